"""Tests of planner.scoring: the objective, pairs, state views, and incremental == from scratch."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.plan import Plan, Visit
from planner.scoring import (
    RouteScorer,
    achievable_per_patch,
    pair_matrix,
    score_plan,
    score_route,
    scorer_for,
)
from planner.state import MissionState
from planner.synthetic import random_instance


@pytest.fixture
def hand(build_instance):
    """Three patches; relative thresholds: view 5..40 deg apart, incidence <= 15 deg apart.

    node 0: patch 0 at (0, 10), patch 1 at (0, 10)
    node 1: patch 0 at (20, 12)         -> pairs with node 0 on patch 0 (20, 2)
    node 2: patch 1 at (2, 10)          -> too close to node 0 for patch 1 (2 < 5)
    node 3: patch 1 at (30, 40)         -> incidence too different from node 0 (30 > 15)
    node 4: patch 2 at (0, 0) and (10, 0): a pair inside one node
    """
    return build_instance([0.0, 1.0, 2.0], [
        (0, 0, 1.0, [(0, 0, 10), (1, 0, 10)]),
        (0, 1, 1.0, [(0, 20, 12)]),
        (1, 1, 1.0, [(1, 2, 10)]),
        (1, 2, 1.0, [(1, 30, 40)]),
        (1, 0, 1.0, [(2, 0, 0), (2, 10, 0)]),
    ], n_patches=4)


def test_hand_scores(hand):
    """Singles, a cross-node pair, both rejected pairs, and a within-node pair score as
    worked out in the fixture's docstring."""
    assert score_route(hand, []).total == 0.0
    s = score_route(hand, [0])
    np.testing.assert_allclose(s.per_patch, [0.5, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(score_route(hand, [0, 1]).per_patch, [1.0, 0.5, 0, 0])
    np.testing.assert_allclose(score_route(hand, [0, 2, 3]).per_patch, [0.5, 0.5, 0, 0])
    s = score_route(hand, [4])
    np.testing.assert_allclose(s.per_patch, [0, 0, 1.0, 0])
    assert (s.n_zero, s.n_single, s.n_pair) == (3, 0, 1)


def test_model_value_excludes_unreachable_patches(hand):
    """Patch 3 has no view, patch 1 no possible pair: max = 1 + 0.5 + 1 + 0 = 2.5."""
    s = score_route(hand, [0, 1, 4])
    assert s.max_value == pytest.approx(2.5)
    assert s.total == pytest.approx(2.5)
    assert s.model_value_pct == pytest.approx(100.0)
    assert score_route(hand, [0]).model_value_pct == pytest.approx(40.0)


def test_order_and_repetition_do_not_matter(hand):
    """The score is a set function."""
    assert score_route(hand, [1, 0, 0]).total == score_route(hand, [0, 1]).total


def test_state_views_count(hand):
    """An accepted view from the state pairs with a route view; visited nodes add nothing."""
    state = MissionState(views_patch=np.array([1]), views_ratings_deg=np.array([[20, 10]]),
                         visited_nodes=frozenset({1}))
    s = score_route(hand, [0], state)
    np.testing.assert_allclose(s.per_patch, [0.5, 1.0, 0, 0])  # patch 1: (0,10) vs (20,10)
    assert score_route(hand, [0, 1], state).total == s.total  # node 1 visited: not counted
    # patch 1 was at most 0.5 in the instance; the state makes 1.0 achievable
    assert achievable_per_patch(hand, state)[1] == pytest.approx(1.0)
    assert s.model_value_pct <= 100.0


def test_bad_state_views_are_errors(hand):
    """Wrong rating columns or patch ids raise ValueError naming the field."""
    with pytest.raises(ValueError, match="views_ratings_deg"):
        score_route(hand, [], MissionState(views_patch=np.array([0]),
                                           views_ratings_deg=np.array([[1, 2, 3]])))
    with pytest.raises(ValueError, match="views_patch"):
        score_route(hand, [], MissionState(views_patch=np.array([9]),
                                           views_ratings_deg=np.array([[1, 2]])))
    with pytest.raises(ValueError, match="node outside"):
        score_route(hand, [42])


def test_pair_matrix_bounds_inclusive(hand):
    """Rating differences exactly at rel_min and rel_max qualify."""
    ok = pair_matrix(hand, np.array([[0, 0]]), np.array([[5, 15], [40, 0], [41, 0], [4, 0]]))
    np.testing.assert_array_equal(ok, [[True, True, False, False]])


def test_score_plan_uses_plan_nodes(hand):
    """score_plan scores the plan's visited nodes."""
    plan = Plan(visits=(Visit(0, 0.0, 0.0, 1.0), Visit(1, 2.0, 2.0, 3.0)))
    assert score_plan(hand, plan).total == score_route(hand, [0, 1]).total


def test_scorer_gain_add_remove(hand):
    """gain predicts add; remove returns the loss; excluded nodes refuse."""
    sc = RouteScorer(hand)
    assert sc.gain(0) == pytest.approx(1.0)
    assert sc.add(0) == pytest.approx(1.0)
    assert sc.gain(0) == 0.0 and sc.add(0) == 0.0
    assert sc.gain(1) == pytest.approx(0.5)
    sc.add(1)
    other = sc.copy()
    assert sc.remove(0) == pytest.approx(1.0)  # patch 0 keeps a single from node 1
    assert other.total == pytest.approx(1.5) and sc.total == pytest.approx(0.5)
    sc2 = RouteScorer(hand, MissionState(visited_nodes=frozenset({4}),
                                         views_ratings_deg=np.zeros((0, 2), np.int32)))
    assert sc2.gain(4) == 0.0
    with pytest.raises(ValueError, match="already visited"):
        sc2.add(4)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), ops=st.lists(st.integers(0, 10_000), max_size=40),
       with_state=st.booleans())
