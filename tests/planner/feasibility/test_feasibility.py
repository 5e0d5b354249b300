"""Tests of planner.feasibility: the time line and every kind of violation the checker reports."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import build_instance
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.feasibility import (
    TOLERANCE,
    check_plan,
    departure_bound_s,
    departure_bounds_s,
    departure_rule_binds,
    departure_s,
    departures_s,
    division_of,
    insertions,
    is_feasible,
    residual_of,
    route_distance_m,
    schedule,
    timeline,
    why_infeasible,
)
from planner.plan import Plan, Visit
from planner.state import MissionState
from planner.synthetic import random_instance


@pytest.fixture
def line():
    """Sites at x = 0, 10, 30 m; speed 1 m/s; divisions of 100 s; service 10 s everywhere.

    Nodes: 0 = (div 0, site 1), 1 = (div 0, site 2), 2 = (div 1, site 1), 3 = (div 1, site 0).
    """
    views = [(0, 0, 10)]
    return build_instance([0.0, 10.0, 30.0],
                          [(0, 1, 10.0, views), (0, 2, 10.0, views),
                           (1, 1, 10.0, views), (1, 0, 10.0, views)], n_patches=1)


@pytest.mark.parametrize("per_division_m", [float("inf"), 1000.0])
def test_schedule_earliest_start_time_line(line, per_division_m):
    """Arrivals follow travel, starts wait for windows, departs add service, and a leg into
    the next division waits at its origin for that division to begin where each division's
    distance is capped (and leaves right after imaging where it is not)."""
    line = dataclasses.replace(line, max_distance_per_division_m=per_division_m)
    plan = schedule(line, [0, 1, 2])
    assert plan is not None
    got = [(v.node, v.arrive_s, v.start_s, v.depart_s) for v in plan.visits]
    # 0->site1: 10 m; 1: 10+10 -> 20 m at 1 m/s; the 20 m leg to node 2 is charged to
    # division 1, so under a per-division cap it leaves site 2 at 100 s (not at 50 s) and
    # arrives at 120 s; without one it leaves at 50 s and waits for the window at site 1
    if np.isfinite(per_division_m):
        assert got == [(0, 10.0, 10.0, 20.0), (1, 40.0, 40.0, 100.0),
                       (2, 120.0, 120.0, 130.0)]
    else:
        assert got == [(0, 10.0, 10.0, 20.0), (1, 40.0, 40.0, 50.0), (2, 70.0, 100.0, 110.0)]
    assert check_plan(line, plan) == []
    assert route_distance_m(line, [0, 1, 2]) == pytest.approx(50.0)


def test_schedule_rejects_window_duplicates_and_bad_nodes(line):
    """Visiting after the close, twice, out of range or out of time order is infeasible."""
    assert schedule(line, [2, 0]) is None  # division 1 then division 0
    assert schedule(line, [0, 0]) is None
    assert schedule(line, [7]) is None
    assert schedule(line, [-1]) is None
    assert schedule(line, []) is not None


def test_schedule_window_boundary_uses_tolerance():
    """A start exactly at the close (up to TOLERANCE) is feasible; beyond it is not."""
    inst = build_instance([0.0, 90.0], [(0, 1, 10.0, [(0, 0, 10)])], n_patches=1)
    assert schedule(inst, [0]) is not None  # arrives at 90 = close
    slow = dataclasses.replace(inst, speed_m_per_s=90.0 / (90.0 + 10 * TOLERANCE))
    assert schedule(slow, [0]) is None


def test_schedule_distance_caps(line):
    """Total and per-division caps bound the route, with the state's distance counted."""
    capped = dataclasses.replace(line, max_total_distance_m=49.0)
    assert schedule(capped, [0, 1, 2]) is None
    assert schedule(capped, [0, 1]) is not None
    per_div = dataclasses.replace(line, max_distance_per_division_m=29.0)
    assert schedule(per_div, [0, 1]) is None  # 10 + 20 charged to division 0
    assert schedule(per_div, [0, 2]) is not None
    state = MissionState(t_s=0.0, site=0, distance_travelled_m=45.0,
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    assert schedule(dataclasses.replace(line, max_total_distance_m=50.0), [0], state) is None
    state = MissionState(t_s=0.0, site=0, distance_in_division_m=25.0,
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    assert schedule(per_div, [0], state) is None  # 25 + 10 > 29 in division 0
    assert schedule(per_div, [2], state) is not None  # charged to division 1


def test_schedule_state_start_and_visited(line):
    """The route starts at the state's site and time and skips visited nodes."""
    state = MissionState(t_s=50.0, site=2, visited_nodes=frozenset({1}),
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    assert schedule(line, [1], state) is None
    assert schedule(line, [0], state) is not None  # 50 + 20 = 70 <= close 90
    plan = schedule(line, [3], state)  # 30 m into division 1, no per-division cap: at 50 s
    assert plan.visits[0].arrive_s == pytest.approx(80.0)
    capped = dataclasses.replace(line, max_distance_per_division_m=1000.0)
    plan = schedule(capped, [3], state)  # under a per-division cap: leaves at 100 s
    assert plan.visits[0].arrive_s == pytest.approx(130.0)
    late = MissionState(t_s=85.0, site=2, views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    assert schedule(line, [0], late) is None


def test_schedule_end_site_deadline(line):
    """With an end site, the return leg must arrive by end_by_s and counts toward distance."""
    depot = dataclasses.replace(line, end_site=0, end_by_s=80.0)
    assert schedule(depot, [1]) is not None  # at 30 m by 30 s, departs 40, back at 70
    depot = dataclasses.replace(line, end_site=0, end_by_s=69.0)
    assert schedule(depot, [1]) is None
    assert schedule(depot, [0]) is not None  # back at 30
    assert route_distance_m(depot, [0]) == pytest.approx(20.0)
    capped = dataclasses.replace(depot, max_total_distance_m=15.0)
    assert schedule(capped, [0]) is None


def test_division_of_clips():
    """division_of floors t/T and clips to the last division."""
    inst = random_instance(0)
    assert division_of(inst, 0.0) == 0
    assert division_of(inst, inst.division_length_s * 1.5) == 1
    assert division_of(inst, 1e12) == inst.n_divisions - 1


@pytest.mark.parametrize("length_s", [22195 / 3, 3600.0, 1000 / 3, 88775 / 12, 2551442.9 / 20])
def test_division_of_agrees_with_the_window_boundaries(length_s):
    """A window opens at the float product ``k * T``: that instant is in division k and the
    float just before it in k - 1. ``floor(t / T)`` gets this wrong for about one boundary in
    twenty (the Mars scenario's dawn at ``14 * 7398.33 s`` among them)."""
    n_div = 60
    inst = random_instance(0, n_divisions=n_div, division_length_s=length_s)
    for k in range(1, n_div):
        boundary_s = k * length_s
        assert division_of(inst, boundary_s) == k
        assert division_of(inst, float(np.nextafter(boundary_s, -np.inf))) == k - 1
        assert division_of(inst, boundary_s + 0.5 * length_s) == k


def _visits(plan):
    return list(plan.visits)


def _with(plan, i, **changes):
    v = _visits(plan)
    v[i] = dataclasses.replace(v[i], **changes)
    return Plan(visits=tuple(v))


@pytest.mark.parametrize("kind", ["window", "timeline", "travel", "per_division", "total",
                                  "start_site", "duplicate", "end_site", "visited",
                                  "depart", "bad_node"])
def test_check_plan_detects_each_violation(line, kind):
    """Each kind of violation yields a message naming it; the valid base plan yields none."""
    base = schedule(line, [0, 2])
    assert check_plan(line, base) == []
    inst, state, plan, needle = line, None, base, ""
    if kind == "window":  # start after the close
        plan, needle = _with(base, 1, start_s=195.0, depart_s=205.0), "outside its window"
    elif kind == "timeline":  # starts before it arrives
        plan, needle = _with(base, 1, arrive_s=100.0, start_s=99.0, depart_s=109.0), "before arriving"
    elif kind == "travel":  # arrives sooner than driving allows
        plan, needle = _with(base, 0, arrive_s=5.0, start_s=5.0, depart_s=15.0), "travel"
    elif kind == "per_division":
        inst, needle = dataclasses.replace(line, max_distance_per_division_m=5.0), "division 0"
    elif kind == "total":
        inst, needle = dataclasses.replace(line, max_total_distance_m=5.0), "total distance"
    elif kind == "start_site":  # the times fit a start at site 1, not at the state's site 2
        state = MissionState(t_s=0.0, site=2, views_ratings_deg=np.zeros((0, 2), np.int32))
        needle = "start site 2"
    elif kind == "duplicate":
        plan = Plan(visits=(base.visits[0], dataclasses.replace(base.visits[0], arrive_s=20.0,
                                                                start_s=20.0, depart_s=30.0)))
        needle = "duplicate"
    elif kind == "end_site":
        inst, needle = dataclasses.replace(line, end_site=2, end_by_s=120.0), "end_by_s"
    elif kind == "visited":
        state = MissionState(visited_nodes=frozenset({2}),
                             views_ratings_deg=np.zeros((0, 2), np.int32))
        needle = "already visited"
    elif kind == "depart":  # leaves before imaging ends
        plan, needle = _with(base, 0, depart_s=15.0), "before imaging"
    elif kind == "bad_node":
        plan, needle = Plan(visits=(Visit(9, 0.0, 0.0, 10.0),)), "not an index"
    problems = check_plan(inst, plan, state)
    assert problems, kind
    assert any(needle in p for p in problems), problems


def test_check_plan_accepts_waiting(line):
    """Arriving later than the earliest possible (the rover waited) is valid."""
    base = schedule(line, [0, 2])
    assert check_plan(line, _with(base, 1, arrive_s=150.0, start_s=150.0, depart_s=160.0)) == []


@pytest.mark.parametrize("seed", range(10))
def test_schedule_and_check_plan_agree_on_random_routes(seed):
    """schedule returns a plan iff the checker passes its time line, on random routes."""
    inst = random_instance(seed, max_total_distance_m=250.0, max_distance_per_division_m=120.0)
    rng = np.random.default_rng(seed)
    lists = [sorted(rng.choice(inst.n_nodes, size=rng.integers(1, 5), replace=False),
                    key=lambda n: inst.node_division[n]) for _ in range(30)]
    n_ok = 0
    for nodes in lists:
        plan = schedule(inst, nodes)
        if plan is not None:
            n_ok += 1
            assert check_plan(inst, plan) == []
            assert is_feasible(inst, nodes)
    assert n_ok > 0


def test_state_over_cap_may_stop_or_stay_but_not_drive():
    """Already over a cap (drove more than planned): staying put is valid, driving is not."""
    inst = build_instance([0.0, 10.0], [(0, 1, 10.0, [(0, 0, 10)]), (1, 1, 10.0, [(0, 20, 10)]),
                                        (1, 0, 10.0, [(0, 30, 10)])],
                          n_patches=1, max_total_distance_m=50.0, max_distance_per_division_m=30.0)
    over = MissionState(t_s=50.0, site=1, distance_travelled_m=60.0, distance_in_division_m=40.0,
                        visited_nodes=frozenset({0}),
                        views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    assert check_plan(inst, schedule(inst, [], over), over) == []
    stay = schedule(inst, [1], over)  # same site, next division: a zero-length leg
    assert stay is not None and check_plan(inst, stay, over) == []
    assert schedule(inst, [2], over) is None  # a 10 m leg
    drive = Plan(visits=(Visit(2, 110.0, 110.0, 120.0),))
    assert any("total distance" in p for p in check_plan(inst, drive, over))


def test_bad_state_is_a_clear_error(line):
    """A state naming a site or node the instance does not have raises ValueError naming it."""
    with pytest.raises(ValueError, match="MissionState.site"):
        schedule(line, [0], MissionState(site=7, views_ratings_deg=np.zeros((0, 2), np.int32)))
    with pytest.raises(ValueError, match="visited_nodes"):
        schedule(line, [0], MissionState(visited_nodes=frozenset({99}),
                                         views_ratings_deg=np.zeros((0, 2), np.int32)))
    assert "MissionState.site" in check_plan(line, schedule(line, [0]),
                                             MissionState(site=7))[0]


#: per-division caps of the property tests: none (the departure rule does not bind) or finite
PER_DIVISION_CAPS = {"no_per_division_cap": (float("inf"),),
                     "per_division_cap": (30.0, 90.0, 1000.0)}


@st.composite
def _route_case(draw, per_division_caps):
    """A random instance (caps, an end site or not), a state (possibly past the caps) and a
    random route of its candidates, with no state excluded."""
    inst = random_instance(draw(st.integers(0, 10_000)), n_sites=draw(st.integers(1, 6)),
                           n_divisions=draw(st.integers(1, 4)),
                           n_patches=draw(st.integers(1, 6)),
                           max_total_distance_m=draw(st.sampled_from([float("inf"), 60.0,
                                                                      200.0])),
                           max_distance_per_division_m=draw(st.sampled_from(
                               per_division_caps)))
    if draw(st.booleans()):
        end_by = draw(st.floats(0.0, inst.division_length_s * inst.n_divisions * 1.2))
        inst = dataclasses.replace(inst, end_site=draw(st.integers(0, inst.n_sites - 1)),
                                   end_by_s=end_by)
    state = None
    if draw(st.booleans()):
        state = MissionState(
            t_s=draw(st.floats(0.0, inst.division_length_s * inst.n_divisions)),
            site=draw(st.integers(0, inst.n_sites - 1)),
            distance_travelled_m=draw(st.floats(0.0, 300.0)),
            distance_in_division_m=draw(st.floats(0.0, 150.0)),
            visited_nodes=frozenset(draw(st.sets(st.integers(0, max(inst.n_nodes - 1, 0)),
                                                 max_size=2)) if inst.n_nodes else ()),
            views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    res = residual_of(inst, state)
    route = (draw(st.lists(st.integers(0, res.m - 1), min_size=1, max_size=6, unique=True))
             if res.m else [])
    # mostly time-ordered routes, so that many are feasible
    if draw(st.booleans()):
        route.sort(key=lambda j: (res.div[j], res.open_s[j]))
    return inst, state, res, route


@pytest.mark.parametrize("caps", PER_DIVISION_CAPS)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_fast_timeline_agrees_with_schedule(caps, data):
    """The fast time line of routing is feasible exactly when ``schedule`` is, with the same
    starts, distance and end, on random routes, instances and states (caps exceeded
    included), with and without a per-division cap (the departure rule binding or not)."""
    inst, state, res, route = data.draw(_route_case(PER_DIVISION_CAPS[caps]))
    tl = timeline(res, route)
    nodes = [int(res.cand[j]) for j in route]
    plan = schedule(inst, nodes, state)
    assert tl.feasible == (plan is not None), why_infeasible(inst, nodes, state)
    if plan is not None:
        assert check_plan(inst, plan, state) == []
        np.testing.assert_allclose(tl.start_s, [v.start_s for v in plan.visits], atol=1e-9)
        assert tl.total_m == pytest.approx(route_distance_m(inst, nodes, state))


@pytest.mark.parametrize("caps", PER_DIVISION_CAPS)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), pick=st.integers(0, 10_000))
def test_insertion_test_agrees_with_schedule(caps, data, pick):
    """An insertion the vectorised test accepts is feasible by ``schedule``; one it refuses is
    infeasible (without an end site, where the test is exact for every rule), with and
    without a per-division cap."""
    inst, state, res, route = data.draw(_route_case(PER_DIVISION_CAPS[caps]))
    tl = timeline(res, route)
    if not tl.feasible or res.m == 0:
        return
    js = np.array([j for j in range(res.m) if j not in route], dtype=np.int64)
    if js.size == 0:
        return
    ok, _ = insertions(res, tl, js)
    for flat in range(min(ok.size, 40)):
        p, c = np.unravel_index((pick + 7 * flat) % ok.size, ok.shape)
        trial = route[:p] + [int(js[c])] + route[p:]
        feasible = schedule(inst, [int(res.cand[j]) for j in trial], state) is not None
        if ok[p, c]:
            assert feasible or res.has_end, (route, p, int(js[c]))
        elif not res.has_end:
            assert not feasible, (route, p, int(js[c]))


def test_departure_rule_is_enforced_by_the_checker(line):
    """Under a per-division cap, a leg charged to the next division that leaves before it
    begins is a violation that names the division; waiting at the origin instead is valid."""
    line = dataclasses.replace(line, max_distance_per_division_m=1000.0)
    early = Plan(visits=(Visit(1, 30.0, 30.0, 40.0), Visit(2, 60.0, 100.0, 110.0)))
    problems = check_plan(line, early)
    assert any("before division 1" in p and "begins at 100" in p for p in problems), problems
    assert check_plan(line, schedule(line, [1, 2])) == []
    assert schedule(line, [1, 2]).visits[0].depart_s == pytest.approx(100.0)


def test_departure_rule_binds_only_under_a_per_division_cap(line):
    """Without a per-division cap (no division's driving to protect) a leg may leave before
    the division it is charged to: the early plan is valid and nothing waits; the bound is
    the division's start exactly when the cap is finite and there are several divisions."""
    early = Plan(visits=(Visit(1, 30.0, 30.0, 40.0), Visit(2, 60.0, 100.0, 110.0)))
    assert check_plan(line, early) == []
    assert schedule(line, [1, 2]).visits[0].depart_s == pytest.approx(40.0)
    capped = dataclasses.replace(line, max_distance_per_division_m=1000.0)
    one = random_instance(0, n_divisions=1, max_distance_per_division_m=50.0)
    assert [departure_bound_s(i, 1) for i in (line, capped)] == [-np.inf, 100.0]
    assert not departure_rule_binds(line) and departure_rule_binds(capped)
    assert not departure_rule_binds(one)
    np.testing.assert_array_equal(departure_bounds_s(capped, np.array([0, 1])), [0.0, 100.0])
    np.testing.assert_array_equal(departure_bounds_s(line, np.array([0, 1])), [-np.inf] * 2)


def test_departures_s_is_departure_s_of_each_leg():
    """The array form times every leg as the scalar rule does: a leg that drives waits for
    its bound, a zero-length leg (or one ready after its bound) leaves when ready."""
    ready = np.array([10.0, 10.0, 150.0, 10.0, 10.0])
    leg = np.array([5.0, 0.0, 5.0, TOLERANCE / 2, 5.0])
    bound = np.array([100.0, 100.0, 100.0, 100.0, -np.inf])
    expected = [departure_s(*args) for args in zip(ready, leg, bound, strict=True)]
    np.testing.assert_array_equal(departures_s(ready, leg, bound), expected)
    assert expected == [100.0, 10.0, 150.0, 10.0, 10.0]


def test_over_cap_states_are_budgets_of_zero():
    """A scope past its cap has a budget of zero: the same rule in the fast and reference
    engines."""
    from planner.feasibility import budget_m, within

    assert budget_m(50.0, 60.0) == 0.0 and within(0.0, 0.0) and not within(1e-3, 0.0)
