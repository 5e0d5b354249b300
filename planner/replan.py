"""Re-planning during a mission: a fast repair of the current plan, and a full re-optimisation.

The onboard scheduler holds a plan and a :class:`~planner.state.MissionState` (what has been
done). When something changes what is worth doing (an image rejected, the rover late or off
plan, a command, a new time division), it needs a valid plan *now* and a better one soon:

- :func:`repair` (fast, tens of milliseconds): keep the plan's remaining visits in order,
  re-time them from where the rover is, drop the ones that became infeasible or worthless,
  then insert the cheapest valuable nodes (largest marginal value per second of added travel
  and imaging) while the route stays feasible. Marginal values come from the objective's
  scorer (:mod:`planner.objective`: OPTWIND's :class:`planner.scoring.RouteScorer`, or the
  model objective's), so a rejected image's patch regains its value (and, for the model
  objective, a rejected image, absent from the state's ``images_taken``, takes its edges of
  the view graph with it).
- :func:`reoptimise` (bounded by ``time_limit_s``): run a full solver from the state
  (``planner.solvers``; ``routing`` by default), warm-started from the repaired plan, and
  return the best-scoring of its plan and the repaired plan, so a re-optimisation never does
  worse than the repair it follows.

Both return plans that :func:`planner.feasibility.check_plan` accepts for the given state.
Nodes a ground operator excluded travel as ``forbidden``: they are added to the state's
``visited_nodes`` for planning (:func:`planning_state`), which solvers, the scorer and the
checker all already honour.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from planner.feasibility import TOLERANCE, Tail, check_plan, division_of, schedule
from planner.objective import OPTWIND, Objective
from planner.plan import Plan, Visit
from planner.problem import Instance
from planner.state import MissionState

if TYPE_CHECKING:
    from planner.solvers.params import SolverParams


@dataclass(frozen=True)
class RepairParams:
    """Limits of :func:`repair`.

    Attributes
    ----------
    max_candidates : int
        Nodes tried for insertion per round, the highest marginal values first.
    time_budget_s : float
        Wall time after which insertion stops (the repaired plan so far is returned).
    drop_worthless : bool
        Remove remaining visits whose views no longer add anything (their patches are done).
    """

    max_candidates: int = 40
    time_budget_s: float = 0.1
    drop_worthless: bool = True

    def __post_init__(self) -> None:
        if self.max_candidates < 0:
            raise ValueError(f"max_candidates must be >= 0, got {self.max_candidates}")
        if not self.time_budget_s > 0:
            raise ValueError(f"time_budget_s must be > 0 seconds, got {self.time_budget_s}")


def planning_state(state: MissionState, forbidden: Iterable[int] = ()) -> MissionState:
    """``state`` with ``forbidden`` nodes marked visited, so no planner goes there."""
    extra = frozenset(int(n) for n in forbidden)
    if not extra - state.visited_nodes:
        return state
    return replace(state, visited_nodes=state.visited_nodes | extra)


def advance_past(instance: Instance, state: MissionState, visit: Visit) -> MissionState:
    """The state right after ``visit`` (committed: it happens as planned, views not yet known).

    Parameters
    ----------
    instance : Instance
    state : MissionState
        The state before the rover drives to ``visit``.
    visit : Visit
        The visit in progress (or being driven to), from the current plan.

    Returns
    -------
    MissionState
        At the visit's site at its ``depart_s``, its node visited, its leg's distance added to
        the total and to its division, its images' bytes to the storage (a data budget). Views
        are unchanged: the images' verdicts arrive as reports.
    """
    site = int(instance.node_site[visit.node])
    leg = float(instance.distance_m[state.site, site])
    if not math.isfinite(leg):
        raise ValueError(f"committed visit to node {visit.node} (site {site}) is unreachable "
                         f"from site {state.site}")
    div = int(instance.node_division[visit.node])
    same = division_of(instance, state.t_s) == div
    t_s = max(float(visit.depart_s), state.t_s)
    return replace(state, t_s=t_s, site=site,
                   distance_travelled_m=state.distance_travelled_m + leg,
                   distance_in_division_m=(state.distance_in_division_m if same else 0.0) + leg,
                   visited_nodes=state.visited_nodes | {int(visit.node)},
                   stored_B=_stored_after(instance, state, visit, t_s))


def _stored_after(instance: Instance, state: MissionState, visit: Visit, t_s: float) -> float:
    """The storage at ``t_s`` once the committed ``visit``'s images still to come are stored
    (a data budget). Those its plan times store by ``state.t_s`` are taken already: they are
    in the state's ``stored_B`` (a rover running late stores one of them later, and discards
    it if it finds no room)."""
    if not instance.has_data_budget:
        return state.stored_B
    from planner.downlink import Queue, image_slots, link_of

    link = link_of(instance)
    q = Queue(state.t_s, state.stored_B)
    ids, times = image_slots(instance, int(visit.node), float(visit.start_s))
    for img, t in zip(ids.tolist(), times.tolist(), strict=True):
        if t > state.t_s:
            q = q.add(link, t, float(instance.image_size_B[img]))
    # an overflow as planned leaves the storage full (the rover discards what does not fit)
    return min(q.at(link, t_s).backlog_B, float(instance.storage_B))


def _remaining(instance: Instance, plan: Plan, state: MissionState) -> list[int]:
    """The plan's nodes still to do, in plan order: not visited, window not yet closed."""
    out = []
    for v in plan.visits:
        n = int(v.node)
        if 0 <= n < instance.n_nodes and n not in state.visited_nodes \
                and instance.node_close_s[n] >= state.t_s - TOLERANCE and n not in out:
            out.append(n)
    return out


