"""Interior sites through the pipeline: the ramp/sheer scenario pair, the prepare report's
achievable wall with and without them, and every solver's plan on a one-way ramp passing the
independent route check (planner.drive.check_route)."""

from __future__ import annotations

import pytest
from helpers import SCENARIOS

from schemas.scenario import load_scenario, scenario_dict
from services.pipeline.prepare import prepare
from services.pipeline.route_check import route_check

RAMP = SCENARIOS / "interior" / "ramp_small.toml"
SHEER = SCENARIOS / "interior" / "sheer_small.toml"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("interior-cache")


def test_the_ramp_pit_reaches_the_floor_and_the_sheer_one_does_not(cache):
    ramp = prepare(RAMP, cache_dir=cache)
    sheer = prepare(SHEER, cache_dir=cache)
    for prep, reaches in ((ramp, True), (sheer, False)):
        inner = prep.summary["interior"]
        assert inner["sites"] > 10
        floor = [n for n, xyz in zip(prep.geometry.site_names, prep.geometry.site_xyz_m,
                                     strict=True)
                 if n in set(prep.instance.meta["interior_names"]) and xyz[2] < -23.9]
        assert floor, "floor sites exist either way"
        reached = [n for n in floor if n not in set(prep.summary["sites"]["unreachable"])]
        assert bool(reached) == reaches
        with_i, rim = inner["achievable_with"], inner["achievable_rim_only"]
        if reaches:
            assert with_i["wall_any"] > rim["wall_any"]
        else:
            assert inner["reachable"] == 0 and with_i == rim


def test_prepare_prints_the_achievable_wall_both_ways(cache):
    from services.commands.prepare import format_summary

    text = format_summary(prepare(RAMP, cache_dir=cache))
    assert "achievable wall, with interior" in text and "achievable wall, rim only" in text


def test_a_grid_too_fine_for_the_pit_is_refused(tmp_path):
    from schemas.scenario import ScenarioError

    bad = tmp_path / "fine.toml"
    bad.write_text(RAMP.read_text().replace("interior_spacing_m = 6.0",
                                            "interior_spacing_m = 0.5"))
    with pytest.raises(ScenarioError, match="interior_spacing_m"):
        load_scenario(bad)


def test_rim_only_scenarios_keep_their_hash_fields():
    data = scenario_dict(load_scenario(SCENARIOS / "lacus_mortis.toml"))
    assert "interior" not in data["sites"] and "max_slope_up_deg" not in data["rover"]
    data = scenario_dict(load_scenario(SCENARIOS / "lacus_mortis_interior.toml"))
    assert data["sites"]["interior"] is True and data["rover"]["max_slope_up_deg"] == 32.0


def _one_way(cache):
    """ramp_small with a rover that climbs 12 deg: down the 30 deg ramp, never back up."""
    s = load_scenario(RAMP)
    s = s.model_copy(update={"rover": s.rover.model_copy(update={"max_slope_up_deg": 12.0})})
    return prepare(RAMP, cache_dir=cache, scenario=s)


@pytest.mark.parametrize("solver", ["greedy", "timewindow", "routing", "exact"])
def test_every_solver_keeps_a_one_way_ramp_one_way(cache, solver):
    """Up 12 deg, down 35: the 30 deg ramp is driven down, never up; every plan's legs pass the
    route check (slopes per direction, lengths charged, the budget)."""
    from planner.solvers import solve_checked

    prep = _one_way(cache)
    inst = prep.instance
    assert (inst.distance_m != inst.distance_m.T).any()
    plan, _ = solve_checked(solver, inst, time_limit_s=2.0, seed=0)
    rc = route_check(prep, plan.nodes)
    assert rc is not None and rc["ok"], rc
    assert rc["steepest_up_deg"] <= 12.0 + 1e-6


def test_replanning_on_the_floor_never_climbs_the_ramp(cache):
    """From a state on the floor (the rover drove down), repair and re-optimise plan only legs
    the surface allows that way: nothing back up the ramp."""
    import numpy as np

    from planner.feasibility import check_plan
    from planner.replan import advance_past, reoptimise, repair
    from planner.solvers import solve_checked
    from planner.state import initial_state

    prep = _one_way(cache)
    inst = prep.instance
    z = prep.geometry.site_xyz_m[:, 2]
    floor = z < -23.9
    plan, _ = solve_checked("routing", inst, time_limit_s=2.0, seed=0)
    on_floor = [k for k, v in enumerate(plan.visits) if floor[inst.node_site[v.node]]]
    assert on_floor, "the plan goes down the ramp (the floor is worth it on this pit)"
    state = initial_state(inst.start_site, inst.n_ratings)
    for v in plan.visits[:on_floor[0] + 1]:
        state = advance_past(inst, state, v)
    rim = ~np.isin(prep.geometry.site_names, inst.meta["interior_names"])
    assert floor[state.site] and not np.isfinite(inst.distance_m[state.site, rim]).any()
    left = float(inst.max_total_distance_m) - state.distance_travelled_m
    for new in (repair(inst, plan, state), reoptimise(inst, state, plan, time_limit_s=1.0)):
        assert check_plan(inst, new, state) == []
        rc = route_check(prep, new.nodes, from_site=state.site, budget_m=left)
        assert rc is not None and rc["ok"], rc
        assert not any(rim[inst.node_site[n]] for n in new.nodes)  # never back on the rim



@pytest.mark.parametrize("solver", ["greedy", "routing", "exact", "sequential"])
def test_every_team_solver_keeps_a_one_way_ramp_one_way(cache, solver):
    """Two rovers on the one-way ramp: every team solver's plans, rover by rover, pass the
    route check (nothing back up the 30 deg ramp a rover climbing 12 deg cannot drive)."""
    from planner.team.instance import RoverLimits, team_of
    from planner.team.solve import solve_team_checked

    prep = _one_way(cache)
    inst = prep.instance
    limits = [RoverLimits(f"r{i}", int(inst.start_site), float(inst.speed_m_per_s),
                          float(inst.max_total_distance_m),
                          float(inst.max_distance_per_division_m)) for i in (1, 2)]
    team = team_of(inst, limits, None)
    plans, _ = solve_team_checked(solver, team, time_limit_s=2.0, seed=0)
    z = prep.geometry.site_xyz_m[:, 2]
    # a rover goes down to the floor (the ramp is worth it): the one-way rule is in play
    assert any(z[inst.node_site[n]] < -23.9 for p in plans for n in p.nodes)
    for lim, plan in zip(limits, plans, strict=True):
        rc = route_check(prep, plan.nodes, from_site=lim.start_site,
                         budget_m=lim.max_total_distance_m)
        assert rc is not None and rc["ok"], (lim.rover_id, rc)
        assert rc["steepest_up_deg"] <= 12.0 + 1e-6
