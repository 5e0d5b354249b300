"""Re-planning: repair keeps plans valid and valuable fast; reoptimise is never worse."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.feasibility import check_plan, schedule
from planner.plan import Plan
from planner.replan import RepairParams, advance_past, planning_state, reoptimise, repair
from planner.scoring import score_route
from planner.state import initial_state
from planner.synthetic import flown_states, random_instance


def _inst(seed=1):
    return random_instance(seed, n_sites=8, n_divisions=4, n_patches=20)


def _start(inst):
    return initial_state(inst.start_site, inst.n_ratings)


@pytest.mark.parametrize("seed", range(6))
def test_repair_from_scratch_is_valid_and_valuable(seed):
    """Repairing an empty plan builds a valid plan with positive value."""
    inst = _inst(seed)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st)
    assert check_plan(inst, plan, st) == []
    assert score_route(inst, plan.nodes, st).total > 0


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("late_s", [0.0, 900.0, 5000.0])
def test_repair_after_commit_and_delay(seed, late_s):
    """After committing the first visit and running late, the repair is valid from the new state."""
    inst = _inst(seed)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st)
    now = advance_past(inst, st, plan.visits[0])
    now = replace(now, t_s=now.t_s + late_s)
    fixed = repair(inst, plan, now)
    assert check_plan(inst, fixed, now) == []
    assert plan.visits[0].node not in fixed.nodes
    assert all(v.start_s >= now.t_s - 1e-6 for v in fixed.visits)


def test_repair_drops_what_became_infeasible():
    """Visits whose windows have closed are dropped, and the rest are kept in order."""
    inst = _inst(2)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st)
    later = replace(st, t_s=inst.division_length_s * 2 + 1.0,
                    site=int(inst.node_site[plan.visits[0].node]))
    fixed = repair(inst, plan, later, params=RepairParams(max_candidates=0))
    assert check_plan(inst, fixed, later) == []
    assert all(inst.node_division[n] >= 2 for n in fixed.nodes)
    kept = [n for n in plan.nodes if n in fixed.nodes]
    assert kept == [n for n in fixed.nodes if n in plan.nodes]  # relative order preserved


def test_repair_honours_forbidden_nodes():
    """Forbidden nodes (excluded sites) never appear in a repaired plan."""
    inst = _inst(3)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st)
    banned = set(np.flatnonzero(inst.node_site == inst.node_site[plan.visits[-1].node]).tolist())
    fixed = repair(inst, plan, st, forbidden=banned)
    assert not banned & set(fixed.nodes)
    assert check_plan(inst, fixed, planning_state(st, banned)) == []


def test_rejected_image_regains_value():
    """A visit done with every image rejected leaves its patches to gain: repair goes after them."""
    inst = _inst(4)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st)
    first = plan.visits[0]
    done = advance_past(inst, st, first)  # visited, but no accepted views recorded
    residual = schedule(inst, [n for n in plan.nodes[1:]], done)
    assert residual is not None
    fixed = repair(inst, plan, done)
    assert score_route(inst, fixed.nodes, done).total >= score_route(
        inst, residual.nodes, done).total


def test_repairs_of_a_mid_size_instance_are_checked():
    """Repairs from a situation after each visit (on time, late by 300 s or 600 s) of a
    mid-size instance all pass the checker and keep no node already flown."""
    inst = random_instance(7, n_sites=30, n_divisions=12, n_patches=200)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st, params=RepairParams(time_budget_s=2.0))
    assert len(plan.visits) >= 5
    for i, v in enumerate(plan.visits):
        now = replace(advance_past(inst, st, v), t_s=v.depart_s + 300.0 * (i % 3))
        fixed = repair(inst, plan, now)
        assert check_plan(inst, fixed, now) == []
        assert not set(fixed.nodes) & now.visited_nodes


@pytest.mark.timed
def test_repair_latency():
    """Repair of a mid-size instance takes well under 200 ms (p95 over 20 situations)."""
    inst = random_instance(7, n_sites=30, n_divisions=12, n_patches=200)
    st = _start(inst)
    plan = repair(inst, Plan(visits=()), st, params=RepairParams(time_budget_s=2.0))
    times = []
    for i, v in enumerate(plan.visits[:20]):
        now = replace(advance_past(inst, st, v), t_s=v.depart_s + 300.0 * (i % 3))
        t0 = time.perf_counter()
        fixed = repair(inst, plan, now)
        times.append(time.perf_counter() - t0)
        assert check_plan(inst, fixed, now) == []
    assert np.percentile(times, 95) < 0.2


def test_reoptimise_not_worse_than_repair():
    """Re-optimising returns a valid plan worth at least the repaired warm start."""
    inst = _inst(5)
    st = _start(inst)
    warm = repair(inst, Plan(visits=()), st)
    now = advance_past(inst, st, warm.visits[0])
    best = reoptimise(inst, now, warm, time_limit_s=1.0, solver="routing")
    assert check_plan(inst, best, now) == []
    floor = repair(inst, warm, now)
    assert score_route(inst, best.nodes, now).total >= score_route(inst, floor.nodes, now).total - 1e-9
    assert "repair" in best.info["candidates"]


@pytest.mark.timed
def test_reoptimise_keeps_its_time_limit():
    """A 1 s re-optimisation returns within 2 s."""
    inst = _inst(5)
    st = _start(inst)
    warm = repair(inst, Plan(visits=()), st)
    now = advance_past(inst, st, warm.visits[0])
    t0 = time.perf_counter()
    reoptimise(inst, now, warm, time_limit_s=1.0, solver="routing")
    assert time.perf_counter() - t0 < 2.0


def test_reoptimise_survives_a_broken_solver():
    """An unknown or failing solver leaves the repaired plan, with the error said in info."""
    inst = _inst(6)
    st = _start(inst)
    best = reoptimise(inst, st, None, time_limit_s=0.5, solver="no-such-solver")
    assert check_plan(inst, best, st) == []
    assert "no-such-solver" in best.info["solver_error"]


def test_bad_params():
    """Parameter dataclasses refuse nonsense."""
    with pytest.raises(ValueError, match="time_budget_s"):
        RepairParams(time_budget_s=0)
    with pytest.raises(ValueError, match="time_limit_s"):
        reoptimise(_inst(), _start(_inst()), time_limit_s=0)


@pytest.mark.slow
@pytest.mark.timed
def test_reference_scenario_replan_latency():
    """On the reference scenario (Lacus Mortis) repair stays under 200 ms at p95 through a
    simulated mission (half of every visit's views rejected, random delays), every repair is
    valid, and a 2 s re-optimisation is valid and no worse. Prints the figures."""
    from services.pipeline.prepare import prepare

    inst = prepare(Path(__file__).resolve().parents[2] / "scenarios" / "lacus_mortis.toml").instance
    st = _start(inst)
    plan = reoptimise(inst, st, repair(inst, Plan(visits=()), st,
                                       params=RepairParams(time_budget_s=5.0)),
                      time_limit_s=10.0)
    lat = []
    for state in flown_states(inst, plan, st):
        t0 = time.perf_counter()
        fixed = repair(inst, plan, state)
        lat.append(time.perf_counter() - t0)
        assert check_plan(inst, fixed, state) == []
        if len(lat) == len(plan.visits) // 2:
            t0 = time.perf_counter()
            full = reoptimise(inst, state, fixed, time_limit_s=2.0)
            t_full = time.perf_counter() - t0
            assert check_plan(inst, full, state) == []
            assert score_route(inst, full.nodes, state).total >= \
                score_route(inst, fixed.nodes, state).total - 1e-9
    p50, p95 = np.percentile(lat, 50), np.percentile(lat, 95)
    print(f"\nlacus_mortis repair over {len(lat)} situations: p50 {p50 * 1e3:.0f} ms, "
          f"p95 {p95 * 1e3:.0f} ms, max {max(lat) * 1e3:.0f} ms; reoptimise(2 s) took "
          f"{t_full:.2f} s ({full.solver}: {full.info['candidates']})")
    assert p95 < 0.2


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n_done=st.integers(0, 4), delay_s=st.floats(0, 8000),
       keep=st.floats(0, 1), cap=st.sampled_from([float("inf"), 150.0, 60.0]))
def test_repair_always_valid_property(seed, n_done, delay_s, keep, cap):
    """Whatever was done, rejected or delayed, and under any distance cap, repair's plan passes
    the checker from the state and never revisits a node."""
    inst = random_instance(seed, n_sites=6, n_divisions=4, n_patches=12,
                           max_total_distance_m=cap)
    state = _start(inst)
    plan = repair(inst, Plan(visits=()), state)
    rng = np.random.default_rng(seed)
    patches, ratings = [], []
    for v in plan.visits[:n_done]:
        sl = inst.views_of(v.node)
        ok = rng.random(sl.stop - sl.start) < keep
        patches += inst.view_patch[sl][ok].tolist()
        ratings += inst.view_ratings_deg[sl][ok].tolist()
        state = advance_past(inst, state, v)
    state = replace(state, t_s=state.t_s + delay_s,
                    views_patch=np.array(patches, dtype=np.int64),
                    views_ratings_deg=np.array(ratings, dtype=np.int32).reshape(-1, 2))
    fixed = repair(inst, plan, state)
    assert check_plan(inst, fixed, state) == []
    assert not set(fixed.nodes) & state.visited_nodes


def test_reoptimise_passes_the_repaired_plan_as_warm_start(monkeypatch):
    """The solver receives the repaired current plan as its warm start (and none when warm
    is off)."""
    import planner.solvers as solvers

    seen = []

    class Spy:
        name = "spy"

        def solve(self, instance, *, state=None, time_limit_s=10.0, seed=0, on_progress=None,
                  warm_start=None):
            seen.append(warm_start)
            return schedule(instance, [], state)

    monkeypatch.setattr(solvers, "get_solver", lambda name, params=None: Spy())
    inst = _inst(2)
    st0 = _start(inst)
    plan = repair(inst, Plan(visits=()), st0)
    got = reoptimise(inst, st0, plan, time_limit_s=1.0, solver="spy")
    assert seen and seen[0] is not None and seen[0].nodes == plan.nodes
    assert got.nodes == plan.nodes  # the spy's empty plan loses to the warm start
    reoptimise(inst, st0, plan, time_limit_s=1.0, solver="spy", warm=False)
    assert seen[1] is None
