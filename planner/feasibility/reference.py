"""The reference time line of a route and the plan checker (eqs. 4-7, the distance caps and
the departure rule).

Rules (docs/formulation.md, eqs. 2-7; ``planner/problem.py``, :mod:`planner.feasibility.rules`):

- The rover starts at ``state.site`` at ``state.t_s`` (default: ``start_site`` at 0).
- For each visit, in order: the leg leaves when the previous visit's imaging ends (the first
  leg: at the start time), or, if it drives, the instance caps each division's distance and
  its node's division has not begun by then, when that division begins (the departure rule,
  :func:`~planner.feasibility.rules.departure_bound_s`: the rover waits at the origin);
  ``arrive = leave + distance / speed``; ``start = max(arrive, node_open_s)``; the visit is
  feasible iff ``start <= node_close_s``; a visit's ``depart_s`` is when its next leg leaves
  (``start + node_service_s``, or later when that leg waits for its division).
- A node appears at most once and never if it is in ``state.visited_nodes``.
- Each leg's distance is charged to the division of the node it leads to; the return leg to
  ``end_site`` (if any) to the division in which it arrives (clipped to the last division).
  What the route drives in all, and in each division, is within its budget
  (:func:`planner.feasibility.rules.budget_m`: the cap minus what the state already drove,
  never below zero), so a state already past a cap still allows a route that drives no
  further there.
- If ``end_site >= 0`` the return leg must arrive by ``end_by_s`` and counts toward the total.
- With a data budget (:mod:`planner.downlink`), no image overflows the rover's storage: the
  downlink queue from the state's ``stored_B``, fed by the route's images at their times and
  emptied during the windows, never holds more than ``storage_B``.

Every comparison allows :data:`~planner.feasibility.rules.TOLERANCE` (seconds or metres), the
same slack as the fast time line of :mod:`planner.feasibility.fast`.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.downlink import downlink_of, overflow_message
from planner.feasibility.rules import (
    TOLERANCE,
    departure_bound_s,
    departure_bounds_s,
    departure_s,
    division_of,
    return_leg,
    start_of,
    within,
)
from planner.plan import Plan, Visit
from planner.problem import Instance
from planner.state import MissionState


@dataclass(frozen=True, eq=False)
class _Lists:
    """Instance arrays as Python lists: scalar indexing of lists is ~10x faster than numpy's."""

    dist: list
    site: list
    division: list
    begin_s: list  # departure bound of each node's division (rules.departure_bound_s)
    open_s: list
    close_s: list
    service_s: list


_LIST_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _lists(instance: Instance) -> _Lists:
    cached = _LIST_CACHE.get(instance)
    if cached is None:
        cached = _Lists(dist=instance.distance_m.tolist(), site=instance.node_site.tolist(),
                        division=instance.node_division.tolist(),
                        begin_s=departure_bounds_s(instance, instance.node_division).tolist(),
                        open_s=instance.node_open_s.tolist(),
                        close_s=instance.node_close_s.tolist(),
                        service_s=instance.node_service_s.tolist())
        _LIST_CACHE[instance] = cached
    return cached


def route_distance_m(instance: Instance, nodes: Sequence[int],
                     state: MissionState | None = None) -> float:
    """Distance driven by the route (start -> nodes -> end site if any), metres.

    Excludes ``state.distance_travelled_m`` (that was driven before the route).
    """
    lists, start = _lists(instance), start_of(instance, state)
    at, total = start.site, 0.0
    for n in nodes:
        total += lists.dist[at][lists.site[n]]
        at = lists.site[n]
    if instance.end_site >= 0:
        total += lists.dist[at][instance.end_site]
    return total


def schedule(instance: Instance, nodes: Sequence[int],
             state: MissionState | None = None) -> Plan | None:
    """The earliest-start time line of ``nodes`` in the given order, or ``None`` if infeasible.

    Parameters
    ----------
    instance : Instance
    nodes : sequence of int
        Node indices in visiting order.
    state : MissionState, optional
        Start site and time, distance already driven, nodes already visited.

    Returns
    -------
    Plan or None
        Visits with arrive/start/depart in seconds since mission start (``solver`` empty), or
        ``None`` when any rule of the module docstring is broken.
    """
    return _schedule(instance, nodes, state)[0]


def why_infeasible(instance: Instance, nodes: Sequence[int],
                   state: MissionState | None = None) -> str:
    """The first rule ``nodes`` breaks in :func:`schedule`'s order, or ``""`` if none."""
    return _schedule(instance, nodes, state)[1]


def schedule_ignoring_data(instance: Instance, nodes: Sequence[int],
                           state: MissionState | None = None) -> Plan | None:
    """:func:`schedule` by every rule but the data budget's: the time line a route would have,
    so that :mod:`planner.data_fit` can see where its images overflow the storage."""
    return _schedule(instance, nodes, state, data=False)[0]


