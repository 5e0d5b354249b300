"""The routing solver: greedy insertion, re-priced OR-Tools rounds, then the ILS, in one budget.

Three stages, all within one total ``time_limit_s``:

1. **A starting route.** Greedy insertion (ratio ``gain**2 / shift``, Vansteenwegen et al.
   2009) from an empty route, and, when a warm start is given (the current plan of a
   re-plan), that route cut to what is still feasible and filled up by the same insertion;
   the better of the two starts stages 2 and 3.
2. **OR-Tools rounds** (:mod:`planner.solvers.routing.ortools_model`): every node is
   optional at its marginal value given the current route; inter-node dependencies (stereo
   pairs) make these prices route-dependent, so the route is re-priced between rounds and
   each round is warm-started from the previous round's route. The model holds the route and
   the most valuable other candidates (at most ``ortools_model.MAX_MODEL_NODES``); the rounds
   stop at the first whose route is worth less than the one it started from (overlapping
   views make the prices add up to more than a route is worth).
3. **Iterated local search** (:mod:`planner.solvers.routing.ils`) on the true objective,
   from the best route so far; its insertions also price the distance they add where a total
   budget binds (``RoutingParams.dist_weight``). Values come from
   :mod:`planner.solvers.routing.values`. A plain OPTW (additive prizes, one division, no
   distance caps, no departure rule: :func:`plain_optw`, the ``skylight bench optw`` case)
   runs this stage compiled instead: the ILS of :mod:`planner.team.toptw_kernel` with one
   route (MaxShift insertion, replace, relocation within the route), from the same start and
   to the same checker; ``info["search"]`` says which ran (``compiled`` or ``python``) and
   ``RoutingSolver(compiled=False)`` keeps the Python ILS for it.

Every route is timed by :mod:`planner.feasibility` (the fast time line during the search,
``schedule`` and ``check_plan`` at the end); a final route the checker refuses raises
:class:`planner.solvers.InvalidPlanError` naming the violations, never an empty plan.

Determinism: guided local search stopped by a time limit depends on machine load. With
``RoutingParams.ortools_solution_limit > 0`` and ``ils_iterations > 0`` every stage is stopped
by counts, not time, and the same seed gives the same plan (``time_limit_s`` then only acts
as a safety net). The ILS draws all its randomness from ``numpy.random.default_rng(seed)``.

On the OPTW benchmark OR-Tools alone is far from the best-known scores, so the ILS does
nearly all the work there and OR-Tools gets ``ortools_fraction`` of the time. The defaults
(``RoutingParams``) were tuned on the OPTW instances the benchmark reports
(``planner.optw.TUNING_INSTANCES``; docs/results/optw.md).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planner.feasibility import (
    Residual,
    check_plan,
    residual_of,
    schedule,
    schedule_ignoring_data,
    why_infeasible,
)
from planner.objective import OPTWIND, Objective
from planner.plan import Plan
from planner.problem import Instance
from planner.scaling import scale_for
from planner.solvers.base import InvalidPlanError, ProgressCallback, Reporter
from planner.solvers.routing.ils import Route, ils, local_search, make_route, repair
from planner.solvers.routing.ortools_model import ortools_round, round_budgets_s
from planner.solvers.routing.params import RoutingParams
from planner.solvers.routing.values import Valuer, prices
from planner.state import MissionState


def _local(res: Residual, nodes: Sequence[int]) -> list[int]:
    """Global node ids as local candidate indices, in order, dropping non-candidates."""
    index = {int(g): j for j, g in enumerate(res.cand.tolist())}
    out: list[int] = []
    for n in nodes:
        j = index.get(int(n))
        if j is not None and j not in out:
            out.append(j)
    return out


def _warm_nodes(warm_start: Plan | Sequence[int] | None) -> list[int]:
    if warm_start is None:
        return []
    if isinstance(warm_start, Plan):
        return warm_start.nodes
    return [int(n) for n in warm_start]


@dataclass
class RoutingSolver:
    """OR-Tools routing + ILS on the true objective. See the module docstring."""

    params: RoutingParams = field(default_factory=RoutingParams)
    name: str = "routing"
    compiled: bool = True  # a plain OPTW goes to the compiled ILS (module docstring)

    def solve(self, instance: Instance, *, state: MissionState | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Plan | Sequence[int] | None = None,
              objective: Objective | None = None) -> Plan:
        """Plan one route for ``instance`` from ``state`` within ``time_limit_s`` seconds.

        Parameters
        ----------
        warm_start : Plan or sequence of int, optional
            A route to start from (global node ids in order, e.g. the current plan); the
            visits that are no longer possible are dropped.
        objective : Objective, optional
            What to maximise (:mod:`planner.objective`; default OPTWIND). The searches only
            see it through the trackers of :mod:`planner.solvers.routing.values`.

        Returns
        -------
        Plan
            The best truly-scored feasible route found; ``info`` holds the stages' values,
            ILS iterations and OR-Tools rounds.

        Raises
        ------
        ValueError
            No route at all is feasible from ``state`` (e.g. the end site is out of reach).
        InvalidPlanError
            The route found fails ``check_plan`` (a bug in this solver; the message names the
            violations).
        """
        reporter = Reporter(on_progress, time_limit_s)
        t_start = time.monotonic()
        deadline = t_start + time_limit_s
        objective = objective or OPTWIND
        p = self.params.for_objective(objective.name)
        res = residual_of(instance, state)
        valuer = Valuer(res, state, objective)
        rng = np.random.default_rng(seed)
        info: dict = {"candidates": res.m, "additive": valuer.additive}

        def report(value: float, it: int) -> None:
            reporter.report(value)

        empty = make_route(res, valuer, [])
        if empty is None:  # nothing at all is feasible (e.g. the end is out of reach)
            raise ValueError(f"{instance.name}: no feasible route from the start "
                             "(the end cannot be reached in time or within the caps)")
        # the start is priced by time alone: with the distance priced as well it is worth more
        # on scale r3_7m but leads the ILS into a worse basin (docs/results/scale.md,
        # "Routing on the target rung")
        start_params = replace(p, dist_weight=0.0)
        best = local_search(res, empty, None, 0.0, deadline, start_params)
        info["greedy_value"] = best.value
        warm = _warm_nodes(warm_start)
        if warm:
            start = make_route(res, valuer, repair(res, _local(res, warm)))
            assert start is not None  # repair returns a feasible route
            info["warm_kept"] = len(start.nodes)
            start = local_search(res, start, None, 0.0, deadline, start_params)
            info["warm_value"] = start.value
            if start.value > best.value + 1e-9:
                best = start
        report(best.value, 0)
        bound = valuer.value_of_all()
        info["upper_bound"] = bound

        best = self._ortools_rounds(res, valuer, best, bound, t_start, time_limit_s, info,
                                    report)
        if self.compiled and plain_optw(res, valuer) and _kernels_ready(deadline):
            best, iters = _compiled_ils(res, valuer, best, p, seed, deadline, report, bound)
            info["search"] = "compiled"
        else:
            best, iters = ils(res, valuer, best, p, rng, deadline, report, bound)
            info["search"] = "python"
        info["ils_iterations"] = iters
        nodes = [int(res.cand[j]) for j in best.nodes]
        return _finish(instance, state, nodes, self.name, time.monotonic() - t_start, info)

    def _ortools_rounds(self, res: Residual, valuer: Valuer, best: Route, bound: float,
                        t_start: float, time_limit_s: float, info: dict, report) -> Route:
        """Stage 2: re-priced OR-Tools rounds from ``best``; the best route after them."""
        p = self.params
        rounds = 0
        if (p.ortools_fraction > 0 and p.ortools_rounds > 0 and res.m
                and best.value < bound - 1e-9):
            scale = scale_for(res.inst)
            cur = best.copy()
            for k, round_s in round_budgets_s(p, t_start, time_limit_s):
                rounds = k  # the rounds begun, for info
                got = ortools_round(res, prices(cur.tracker, cur.nodes, res.m), cur.nodes,
                                    scale, round_s, p.ortools_solution_limit)
                if got is None:
                    break
                fixed = repair(res, got)
                # OR-Tools' integer model rounds conservatively, so this should stay 0
                info["ortools_repaired"] = info.get("ortools_repaired", 0) + len(got) - len(fixed)
                new = make_route(res, valuer, fixed)
                if new is None:
                    break
                if new.value < cur.value - 1e-9:
                    # the prices misled the round (overlapping views: each node priced alone,
                    # so a route of many small overlapping gains looks better than it is; on
                    # scale r3_7m one round turned the greedy 448.0 into 237.0); more rounds
                    # from there would only spend the ILS's time
                    info["ortools_worse"] = new.value
                    break
                same = new.nodes == cur.nodes
                cur = new
                if cur.value > best.value + 1e-9:
                    best = cur.copy()
                    report(best.value, 0)
                if same:
                    break
            info["ortools_value"] = cur.value
        info["ortools_rounds"] = rounds
        return best


def plain_optw(res: Residual, valuer: Valuer) -> bool:
    """Whether the problem from ``res`` is a plain OPTW, the compiled ILS's case: additive
    prizes (:class:`~planner.solvers.routing.values.Valuer`) and a plain TOPTW of one route
    (the one-route case of :func:`planner.team.toptw.applies`: one division, or no end to
    return to; no distance caps, no departure rule).

    The kernels value a route as the sum of ``valuer.prize``, so they run only where the
    valuer says that sum is the objective (``Valuer.additive``); any other value (stereo
    pairs, shared patches, an objective that is not a sum of node prizes) keeps the Python
    ILS, whose values come from the one scorer."""
    return (valuer.additive and res.m > 0 and not res.departures_bind and not res.has_div_caps
            and not math.isfinite(res.total_left_m)
            and (res.inst.n_divisions == 1 or not res.has_end))


#: Time left (s) a solve needs to load the compiled kernels itself: importing numba and
#: reading its cache take about a second on a free core (tens of seconds the first time
#: after an install, when numba compiles them). With less time left and the kernels not
#: loaded in this process, a plain OPTW runs the Python ILS, so the time limit holds; a
#: benchmark loads them before its clock (:func:`planner.team.toptw.compile_kernels`).
KERNEL_LOAD_S = 3.0


def _kernels_ready(deadline: float) -> bool:
    """Whether the compiled kernels are loaded, loading them when :data:`KERNEL_LOAD_S` is
    left before ``deadline``; False if they are not, or if loading used up the time."""
    kernel = sys.modules.get("planner.team.toptw_kernel")
    if kernel is None or not kernel.ils.signatures:
        if deadline - time.monotonic() < KERNEL_LOAD_S:
            return False
        from planner.team.toptw import compile_kernels

        compile_kernels()
    return time.monotonic() < deadline


#: Non-improving iterations before the compiled single-route search restarts, alternately
#: from its best and from an empty route seeded with ``RoutingParams.seed_nodes`` random
#: nodes: segment removals seldom move one route between clusters of customers. Chosen on
#: the tuning instances (``planner.optw.TUNING_INSTANCES``; the runs are in
#: docs/results/optw_single.md).
COMPILED_RESTART_AFTER = 50


def _compiled_ils(res: Residual, valuer: Valuer, start: Route, p: RoutingParams, seed: int,
                  deadline: float, report, bound: float) -> tuple[Route, int]:
    """Stage 3 of a plain OPTW in the compiled kernels (:class:`planner.team.toptw.ToptwSearch`
    with one route, no packing: one route's pool holds nothing its best does not); the best
    route (never worse than ``start``) and the iterations run."""
    from planner.team import toptw

    search = toptw.ToptwSearch(res, valuer.prize, 1, p, seed, pack=False, rebuild=True,
                               restart_after=COMPILED_RESTART_AFTER)
    routes, iters = search.run([list(start.nodes)], deadline, lambda v: report(v, 0), bound)
    got = make_route(res, valuer, routes[0])
    if got is None or got.value < start.value - 1e-9:
        return start, iters
    return got, iters


def _finish(instance: Instance, state: MissionState | None, nodes: list[int], solver: str,
            elapsed_s: float, info: dict) -> Plan:
    """The route timed by ``schedule`` and verified by ``check_plan``, or an error naming why.

    The search plans time and distance only: on an instance with a data budget the route is
    timed without it and :func:`planner.solvers.solve_checked` fits it (:mod:`planner.data_fit`).
    """
    if instance.has_data_budget:
        plan = schedule_ignoring_data(instance, nodes, state)
        if plan is None:
            raise InvalidPlanError(f"solver {solver!r} found a route for {instance.name!r} that "
                                   f"planner.feasibility.schedule refuses (route {nodes})")
        return Plan(visits=plan.visits, solver=solver, solve_time_s=elapsed_s, info=info)
    plan = schedule(instance, nodes, state)
    if plan is None:
        raise InvalidPlanError(f"solver {solver!r} found a route for {instance.name!r} that "
                               f"planner.feasibility.schedule refuses: "
                               f"{why_infeasible(instance, nodes, state)} (route {nodes})")
    problems = check_plan(instance, plan, state)
    if problems:
        raise InvalidPlanError(f"solver {solver!r} returned an invalid plan for "
                               f"{instance.name!r}: " + "; ".join(problems))
    return Plan(visits=plan.visits, solver=solver, solve_time_s=elapsed_s, info=info)
