"""The exact OPTWIND solver: one CP-SAT model (``ortools.sat.python.cp_model``), the oracle.

Model (docs/formulation.md, eqs. 2-13):

- ``x_n``: node ``n`` is visited. Nodes already visited (state) or whose window cannot hold a
  start are left out.
- A circuit (``AddCircuit``) through a depot ``0`` that stands for the start (and the end site,
  if any): arc ``0 -> n`` is the first leg, ``n -> 0`` the end of the route, ``n -> n`` (the
  negation of ``x_n``) skips ``n``, ``0 -> 0`` is the empty route. Arcs ``i -> j`` exist only
  where ``j`` can still start after ``i``'s earliest end plus travel, which also makes the
  time line acyclic.
- Start times ``s_n`` in ticks within the window; an arc ``i -> j`` enforces
  ``s_j >= s_i + service_i + travel_ij`` (eq. 5); ``0 -> j`` enforces
  ``s_j >= t_start + travel``; ``i -> 0`` with an end site enforces the return by ``end_by_s``.
- The departure rule (:mod:`planner.feasibility.rules`, where it binds: a finite per-division
  cap): an arc ``i -> j`` that drives also enforces ``s_j >= begin(division of j) +
  travel_ij``. The return leg needs no such constraint: a per-division cap together with an
  end site is refused (below), and without the cap the rule does not bind.
- Distances: ``sum arc * d + already travelled <= max_total_distance_m`` (eq. 4) and, per
  division, the legs leading into its nodes (plus the state's distance in the current
  division) ``<= max_distance_per_division_m``; a scope already past its cap gets a right-hand
  side of 0 (no further driving), as :mod:`planner.feasibility` rules.
- Objective (eqs. 8, 11, 12): ``y_k <= sum x_n`` over nodes with a view of ``k`` (first view);
  ``p_k <= sum z_ij + sum x_n`` over node pairs ``(i, j)`` with a stereo pair for ``k``
  (``z_ij <= x_i``, ``z_ij <= x_j``), nodes with a pair inside their own views, and nodes
  pairing with a view the state already holds; patches the state already covers are
  constants. Maximise ``sum score_single_k y_k + score_stereo_k p_k``.
- Warm start: the better of the greedy and timewindow routes is the hint, and the fallback
  when CP-SAT finds nothing in time.

Integer scaling: times and distances go through :mod:`planner.scaling` (the one place that
owns it), rounding so that a tick-feasible route is feasible in real arithmetic (durations and
opens up, closes and caps down). Optimality is therefore proven for that conservatively rounded
time line (0.01 s, 1 cm by default); the returned plan is re-timed by
:func:`planner.feasibility.schedule` and re-scored by :mod:`planner.scoring`. Scores become
integers by :func:`to_score_units`; the reported upper bound adds back any rounding loss.

Determinism: one CP-SAT worker (``ExactParams.num_workers = 1``) with ``random_seed = seed``
repeats its search; a run stopped by the wall-clock limit can still end at a different point.

A size guard refuses instances with too many arcs or pair variables (``ValueError`` naming the
numbers and suggesting the ``routing`` solver) instead of building a model that would not solve.

Another objective than OPTWIND (``objective=``, :mod:`planner.objective`: the model objective
has no linear model) is solved by exhaustive search instead (:mod:`planner.solvers.enumerate`),
with the same warm start as the incumbent, on instances of at most
``ExactParams.max_enumerated_nodes`` candidate nodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from ortools.sat.python import cp_model

from planner.feasibility import (
    TOLERANCE,
    departure_bounds_s,
    schedule,
    schedule_ignoring_data,
    start_of,
)
from planner.objective import OPTWIND, Objective
from planner.plan import Plan
from planner.problem import Instance
from planner.scaling import UNBOUNDED_TICKS, scale_for
from planner.scoring import RouteScorer, _pair_table, score_route
from planner.solvers.base import ProgressCallback, Reporter
from planner.solvers.greedy import greedy_route
from planner.solvers.timewindow import timewindow_route
from planner.state import MissionState

#: Integer objective units per score point (0.5 -> 500 000).
SCORE_UNITS_PER_POINT = 1_000_000


def to_score_units(score: float | np.ndarray) -> np.ndarray:
    """Scores (points) to the integer objective units of the CP-SAT model (nearest)."""
    return np.rint(np.asarray(score, dtype=float) * SCORE_UNITS_PER_POINT).astype(np.int64)


@dataclass(frozen=True)
class ExactParams:
    """Model size guard and CP-SAT settings."""

    max_arcs: int = 40_000
    max_pair_vars: int = 50_000
    num_workers: int = 1  # 1 = deterministic search order for a given seed
    warm_start: bool = True  # hint CP-SAT with the better of the greedy and timewindow routes
    max_enumerated_nodes: int = 40  # candidate nodes at most for the exhaustive search

    def __post_init__(self) -> None:
        for name in ("max_arcs", "max_pair_vars", "num_workers", "max_enumerated_nodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"ExactParams.{name} must be >= 1, got {getattr(self, name)}")


@dataclass
class _Model:
    model: cp_model.CpModel
    nodes: np.ndarray  # (M,) instance node of model node m + 1
    x: list
    arcs: dict  # (tail, head) -> literal, model indices (0 = depot)
    start: list  # start-time variables per model node
    objective_terms: list  # (weight_units, true_weight_points, variable)
    constant: float  # score the state already holds (points)
    n_pair_vars: int


def _too_large(what: str, n: int, limit: int) -> ValueError:
    return ValueError(f"instance too large for the exact solver: {n} {what} (limit {limit}); "
                      f"use the 'routing' solver for instances of this size")


@dataclass
class _RouteVars:
    """One route's part of a CP-SAT model (see the module docstring): model node ``i + 1`` is
    instance node ``nodes[i]``, visited iff ``x[i]``; ``arcs`` maps (tail, head) model indices
    (0 = the depot) to literals; ``start`` holds the start-time variables."""

    nodes: np.ndarray
    x: list
    arcs: dict
    start: list


def add_route(md: cp_model.CpModel, instance: Instance, state: MissionState | None,
              params: ExactParams, tag: str = "") -> _RouteVars:
    """Add one route's variables and constraints (circuit, times, departures, caps) to ``md``;
    ``tag`` prefixes the variable names (several routes in one model). Raises ``ValueError``
    when the route alone needs more than ``params.max_arcs`` arcs."""
    if instance.end_site >= 0 and np.isfinite(instance.max_distance_per_division_m):
        raise ValueError("the exact solver does not model a per-division distance cap together "
                         "with an end site (the return leg's division is not fixed); use "
                         "'routing'")
    start = start_of(instance, state)
    scale = scale_for(instance)
    tick = scale.time_ticks
    dtick = scale.distance_ticks
    t0 = int(tick(start.t_s, "up"))
    open_t = np.maximum(tick(instance.node_open_s, "up"), t0)
    close_t = tick(instance.node_close_s, "down")
    serv_t = tick(instance.node_service_s, "up")
    keep = [n for n in range(instance.n_nodes)
            if n not in start.visited and open_t[n] <= close_t[n]]
    nodes = np.array(keep, dtype=np.int64)
    m = nodes.size
    site = instance.node_site[nodes]
    sites = np.r_[start.site, site]  # model index -> site
    dist_m = instance.distance_m[sites[:, None], sites[None, :]]
    travel_t = tick(dist_m / instance.speed_m_per_s, "up")
    dist_t = dtick(dist_m, "up")
    lo = np.r_[t0, open_t[nodes]]
    hi = np.r_[t0, close_t[nodes]]
    serv = np.r_[0, serv_t[nodes]]
    finite = np.isfinite(dist_m)
    # the departure rule: a leg that drives leaves no earlier than its node's departure bound
    # (no bound, -inf, becomes 0: no start precedes it, so no arc gets the constraint)
    drives = finite & (dist_m > TOLERANCE)
    bound_s = np.maximum(departure_bounds_s(instance, instance.node_division[nodes]), 0.0)
    begin_t = np.r_[0, tick(bound_s, "up")]
    leave_t = np.where(drives, np.maximum(lo[:, None] + serv[:, None], begin_t[None, :]),
                       lo[:, None] + serv[:, None])
    # arc i -> j (j >= 1) can exist only if j may start after i's earliest departure + travel
    ok = finite & (leave_t + travel_t <= hi[None, :])
    np.fill_diagonal(ok, False)
    ok[:, 0] = False
    end_ok = np.ones(m + 1, dtype=bool)
    if instance.end_site >= 0:
        back_m = instance.distance_m[sites, instance.end_site]
        back_t = tick(back_m / instance.speed_m_per_s, "up")
        back_d = dtick(back_m, "up")
        end_by = int(tick(instance.end_by_s, "down"))
        end_ok = np.isfinite(back_m) & (lo + serv + back_t <= end_by)
    n_arcs = int(ok.sum()) + int(end_ok.sum()) + m
    if n_arcs > params.max_arcs:
        raise _too_large("arcs", n_arcs, params.max_arcs)

    x = [md.new_bool_var(f"{tag}x{int(n)}") for n in nodes]
    s = [md.new_constant(t0)] + [md.new_int_var(int(lo[i]), int(hi[i]),
                                                f"{tag}s{int(nodes[i - 1])}")
                                 for i in range(1, m + 1)]
    arcs: dict = {}
    circuit: list = []
    for i, j in zip(*np.nonzero(ok), strict=True):
        lit = md.new_bool_var(f"{tag}a{i}_{j}")
        arcs[(int(i), int(j))] = lit
        circuit.append((int(i), int(j), lit))
        md.add(s[j] >= s[i] + int(serv[i]) + int(travel_t[i, j])).only_enforce_if(lit)
        if drives[i, j] and begin_t[j] > lo[i] + serv[i]:
            md.add(s[j] >= int(begin_t[j]) + int(travel_t[i, j])).only_enforce_if(lit)
    for i in range(1, m + 1):
        if end_ok[i]:
            lit = md.new_bool_var(f"{tag}a{i}_0")
            arcs[(i, 0)] = lit
            circuit.append((i, 0, lit))
            if instance.end_site >= 0:
                md.add(s[i] + int(serv[i]) + int(back_t[i]) <= end_by).only_enforce_if(lit)
        circuit.append((i, i, x[i - 1].Not()))
    empty = md.new_bool_var(f"{tag}empty_route")
    circuit.append((0, 0, empty))
    if not end_ok[0]:
        md.add(empty == 0)  # the rover cannot even go straight back: it must not stay idle
    md.add_circuit(circuit)

    def leg_d(i: int, j: int) -> int:
        return int(back_d[i]) if j == 0 and instance.end_site >= 0 else int(dist_t[i, j]) if j else 0

    cap_total = int(dtick(instance.max_total_distance_m, "down"))
    if cap_total < UNBOUNDED_TICKS:
        used = int(dtick(start.distance_m, "up"))
        empty_d = int(back_d[0]) if instance.end_site >= 0 else 0
        md.add(sum(leg_d(i, j) * lit for (i, j), lit in arcs.items()) + empty_d * empty
               <= max(cap_total - used, 0))  # over the cap already: drive no further
    cap_div = int(dtick(instance.max_distance_per_division_m, "down"))
    if cap_div < UNBOUNDED_TICKS:
        used_div = int(dtick(start.distance_in_division_m, "up"))
        div = np.r_[-1, instance.node_division[nodes]]
        for d in np.unique(div[1:]):
            terms = [int(dist_t[i, j]) * lit for (i, j), lit in arcs.items() if j and div[j] == d]
            base = used_div if d == start.division else 0
            if terms:
                md.add(sum(terms) <= max(cap_div - base, 0))
    return _RouteVars(nodes=nodes, x=x, arcs=arcs, start=s)


def add_objective(md: cp_model.CpModel, instance: Instance, state: MissionState | None,
                  nodes: np.ndarray, x: list, params: ExactParams) -> tuple[list, float, int]:
    """Add the objective of the module docstring over visit literals ``x[i]`` of instance
    nodes ``nodes[i]`` (distinct) and maximise it. Returns the objective terms
    ``(weight_units, true_weight_points, variable)``, the score the state already holds and
    the number of pair variables."""
    m = nodes.size
    scorer = RouteScorer(instance, state)
    have_single = scorer._n_views > 0
    have_pair = scorer._n_pairs > 0
    table = _pair_table(instance)
    model_of = np.full(instance.n_nodes, -1, dtype=np.int64)
    model_of[nodes] = np.arange(m)
    view_node = np.repeat(np.arange(instance.n_nodes), np.diff(instance.node_view_ptr))
    in_model = model_of[view_node] >= 0
    v_patch = instance.view_patch
    # first views
    singles: dict[int, dict] = {}
    for v in np.flatnonzero(in_model & ~have_single[v_patch]):
        singles.setdefault(int(v_patch[v]), {})[int(model_of[view_node[v]])] = None
    # pairs: across nodes (z), inside one node, and with the state's views
    pair_sources: dict[int, dict] = {}  # patch -> ordered set of literals (stable model order)
    row = np.repeat(np.arange(instance.n_views), np.diff(table.partner_ptr))
    col = table.partner.astype(np.int64)
    na, nb = model_of[view_node[row]], model_of[view_node[col]]
    sel = (na >= 0) & (nb >= 0) & ~have_pair[v_patch[row]] & (na <= nb)
    node_pairs = np.unique(np.column_stack([na[sel], nb[sel], v_patch[row[sel]]]), axis=0)
    z: dict = {}
    for a, b, k in node_pairs:
        both: Any
        if a == b:
            both = x[a]
        else:
            both = z.get((a, b))
            if both is None:
                if len(z) >= params.max_pair_vars:
                    raise _too_large("pair variables (or more)", len(z) + 1, params.max_pair_vars)
                both = md.new_bool_var(f"z{a}_{b}")
                md.add_implication(both, x[a])
                md.add_implication(both, x[b])
                z[(a, b)] = both
        pair_sources.setdefault(int(k), {})[id(both)] = both
    with_state = np.flatnonzero(in_model & (scorer._partner_count > 0) & ~have_pair[v_patch])
    for v in with_state:
        lit = x[int(model_of[view_node[v]])]
        pair_sources.setdefault(int(v_patch[v]), {})[id(lit)] = lit

    terms = []
    for k, members in singles.items():
        y = md.new_bool_var(f"y{k}")
        md.add(y <= sum(x[i] for i in members))
        terms.append((int(to_score_units(instance.score_single[k])),
                      float(instance.score_single[k]), y))
    for k, lits in pair_sources.items():
        p = md.new_bool_var(f"p{k}")
        md.add(p <= sum(lits.values()))
        terms.append((int(to_score_units(instance.score_stereo[k])),
                      float(instance.score_stereo[k]), p))
    md.maximize(sum(w * var for w, _, var in terms))
    return terms, scorer.total, len(z)


def build_model(instance: Instance, state: MissionState | None = None,
                params: ExactParams | None = None) -> _Model:
    """The CP-SAT model of the module docstring (raises ``ValueError`` when too large)."""
    params = params or ExactParams()
    md = cp_model.CpModel()
    route = add_route(md, instance, state, params)
    terms, constant, n_pair_vars = add_objective(md, instance, state, route.nodes, route.x,
                                                 params)
    return _Model(model=md, nodes=route.nodes, x=route.x, arcs=route.arcs, start=route.start,
                  objective_terms=terms, constant=constant, n_pair_vars=n_pair_vars)


class SolutionReporter(cp_model.CpSolverSolutionCallback):
    """Reports each CP-SAT solution's value in points (``constant`` plus the objective)."""

    def __init__(self, reporter: Reporter, constant: float) -> None:
        super().__init__()
        self._reporter, self._constant = reporter, constant

    def on_solution_callback(self) -> None:
        self._reporter.report(self._constant + self.objective_value / SCORE_UNITS_PER_POINT)