def _schedule(instance: Instance, nodes: Sequence[int],
              state: MissionState | None, data: bool = True) -> tuple[Plan | None, str]:
    """:func:`schedule`, and the first rule the route breaks ("" when it breaks none)."""
    lists, start = _lists(instance), start_of(instance, state)
    n_nodes, tol = instance.n_nodes, TOLERANCE
    speed = instance.speed_m_per_s
    total_budget = start.total_budget_m(instance)
    driven_div: dict[int, float] = {}
    seen: set[int] = set()
    at, t, driven = start.site, start.t_s, 0.0
    visits: list[Visit] = []
    for n in nodes:
        n = int(n)
        if not 0 <= n < n_nodes:
            return None, f"node {n} is not an index 0..{n_nodes - 1}"
        if n in seen or n in start.visited:
            return None, f"node {n} is visited twice (or was visited before the state)"
        seen.add(n)
        leg = lists.dist[at][lists.site[n]]
        leave = departure_s(t, leg, lists.begin_s[n])
        if visits and leave > t:  # the previous visit waits at its site for this division
            visits[-1] = Visit(visits[-1].node, visits[-1].arrive_s, visits[-1].start_s, leave)
        arrive = leave + leg / speed
        begin = max(arrive, lists.open_s[n])
        if not begin <= lists.close_s[n] + tol:  # also rejects inf/nan legs
            return None, (f"node {n} cannot start by its close {lists.close_s[n]:.6f} s "
                          f"(earliest {begin:.6f} s)")
        d = lists.division[n]
        driven += leg
        driven_div[d] = driven_div.get(d, 0.0) + leg
        if not within(driven, total_budget):
            return None, f"the leg to node {n} takes the total distance past its cap"
        if not within(driven_div[d], start.division_budget_m(instance, d)):
            return None, f"the leg to node {n} takes division {d}'s distance past its cap"
        t = begin + lists.service_s[n]
        at = lists.site[n]
        visits.append(Visit(node=n, arrive_s=arrive, start_s=begin, depart_s=t))
    if instance.end_site >= 0:
        leg = lists.dist[at][instance.end_site]
        leave, arrive, d = return_leg(instance, t, leg)
        if leg > tol and leave < departure_bound_s(instance, d) - tol:
            return None, "the return leg is longer than a division: no departure fits it"
        if visits and leave > t:
            visits[-1] = Visit(visits[-1].node, visits[-1].arrive_s, visits[-1].start_s, leave)
        driven += leg
        driven_div[d] = driven_div.get(d, 0.0) + leg
        if not arrive <= instance.end_by_s + tol:
            return None, f"the return leg arrives at {arrive:.6f} s, after end_by_s"
        if not (within(driven, total_budget)
                and within(driven_div[d], start.division_budget_m(instance, d))):
            return None, "the return leg takes a distance past its cap"
    if data and instance.has_data_budget:
        dl = downlink_of(instance, visits, t0_s=start.t_s, backlog_B=_backlog_B(state))
        if dl.overflow >= 0:
            return None, overflow_message(instance, dl, visits)
    return Plan(visits=tuple(visits)), ""


def _backlog_B(state: MissionState | None) -> float:
    """The bytes in storage when the route begins (the state's ``stored_B``)."""
    return float(state.stored_B) if state is not None else 0.0


def is_feasible(instance: Instance, nodes: Sequence[int],
                state: MissionState | None = None) -> bool:
    """``schedule(...) is not None``."""
    return schedule(instance, nodes, state) is not None


