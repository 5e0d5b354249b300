"""Tests of the greedy baseline: its documented rule on a hand instance, stopping, state."""

from __future__ import annotations

import numpy as np
import pytest

from planner.feasibility import check_plan, schedule
from planner.scoring import RouteScorer, score_route
from planner.solvers import Progress, get_solver, solve_checked
from planner.state import MissionState
from planner.synthetic import random_instance


def test_golden_greedy_route(hand_instance):
    """Literal rule (waiting free) on golden_instance: from S0, n0 (0.5 / 20 s) ties n1
    (1.0 / 40 s) and wins on the earlier start; then n2 (0.5 / 10 s) beats n1 (1.0 / 30 s);
    then n3 pairs patch 1 (0.5 / 30 s); n1 no longer fits the 40 m cap. Value 1.5, below the
    optimum 2.0."""
    from planner.solvers.greedy import GreedyParams, GreedySolver

    plan, score = solve_checked(GreedySolver(GreedyParams(charge_waiting=False)),
                                hand_instance)
    assert plan.nodes == [0, 2, 3]
    assert score.total == pytest.approx(1.5)


@pytest.mark.parametrize("charge_waiting", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_greedy_stops_only_when_nothing_adds_value(seed, charge_waiting):
    """At the end no feasible append adds value, and each step took the best ratio of gain to
    the time the visit uses (travel + imaging, plus waiting when it is charged)."""
    from planner.solvers.greedy import GreedyParams, GreedySolver, greedy_route

    inst = random_instance(seed, max_total_distance_m=300.0, max_distance_per_division_m=150.0)
    route = greedy_route(inst, params=GreedyParams(charge_waiting=charge_waiting))
    assert route == GreedySolver(GreedyParams(charge_waiting=charge_waiting)).solve(inst).nodes
    assert schedule(inst, route) is not None
    sc = RouteScorer(inst)

    def cost_s(prefix: list[int], m: int) -> float:
        plan = schedule(inst, [*prefix, m])
        # ready to leave when imaging ends (it may then wait at the origin for a division)
        ready = (plan.visits[-2].start_s + inst.node_service_s[prefix[-1]]) if prefix else 0.0
        last = plan.visits[-1]
        if charge_waiting:
            return last.depart_s - ready
        at = inst.node_site[prefix[-1]] if prefix else inst.start_site
        return inst.distance_m[at, inst.node_site[m]] / inst.speed_m_per_s + inst.node_service_s[m]

    for i, n in enumerate(route):
        prefix, best = route[:i], -1.0
        for m in range(inst.n_nodes):
            if m in prefix or schedule(inst, [*prefix, m]) is None:
                continue
            if prefix and inst.node_division[m] < inst.node_division[prefix[-1]]:
                continue
            g = sc.gain(m)
            if g > 0:
                best = max(best, g / cost_s(prefix, m))
        assert sc.gain(n) / cost_s(prefix, n) == pytest.approx(best)
        sc.add(n)
    for m in range(inst.n_nodes):
        if m not in route and schedule(inst, [*route, m]) is not None:
            assert sc.gain(m) == 0.0


def test_greedy_respects_state_and_reports_progress():
    """From a state it starts at the state's site/time, skips visited nodes, counts views."""
    inst = random_instance(2, max_total_distance_m=300.0)
    state = MissionState(t_s=1800.0, site=2, distance_travelled_m=50.0,
                         visited_nodes=frozenset({0, 1}), views_patch=np.array([3]),
                         views_ratings_deg=np.array([[0, 10]], dtype=np.int32))
    events: list[Progress] = []
    plan, score = solve_checked("greedy", inst, state=state, on_progress=events.append)
    assert check_plan(inst, plan, state) == []
    assert not {0, 1} & set(plan.nodes)
    assert plan.visits[0].arrive_s >= 1800.0
    assert score.total == pytest.approx(score_route(inst, plan.nodes, state).total)
    assert events and events[-1].message == "done"
    assert [e.best_value for e in events] == sorted(e.best_value for e in events)


def test_greedy_deterministic():
    """Same instance, same plan, whatever the seed."""
    inst = random_instance(4)
    a = get_solver("greedy").solve(inst, seed=1)
    b = get_solver("greedy").solve(inst, seed=2)
    assert a.visits == b.visits


@pytest.mark.parametrize("seed", range(4))
def test_charge_waiting_variant(seed):
    """The variant divides by travel + wait + imaging: its first pick maximises that ratio."""
    from planner.solvers.greedy import GreedyParams, GreedySolver

    inst = random_instance(seed, n_divisions=4, max_total_distance_m=400.0)
    plan, _ = solve_checked(GreedySolver(GreedyParams(charge_waiting=True)), inst)
    sc = RouteScorer(inst)
    ratios = {}
    for m in range(inst.n_nodes):
        first = schedule(inst, [m])
        if first is not None and sc.gain(m) > 0:
            ratios[m] = sc.gain(m) / first.visits[0].depart_s
    assert plan.nodes[0] in ratios
    assert ratios[plan.nodes[0]] == pytest.approx(max(ratios.values()))
    with pytest.raises(ValueError, match="charge_waiting"):
        GreedyParams(charge_waiting="yes")
