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