def check_plan(instance: Instance, plan: Plan, state: MissionState | None = None) -> list[str]:
    """Every violation of ``plan`` against ``instance`` (and ``state``), human readable.

    Recomputes everything from the plan's recorded times, independently of :func:`schedule`:
    a visit may start later than the earliest possible (waiting is allowed) but never earlier
    than travel allows, the rover never leaves before imaging ends, and a leg that drives
    leaves no earlier than its departure bound
    (:func:`~planner.feasibility.rules.departure_bound_s`: where the instance caps each
    division's distance, the start of the division it is charged to). A leg leaves at the previous
    visit's ``depart_s``; the first leg at ``arrive_s`` minus its travel time (a plan does not
    record when the rover leaves its start, so the latest departure its arrival allows).

    Returns
    -------
    list of str
        Empty when the plan is valid.
    """
    problems: list[str] = []
    try:
        start = start_of(instance, state)
    except ValueError as exc:
        return [str(exc)]
    tol, speed = TOLERANCE, instance.speed_m_per_s
    at, t = start.site, start.t_s
    where = f"start site {start.site} ({instance.site_names[start.site]}) at t={start.t_s:g} s"
    driven_total, driven_div = 0.0, dict[int, float]()  # what this plan drives: caps bind it
    seen: dict[int, int] = {}
    for i, v in enumerate(plan.visits):
        tag = f"visit {i} (node {v.node})"
        if not isinstance(v.node, int | np.integer) or not 0 <= v.node < instance.n_nodes:
            problems.append(f"{tag}: node is not an index 0..{instance.n_nodes - 1}")
            return problems
        n = int(v.node)
        times = (v.arrive_s, v.start_s, v.depart_s)
        if not all(math.isfinite(x) for x in times):
            problems.append(f"{tag}: non-finite time {times}")
            return problems
        if n in seen:
            problems.append(f"{tag}: duplicate: node {n} already visited at visit {seen[n]}")
        seen.setdefault(n, i)
        if n in start.visited:
            problems.append(f"{tag}: node {n} was already visited before this plan (state)")
        site, d = int(instance.node_site[n]), int(instance.node_division[n])
        leg = float(instance.distance_m[at, site])
        if not math.isfinite(leg):
            problems.append(f"{tag}: site {site} is unreachable from {where}")
            return problems
        earliest = t + leg / speed
        if v.arrive_s < earliest - tol:
            problems.append(f"{tag}: arrives at {v.arrive_s:.6f} s but travel of {leg:.3f} m from "
                            f"{where} takes until {earliest:.6f} s")
        leaves = t if i else v.arrive_s - leg / speed
        begins = departure_bound_s(instance, d)
        if leg > tol and leaves < begins - tol:
            problems.append(f"{tag}: its {leg:.3f} m leg from {where} leaves at {leaves:.6f} s, "
                            f"before division {d} (to which it is charged) begins at "
                            f"{begins:.6f} s")
        if v.start_s < v.arrive_s - tol:
            problems.append(f"{tag}: starts at {v.start_s:.6f} s before arriving at "
                            f"{v.arrive_s:.6f} s")
        lo, hi = float(instance.node_open_s[n]), float(instance.node_close_s[n])
        if v.start_s < lo - tol or v.start_s > hi + tol:
            problems.append(f"{tag}: starts at {v.start_s:.6f} s outside its window "
                            f"[{lo:.6f}, {hi:.6f}] s (division {d})")
        service = float(instance.node_service_s[n])
        if v.depart_s < v.start_s + service - tol:
            problems.append(f"{tag}: departs at {v.depart_s:.6f} s before imaging "
                            f"({service:g} s from {v.start_s:.6f} s) ends")
        driven_total += leg
        driven_div[d] = driven_div.get(d, 0.0) + leg
        at, t = site, v.depart_s
        where = f"visit {i} (site {site}) departing at {t:.6f} s"
    if instance.end_site >= 0:
        leg = float(instance.distance_m[at, instance.end_site])
        if not plan.visits and math.isfinite(leg):  # nothing recorded: it waits at the start
            t, arrive, _ = return_leg(instance, t, leg)
        arrive = t + leg / speed
        if not arrive <= instance.end_by_s + tol:
            problems.append(f"return to end site {instance.end_site} from {where} arrives at "
                            f"{arrive:.6f} s, after end_by_s {instance.end_by_s:.6f} s")
        if math.isfinite(leg):
            d = division_of(instance, arrive)
            begins = departure_bound_s(instance, d)
            if leg > tol and t < begins - tol:
                problems.append(f"the {leg:.3f} m return leg from {where} leaves before "
                                f"division {d} (in which it arrives, to which it is charged) "
                                f"begins at {begins:.6f} s")
            driven_total += leg
            driven_div[d] = driven_div.get(d, 0.0) + leg
    if not within(driven_total, start.total_budget_m(instance)):
        problems.append(f"total distance {start.distance_m + driven_total:.3f} m (including "
                        f"{start.distance_m:.3f} m already travelled) exceeds "
                        f"max_total_distance_m {instance.max_total_distance_m:.3f} m")
    for d in sorted(driven_div):
        if not within(driven_div[d], start.division_budget_m(instance, d)):
            before = start.distance_in_division_m if d == start.division else 0.0
            problems.append(f"division {d}: distance {before + driven_div[d]:.3f} m exceeds "
                            f"max_distance_per_division_m "
                            f"{instance.max_distance_per_division_m:.3f} m")
    if instance.has_data_budget:
        dl = downlink_of(instance, plan.visits, t0_s=start.t_s, backlog_B=_backlog_B(state))
        if dl.overflow >= 0:
            problems.append("data: " + overflow_message(instance, dl, plan.visits))
    return problems