def test_incremental_equals_from_scratch(seed, ops, with_state):
    """RouteScorer's total equals score_route exactly after every add/remove; gains match."""
    inst = random_instance(seed, n_sites=4, n_divisions=3, n_patches=6, view_prob=0.6)
    state = None
    if with_state:
        rng = np.random.default_rng(seed)
        w = int(rng.integers(0, 4))
        state = MissionState(views_patch=rng.integers(0, 6, w),
                             views_ratings_deg=rng.integers(-45, 60, (w, 2)).astype(np.int32),
                             visited_nodes=frozenset({0}))
    sc = RouteScorer(inst, state)
    current: set[int] = set()
    for op in ops:
        n = op % inst.n_nodes
        if state is not None and n in state.visited_nodes:
            assert sc.gain(n) == 0.0
            continue
        before = sc.total
        if n in current:
            predicted = sc.loss(n)
            loss = sc.remove(n)
            assert predicted == loss  # bit for bit, and loss() changed nothing
            current.discard(n)
            assert loss == pytest.approx(before - sc.total)
        else:
            g = sc.gain(n)
            assert sc.add(n) == pytest.approx(g)
            current.add(n)
            assert g >= 0.0  # adding a visit never lowers the score
        ref = score_route(inst, sorted(current), state)
        assert sc.total == ref.total
        np.testing.assert_array_equal(sc.score().per_patch, ref.per_patch)
        assert 0.0 <= ref.total <= ref.max_value + 1e-9
    assert scorer_for(inst, current, state).total == score_route(inst, sorted(current), state).total


@pytest.mark.parametrize("seed", range(10))
def test_achievable_is_the_score_of_every_view_with_the_state(seed):
    """achievable_per_patch == max(best_score, score of all instance views + state views)."""
    inst = random_instance(seed, n_sites=4, n_patches=6)
    rng = np.random.default_rng(seed)
    w = int(rng.integers(1, 6))
    state = MissionState(views_patch=rng.integers(0, 6, w),
                         views_ratings_deg=rng.integers(-60, 80, (w, 2)).astype(np.int32))
    every = score_route(inst, range(inst.n_nodes), state).per_patch
    np.testing.assert_allclose(achievable_per_patch(inst, state),
                               np.maximum(inst.best_score, every))
    np.testing.assert_allclose(achievable_per_patch(inst), inst.best_score)


def test_scorer_matches_on_within_node_pairs(hand):
    """Every subset of the hand instance (which has a pair inside node 4) scores the same
    incrementally and from scratch."""
    from itertools import combinations

    for r in range(hand.n_nodes + 1):
        for subset in combinations(range(hand.n_nodes), r):
            sc = scorer_for(hand, subset[::-1])
            assert sc.total == score_route(hand, subset).total
            for n in subset:
                copy = sc.copy()
                assert sc.loss(n) == copy.remove(n)  # within-node pairs taken off once
                rest = [m for m in subset if m != n]
                assert copy.total == score_route(hand, rest).total


# ----- caches and the vectorised paths ---------------------------------------------------

