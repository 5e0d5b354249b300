"""Tests of the exact CP-SAT solver: a hand-solved golden instance, brute force, guard, state."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from helpers import brute_force, build_instance, golden_instance

from planner.feasibility import check_plan
from planner.solvers import get_solver, solve_checked
from planner.solvers.exact import (
    SCORE_UNITS_PER_POINT,
    ExactParams,
    ExactSolver,
    build_model,
    to_score_units,
)
from planner.state import MissionState
from planner.synthetic import random_instance


def test_golden_optimum():
    """The hand-worked optimum of golden_instance's docstring."""
    plan, score = solve_checked("exact", golden_instance())
    assert plan.nodes == [0, 1, 3]
    assert score.total == pytest.approx(2.0)
    assert plan.info["optimal"] is True
    assert plan.info["upper_bound"] == pytest.approx(2.0)


def test_golden_per_division_cap():
    """A 25 m per-division cap excludes node 1: the optimum drops to [0, 2, 3] = 1.5."""
    inst = golden_instance(max_distance_per_division_m=25.0)
    plan, score = solve_checked("exact", inst)
    assert plan.nodes == [0, 2, 3]
    assert score.total == pytest.approx(1.5)
    assert brute_force(inst)[0] == pytest.approx(1.5)


@pytest.mark.parametrize("seed", range(8))
def test_exact_equals_brute_force(seed):
    """On tiny random instances with binding caps, exact finds the brute-force optimum."""
    rng = np.random.default_rng(seed)
    inst = random_instance(seed, n_sites=3, n_divisions=3, n_patches=5, view_prob=0.6,
                           max_total_distance_m=float(rng.uniform(60, 250)),
                           max_distance_per_division_m=float(rng.uniform(40, 120)))
    plan, score = solve_checked("exact", inst, time_limit_s=10.0)
    expect, _ = brute_force(inst)
    assert plan.info["optimal"]
    assert score.total == pytest.approx(expect, abs=1e-9)
    assert plan.info["upper_bound"] >= score.total - 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_exact_equals_brute_force_from_a_state(seed):
    """From a mid-mission state (site, time, distance, visited nodes, accepted views)."""
    inst = random_instance(seed, n_sites=3, n_divisions=3, n_patches=5, view_prob=0.6,
                           max_total_distance_m=200.0, max_distance_per_division_m=100.0)
    state = MissionState(t_s=inst.division_length_s * 0.5, site=1, distance_travelled_m=40.0,
                         distance_in_division_m=30.0, visited_nodes=frozenset({0}),
                         views_patch=np.array([0, 1]),
                         views_ratings_deg=np.array([[10, 20], [-30, 5]], dtype=np.int32))
    plan, score = solve_checked("exact", inst, state=state)
    assert check_plan(inst, plan, state) == []
    assert 0 not in plan.nodes
    assert score.total == pytest.approx(brute_force(inst, state)[0], abs=1e-9)


