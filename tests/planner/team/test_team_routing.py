"""Tests of the team solvers planner.team.routing and planner.team.exact: checked plans,
team routing equal to the exact optimum on small team cases, and a rover-by-rover baseline."""

from __future__ import annotations

import numpy as np
import pytest

from planner.solvers.routing import RoutingParams
from planner.synthetic import random_instance
from planner.team import (
    RoverLimits,
    check_team,
    get_team_solver,
    score_team,
    solve_team_checked,
    team_of,
)
from planner.team.routing import TeamRoutingSolver

#: Counts, not time, stop every stage: the same seed gives the same plans.
DETERMINISTIC = RoutingParams(ortools_solution_limit=50, ils_iterations=400)


def _small_team(seed: int, cap_m: float = 120.0, keep_out_m: float | None = 10.0,
                n_rovers: int = 2):
    """A random 6-site, 3-division instance; the rovers start at the sites farthest apart."""
    inst = random_instance(seed, n_sites=6, n_divisions=3, n_patches=10,
                           max_total_distance_m=cap_m, division_length_s=1800.0)
    d = np.where(np.isfinite(inst.distance_m), inst.distance_m, -1.0)
    a, b = np.unravel_index(int(np.argmax(d)), d.shape)
    starts = [int(a), int(b), int(np.argmax(d[a] + d[b]))][:n_rovers]
    limits = [RoverLimits(f"r{i}", s, inst.speed_m_per_s, cap_m) for i, s in enumerate(starts)]
    return team_of(inst, limits, keep_out_m)


@pytest.mark.parametrize(("seed", "cap_m", "n_rovers"), [
    (0, 120.0, 2), (3, 60.0, 2),
    pytest.param(7, 120.0, 2, marks=pytest.mark.slow),
    pytest.param(11, 80.0, 2, marks=pytest.mark.slow),
    pytest.param(5, 60.0, 3, marks=pytest.mark.slow),
])
def test_team_routing_equals_exact_on_small_teams(seed, cap_m, n_rovers):
    """Team routing reaches the proven team optimum of CP-SAT on small team instances."""
    team = _small_team(seed, cap_m, n_rovers=n_rovers)
    exact, e_score = solve_team_checked("exact", team, time_limit_s=60.0)
    assert exact[0].info["optimal"]
    routed, r_score = solve_team_checked(TeamRoutingSolver(DETERMINISTIC), team,
                                         time_limit_s=60.0, seed=0)
    assert r_score.total == pytest.approx(e_score.total)
    assert check_team(team, routed) == [] and check_team(team, exact) == []


def test_exact_is_never_below_team_greedy():
    """The exact team optimum is never below team greedy's value, and its bound covers it."""
    team = _small_team(0)
    plans, score = solve_team_checked("exact", team, time_limit_s=60.0)
    _, greedy = solve_team_checked("greedy", team)
    assert score.total >= greedy.total
    assert plans[0].info["upper_bound"] >= score.total - 1e-9


def test_team_routing_is_deterministic_with_counts():
    """With counted stages the same seed gives the same team plans."""
    team = _small_team(7)
    quick = RoutingParams(ortools_solution_limit=20, ils_iterations=60)
    a, _ = solve_team_checked(TeamRoutingSolver(quick), team, time_limit_s=60.0, seed=3)
    b, _ = solve_team_checked(TeamRoutingSolver(quick), team, time_limit_s=60.0, seed=3)
    assert [p.nodes for p in a] == [p.nodes for p in b]


def test_team_routing_keeps_out_and_beats_greedy(tmp_path):
    """On the tiny team scenario routing's plans pass the team checker and are no worse than
    team greedy's."""
    import helpers

    from services.pipeline.team import prepare_team

    team = prepare_team(helpers.SCENARIOS / "tiny_team.toml", cache_dir=tmp_path).team
    plans, score = solve_team_checked(TeamRoutingSolver(DETERMINISTIC), team, time_limit_s=60.0)
    _, greedy = solve_team_checked("greedy", team)
    assert score.total >= greedy.total and check_team(team, plans) == []


def test_toptw_vehicles_share_a_depot_without_keep_out():
    """Without a keep-out distance vehicles may share their start (a TOPTW depot), and the
    routes never visit one node twice."""
    inst = random_instance(2, n_sites=5, n_divisions=2, n_patches=8)
    team = team_of(inst, [RoverLimits(f"v{i}", inst.start_site, inst.speed_m_per_s)
                          for i in range(2)], None)
    plans, score = solve_team_checked(TeamRoutingSolver(DETERMINISTIC), team, time_limit_s=60.0)
    nodes = [n for p in plans for n in p.nodes]
    assert len(nodes) == len(set(nodes))
    assert score.total == score_team(team, plans).total


def test_sequential_plans_rover_by_rover():
    """The sequential baseline plans each rover given the ones before and passes the checker."""
    team = _small_team(3, 60.0)
    plans, score = solve_team_checked(get_team_solver("sequential-greedy"), team)
    assert plans[0].solver == "sequential-greedy" and check_team(team, plans) == []
    assert score.total > 0


def test_unknown_team_solver_names_the_known_ones():
    """An unknown team solver name is refused with the names it accepts."""
    with pytest.raises(ValueError, match="greedy, routing, exact, sequential"):
        get_team_solver("annealing")
