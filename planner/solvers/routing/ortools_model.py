"""The OR-Tools routing model of one re-priced round (``ortools.constraint_solver``).

One vehicle from an extra start node (the rover's site at ``state.t_s``) to an end node (the
depot for OPTW, a dummy with zero arcs for OPTWIND's open end), over the route and the most
valuable other candidates, at most :data:`MAX_MODEL_NODES` (:func:`model_nodes`; every matrix
is square in the model's nodes, and at 12,000 candidates the full model needed 12-15 GB). A time dimension
carries the windows with service times in the transit matrix (waiting is slack); the
departure rule of :mod:`planner.feasibility.rules` (where each division's distance is capped,
a leg that drives leaves once its destination's division has begun) is one element
constraint per node on its slack: ``start + service + slack >= begin(next)``, left out where
the rule does not bind. A distance dimension carries the total budget; one more dimension,
reset (by a credit) where the route enters a new division, holds every finite per-division
cap (:func:`_division_caps`). Every node is optional through a disjunction whose penalty is
its marginal value given the current route (a route node: the value lost without it; another
node: the value it would add); the round is warm-started from a route
(``ReadAssignmentFromRoutes`` + ``SolveFromAssignmentWithParameters``) under guided local
search. Arc costs are distance ticks, scaled far below one unit of value, as a tie-break.
Times and distances become integers through :mod:`planner.scaling`, rounded so that a
tick-feasible route is feasible in real arithmetic.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np

from planner.feasibility import TOLERANCE, Residual
from planner.scaling import UNBOUNDED_TICKS, TickScale
from planner.solvers.routing.params import RoutingParams

#: Largest number of candidate nodes one round's model holds (see :func:`model_nodes`).
MAX_MODEL_NODES = 1500


def model_nodes(prizes: np.ndarray, warm: list[int], max_nodes: int = MAX_MODEL_NODES
                ) -> np.ndarray:
    """The local candidates one round's model holds, sorted: the route's, then the others by
    prize, the most valuable first, up to ``max_nodes`` in all.

    Every matrix and the element tables grow with the square of the model's nodes (about
    100 bytes an entry while building), and a route of a few dozen visits draws on few of
    them, so past ``max_nodes`` the least valuable are left out; the ILS still sees every
    candidate. Below the cap every candidate stays, those without value too: leaving them out
    lost the tiny scenario's optimum (docs/results/routing_knobs.md, "Candidates without
    value in the OR-Tools model").
    """
    route = np.unique(np.asarray(warm, dtype=np.int64))
    prizes = np.asarray(prizes, dtype=float)
    others = np.setdiff1d(np.arange(prizes.size), route)
    room = max(int(max_nodes) - route.size, 0)
    if others.size > room:
        others = others[np.argsort(-prizes[others], kind="stable")[:room]]
    return np.sort(np.concatenate([route, others]))


def ortools_round(res: Residual, prizes: np.ndarray, warm: list[int], scale: TickScale,
                   time_limit_s: float, solution_limit: int,
                   max_nodes: int = MAX_MODEL_NODES) -> list[int] | None:
    """One OR-Tools solve with node prizes ``prizes`` (value units), warm-started.

    ``prizes`` is (res.m,), ``warm`` and the result are local candidate indices in route order;
    the model holds :func:`model_nodes` (at most ``max_nodes`` candidates).
    """
    from ortools.constraint_solver import pywrapcp

    keep = model_nodes(prizes, warm, max_nodes)
    local_of = {int(c): j for j, c in enumerate(keep.tolist())}
    m = int(keep.size)
    l_ = res.inst.n_sites
    site, open_s, close_s = res.site[keep], res.open_s[keep], res.close_s[keep]
    service_s, div = res.service_s[keep], res.div[keep]
    prizes = np.asarray(prizes, dtype=float)[keep]
    # node 0 = start, 1..m = model candidates, m + 1 = end
    sites = np.concatenate([[res.start_site], site, [res.end_site]])
    service = np.concatenate([[0.0], service_s, [0.0]])
    travel_t = scale.time_ticks(res.travel_s[np.ix_(sites, sites)], "up")
    service_t = scale.time_ticks(service, "up")
    time_mat = travel_t + service_t[:, None]
    del travel_t
    dist_t = scale.distance_ticks(res.dist_m[np.ix_(sites, sites)], "up")
    for mat in (time_mat, dist_t):
        mat[:, 0] = 0  # nothing returns to the start
        mat[m + 1, :] = 0
        if res.end_site == l_:
            mat[:, m + 1] = 0  # open end: the dummy end costs nothing
    finite_travel = res.travel_s[np.isfinite(res.travel_s)]
    latest_s = (max(float(close_s.max(initial=res.t0_s)), res.t0_s)
                + float(service_s.max(initial=0.0)) + float(finite_travel.max(initial=0.0)))
    if math.isfinite(res.end_by_s):
        latest_s = max(latest_s, res.end_by_s)
    horizon = int(min(UNBOUNDED_TICKS, int(scale.time_ticks(latest_s, "up"))))
    time_mat = np.minimum(time_mat, horizon + 1)
    dist_t = np.minimum(dist_t, UNBOUNDED_TICKS)

    manager = pywrapcp.RoutingIndexManager(m + 2, 1, [0], [m + 1])
    routing = pywrapcp.RoutingModel(manager)
    # matrices are indexed by NodeIndex; RegisterTransitMatrix maps indices itself
    t_idx = routing.RegisterTransitMatrix(time_mat.tolist())
    d_idx = routing.RegisterTransitMatrix(dist_t.tolist())
    routing.AddDimension(t_idx, horizon, horizon, False, "time")
    time_dim = routing.GetDimensionOrDie("time")
    open_t = scale.time_ticks(open_s, "up")
    close_t = scale.time_ticks(close_s, "down")
    too_narrow = []  # windows narrower than a tick once rounded inwards: never visited here
    for j in range(m):
        idx = manager.NodeToIndex(j + 1)
        lo, hi = int(min(int(open_t[j]), horizon)), int(min(int(close_t[j]), horizon))
        if lo > hi:
            too_narrow.append(idx)
            continue
        time_dim.CumulVar(idx).SetRange(lo, hi)
    t0 = int(scale.time_ticks(res.t0_s, "up"))
    _departure_rule(routing, manager, time_dim, res, keep, scale, service_t, horizon)
    time_dim.CumulVar(routing.Start(0)).SetRange(t0, t0)
    if math.isfinite(res.end_by_s):
        time_dim.CumulVar(routing.End(0)).SetMax(int(scale.time_ticks(res.end_by_s, "down")))
    if math.isfinite(res.total_left_m):
        cap = int(max(int(scale.distance_ticks(res.total_left_m, "down")), 0))
        routing.AddDimension(d_idx, 0, cap, True, "distance")
    if res.has_div_caps:
        _division_caps(routing, manager, res, div, dist_t, scale)
    routing.SetArcCostEvaluatorOfAllVehicles(d_idx)
    factor = prize_factor(prizes, dist_t, m)
    for j in range(m):
        pen = int(round(prizes[j] * factor))
        routing.AddDisjunction([manager.NodeToIndex(j + 1)], max(pen, 0))
    for idx in too_narrow:
        routing.ActiveVar(idx).SetValue(0)
    routes = solve_routes(routing, manager, search_parameters(time_limit_s, solution_limit),
                          [[manager.NodeToIndex(local_of[int(j)] + 1) for j in warm]])
    if routes is None:
        return None
    return [int(keep[node - 1]) for node in routes[0]]


#: Largest sum of disjunction penalties a model may carry: OR-Tools adds the penalties of every
#: dropped node and the arc costs into one int64 objective, so the sum, not each penalty, must
#: stay clear of 2**63 (arc costs are bounded by UNBOUNDED_TICKS per arc).
MAX_PENALTY_SUM = 2**60


def prize_factor(prizes: np.ndarray, dist_t: np.ndarray, m: int) -> float:
    """Ticks per unit of value for the nodes' disjunction penalties: one unit of value must
    outweigh any route's distance ticks (distance is only a tie-break), unless that would let
    the penalties of all ``m`` nodes together overflow int64, when value is scaled down to fit
    (the route's ticks then weigh a little against the smallest prizes)."""
    max_route_ticks = float(dist_t[dist_t < UNBOUNDED_TICKS].max(initial=0)) * (m + 1) + 1.0
    pos = prizes[prizes > 1e-12]
    unit = float(pos.min()) if pos.size else 1.0
    factor = max_route_ticks / unit + 1.0
    total = float(np.clip(prizes, 0.0, None).sum())
    if factor * total > MAX_PENALTY_SUM:
        factor = MAX_PENALTY_SUM / total
    return factor


def solve_routes(routing, manager, params, warm: list[list[int]]) -> list[list[int]] | None:
    """Close and solve a routing model of one vehicle or a team: from the ``warm`` routes (per
    vehicle, the model's variable indices in order) when any holds a visit and OR-Tools
    accepts them, else from nothing. Each vehicle's route as model nodes in order, or None
    when OR-Tools finds no solution."""
    routing.CloseModelWithParameters(params)
    sol = None
    if any(warm):
        init = routing.ReadAssignmentFromRoutes(warm, True)
        if init is not None:
            sol = routing.SolveFromAssignmentWithParameters(init, params)
    if sol is None:
        sol = routing.SolveWithParameters(params)
    if sol is None:
        return None
    routes = []
    for vehicle in range(routing.vehicles()):
        route = []
        idx = sol.Value(routing.NextVar(routing.Start(vehicle)))
        while not routing.IsEnd(idx):
            route.append(manager.IndexToNode(idx))
            idx = sol.Value(routing.NextVar(idx))
        routes.append(route)
    return routes


def round_budgets_s(params: RoutingParams, t_start: float, time_limit_s: float
                    ) -> Iterator[tuple[int, float]]:
    """The OR-Tools rounds of one solve (one rover or a team) and the seconds each may use:
    ``(round, seconds)`` from round 1, the OR-Tools share of the time limit
    (``ortools_fraction`` of ``time_limit_s`` from ``t_start``, ``time.monotonic``) spread
    evenly over the rounds still to come, so a round that ends early leaves its time to the
    next. Stops after ``ortools_rounds``, or once 0.05 s or less of the share is left (too
    little for OR-Tools to build a model)."""
    deadline = t_start + params.ortools_fraction * time_limit_s
    for k in range(1, params.ortools_rounds + 1):
        left_s = deadline - time.monotonic()
        if left_s <= 0.05:
            return
        yield k, left_s / (params.ortools_rounds - k + 1)


def search_parameters(time_limit_s: float, solution_limit: int = 0):
    """OR-Tools search parameters of every routing round (one vehicle or a team): cheapest arc
    to start, guided local search within ``time_limit_s``, at most ``solution_limit``
    solutions when positive."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
    params.time_limit.FromMilliseconds(max(int(time_limit_s * 1000), 1))
    if solution_limit > 0:
        params.solution_limit = solution_limit
    return params


def _departure_rule(routing, manager, time_dim, res: Residual, keep: np.ndarray,
                    scale: TickScale, service_t: np.ndarray, horizon: int) -> None:
    """``start + service + slack >= begin(next)`` for every node whose next leg may drive into
    a division that has not begun by the time the node's imaging can end (ticks, rounded up).

    The slack of a node is its wait before its next leg leaves, so the left side is that leg's
    departure; ``begin(next)`` is an element of the next node's departure bound
    (:func:`planner.feasibility.rules.departure_bound_s`), zero for a zero-length leg (it
    drives nothing, so waits for nothing) and for the end node. Nothing is added where the
    rule does not bind (no per-division cap): every bound is then ``-inf``.
    """
    if not res.departures_bind:
        return
    m = int(keep.size)
    solver = routing.solver()
    sites = np.concatenate([[res.start_site], res.site[keep], [res.end_site]])
    begin_t = np.minimum(scale.time_ticks(np.concatenate([[0.0], res.begin_s[keep], [0.0]]),
                                          "up"), horizon)
    ready_t = np.concatenate([[int(scale.time_ticks(res.t0_s, "up"))],
                              scale.time_ticks(res.open_s[keep], "up") + service_t[1:m + 1],
                              [0]])
    drives = res.dist_m[np.ix_(sites, sites)] > TOLERANCE
    size = routing.Size() + routing.vehicles()
    node_of = [manager.IndexToNode(i) for i in range(size)]
    for node in range(m + 1):  # the start and each candidate (the end has no next)
        bound = np.where(drives[node], begin_t, 0)
        bound[0] = 0
        if not (bound > ready_t[node]).any():
            continue  # every next leg leaves after its division began anyway
        idx = manager.NodeToIndex(node) if node else routing.Start(0)
        table = [int(bound[node_of[i]]) for i in range(size)]
        # an interval-domain target: Element(...).Var() enumerates the table's values into
        # the variable's domain, which costs milliseconds a node in a full model
        begins = solver.IntVar(0, int(max(table)), f"begin_after_{node}")
        solver.Add(solver.ElementEquality(table, routing.NextVar(idx), begins))
        solver.Add(time_dim.CumulVar(idx) + time_dim.SlackVar(idx) + int(service_t[node])
                   >= begins)


def _division_caps(routing, manager, res: Residual, div: np.ndarray, dist_t: np.ndarray,
                   scale: TickScale) -> None:
    """Every finite per-division cap in one dimension whose cumul restarts at each division.

    A leg into a node is charged to the node's division (the departure rule makes it drive
    there), and a route visits a division's nodes one after another, so the distance a
    division has used is the cumul of one dimension reset where the route enters a new
    division. A dimension cannot reset, but it can be credited: the leg ``i -> j`` into a new
    capped division ``div(j) != div(i)`` has transit ``d(i, j) - C`` (``C`` the largest cap),
    and an element constraint on ``i``'s slack, ``cumul(i) + slack(i) >= C`` when ``next(i)``
    is such a leg, so ``cumul(j) >= d(i, j)``; within a division the transit is the leg's
    distance. Slack only ever adds, so the model is conservative (never more permissive than
    the caps), and ``cumul(j) <= cap(div(j))`` holds every division to its own cap. One matrix
    for all divisions, where a dimension per division held one each. Legs into uncapped
    divisions and the end (the return leg's division depends on its arrival time, which no
    arc can express; the time line checks that one afterwards) are not charged.
    """
    m = int(div.size)
    cap_t = np.full(res.div_cap_m.shape, -1, dtype=np.int64)  # -1: uncapped
    finite = np.isfinite(res.div_cap_m)
    cap_t[finite] = np.maximum(scale.distance_ticks(res.div_cap_m[finite], "down"), 0)
    node_cap = np.concatenate([[-1], cap_t[div], [-1]])  # start, candidates, end
    if not (node_cap >= 0).any():
        return
    big = int(node_cap.max())  # C: no cumul exceeds it
    node_div = np.concatenate([[-1], div, [-2]])
    charged = node_cap >= 0
    charge = np.where(charged[None, :], dist_t, 0)
    cross = charged[None, :] & (node_div[:, None] != node_div[None, :])
    cross[0, :] = False  # the start's cumul is zero: the cap left to its division is div_cap_m
    charge = charge - big * cross
    c_idx = routing.RegisterTransitMatrix(charge.tolist())
    del charge
    routing.AddDimension(c_idx, big, big, True, "division_distance")
    dim = routing.GetDimensionOrDie("division_distance")
    for j in range(m):
        if node_cap[j + 1] >= 0:
            dim.CumulVar(manager.NodeToIndex(j + 1)).SetMax(int(node_cap[j + 1]))
    solver = routing.solver()
    size = routing.Size() + routing.vehicles()
    node_of = np.array([manager.IndexToNode(i) for i in range(size)], dtype=np.int64)
    for node in range(1, m + 1):
        row = cross[node]
        if not row.any():
            continue
        idx = manager.NodeToIndex(node)
        table = (row[node_of] * big).tolist()
        credit = solver.IntVar(0, big, f"division_credit_{node}")
        solver.Add(solver.ElementEquality(table, routing.NextVar(idx), credit))
        solver.Add(dim.CumulVar(idx) + dim.SlackVar(idx) >= credit)
