"""Tests of planner.team: the team instance, team scoring, the keep-out rule, the team
checker, team greedy and planning one rover given its team-mates."""

from __future__ import annotations

import math

import helpers
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from planner.feasibility import schedule
from planner.scoring import score_route
from planner.solvers.greedy import greedy_route
from planner.state import MissionState
from planner.team import (
    Mates,
    RoverLimits,
    TeamInstance,
    check_team,
    concat_instances,
    conflicts,
    mates_of,
    plan_rover,
    rover_instance,
    score_team,
    solve_team_checked,
    state_with_mates,
    team_of,
    team_with_cameras,
)
from planner.team.greedy import team_greedy_routes


def _line_team(sites_x_m=(0.0, 5.0, 20.0, 40.0), starts=(0, 3), keep_out_m=10.0):
    """Sites on a line, two divisions; patch 0 seen from site 1 (view 0 deg) and site 2
    (view 20 deg, a stereo partner), patch 1 from site 3 only."""
    inst = helpers.build_instance(list(sites_x_m), [
        (0, 1, 10.0, [(0, 0, 10)]),
        (0, 2, 10.0, [(0, 20, 10)]),
        (1, 1, 10.0, [(0, 1, 10)]),
        (1, 2, 10.0, [(0, 21, 10)]),
        (1, 3, 10.0, [(1, 0, 10)]),
    ], n_patches=2)
    limits = [RoverLimits(f"r{i}", s, 1.0) for i, s in enumerate(starts)]
    return team_of(inst, limits, keep_out_m)


@pytest.fixture(scope="module")
def tiny_team(tmp_path_factory):
    """``scenarios/tiny_team.toml`` prepared once (own cache)."""
    from services.pipeline.team import prepare_team

    return prepare_team(helpers.SCENARIOS / "tiny_team.toml",
                        cache_dir=tmp_path_factory.mktemp("tiny-team-cache")).team


def test_one_rover_with_the_others_empty_scores_as_alone(tiny_team):
    """A team score where every route but one is empty equals single-rover scoring, exactly."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        r = int(rng.integers(tiny_team.n_rovers))
        inst = tiny_team.rovers[r]
        nodes = sorted(rng.choice(inst.n_nodes, size=int(rng.integers(0, 6)), replace=False))
        routes = [[] for _ in range(tiny_team.n_rovers)]
        routes[r] = [int(n) for n in nodes]
        team = score_team(tiny_team, routes)
        alone = score_route(inst, routes[r])
        assert team.total == alone.total
        assert team.max_value == alone.max_value
        assert_array_equal(team.status, alone.status)


def test_a_pair_across_two_rovers_counts():
    """A patch's first view from one rover and its stereo partner from another score a pair."""
    team = _line_team()
    a, b = team.rovers[0].node_index(0, 1), team.rovers[1].node_index(0, 2)
    both = score_team(team, [[a], [b]])
    assert both.per_patch[0] == 1.0
    assert score_team(team, [[a], []]).per_patch[0] == 0.5
    assert score_team(team, [[], [b]]).per_patch[0] == 0.5


def test_team_states_count_every_rovers_accepted_views():
    """Accepted views of one rover's state pair with another rover's route."""
    team = _line_team()
    b = team.rovers[1].node_index(0, 2)
    s0 = MissionState(site=1, views_patch=np.array([0]), views_ratings_deg=np.array([[0, 10]]))
    assert score_team(team, [[], [b]], [s0, None]).per_patch[0] == 1.0


