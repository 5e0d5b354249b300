"""Fit a route to the data budget: drop what overflows the storage or never gets home.

The routing search (its vectorised time line) and CP-SAT plan time and distance only; greedy,
timewindow and the repair append through :func:`planner.feasibility.schedule`, which refuses
an overflowing image as it is appended. This step makes any route fit
(:func:`planner.solvers.solve_checked` and the re-optimisation run it on every plan of an
instance with a data budget, :mod:`planner.downlink`):

1. **Overflow.** While an image overflows the storage, drop one visit whose images are in the
   storage at that moment (stored by then, not yet sent), the one that loses the least
   objective value per byte it holds among those whose removal keeps the route feasible (or,
   if none, the overflowing visit and every visit after it); re-time the route (earliest
   start) and look again.
2. **Never home.** While a visit's images do not all arrive by the mission end (worth nothing
   to the ground, :func:`planner.scoring.score_route` does not count them; by FIFO order the
   route's last visits), drop either a visit ahead of it in the same busy spell of the queue
   (its bytes delay the late one) that is worth less per byte than the late visit, the least
   worth per byte first, or else the late visit itself.
3. **Refill.** The freed storage may take other visits: :func:`planner.replan.repair` inserts
   the cheapest by value per second through the budget-aware time line; the refilled route
   is kept only if the one judge scores it higher.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.downlink import BYTES_TOLERANCE, downlink_of
from planner.feasibility import schedule, schedule_ignoring_data, start_of
from planner.objective import OPTWIND, Objective
from planner.plan import Plan
from planner.problem import Instance
from planner.state import MissionState


def fit_route(instance: Instance, nodes: Sequence[int], state: MissionState | None = None,
              objective: Objective = OPTWIND) -> tuple[list[int], list[int]]:
    """Steps 1-2 of the module docstring: (kept route, dropped nodes), the route in order.

    A route that breaks a rule other than the data budget's is returned as it is (the checker
    will name that rule).
    """
    route = [int(n) for n in nodes]
    dropped: list[int] = []
    if not instance.has_data_budget or not route:
        return route, dropped
    start = start_of(instance, state)
    backlog = float(state.stored_B) if state is not None else 0.0
    scorer = objective.scorer(instance, state)
    scorer.add_many(route)
    sizes = instance.image_size_B
    while route:
        timed = schedule_ignoring_data(instance, route, state)
        if timed is None:
            return route, dropped
        dl = downlink_of(instance, timed.visits, t0_s=start.t_s, backlog_B=backlog)
        if dl.overflow >= 0:  # step 1: the visits whose images the storage holds then
            k = dl.overflow
            held = np.flatnonzero((np.arange(dl.image.size) <= k)
                                  & (dl.arrive_s > dl.stored_s[k]))
            late = -1
        else:  # step 2: the first visit not wholly home, against those ahead of it
            missing = dl.visit[~dl.arrived]
            if missing.size == 0:
                break
            late = int(missing.min())
            first = int(np.flatnonzero(dl.visit == late)[0])
            # only bytes in the same busy spell of the queue delay it (an image sent before
            # the queue last ran empty took nothing from it)
            empty = np.flatnonzero(dl.storage_B[:first + 1] - sizes[dl.image[:first + 1]]
                                   <= BYTES_TOLERANCE)
            spell = int(empty[-1]) if empty.size else 0
            held = np.arange(spell, first)
            k = first
        visits = np.unique(dl.visit[held])
        rate = {int(i): scorer.loss(route[int(i)]) / max(float(
            sizes[dl.image[dl.visit == i]].sum()), 1.0) for i in {*visits.tolist(), late}
            if i >= 0}
        order = sorted((i for i in visits.tolist() if late < 0 or rate[i] < rate[late]),
                       key=lambda i: (rate[i], i))
        if late >= 0:
            order.append(late)  # nothing ahead is worth less per byte: the late visit goes
        # a visit whose removal keeps the rest feasible (a leg it splits may break a division's
        # cap when driven whole); else cut the route at the visit the step is about
        cut = next((i for i in order
                    if schedule_ignoring_data(instance, route[:i] + route[i + 1:], state)
                    is not None), None)
        gone = [route.pop(cut)] if cut is not None else _cut(instance, route, int(dl.visit[k]),
                                                             state)
        for n in gone:
            scorer.remove(n)
        dropped += gone
    return route, dropped


def _cut(instance: Instance, route: list[int], at: int, state: MissionState | None) -> list[int]:
    """Drop ``route[at:]`` and then, while the rest is infeasible (a return leg), its last
    visit; edits ``route``, returns what it dropped."""
    gone = route[at:]
    del route[at:]
    while route and schedule_ignoring_data(instance, route, state) is None:
        gone.insert(0, route.pop())
    return gone


def fit_plan(instance: Instance, plan: Plan, state: MissionState | None = None,
             objective: Objective = OPTWIND) -> Plan:
    """``plan`` fitted to the data budget (steps 1-3), re-timed; ``plan`` itself when it has
    no budget or nothing to change. ``info["data_fit"]`` lists the dropped and inserted nodes."""
    if not instance.has_data_budget:
        return plan
    from planner.replan import RepairParams, repair  # replan imports the solvers' package

    route, _ = fit_route(instance, plan.nodes, state, objective)
    timed = schedule(instance, route, state)
    if timed is None:  # another rule is broken: the checker names it
        return plan
    fitted = Plan(visits=timed.visits)
    # the repair's insertion runs through the budget-aware time line and ends with steps 1-2
    refilled = repair(instance, fitted, state if state is not None else _initial(instance),
                      params=RepairParams(time_budget_s=0.5, drop_worthless=False),
                      objective=objective)
    if (refilled.nodes != fitted.nodes and objective.score(instance, refilled.nodes, state).total
            > objective.score(instance, fitted.nodes, state).total + 1e-9):
        fitted = Plan(visits=refilled.visits)
    if fitted.visits == plan.visits:
        return plan
    final, first = set(fitted.nodes), set(plan.nodes)
    info = {**plan.info, "data_fit": {"dropped": [n for n in plan.nodes if n not in final],
                                      "inserted": [n for n in fitted.nodes if n not in first]}}
    if info.get("optimal"):  # optimal without the budget; its bound still holds
        info["optimal"] = False
    return Plan(visits=fitted.visits, solver=plan.solver, solve_time_s=plan.solve_time_s,
                info=info)


def _initial(instance: Instance) -> MissionState:
    """The mission's start as a state (the repair plans from a state)."""
    from planner.state import initial_state

    return initial_state(instance.start_site, instance.n_ratings)
