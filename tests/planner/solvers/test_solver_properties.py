"""Hypothesis properties every solver must satisfy on small random instances and states."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.feasibility import check_plan
from planner.scoring import score_route
from planner.solvers import SOLVER_NAMES, get_solver, solve_checked
from planner.state import MissionState
from planner.synthetic import random_instance

HEURISTICS = ("greedy", "timewindow")
#: routing uses its whole time limit, so it gets a short one and fewer examples here; its
#: determinism under deterministic search limits is tested in test_routing.py
OWN_SOLVERS = tuple(n for n in SOLVER_NAMES if n != "routing")
PROPERTY = settings(max_examples=20, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def instances(draw):
    """A small random instance, with or without binding distance caps."""
    seed = draw(st.integers(0, 100_000))
    total = draw(st.sampled_from([float("inf"), 150.0, 300.0]))
    per_div = draw(st.sampled_from([float("inf"), 80.0, 150.0]))
    return random_instance(seed, n_sites=draw(st.integers(2, 5)),
                           n_divisions=draw(st.integers(1, 3)),
                           n_patches=draw(st.integers(1, 8)),
                           max_total_distance_m=total, max_distance_per_division_m=per_div)


@st.composite
def instance_and_state(draw):
    """An instance and a mid-mission state on it (whose distances may exceed the caps)."""
    inst = draw(instances())
    cap_total, cap_div = 200.0, 100.0
    t_s = draw(st.floats(0.0, inst.division_length_s * inst.n_divisions))
    n_views = draw(st.integers(0, 3))
    visited = (draw(st.sets(st.integers(0, inst.n_nodes - 1), max_size=2))
               if inst.n_nodes else set())
    state = MissionState(
        t_s=t_s, site=draw(st.integers(0, inst.n_sites - 1)),
        distance_travelled_m=draw(st.floats(0.0, cap_total)),
        distance_in_division_m=draw(st.floats(0.0, cap_div)), visited_nodes=frozenset(visited),
        views_patch=np.array(draw(st.lists(st.integers(0, inst.n_patches - 1),
                                           min_size=n_views, max_size=n_views)), dtype=np.int64),
        views_ratings_deg=np.array(draw(st.lists(st.tuples(st.integers(-45, 45),
                                                           st.integers(0, 70)),
                                                 min_size=n_views, max_size=n_views)),
                                   dtype=np.int32).reshape(n_views, 2))
    return inst, state


def _check_solver(name, inst, state, time_limit_s):
    plan, score = solve_checked(name, inst, state=state, time_limit_s=time_limit_s)
    assert check_plan(inst, plan, state) == []
    assert not set(plan.nodes) & state.visited_nodes
    assert 0.0 <= score.total <= score.max_value + 1e-9
    assert score.total == score_route(inst, plan.nodes, state).total


@pytest.mark.parametrize("name", OWN_SOLVERS)
@PROPERTY
@given(case=instance_and_state())
def test_plan_passes_checker_and_score_in_range(name, case):
    """Every solver's plan passes the checker (solve_checked raises otherwise), and its
    score lies in [0, achievable]."""
    _check_solver(name, *case, time_limit_s=2.0)


@settings(max_examples=15, deadline=None)
@given(case=instance_and_state())
def test_routing_plan_passes_checker_and_score_in_range(case):
    """The same for the routing solver, at a short time limit, on the same states (those past
    a cap included)."""
    _check_solver("routing", *case, time_limit_s=0.3)


@PROPERTY
@given(inst=instances())
def test_heuristics_never_beat_exact(inst):
    """exact is the oracle: greedy and timewindow score at most its optimum."""
    exact_plan, exact = solve_checked("exact", inst, time_limit_s=10.0)
    assert exact_plan.info["optimal"]
    for name in HEURISTICS:
        assert solve_checked(name, inst)[1].total <= exact.total + 1e-9


@PROPERTY
@given(inst=instances())
def test_adding_a_visit_never_lowers_the_score(inst):
    """The objective is monotone in the visited set."""
    plan, score = solve_checked("greedy", inst)
    for node in range(inst.n_nodes):
        assert score_route(inst, [*plan.nodes, node]).total >= score.total


@pytest.mark.parametrize("name", OWN_SOLVERS)
@settings(max_examples=8, deadline=None)
@given(inst=instances(), seed=st.integers(0, 5))
def test_same_seed_same_plan(name, inst, seed):
    """Determinism: the same instance and seed give the same visits."""
    a = get_solver(name).solve(inst, seed=seed, time_limit_s=2.0)
    b = get_solver(name).solve(inst, seed=seed, time_limit_s=2.0)
    assert a.visits == b.visits


class _BadSolver:
    """Returns a plan that teleports: arrives at once wherever it goes."""

    name = "bad"

    def solve(self, instance, *, state=None, time_limit_s=10.0, seed=0, on_progress=None):
        from planner.plan import Plan, Visit

        n = int(np.argmax(instance.distance_m[instance.start_site, instance.node_site]))
        start = float(instance.node_open_s[n])
        return Plan(visits=(Visit(n, 0.0, start, start + instance.node_service_s[n]),))


def test_solve_checked_never_returns_an_invalid_plan():
    """A plan failing the checker raises InvalidPlanError naming the solver and the problem."""
    from planner.solvers import InvalidPlanError, Solver

    assert isinstance(_BadSolver(), Solver)
    with pytest.raises(InvalidPlanError, match="'bad'.*travel"):
        solve_checked(_BadSolver(), random_instance(0))


def test_get_solver_names():
    """Every registered name resolves to a solver with that name; unknown names list them."""
    for name in SOLVER_NAMES:
        assert get_solver(name).name == name
    with pytest.raises(ValueError, match="greedy"):
        get_solver("nope")


@pytest.mark.parametrize("name", OWN_SOLVERS)
def test_progress_is_reported_and_monotone(name):
    """on_progress receives Progress events whose best value never decreases and ends at the
    plan's value."""
    from planner.solvers import Progress

    inst = random_instance(3, max_total_distance_m=300.0)
    events: list[Progress] = []
    plan, score = solve_checked(name, inst, on_progress=events.append)
    assert events
    best = [e.best_value for e in events]
    assert best == sorted(best)
    assert best[-1] == pytest.approx(score.total)
    assert all(e.elapsed_s >= 0 for e in events)