@pytest.mark.parametrize(("sites_x", "keep_out", "close"), [
    ((0.0, 5.0, 20.0, 40.0), 10.0, False),  # sites 1 and 2 are 15 m apart
    ((0.0, 5.0, 12.0, 40.0), 10.0, True),   # 7 m apart
    ((0.0, 5.0, 20.0, 40.0), 20.0, True),   # 15 m < 20 m
    ((0.0, 5.0, 20.0, 40.0), 0.0, False),   # different sites never conflict at 0 m
])
def test_keep_out_between_two_sites_in_one_division(sites_x, keep_out, close):
    """Two rovers at sites closer than the keep-out distance in one division conflict."""
    team = _line_team(sites_x, keep_out_m=keep_out)
    a, b = team.rovers[0].node_index(0, 1), team.rovers[1].node_index(0, 2)
    found = conflicts(team, [[a], [b]])
    assert bool(found) == close
    if close:
        assert "keep-out" in found[0] and "division 0" in found[0]


def test_keep_out_one_site_is_always_too_close():
    """Two rovers at one site in one division conflict even with a keep-out of 0 m; in two
    divisions they do not."""
    team = _line_team(keep_out_m=0.0)
    a = team.rovers[0].node_index(0, 1)
    assert conflicts(team, [[a], [a]])
    assert not conflicts(team, [[a], [team.rovers[1].node_index(1, 1)]])


def test_keep_out_counts_the_start_site():
    """A rover may not visit, in the first division, a site next to a team-mate's start."""
    team = _line_team(starts=(0, 3), keep_out_m=10.0)
    near_start = team.rovers[1].node_index(0, 1)  # site 1 is 5 m from rover 0's start
    assert conflicts(team, [[], [near_start]])


def test_check_team_checks_every_route_and_the_keep_out():
    """The team checker reports a rover's own rule breaks, named, and keep-out conflicts."""
    team = _line_team(keep_out_m=20.0)
    i0, i1 = team.rovers[0], team.rovers[1]
    a, b = i0.node_index(0, 1), i1.node_index(0, 2)
    plans = [schedule(i0, [a]), schedule(i1, [b])]
    assert any("keep-out" in p for p in check_team(team, plans))
    late = schedule(i1, [i1.node_index(1, 2)])
    assert check_team(team, [plans[0], late]) == []
    # rover 1 moving twice as fast on paper: its recorded times break rover 0's rules
    fast = rover_instance(i1, RoverLimits("fast", 3, 10.0))
    quick = schedule(fast, [fast.node_index(1, 3)])
    problems = check_team(team, [quick, late])
    assert problems and all(p.startswith("rover 'r0'") for p in problems)
    assert check_team(team, [plans[0]]) == ["1 plans for a team of 2 rovers (r0, r1)"]


def test_checked_plans_are_stamped_alike_for_one_rover_and_a_team():
    """One rover's checked plan and each of a team's leave through the same stamp
    (``planner.solvers.base.stamped``): the solver's name and the solve's time where the solver
    left them empty, a solver's own kept, and the checked solve's info added to the solver's."""
    from dataclasses import replace

    from planner.plan import Plan
    from planner.solvers import solve_checked
    from planner.solvers.base import stamped

    bare = Plan(visits=(), info={"mine": 1})
    out = stamped(bare, "greedy", 0.5, score={"total": 0.0})
    assert (out.solver, out.solve_time_s) == ("greedy", 0.5)
    assert out.info == {"mine": 1, "score": {"total": 0.0}}
    own = stamped(replace(bare, solver="routing", solve_time_s=2.0), "greedy", 0.5)
    assert (own.solver, own.solve_time_s, own.info) == ("routing", 2.0, {"mine": 1})

    team = _line_team()
    plan, score = solve_checked("greedy", team.rovers[0])
    assert plan.solver == "greedy" and plan.solve_time_s > 0
    assert plan.info["score"] == score.summary() and plan.info["objective"] == "optwind"
    plans, team_score = solve_team_checked("greedy", team)
    assert len(plans) == team.n_rovers
    for p in plans:
        assert p.solver == "greedy" and p.solve_time_s > 0
        assert p.info["team_score"] == team_score.summary() and "score" in p.info