def _random_state(inst, rng, w, visited=()):
    return MissionState(views_patch=rng.integers(0, inst.n_patches, w),
                        views_ratings_deg=rng.integers(-60, 80, (w, inst.n_ratings)).astype(np.int32),
                        visited_nodes=frozenset(visited))


def _scorer_arrays(sc):
    return [sc._n_views, sc._n_pairs, sc._partner_count]


@pytest.mark.parametrize("seed", range(6))
def test_cached_index_equals_a_fresh_build(seed, monkeypatch):
    """Scores, counters and achievable values from the warm caches equal those built from
    empty caches, and a build in tiny chunks (many chunk boundaries) equals both."""
    from planner import scoring

    inst = random_instance(seed, n_sites=5, n_patches=7, view_prob=0.7)
    rng = np.random.default_rng(seed)
    state = _random_state(inst, rng, 9, visited={0})
    route = [int(n) for n in rng.choice(np.arange(1, inst.n_nodes), 6, replace=False)]

    def snapshot():
        sc = scorer_for(inst, route, state)
        return (sc.total, sc.score().max_value, *_scorer_arrays(sc),
                achievable_per_patch(inst, state), score_route(inst, route, state).per_patch,
                scoring._pair_table(inst).partner.copy())

    snapshot()  # warm every cache
    assert inst in scoring._STATE_CACHE and inst in scoring._INDEX_CACHE
    warm = snapshot()
    for cache in (scoring._STATE_CACHE, scoring._PAIR_CACHE, scoring._INDEX_CACHE,
                  scoring._BY_PATCH_CACHE, scoring._R32_CACHE):
        cache.pop(inst, None)
    fresh = snapshot()
    for cache in (scoring._STATE_CACHE, scoring._PAIR_CACHE, scoring._INDEX_CACHE):
        cache.pop(inst, None)
    monkeypatch.setattr(scoring, "_CHUNK_PAIRS", 3)
    chunked = snapshot()
    for a, b, c in zip(warm, fresh, chunked, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


_STATE_FIELDS = ("n_views", "n_pairs", "partner_count", "cross", "achievable")


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("chunk", [None, 3])
@pytest.mark.parametrize("best_known", [True, False])
def test_state_index_extended_by_appended_views_equals_a_rebuild(seed, chunk, best_known,
                                                                 monkeypatch):
    """A state whose views extend a cached state's is indexed from that entry, and every
    counter and achievable value equals a rebuild from nothing, bit for bit (also with
    ``best_score`` zero, where whether the instance alone has a pair must be asked)."""
    from dataclasses import replace

    from planner import scoring

    if chunk is not None:
        monkeypatch.setattr(scoring, "_CHUNK_PAIRS", chunk)
    inst = random_instance(seed, n_sites=5, n_patches=6, view_prob=0.7)
    if not best_known:
        inst = replace(inst, best_score=np.zeros(inst.n_patches))
    rng = np.random.default_rng(seed)
    full = _random_state(inst, rng, 24)
    scoring._STATE_CACHE.pop(inst, None)
    builds = []
    real_build = scoring._build_state_index
    monkeypatch.setattr(scoring, "_build_state_index",
                        lambda *a: builds.append(1) or real_build(*a))
    cuts = [1, 2, 5, 6, 13, 24]
    for w in cuts:
        s_patch, s_rat = full.views_patch[:w], full.views_ratings_deg[:w].astype(float)
        got = scoring._state_index(inst, s_patch, s_rat)
        want = real_build(inst, s_patch.astype(np.int64), s_rat)
        for name in _STATE_FIELDS:
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        best = np.asarray(inst.best_score, dtype=float)
        moot = best >= inst.score_single + np.maximum(inst.score_stereo, 0.0)
        held = (want.n_views > 0) & ~moot  # where the answer can change a value
        np.testing.assert_array_equal(got.has_pair[held], want.has_pair[held])
        state = MissionState(views_patch=s_patch, views_ratings_deg=full.views_ratings_deg[:w])
        route = [int(n) for n in rng.choice(inst.n_nodes, 4, replace=False)]
        sc = scorer_for(inst, route, state)
        assert sc.total == score_route(inst, route, state).total
    assert len(builds) == 1  # only the first state was built from nothing


def test_state_index_of_changed_views_is_rebuilt(hand):
    """A state whose earlier views differ from every cached entry's is built from nothing."""
    from planner import scoring

    a = MissionState(views_patch=np.array([1]), views_ratings_deg=np.array([[20, 10]]))
    b = MissionState(views_patch=np.array([1, 1]), views_ratings_deg=np.array([[1, 10], [20, 10]]))
    assert achievable_per_patch(hand, a)[1] == pytest.approx(1.0)
    np.testing.assert_array_equal(
        achievable_per_patch(hand, b),
        scoring._build_state_index(hand, b.views_patch, b.views_ratings_deg.astype(float)).achievable)


def test_two_instances_never_share_a_cache_entry():
    """Two instances with the same shapes and the same state views but different pair
    thresholds keep separate entries and score differently; a dropped instance's entries go."""
    import gc
    import weakref
    from dataclasses import replace

    from planner import scoring

    a = random_instance(3, n_sites=4, n_patches=5, view_prob=0.8)
    b = replace(a, rel_min_deg=a.rel_min_deg + 1000.0)  # no pair can qualify in b
    rng = np.random.default_rng(0)
    state = _random_state(a, rng, 6)
    route = list(range(a.n_nodes))
    sa, sb = scorer_for(a, route, state), scorer_for(b, route, state)
    assert scoring._INDEX_CACHE[a] is not scoring._INDEX_CACHE[b]
    assert scoring._STATE_CACHE[a] is not scoring._STATE_CACHE[b]
    assert sb.score().n_pair == 0 and score_route(b, route, state).n_pair == 0
    assert sa.score().n_pair == score_route(a, route, state).n_pair > 0
    assert sa.total == score_route(a, route, state).total
    assert sb.total == score_route(b, route, state).total < sa.total
    gc.collect()  # earlier tests' garbage goes first, so only b can go below
    n_before = len(scoring._STATE_CACHE)
    b_ref = weakref.ref(b)
    del b, sb
    gc.collect()
    assert b_ref() is None and a in scoring._STATE_CACHE
    assert len(scoring._STATE_CACHE) == n_before - 1


def test_state_cache_is_keyed_by_the_views_not_the_object(hand):
    """Equal views in a new state object hit the same entry; views changed in place do not."""
    from planner import scoring

    state = MissionState(views_patch=np.array([1]), views_ratings_deg=np.array([[20, 10]]))
    assert achievable_per_patch(hand, state)[1] == pytest.approx(1.0)
    same = MissionState(views_patch=np.array([1]), views_ratings_deg=np.array([[20, 10]]))
    n = len(scoring._STATE_CACHE[hand])
    achievable_per_patch(hand, same)
    assert len(scoring._STATE_CACHE[hand]) == n
    state.views_ratings_deg[0] = (1, 10)  # 1 deg from node 0's view: no longer a pair
    assert achievable_per_patch(hand, state)[1] == pytest.approx(0.5)
    assert score_route(hand, [0], state).per_patch[1] == pytest.approx(0.5)


@pytest.mark.parametrize("seed", range(8))
def test_gains_equal_gain_bit_for_bit(seed):
    """The vectorised gains() equals gain() exactly, with state, counted and excluded nodes."""
    inst = random_instance(seed, n_sites=5, n_patches=8, view_prob=0.6)
    rng = np.random.default_rng(seed)
    sc = RouteScorer(inst, _random_state(inst, rng, 4, visited={0, 1}))
    for n in rng.choice(np.arange(2, inst.n_nodes), 3, replace=False):
        sc.add(int(n))
    nodes = rng.integers(0, inst.n_nodes, 40)
    got = sc.gains(nodes)
    assert got.dtype == float and got.shape == (40,)
    assert [float(g) for g in got] == [sc.gain(int(n)) for n in nodes]
    assert sc.gains([]).shape == (0,)
    assert sc.gains(n for n in [0, 1]).tolist() == [0.0, 0.0]  # excluded: nothing to gain


@pytest.mark.parametrize("seed", range(5))
def test_pair_table_is_pair_matrix(seed):
    """Each view's partner list is exactly the other views of its patch that pair_matrix
    accepts, in ascending order."""
    from planner.scoring import _pair_table

    inst = random_instance(seed, n_sites=4, n_patches=3, view_prob=0.9)
    tab = _pair_table(inst)
    for v in range(inst.n_views):
        same = np.flatnonzero(inst.view_patch == inst.view_patch[v])
        ok = pair_matrix(inst, inst.view_ratings_deg[[v]], inst.view_ratings_deg[same])[0]
        want = same[ok & (same != v)]
        np.testing.assert_array_equal(tab.partner[tab.partner_ptr[v]:tab.partner_ptr[v + 1]], want)
