"""Tests of the timewindow baseline: step 1 values by hand, the golden walk-through, steps."""

from __future__ import annotations

import numpy as np
import pytest

from planner.feasibility import check_plan, route_distance_m
from planner.solvers import get_solver, solve_checked
from planner.solvers.base import Reporter
from planner.solvers.timewindow import (
    TimewindowParams,
    TimewindowSolver,
    _Search,
    node_values,
    timewindow_route,
)
from planner.state import MissionState
from planner.synthetic import random_instance


def test_step1_node_values_by_hand(hand_instance):
    """golden_instance: patch 0 is available in division 0 only (100 s), patch 1 in both
    (200 s); both can still earn 1.0. Values: n0 = 1/100, n1 = 1/100 + 1/200, n2 = n3 = 1/200."""
    np.testing.assert_allclose(node_values(hand_instance), [0.01, 0.015, 0.005, 0.005])


def test_step1_state_lowers_potential(hand_instance):
    """A patch the state already covers with a pair has no potential left."""
    inst = hand_instance
    state = MissionState(views_patch=np.array([0, 0]),
                         views_ratings_deg=np.array([[0, 10], [20, 10]], dtype=np.int32))
    np.testing.assert_allclose(node_values(inst, state), [0.0, 0.005, 0.005, 0.005])


def test_golden_walk_through(hand_instance):
    """Step 2 takes n1 (top of division 0) then n3 (n2 ties on value, wins on index, but
    [1, 2] is 50 m > 40 m); step 3 inserts n0 in division 0 (it pairs patch 0) at the front
    (10 + 20 m) rather than after n1 (70 m): [0, 1, 3] = 2.0, the optimum."""
    inst = hand_instance
    search = _Search(inst, None, Reporter(None, 10.0))
    search.initial_trajectory(node_values(inst))
    assert search.route == [1, 3]
    search.insert_by_set_difference()
    assert search.route == [0, 1, 3]
    plan, score = solve_checked("timewindow", inst)
    assert plan.nodes == [0, 1, 3] and score.total == pytest.approx(2.0)


@pytest.mark.parametrize("seed", range(5))
def test_local_search_never_lengthens_and_keeps_set(seed):
    """Step 4 keeps the node set and feasibility and does not increase the distance."""
    inst = random_instance(seed, n_sites=7, max_total_distance_m=500.0)
    search = _Search(inst, None, Reporter(None, 10.0))
    search.initial_trajectory(node_values(inst))
    search.insert_by_set_difference()
    before = list(search.route)
    search.shorten()
    assert sorted(search.route) == sorted(before)
    assert route_distance_m(inst, search.route) <= route_distance_m(inst, before) + 1e-9
    assert search.feasible(search.route)


@pytest.mark.parametrize("seed", range(5))
def test_rounds_and_state(seed):
    """Steps 3-5 repeat at most max_rounds; plans from a state pass the checker."""
    inst = random_instance(seed, max_total_distance_m=300.0, max_distance_per_division_m=150.0)
    route, rounds = timewindow_route(inst, params=TimewindowParams(max_rounds=2))
    assert 1 <= rounds <= 2
    state = MissionState(t_s=900.0, site=1, distance_travelled_m=20.0,
                         visited_nodes=frozenset({0}), views_patch=np.array([2]),
                         views_ratings_deg=np.array([[5, 30]], dtype=np.int32))
    plan = get_solver("timewindow").solve(inst, state=state)
    assert check_plan(inst, plan, state) == []
    assert 0 not in plan.nodes


def test_params_validate():
    """Bad parameters name the field."""
    with pytest.raises(ValueError, match="max_rounds"):
        TimewindowParams(max_rounds=0)
    with pytest.raises(ValueError, match="value_threshold"):
        TimewindowParams(value_threshold=-1.0)
    assert TimewindowSolver(TimewindowParams(max_rounds=1)).params.max_rounds == 1


def _stranding_instance(max_distance_per_division_m=1000.0):
    """Sites S0 = 0 m (start), S1 = 10 m, S2 = 20 m; 1 m/s; two divisions of 100 s; service
    10 s; a per-division cap (so the departure rule binds) unless told otherwise. One patch per
    view, each seen by one node only, so a node's step 1 value is 0.005 per patch.

    node 0 = a (div 0, S1): 1 patch     node 1 = b (div 0, S2): 3 patches
    node 2 = c (div 1, S1): 4 patches, window [100, 105] s: it opens its division
    node 3 = d (div 1, S2): 1 patch

    A driving leg into division 1 leaves at 100 s and arrives 10 s later, after c closes: c is
    reachable only by a rover already at S1 when division 1 begins.
    """
    import dataclasses

    from helpers import build_instance

    patches = iter(range(9))

    def views(n):
        return [(next(patches), 0, 10) for _ in range(n)]

    inst = build_instance([0.0, 10.0, 20.0], [
        (0, 1, 10.0, views(1)), (0, 2, 10.0, views(3)),
        (1, 1, 10.0, views(4)), (1, 2, 10.0, views(1)),
    ], n_patches=9, max_distance_per_division_m=max_distance_per_division_m)
    return dataclasses.replace(inst, node_close_s=np.array([90.0, 90.0, 105.0, 190.0]))