def test_team_instance_refuses_starts_closer_than_the_keep_out():
    """Rovers starting at sites closer than the keep-out distance are refused, named."""
    with pytest.raises(ValueError, match="'r0' and 'r1' start at sites"):
        _line_team(starts=(1, 2), keep_out_m=20.0)
    with pytest.raises(ValueError, match="duplicate rover ids"):
        inst = _line_team().instance
        team_of(inst, [RoverLimits("a", 0, 1.0), RoverLimits("a", 3, 1.0)], 1.0)


@pytest.mark.parametrize(("kw", "match"), [
    ({"rover_id": "a b"}, "rover_id"),
    ({"speed_m_per_s": -1.0}, "speed_m_per_s"),
    ({"speed_m_per_s": math.nan}, "speed_m_per_s"),
    ({"max_total_distance_m": 0.0}, "max_total_distance_m"),
])
def test_rover_limits_refuse_bad_values(kw, match):
    """RoverLimits says which field is wrong."""
    with pytest.raises(ValueError, match=match):
        RoverLimits(**{"rover_id": "r", "start_site": 0, "speed_m_per_s": 1.0, **kw})


def test_team_greedy_of_one_rover_is_the_greedy_rule(tiny_team):
    """Team greedy with one rover builds the single-rover greedy route."""
    for r in range(tiny_team.n_rovers):
        one = tiny_team.subteam([r])
        assert team_greedy_routes(one) == [greedy_route(tiny_team.rovers[r])]


def test_team_greedy_plans_pass_the_team_checker(tiny_team):
    """Team greedy's plans pass the team checker and beat either rover alone."""
    plans, score = solve_team_checked("greedy", tiny_team)
    assert check_team(tiny_team, plans) == []
    for r in range(tiny_team.n_rovers):
        assert score.total >= score_route(tiny_team.rovers[r], greedy_route(tiny_team.rovers[r])).total
    assert plans[0].info["team_score"]["total"] == score.total


def test_plan_rover_counts_team_mates_views_and_keeps_out():
    """One rover planned given a team-mate's route takes the partner view, not the same cell."""
    team = _line_team(keep_out_m=10.0)
    a = team.rovers[0].node_index(0, 1)
    mates = mates_of(team, 1, [[a], None])
    state = state_with_mates(team, 1, None, mates)
    assert team.rovers[1].node_index(0, 1) in state.visited_nodes  # rover 0's cell
    plan, score = plan_rover(team, 1, "greedy", mates=mates, time_limit_s=2.0)
    assert team.rovers[1].node_index(0, 1) not in plan.nodes
    assert check_team(team, [schedule(team.rovers[0], [a]), plan]) == []
    # the plan's score counts rover 0's view: patch 0 paired across the rovers
    assert score.per_patch[0] == 1.0


def test_mates_need_matching_shapes():
    """Mates refuses views and ratings of different lengths."""
    with pytest.raises(ValueError, match="differ in length"):
        Mates(views_patch=np.zeros(2, dtype=np.int64),
              views_ratings_deg=np.zeros((1, 2), dtype=np.int32))


def test_rovers_with_different_cameras_share_one_scoring_space():
    """With two cameras the team's node space holds both blocks; a view of each pairs."""
    a = helpers.build_instance([0.0, 20.0], [(0, 0, 10.0, [(0, 0, 10)])], n_patches=1)
    b = helpers.build_instance([0.0, 20.0], [(0, 1, 10.0, [(0, 20, 10)])], n_patches=1)
    merged, offsets = concat_instances([a, b])
    assert_array_equal(offsets, [0, 1])
    assert merged.n_nodes == 2 and merged.best_score[0] == 1.0  # a pair only across blocks
    team = team_with_cameras([a, b], [0, 1], [RoverLimits("x", 0, 1.0),
                                              RoverLimits("y", 1, 1.0)], 5.0)
    assert isinstance(team, TeamInstance)
    assert score_team(team, [[0], [0]]).total == 1.0
    assert score_team(team, [[0], []]).total == 0.5