def _feasible_subsequence(instance: Instance, nodes: list[int],
                          state: MissionState) -> tuple[list[int], list[int]]:
    """Keep ``nodes`` in order, skipping each one that cannot be appended feasibly.

    Appending is checked with an O(1) running time line (:class:`planner.feasibility.Tail`,
    the rules of :func:`planner.feasibility.schedule`); returns (kept, dropped).
    """
    kept, dropped = [], []
    tl = Tail.begin(instance, state)
    for n in nodes:
        nxt = tl.append(instance, n)
        if nxt is None:
            dropped.append(n)
        else:
            kept.append(n)
            tl = nxt
    # the end-site leg (OPTW), which Tail does not model, is settled by schedule()
    while kept and schedule(instance, kept, state) is None:
        dropped.append(kept.pop())
    return kept, dropped


def repair(instance: Instance, plan: Plan, state: MissionState, *,
           forbidden: Iterable[int] = (), params: RepairParams | None = None,
           objective: Objective = OPTWIND) -> Plan:
    """A valid plan from ``state``, as close to ``plan`` as the new situation allows.

    Parameters
    ----------
    instance : Instance
    plan : Plan
        The current plan (visits already done or in the past are ignored).
    state : MissionState
        Where the rover is, what it has done (accepted views), what it has visited.
    forbidden : iterable of int
        Nodes no longer allowed (excluded sites).
    params : RepairParams, optional
    objective : Objective
        What the marginal values are of (default OPTWIND).

    Returns
    -------
    Plan
        ``solver="repair"``; ``info`` holds ``dropped`` and ``inserted`` node lists and the
        score summary. Passes ``check_plan(instance, result, planning_state(state, forbidden))``.
    """
    params = params or RepairParams()
    t0 = time.perf_counter()
    deadline = t0 + params.time_budget_s
    pstate = planning_state(state, forbidden)
    route, dropped = _feasible_subsequence(instance, _remaining(instance, plan, pstate), pstate)
    scorer = objective.scorer(instance, pstate)
    scorer.add_many(route)
    if params.drop_worthless:
        for n in list(route):
            # loss() neither copies the scorer nor searches partners (remove does both)
            if scorer.loss(n) <= 1e-12:
                trial = [m for m in route if m != n]
                if schedule(instance, trial, pstate) is not None:
                    scorer.remove(n)
                    route = trial
                    dropped.append(n)
    inserted = _insert_cheapest(instance, route, scorer, pstate, params, deadline)
    if instance.has_data_budget:  # the insertion fills the storage, not what gets home
        from planner.data_fit import fit_route

        route, late = fit_route(instance, route, pstate, objective)
        dropped += [n for n in late if n not in inserted]
        inserted = [n for n in inserted if n not in late]
    timed = schedule(instance, route, pstate)
    if timed is None:  # cannot happen: every step above kept the route feasible
        raise RuntimeError("repair produced an infeasible route; this is a bug in repair")
    score = scorer.score()
    return Plan(visits=timed.visits, solver="repair", solve_time_s=time.perf_counter() - t0,
                info={"dropped": [int(n) for n in dropped], "inserted": inserted,
                      "score": score.summary(), "based_on": plan.solver})


def _insert_cheapest(instance: Instance, route: list[int], scorer, state: MissionState,
                     params: RepairParams, deadline: float) -> list[int]:
    """Insert nodes by marginal value per second added until none fits; edits ``route``."""
    inserted: list[int] = []
    open_ok = instance.node_close_s >= state.t_s - TOLERANCE
    excluded = np.zeros(instance.n_nodes, dtype=bool)
    if state.visited_nodes:
        excluded[list(state.visited_nodes)] = True
    pool = np.flatnonzero(open_ok & ~excluded)
    dist, speed = instance.distance_m, instance.speed_m_per_s
    while time.perf_counter() < deadline and params.max_candidates:
        in_route = set(route)
        cand = np.array([n for n in pool if n not in in_route], dtype=np.int64)
        if cand.size == 0:
            break
        gains = scorer.gains(cand)
        order = np.argsort(-gains, kind="stable")[:params.max_candidates]
        order = order[gains[order] > 1e-12]
        if order.size == 0:
            break
        tl = schedule(instance, route, state)
        starts = [v.start_s for v in tl.visits] if tl is not None else []
        best: tuple[float, int, int] | None = None  # (ratio, node, position)
        for j in order:
            if time.perf_counter() >= deadline:
                break
            n = int(cand[j])
            s_n = int(instance.node_site[n])
            # time order: only positions between visits that can precede / follow it
            lo = int(np.searchsorted(starts, instance.node_open_s[n] - instance.division_length_s))
            hi = int(np.searchsorted(starts, instance.node_close_s[n], side="right"))
            for pos in range(lo, hi + 1):
                prev_site = state.site if pos == 0 else int(instance.node_site[route[pos - 1]])
                added = dist[prev_site, s_n]
                if pos < len(route):
                    nxt = int(instance.node_site[route[pos]])
                    added += dist[s_n, nxt] - dist[prev_site, nxt]
                if not math.isfinite(added):
                    continue
                cost_s = added / speed + float(instance.node_service_s[n]) + 1.0
                ratio = float(gains[j]) / cost_s
                if best is not None and ratio <= best[0]:
                    continue
                if schedule(instance, route[:pos] + [n] + route[pos:], state) is not None:
                    best = (ratio, n, pos)
        if best is None:
            break
        _, n, pos = best
        route.insert(pos, n)
        scorer.add(n)
        inserted.append(n)
    return inserted