def test_step2_forward_rule_strands_the_rover_and_the_chain_does_not():
    """The source's forward rule takes b (the top of division 0), leaves the rover at S2 and
    misses c; steps 3-5 cannot bring c back (only a visit at S1 ending division 0 reaches it,
    and no insertion ahead of c moves the rover there): 2.5 of 4.5. The chain of largest
    value is a then c (0.025 against b then d, 0.02; by the objective 2.5 against 2.0); from
    it step 3 inserts b ahead of a and d after c: every patch, 4.5. Without the per-division cap the departure rule does not
    bind and the forward trajectory reaches c itself (b, then the 10 m leg leaves at 30 s)."""
    from planner.solvers.timewindow import best_chain

    inst = _stranding_instance()
    values = node_values(inst)
    np.testing.assert_allclose(values, [0.005, 0.015, 0.02, 0.005])
    search = _Search(inst, None, Reporter(None, 10.0))
    assert search.forward_trajectory(values) == [1, 3]
    assert best_chain(inst, values, search.start, search.available) == [0, 2]
    search.route = [1, 3]
    for n in search.route:
        search.scorer.add(n)
    search.insert_by_set_difference()
    search.shorten()
    search.insert_for_lacking()
    assert 2 not in search.route and search.scorer.total == pytest.approx(2.5)
    plan, score = solve_checked("timewindow", inst)
    assert plan.nodes == [1, 0, 2, 3] and score.total == pytest.approx(4.5)
    free = _stranding_instance(max_distance_per_division_m=float("inf"))
    assert _Search(free, None, Reporter(None, 10.0)).forward_trajectory(values) == [1, 2]


def test_step2_keeps_the_forward_trajectory_on_a_tie(hand_instance):
    """golden_instance: the chain of largest value is the forward rule's own [1, 3]; on a
    tie step 2 keeps the source's trajectory."""
    from planner.solvers.timewindow import best_chain

    search = _Search(hand_instance, None, Reporter(None, 10.0))
    values = node_values(hand_instance)
    assert best_chain(hand_instance, values, search.start, search.available) == [1, 3]
    search.initial_trajectory(values)
    assert search.route == [1, 3]


@pytest.mark.parametrize("seed", range(5))
def test_step2_chain_is_feasible_and_worth_at_least_the_forward_rule(seed):
    """On random instances under both caps, from the start and from a state: step 2's
    trajectory passes the time line and the objective values it at least as much as the
    forward rule's."""
    from planner.scoring import score_route

    inst = random_instance(seed, max_total_distance_m=300.0, max_distance_per_division_m=150.0)
    for state in (None, MissionState(t_s=900.0, site=1, distance_travelled_m=20.0,
                                     visited_nodes=frozenset({0}))):
        search = _Search(inst, state, Reporter(None, 10.0))
        values = node_values(inst, state)
        search.initial_trajectory(values)
        assert search.feasible(search.route)
        forward = search.forward_trajectory(values)
        assert (score_route(inst, search.route, state).total
                >= score_route(inst, forward, state).total - 1e-9)
        assert search.scorer.total == pytest.approx(score_route(inst, search.route, state).total)


@pytest.mark.parametrize("seed", range(6))
def test_best_chain_is_the_best_one_node_per_division_route(seed):
    """Where the departure rule binds (a per-division cap) and no total cap or end site
    applies, the chain is exact: feasible as it stands, and worth as much by step 1 as the
    best of every route of at most one node per division (all of them tried), with windows
    narrowed to random parts of their divisions so that the rule and the windows bite."""
    import dataclasses
    import itertools

    from planner.feasibility import schedule, start_of
    from planner.solvers.timewindow import best_chain

    rng = np.random.default_rng(seed)
    inst = random_instance(seed, n_sites=4, n_divisions=4, max_distance_per_division_m=90.0)
    t = inst.division_length_s
    open_s = inst.node_division * t + rng.uniform(0.0, 0.6, inst.n_nodes) * t
    close_s = np.minimum(open_s + rng.uniform(0.0, 0.3, inst.n_nodes) * t,
                         (inst.node_division + 1) * t - inst.node_service_s)
    inst = dataclasses.replace(inst, node_open_s=open_s, node_close_s=close_s)
    values = node_values(inst)
    chain = best_chain(inst, values, start_of(inst), np.ones(inst.n_nodes, dtype=bool))
    assert schedule(inst, chain) is not None
    assert np.all(np.diff(inst.node_division[chain]) > 0)
    per_division = [[None, *np.flatnonzero(inst.node_division == d).tolist()]
                    for d in range(inst.n_divisions)]
    best = max(values[route].sum()
               for pick in itertools.product(*per_division)
               if schedule(inst, route := [n for n in pick if n is not None]) is not None)
    assert values[chain].sum() == pytest.approx(best)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_timewindow_holds_its_share_on_the_martian_skylight(seed):
    """On mars_skylight (48 divisions of 2.05 h, a 10 m overhang all round) timewindow
    reaches at least 85 % of the achievable value (91.3 % when this was written; 79.8 % with
    step 2's forward rule alone, which strands the rover away from the sites whose windows
    open at dawn: docs/results/timewindow.md)."""
    from helpers import SCENARIOS

    from services.pipeline.prepare import prepare

    inst = prepare(SCENARIOS / "mars_skylight.toml").instance
    _, score = solve_checked("timewindow", inst, time_limit_s=30.0, seed=seed)
    assert score.model_value_pct >= 85.0
