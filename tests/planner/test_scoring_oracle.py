"""planner.scoring against its pair-table predecessor (tests/scoring_reference.py): same bits.

The scorer stopped listing every pair of views (issue 14); these tests hold it to the scores,
counters, gains and achievable values of the implementation it replaced, on every built-in
scenario and on random small instances with thresholds that exercise each window shape.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scoring_reference as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import scoring as cur
from planner.state import MissionState
from planner.synthetic import random_instance

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted([*ROOT.glob("scenarios/*.toml"), *ROOT.glob("scenarios/variants/*.toml")])


def _state(inst, rng, n_visited: int, jitter: bool) -> MissionState:
    """Visited nodes with a random half of their views accepted (ratings jittered off the
    integer grid when ``jitter``, as achieved ratings may be), plus a few foreign views."""
    visited = rng.choice(inst.n_nodes, min(n_visited, inst.n_nodes), replace=False)
    idx = np.concatenate([np.arange(inst.node_view_ptr[n], inst.node_view_ptr[n + 1])
                          for n in visited]) if visited.size else np.zeros(0, dtype=np.int64)
    idx = idx[rng.random(idx.size) < 0.5]
    patch = np.r_[inst.view_patch[idx], rng.integers(0, inst.n_patches, 5)].astype(np.int64)
    ratings = np.vstack([inst.view_ratings_deg[idx].astype(float),
                         rng.integers(-60, 80, (5, inst.n_ratings)).astype(float)])
    if jitter:
        ratings = ratings + rng.uniform(-0.6, 0.6, ratings.shape)
    return MissionState(views_patch=patch, views_ratings_deg=ratings,
                        visited_nodes=frozenset(int(n) for n in visited))


def _assert_same(inst, route, state) -> None:
    """Every public figure and every counter agrees exactly between the two scorers."""
    if state is not None:  # a scorer refuses visited nodes; score_route ignores them
        route = [n for n in route if n not in state.visited_nodes]
    a, b = ref.score_route(inst, route, state), cur.score_route(inst, route, state)
    assert (a.total, a.max_value) == (b.total, b.max_value)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(ref.achievable_per_patch(inst, state),
                                  cur.achievable_per_patch(inst, state))
    sa, sb = ref.scorer_for(inst, route, state), cur.scorer_for(inst, route, state)
    assert sa.total == sb.total == b.total
    for name in ("_n_views", "_n_pairs", "_partner_count"):
        np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name))
    every = np.arange(inst.n_nodes)
    np.testing.assert_array_equal(sa.gains(every), sb.gains(every))
    for n in route[:3]:  # removal keeps the counters equal too
        if n in sa:
            assert sa.remove(n) == sb.remove(n)
            np.testing.assert_array_equal(sa._partner_count, sb._partner_count)


@pytest.mark.parametrize("grid", [False, True], ids=["cost-chosen", "grid"])
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_built_in_scenarios_score_as_before(path, grid, tmp_path, monkeypatch):
    """Random routes, with and without a mid-mission state, on every built-in scenario (batch
    adds as the cost rule picks them, and all on the occupancy grid)."""
    from services.pipeline.prepare import prepare

    if grid:
        monkeypatch.setattr(cur, "_grid_pays", lambda inst, views: True)
    inst = prepare(path, cache_dir=tmp_path).instance
    rng = np.random.default_rng(len(path.stem))
    for size in (0, 8, min(60, inst.n_nodes)):
        route = [int(n) for n in rng.choice(inst.n_nodes, size, replace=False)]
        _assert_same(inst, route, None)
        _assert_same(inst, route, _state(inst, rng, 10, jitter=size == 8))


# thresholds: as built, no lower bound on either rating, an open upper bound, a band
# narrower than a degree, and pairs impossible
THRESHOLDS = [None, ([0.0, 0.0], [30.0, 15.0]), ([5.0, 0.0], [np.inf, 20.0]),
              ([10.0, 2.0], [10.5, 60.0]), ([50.0, 0.0], [40.0, 15.0])]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), which=st.integers(0, len(THRESHOLDS) - 1),
       jitter=st.booleans(), size=st.integers(0, 30))
def test_random_instances_score_as_before(seed, which, jitter, size):
    """Random instances and thresholds: the same scores, counters and gains."""
    inst = random_instance(seed, n_sites=6, n_divisions=3, n_patches=7, view_prob=0.7)
    if THRESHOLDS[which] is not None:
        lo, hi = THRESHOLDS[which]
        inst = replace(inst, rel_min_deg=np.array(lo), rel_max_deg=np.array(hi))
    rng = np.random.default_rng(seed)
    route = [int(n) for n in rng.choice(inst.n_nodes, min(size, inst.n_nodes), replace=False)]
    _assert_same(inst, route, None)
    _assert_same(inst, route, _state(inst, rng, 3, jitter))


def test_within_node_pairs_score_as_before():
    """Several views of one patch in one node (pairs inside a visit) score as before."""
    from helpers import build_instance

    inst = build_instance([0.0, 1.0], [
        (0, 0, 1.0, [(0, 0, 10), (0, 10, 10), (0, 20, 11), (1, 3, 0)]),
        (0, 1, 1.0, [(0, 30, 12), (1, 0, 0), (1, 9, 0)]),
        (1, 1, 1.0, [(0, 1, 10), (1, 40, 40)]),
    ], n_patches=3)
    for route in ([], [0], [1], [0, 1], [0, 1, 2], [2, 1]):
        _assert_same(inst, route, None)
        _assert_same(inst, route, _state(inst, np.random.default_rng(len(route)), 1, False))


def test_no_pair_list_is_built_by_the_scorer():
    """Scoring, gains, adds and states never build the O(pairs) table (only exact asks)."""
    inst = random_instance(5, n_sites=6, n_patches=7, view_prob=0.8)
    rng = np.random.default_rng(0)
    state = _state(inst, rng, 2, False)
    sc = cur.scorer_for(inst, [n for n in range(0, inst.n_nodes, 2)
                               if n not in state.visited_nodes], state)
    sc.gains(range(inst.n_nodes))
    cur.achievable_per_patch(inst, _state(inst, rng, 3, True))
    assert inst not in cur._PAIR_CACHE


@pytest.mark.parametrize("which", range(len(THRESHOLDS)))
@pytest.mark.parametrize("seed", range(4))
def test_add_many_counts_as_adding_one_by_one(seed, which, monkeypatch):
    """The occupancy-grid batch add leaves every counter as sequential adds do, from an empty
    scorer and on top of a state and earlier nodes, with pairs inside nodes."""
    monkeypatch.setattr(cur, "_ADD_MANY_MIN", 0)
    monkeypatch.setattr(cur, "_grid_pays", lambda inst, views: True)
    inst = random_instance(seed, n_sites=6, n_patches=5, view_prob=0.8)
    if THRESHOLDS[which] is not None:
        lo, hi = THRESHOLDS[which]
        inst = replace(inst, rel_min_deg=np.array(lo), rel_max_deg=np.array(hi))
    rng = np.random.default_rng(seed)
    state = _state(inst, rng, 2, jitter=True)
    free = [n for n in range(inst.n_nodes) if n not in state.visited_nodes]
    first, rest = free[::3], [n for n in free if n % 3]
    one = cur.RouteScorer(inst, state)
    many = cur.RouteScorer(inst, state)
    for n in first:
        one.add(n)
        many.add(n)
    gain_one = sum(one.add(n) for n in rest)
    gain_many = many.add_many(rest + rest[:2])  # repeats and counted nodes are no-ops
    assert gain_many == pytest.approx(gain_one)
    assert many.total == one.total
    for name in ("_n_views", "_n_pairs", "_partner_count", "_visited", "_value"):
        np.testing.assert_array_equal(getattr(many, name), getattr(one, name))
    with pytest.raises(ValueError, match="already visited"):
        many.add_many(sorted(state.visited_nodes))


def test_add_many_with_pairs_inside_nodes(monkeypatch):
    """Within-node pairs (several views of one patch in one visit) count once in a batch."""
    from helpers import build_instance

    monkeypatch.setattr(cur, "_ADD_MANY_MIN", 0)
    monkeypatch.setattr(cur, "_grid_pays", lambda inst, views: True)
    inst = build_instance([0.0, 1.0], [
        (0, 0, 1.0, [(0, 0, 10), (0, 10, 10), (0, 20, 11), (1, 3, 0)]),
        (0, 1, 1.0, [(0, 30, 12), (1, 0, 0), (1, 9, 0)]),
        (1, 1, 1.0, [(0, 1, 10), (1, 40, 40)]),
    ], n_patches=3)
    for nodes in ([0], [1], [0, 1], [0, 1, 2]):
        one, many = cur.RouteScorer(inst), cur.RouteScorer(inst)
        for n in nodes:
            one.add(n)
        many.add_many(nodes)
        for name in ("_n_views", "_n_pairs", "_partner_count"):
            np.testing.assert_array_equal(getattr(many, name), getattr(one, name))
        assert many.total == ref.score_route(inst, nodes).total


def test_grid_is_chosen_for_many_nodes_and_not_for_a_few(tmp_path):
    """The cost rule sends a whole instance to the grid and a short route to the search."""
    from services.pipeline.prepare import prepare

    inst = prepare(ROOT / "scenarios" / "lacus_mortis.toml", cache_dir=tmp_path).instance
    ptr = inst.node_view_ptr
    assert cur._grid_pays(inst, np.arange(inst.n_views))
    assert not cur._grid_pays(inst, np.arange(ptr[0], ptr[20]))


@pytest.mark.parametrize("which", range(len(THRESHOLDS)))
def test_views_with_a_partner_match_the_pair_table(which, monkeypatch):
    """views_with_a_partner is the pair table's non-empty rows, on the grid and by search."""
    inst = random_instance(which, n_sites=6, n_patches=5, view_prob=0.8)
    if THRESHOLDS[which] is not None:
        lo, hi = THRESHOLDS[which]
        inst = replace(inst, rel_min_deg=np.array(lo), rel_max_deg=np.array(hi))
    want = np.diff(ref._pair_table(inst).partner_ptr) > 0
    np.testing.assert_array_equal(cur.views_with_a_partner(inst), want)
    monkeypatch.setattr(cur, "_grid_dims", lambda inst: None)  # the window search instead
    np.testing.assert_array_equal(cur.views_with_a_partner(inst), want)