def reoptimise(instance: Instance, state: MissionState, warm_start: Plan | None = None, *,
               time_limit_s: float = 2.0, solver: str = "routing", seed: int = 0,
               forbidden: Iterable[int] = (),
               on_progress: Callable[..., None] | None = None, warm: bool = True,
               params: SolverParams | None = None, objective: Objective = OPTWIND) -> Plan:
    """A fully re-optimised plan from ``state``, never worse than repairing ``warm_start``.

    Parameters
    ----------
    instance : Instance
    state : MissionState
    warm_start : Plan, optional
        The current plan. It is repaired first (that is the floor), and the solver starts
        from the repaired route (``routing``: the ILS's starting route and the first OR-Tools
        round's ``ReadAssignmentFromRoutes``; ``exact``: a CP-SAT hint).
    time_limit_s : float
        Wall-time budget for the whole call, seconds.
    solver : str
        A ``planner.solvers.get_solver`` name; when it fails, the repaired plan stands and
        ``info["solver_error"]`` says why.
    seed : int
    forbidden : iterable of int
        Nodes no longer allowed.
    on_progress : callable, optional
        Passed to the solver.
    warm : bool
        Pass the repaired plan to the solver as its warm start (False: a cold start, for
        measuring what the warm start buys).
    params : SolverParams, optional
        The solver's parameters (its table) and the repair's (``[repair]``; the repair's time
        budget is capped at a quarter of ``time_limit_s`` and 0.2 s).
    objective : Objective
        What the repair, the solver and the choice between them maximise (default OPTWIND).

    Returns
    -------
    Plan
        The best-scoring valid plan among the solver's and the repaired warm start's (the
        warm start wins ties, so a re-plan does not churn the rover for nothing).
        ``info["candidates"]`` lists each candidate's value.
    """
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0 seconds, got {time_limit_s}")
    from planner.solvers import get_solver  # lazy: OR-Tools loads only when re-optimising

    t0 = time.perf_counter()
    pstate = planning_state(state, forbidden)
    repair_params = params.of("repair") if params is not None else RepairParams()
    base = repair(instance, warm_start or Plan(visits=()), pstate,
                  params=replace(repair_params, time_budget_s=min(
                      repair_params.time_budget_s, 0.2, time_limit_s / 4)),
                  objective=objective)
    candidates: list[tuple[float, int, Plan]] = [
        (objective.score(instance, base.nodes, pstate).total, 1, base)]
    info: dict = {}
    left = time_limit_s - (time.perf_counter() - t0)
    if left > 0.05:
        try:
            s = get_solver(solver, params)
            # the solver's own set-up and check run past its limit: keep a margin
            extra = {} if objective.name == OPTWIND.name else {"objective": objective}
            got = s.solve(instance, state=pstate, time_limit_s=max(0.05, 0.85 * (left - 0.05)),
                          seed=seed, on_progress=on_progress,
                          warm_start=base if warm else None, **extra)
            if instance.has_data_budget:
                from planner.data_fit import fit_plan

                got = fit_plan(instance, got, pstate, objective)
            problems = check_plan(instance, got, pstate)
            if problems:
                info["solver_error"] = f"{solver} plan invalid: " + "; ".join(problems[:3])
            else:
                candidates.append((objective.score(instance, got.nodes, pstate).total, 0, got))
        except Exception as exc:  # a solver bug must not leave the rover without a plan
            info["solver_error"] = f"{solver}: {type(exc).__name__}: {exc}"
    _, _, best = max(candidates, key=lambda c: (round(c[0], 9), c[1]))
    info["candidates"] = {c[2].solver or solver: c[0] for c in candidates}
    info["score"] = objective.score(instance, best.nodes, pstate).summary()
    return Plan(visits=best.visits, solver=f"reoptimise:{best.solver or solver}",
                solve_time_s=time.perf_counter() - t0, info={**best.info, **info})