def test_exact_from_a_state_over_the_caps():
    """A state already past both caps allows only zero-length legs; exact agrees with brute
    force."""
    inst = random_instance(2, n_sites=3, n_divisions=3, n_patches=5, view_prob=0.6,
                           max_total_distance_m=100.0, max_distance_per_division_m=60.0)
    state = MissionState(t_s=0.0, site=0, distance_travelled_m=150.0,
                         distance_in_division_m=80.0,
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    plan, score = solve_checked("exact", inst, state=state)
    assert all(inst.node_site[n] == 0 for n in plan.nodes)
    assert score.total == pytest.approx(brute_force(inst, state)[0])


def test_end_site_deadline():
    """With an end site, the optimum respects the return deadline (OPTW depot)."""
    inst = golden_instance(end_site=0, end_by_s=150.0, max_total_distance_m=float("inf"))
    plan, score = solve_checked("exact", inst)
    assert score.total == pytest.approx(brute_force(inst)[0])
    assert plan.visits[-1].depart_s + inst.distance_m[inst.node_site[plan.nodes[-1]], 0] <= 150.0


def test_size_guard_refuses_before_solving():
    """A big instance raises ValueError naming the size and 'routing', without solving."""
    inst = random_instance(0, n_sites=30, n_divisions=12, n_patches=50, view_prob=0.3)
    with pytest.raises(ValueError, match="too large.*routing"):
        get_solver("exact").solve(inst, time_limit_s=60.0)
    with pytest.raises(ValueError, match="pair variables"):
        build_model(random_instance(1), params=ExactParams(max_pair_vars=3))


@pytest.mark.timed
def test_size_guard_refuses_quickly():
    """The size guard answers in well under 5 s although the time limit is 60 s."""
    inst = random_instance(0, n_sites=30, n_divisions=12, n_patches=50, view_prob=0.3)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="too large"):
        get_solver("exact").solve(inst, time_limit_s=60.0)
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.timed
def test_time_limit_is_kept():
    """A 0.5 s limit on a mid-size instance returns within 5 s (model building included)."""
    inst = random_instance(3, n_sites=8, n_divisions=4, n_patches=25, view_prob=0.4,
                           max_total_distance_m=400.0)
    t0 = time.perf_counter()
    solve_checked("exact", inst, time_limit_s=0.5)
    assert time.perf_counter() - t0 < 5.0


def test_time_limit_returns_best_with_bound():
    """At a short time limit a mid-size instance still yields a valid plan with a bound."""
    inst = random_instance(3, n_sites=8, n_divisions=4, n_patches=25, view_prob=0.4,
                           max_total_distance_m=400.0)
    plan, score = solve_checked("exact", inst, time_limit_s=0.5)
    ub = plan.info["upper_bound"]
    assert ub is None or ub >= score.total - 1e-9
    if plan.info["optimal"]:
        assert ub == pytest.approx(score.total)


def test_score_units_round_trip():
    """to_score_units owns the objective's integer scale and round-trips usual scores."""
    s = np.array([0.5, 1.0, 0.25, 0.0, 1.234567])
    np.testing.assert_allclose(to_score_units(s) / SCORE_UNITS_PER_POINT, s, atol=1e-6)
    assert to_score_units(0.5).dtype == np.int64


def test_params_validate():
    """Bad parameters name the field."""
    with pytest.raises(ValueError, match="max_arcs"):
        ExactParams(max_arcs=0)
    with pytest.raises(ValueError, match="time_limit_s"):
        ExactSolver().solve(golden_instance(), time_limit_s=0.0)


def test_unsupported_end_site_with_division_cap():
    """The one combination the model does not cover is refused with a reason."""
    inst = golden_instance(end_site=0, end_by_s=200.0, max_distance_per_division_m=50.0)
    with pytest.raises(ValueError, match="per-division"):
        build_model(inst)


def test_deterministic_for_seed():
    """Same seed, same plan."""
    inst = random_instance(5, n_sites=5, n_divisions=3, max_total_distance_m=300.0)
    a = get_solver("exact").solve(inst, seed=3)
    b = get_solver("exact").solve(inst, seed=3)
    assert a.visits == b.visits
    assert dataclasses.replace(a, info={}) == dataclasses.replace(b, info={}, solve_time_s=a.solve_time_s)


def test_exact_counts_pairs_inside_one_node():
    """A node whose own two images form a pair is worth the pair in the model too."""
    inst = build_instance([0.0, 50.0], [(0, 1, 10.0, [(0, 0, 0), (0, 10, 0)]),
                                        (0, 0, 10.0, [(1, 0, 0)])], n_patches=2,
                          n_divisions=1, max_total_distance_m=60.0)
    plan, score = solve_checked("exact", inst)
    # [1, 0]: image at the start (patch 1 single), then 50 m to node 0 (patch 0 pair) = 1.5;
    # [0, 1] would drive 100 m > 60 m
    assert plan.nodes == [1, 0]
    assert score.total == pytest.approx(1.5)
    assert brute_force(inst)[0] == pytest.approx(1.5)