def _route_of(built: _Model, solver: cp_model.CpSolver) -> list[int]:
    """Follow the chosen arcs from the depot."""
    nxt = {i: j for (i, j), lit in built.arcs.items() if solver.boolean_value(lit)}
    route, at = [], nxt.get(0, 0)
    while at != 0:
        route.append(int(built.nodes[at - 1]))
        at = nxt[at]
    return route


class ExactSolver:
    """CP-SAT OPTWIND as a :class:`planner.solvers.Solver`; see the module docstring.

    ``Plan.info`` carries ``optimal`` (proven), ``upper_bound`` (points, including what the
    state already holds), ``status``, ``n_arcs`` and ``n_pair_vars``.
    """

    name = "exact"

    def __init__(self, params: ExactParams | None = None) -> None:
        self.params = params or ExactParams()

    @staticmethod
    def _warm_start(instance: Instance, state: MissionState | None, reporter: Reporter,
                    given: Sequence[int] = (), objective: Objective = OPTWIND) -> list[int]:
        """The best of the greedy and timewindow routes (within a tenth of the time limit)
        and of ``given`` cut to its longest feasible in-order part."""
        budget = Reporter(None, max(0.1 * reporter.time_limit_s, 1e-3))
        routes = [greedy_route(instance, state, budget, objective=objective)]
        if not budget.out_of_time:
            routes.append(timewindow_route(instance, state, budget, objective=objective)[0])
        if given:
            kept: list[int] = []
            for n in given:
                if schedule(instance, [*kept, int(n)], state) is not None:
                    kept.append(int(n))
            routes.append(kept)
        return max(routes, key=lambda r: objective.score(instance, r, state).total)

    def solve(self, instance: Instance, *, state: MissionState | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Plan | Sequence[int] | None = None,
              objective: Objective | None = None) -> Plan:
        """The CP-SAT optimum (or the best found in time); ``warm_start`` (a plan or node ids)
        joins the greedy and timewindow routes as a candidate hint. Another objective than
        OPTWIND is solved by exhaustive search (see the module docstring)."""
        reporter = Reporter(on_progress, time_limit_s)
        given = (warm_start.nodes if isinstance(warm_start, Plan)
                 else list(warm_start or ()))
        if objective is not None and objective.name != OPTWIND.name:
            return self._enumerate(instance, state, reporter, given, objective)
        built = build_model(instance, state, self.params)
        hint = (self._warm_start(instance, state, reporter, given) if self.params.warm_start
                else [])
        if hint:
            chosen = set(hint)
            index = {int(n): i + 1 for i, n in enumerate(built.nodes)}
            seq = [0] + [index[n] for n in hint if n in index] + [0]
            used = set(zip(seq[:-1], seq[1:], strict=True))
            for i, n in enumerate(built.nodes):
                built.model.add_hint(built.x[i], int(n) in chosen)
            for key, lit in built.arcs.items():
                built.model.add_hint(lit, key in used)
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = max(reporter.remaining_s, 0.01)
        solver.parameters.num_workers = self.params.num_workers
        solver.parameters.random_seed = int(seed)
        status = solver.solve(built.model, SolutionReporter(reporter, built.constant))
        if status == cp_model.MODEL_INVALID:
            raise RuntimeError(f"exact: invalid CP-SAT model: {built.model.validate()}")
        if status == cp_model.INFEASIBLE:
            raise ValueError(f"instance {instance.name!r} has no feasible route from this state "
                             "(not even the empty one): check the end site deadline and caps")
        found = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
        route = _route_of(built, solver) if found else hint  # UNKNOWN: nothing found in time
        if found and hint and (score_route(instance, hint, state).total
                               > score_route(instance, route, state).total):
            route = hint  # CP-SAT stopped before matching its hint: keep the better plan
        # the model knows time and distance only: solve_checked fits a data budget after it
        plan = (schedule_ignoring_data if instance.has_data_budget else schedule)(
            instance, route, state)
        if plan is None:  # tick rounding is conservative, so this is a modelling bug
            raise RuntimeError(f"exact: CP-SAT route {route} is infeasible in real arithmetic")
        value = score_route(instance, route, state).total
        bound = float("nan")
        if np.isfinite(solver.best_objective_bound):
            slack = sum(max(0.0, true - w / SCORE_UNITS_PER_POINT)
                        for w, true, _ in built.objective_terms)
            bound = built.constant + solver.best_objective_bound / SCORE_UNITS_PER_POINT + slack
        optimal = status == cp_model.OPTIMAL
        reporter.report(value, "optimal" if optimal else solver.status_name(status).lower())
        return Plan(visits=plan.visits, solver=self.name, solve_time_s=reporter.elapsed_s,
                    info={"optimal": optimal, "upper_bound": float(max(bound, value))
                          if np.isfinite(bound) else None,
                          "status": solver.status_name(status), "n_arcs": len(built.arcs),
                          "n_pair_vars": built.n_pair_vars})


    def _enumerate(self, instance: Instance, state: MissionState | None, reporter: Reporter,
                   given: list[int], objective: Objective) -> Plan:
        """The exhaustive search of :mod:`planner.solvers.enumerate`."""
        from planner.solvers.enumerate import enumerate_best

        hint = (self._warm_start(instance, state, reporter, given, objective)
                if self.params.warm_start else [])
        route, optimal, routes = enumerate_best(instance, state, objective, reporter,
                                                self.params.max_enumerated_nodes, hint)
        plan = schedule(instance, route, state)
        if plan is None:  # every recorded route passed schedule(): a bug
            raise RuntimeError(f"exact: enumerated route {route} is infeasible")
        value = float(objective.score(instance, route, state).total)
        reporter.report(value, "optimal" if optimal else "time limit")
        return Plan(visits=plan.visits, solver=self.name, solve_time_s=reporter.elapsed_s,
                    info={"optimal": optimal, "upper_bound": value if optimal else None,
                          "status": "OPTIMAL" if optimal else "FEASIBLE",
                          "search": "exhaustive", "routes_visited": routes})


def solve(instance: Instance, **kw) -> Plan:
    """``ExactSolver().solve(instance, **kw)``."""
    return ExactSolver().solve(instance, **kw)