@st.composite
def tiny_instance_and_state(draw):
    """At most 3 sites x 3 divisions, with or without a mid-mission state."""
    seed = draw(st.integers(0, 100_000))
    inst = random_instance(seed, n_sites=draw(st.integers(1, 3)),
                           n_divisions=draw(st.integers(1, 3)),
                           n_patches=draw(st.integers(1, 5)), view_prob=0.6,
                           max_total_distance_m=draw(st.sampled_from([float("inf"), 80.0, 200.0])),
                           max_distance_per_division_m=draw(st.sampled_from([float("inf"), 60.0])))
    if not draw(st.booleans()) or inst.n_nodes == 0:
        return inst, None
    state = MissionState(
        t_s=draw(st.floats(0.0, inst.division_length_s * inst.n_divisions)),
        site=draw(st.integers(0, inst.n_sites - 1)),
        distance_travelled_m=draw(st.floats(0.0, 100.0)),
        visited_nodes=frozenset(draw(st.sets(st.integers(0, inst.n_nodes - 1), max_size=2))),
        views_patch=np.array([draw(st.integers(0, inst.n_patches - 1))]),
        views_ratings_deg=np.array([[draw(st.integers(-45, 45)), draw(st.integers(0, 70))]],
                                   dtype=np.int32))
    return inst, state


@PROPERTY
@given(case=tiny_instance_and_state())
def test_exact_equals_brute_force(brute_force, case):
    """exact's value is the brute-force optimum over every feasible time-ordered route."""
    inst, state = case
    plan, score = solve_checked("exact", inst, state=state, time_limit_s=10.0)
    assert plan.info["optimal"]
    assert score.total == pytest.approx(brute_force(inst, state)[0], abs=1e-9)
