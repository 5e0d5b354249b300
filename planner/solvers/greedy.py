"""The greedy baseline of the source: always move to the next best reachable node.

The rule, precisely. From the rover's current node (at first: the state's site and time), call
a node *reachable* when it is not on the route, not visited before (state), of the current
division or a later one, and appending it keeps the whole route feasible
(:func:`planner.feasibility.schedule`: its window, the total and per-division distance caps,
and the return to the end site if the instance has one). Among the reachable nodes whose
marginal value ``g`` (the objective's scorer, :mod:`planner.objective`: for OPTWIND new single
views plus new stereo pairs, with the state's views counted) is positive, append the one with the largest

``g / (travel_s + wait_s + service_s)``

where ``travel_s`` is the drive from the current site, ``wait_s`` the wait until the node's
window opens after arriving, and ``service_s`` the node's imaging time: the whole mission time
the visit uses up. Ties go to the earlier start, then to the lower node index. Stop when no
reachable node adds value, or at the time limit.

The source (docs/formulation.md, the baselines) gives "value per unit of travel plus imaging
time" as an example and leaves waiting open. Charging waiting is the default because with
waiting free the rule jumps to a late division whose node has a large gain and gives up
everything before it (on the reference scenario, ``scenarios/lacus_mortis.toml``, it reaches
far less model value: docs/results/model.md, "The greedy baseline: waiting charged or free"),
which makes a poor baseline and flatters every other solver.
``GreedyParams(charge_waiting=False)`` is the literal "travel plus imaging" variant. Waiting
includes the wait at the origin for the next leg's division to begin where the departure rule
of :mod:`planner.feasibility.rules` binds (instances with a per-division cap).

The rule has no randomness: ``seed`` is accepted for the protocol and ignored.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.feasibility import TOLERANCE, departure_bounds_s, division_of, schedule, start_of
from planner.objective import OPTWIND, Objective
from planner.plan import Plan
from planner.problem import Instance
from planner.solvers.base import ProgressCallback, Reporter
from planner.state import MissionState


@dataclass(frozen=True)
class GreedyParams:
    """Variant switch of the greedy rule (see the module docstring)."""

    charge_waiting: bool = True  # False: divide by travel + imaging time only

    def __post_init__(self) -> None:
        if not isinstance(self.charge_waiting, bool):
            raise ValueError(f"GreedyParams.charge_waiting must be a bool, got "
                             f"{self.charge_waiting!r}")


def greedy_route(instance: Instance, state: MissionState | None = None,
                 reporter: Reporter | None = None,
                 params: GreedyParams | None = None,
                 objective: Objective = OPTWIND) -> list[int]:
    """The greedy route (node indices in visiting order); see the module docstring."""
    params = params or GreedyParams()
    start = start_of(instance, state)
    scorer = objective.scorer(instance, state)
    speed = instance.speed_m_per_s
    site = instance.node_site
    allowed = np.ones(instance.n_nodes, dtype=bool)
    allowed[list(start.visited)] = False
    route: list[int] = []
    at, t_s, division = start.site, start.t_s, division_of(instance, start.t_s)
    # the rules of planner.feasibility: budgets of the caps, departure bounds
    total_budget_m = start.total_budget_m(instance)
    div_budget_m = np.array([start.division_budget_m(instance, k)
                             for k in range(instance.n_divisions)])
    node_begin_s = departure_bounds_s(instance, instance.node_division)
    driven_m = 0.0
    driven_div_m = np.zeros(instance.n_divisions)
    while reporter is None or not reporter.out_of_time:
        # vectorised necessary conditions; the exact test is schedule() on the winner
        leg_m = instance.distance_m[at, site]
        leave_s = np.where(leg_m > TOLERANCE, np.maximum(t_s, node_begin_s), t_s)
        with np.errstate(invalid="ignore"):
            begin_s = np.maximum(leave_s + leg_m / speed, instance.node_open_s)
        ok = (allowed & (instance.node_division >= division)
              & (begin_s <= instance.node_close_s + TOLERANCE)
              & (driven_m + leg_m <= total_budget_m + TOLERANCE)
              & (driven_div_m[instance.node_division] + leg_m
                 <= div_budget_m[instance.node_division] + TOLERANCE))
        cand = np.flatnonzero(ok)
        gain = scorer.gains(cand)
        keep = gain > 0
        cand, gain = cand[keep], gain[keep]
        if cand.size == 0:
            break
        if params.charge_waiting:
            cost_s = begin_s[cand] + instance.node_service_s[cand] - t_s
        else:
            cost_s = leg_m[cand] / speed + instance.node_service_s[cand]
        cost_s = np.maximum(cost_s, 1e-9)
        ratio = gain / cost_s
        # best ratio first; ties: earlier start, then lower index (lexsort: last key primary)
        order = np.lexsort((cand, begin_s[cand], -ratio))
        chosen = -1
        for i in order:
            n = int(cand[i])
            if schedule(instance, [*route, n], state) is not None:
                chosen = n
                break
            allowed[n] = False  # infeasible now, so for ever: the route only grows later
        if chosen < 0:
            break
        route.append(chosen)
        scorer.add(chosen)
        allowed[chosen] = False
        leg = float(instance.distance_m[at, site[chosen]])
        driven_m += leg
        driven_div_m[instance.node_division[chosen]] += leg
        t_s = float(begin_s[chosen] + instance.node_service_s[chosen])
        at, division = int(site[chosen]), int(instance.node_division[chosen])
        if reporter is not None:
            reporter.report(scorer.total)
    return route


class GreedySolver:
    """The greedy baseline as a :class:`planner.solvers.Solver`."""

    name = "greedy"

    def __init__(self, params: GreedyParams | None = None) -> None:
        self.params = params or GreedyParams()

    def solve(self, instance: Instance, *, state: MissionState | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Plan | Sequence[int] | None = None,
              objective: Objective | None = None) -> Plan:
        """The rule's route; ``warm_start`` is accepted for the protocol and ignored (the
        rule constructs its route from the state alone)."""
        reporter = Reporter(on_progress, time_limit_s)
        route = greedy_route(instance, state, reporter, self.params, objective or OPTWIND)
        plan = schedule(instance, route, state)
        if plan is None:  # every append was checked by schedule(); this is a bug
            raise RuntimeError("greedy built an infeasible route")
        reporter.report(max(reporter.best_value, 0.0), "done")
        return Plan(visits=plan.visits, solver=self.name, solve_time_s=reporter.elapsed_s,
                    info={"rule": "max gain / (travel_s + wait_s + service_s)"
                          if self.params.charge_waiting else "max gain / (travel_s + service_s)"})


def solve(instance: Instance, **kw) -> Plan:
    """``GreedySolver().solve(instance, **kw)``."""
    return GreedySolver().solve(instance, **kw)
