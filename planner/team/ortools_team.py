"""The OR-Tools routing model of one re-priced team round: one vehicle per rover.

The single-rover model (``planner.solvers.routing.ortools_model``) with several vehicles:
vehicle ``r`` runs from its own start node (rover ``r``'s site at its state's time) to its own
end node (the depot for TOPTW, a dummy with zero arcs for OPTWIND's open end) at its own
speed (one time transit matrix per vehicle, ``AddDimensionWithVehicleTransits``) and under its
own caps (``AddDimensionWithVehicleCapacity`` for the total and each capped division). The
nodes are team nodes (``planner.team.TeamInstance``): a node may be served by the vehicles
whose rover has it as a candidate (the domain of its vehicle variable), and at most once. The
keep-out rule is one constraint per pair of nodes of one division at close sites: both may be
visited only by one vehicle (``v_i = -1 or v_j = -1 or v_i = v_j``); cells near a team-mate's
start in its first division are closed to the others through the allowed vehicles. The
departure rule is the single model's element constraint, for every vehicle when any rover's
rule binds (conservative for a rover whose rule does not: the result is re-timed and repaired
by the caller). Every node is optional at its marginal team value given the current routes;
arc costs are distance ticks, far below one unit of value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.feasibility import TOLERANCE, Residual
from planner.scaling import UNBOUNDED_TICKS, TickScale
from planner.solvers.routing.ortools_model import prize_factor, search_parameters, solve_routes


def team_ortools_round(residuals: Sequence[Residual], team_cand: Sequence[np.ndarray],
                       node_pool: np.ndarray, prizes: np.ndarray, close_pairs: np.ndarray,
                       closed: Sequence[np.ndarray], warm: Sequence[list[int]],
                       scale: TickScale, time_limit_s: float, solution_limit: int,
                       max_division_dims: int = 24) -> list[list[int]] | None:
    """One multi-vehicle OR-Tools solve; each vehicle's route as team nodes, in order.

    Parameters
    ----------
    residuals : one :class:`planner.feasibility.Residual` per rover (its start, speed, caps).
    team_cand : per rover, (m_r,) team node of each of its local candidates.
    node_pool : (M,) team nodes in the model (every rover's candidates, distinct).
    prizes : (M,) marginal team value of each pool node (value units).
    close_pairs : (C, 2) pool positions of two nodes of one division at close sites.
    closed : per rover, (M,) bool: pool nodes it may not visit (keep-out of starts).
    warm : per rover, its current route as team nodes.
    """
    from ortools.constraint_solver import pywrapcp

    r_count = len(residuals)
    m = int(node_pool.size)
    inst0 = residuals[0].inst
    l_ = inst0.n_sites
    pos_of = {int(n): i for i, n in enumerate(node_pool.tolist())}
    # pool node attributes (the same for every rover that has the node)
    site = np.zeros(m, dtype=np.int64)
    open_s, close_s = np.zeros(m), np.zeros(m)
    service_s, begin_s = np.zeros(m), np.full(m, -math.inf)
    div = np.zeros(m, dtype=np.int64)
    allowed: list[list[int]] = [[] for _ in range(m)]
    for r, (res, tc) in enumerate(zip(residuals, team_cand, strict=True)):
        p = np.array([pos_of[int(n)] for n in tc.tolist()], dtype=np.int64)
        if p.size == 0:
            continue
        site[p], open_s[p], close_s[p] = res.site, res.open_s, res.close_s
        service_s[p], div[p] = res.service_s, res.div
        begin_s[p] = np.maximum(begin_s[p], res.begin_s)
        for q in p[~closed[r][p]].tolist():
            allowed[q].append(r)
    # node layout: 0..m-1 pool, m..m+R-1 starts, m+R..m+2R-1 ends
    n_all = m + 2 * r_count
    starts = list(range(m, m + r_count))
    ends = list(range(m + r_count, m + 2 * r_count))
    sites_all = np.concatenate([site, [res.start_site for res in residuals],
                                [res.end_site for res in residuals]])
    service_all = np.concatenate([service_s, np.zeros(2 * r_count)])
    service_t = scale.time_ticks(service_all, "up")
    dist_full = residuals[0].dist_m  # (L+1, L+1) with the dummy end, shared by every rover
    dist_t = scale.distance_ticks(dist_full[np.ix_(sites_all, sites_all)], "up")
    is_start = np.zeros(n_all, dtype=bool)
    is_start[starts] = True
    is_end = np.zeros(n_all, dtype=bool)
    is_end[ends] = True
    open_end = np.array([res.end_site == l_ for res in residuals])

    def clean(mat: np.ndarray) -> np.ndarray:
        mat[:, is_start] = 0  # nothing returns to a start
        mat[is_end, :] = 0
        for r in range(r_count):
            if open_end[r]:
                mat[:, ends[r]] = 0  # open end: the dummy end costs nothing
        return mat

    latest_s = 0.0
    time_mats = []
    for res in residuals:
        travel = res.travel_s[np.ix_(sites_all, sites_all)]
        finite = travel[np.isfinite(travel)]
        latest_s = max(latest_s, float(close_s.max(initial=res.t0_s)), res.t0_s)
        latest_s = max(latest_s, float(close_s.max(initial=0.0)) + float(service_s.max(initial=0.0))
                       + float(finite.max(initial=0.0)))
        if math.isfinite(res.end_by_s):
            latest_s = max(latest_s, res.end_by_s)
        time_mats.append(clean(scale.time_ticks(travel, "up") + service_t[:, None]))
    horizon = int(min(UNBOUNDED_TICKS, int(scale.time_ticks(latest_s, "up"))))
    time_mats = [np.minimum(t, horizon + 1) for t in time_mats]
    dist_t = np.minimum(clean(dist_t), UNBOUNDED_TICKS)

    manager = pywrapcp.RoutingIndexManager(n_all, r_count, starts, ends)
    routing = pywrapcp.RoutingModel(manager)
    t_idx = [routing.RegisterTransitMatrix(t.tolist()) for t in time_mats]
    d_idx = routing.RegisterTransitMatrix(dist_t.tolist())
    routing.AddDimensionWithVehicleTransits(t_idx, horizon, horizon, False, "time")
    time_dim = routing.GetDimensionOrDie("time")
    open_t = scale.time_ticks(open_s, "up")
    close_t = scale.time_ticks(close_s, "down")
    for j in range(m):
        idx = manager.NodeToIndex(j)
        lo, hi = int(min(int(open_t[j]), horizon)), int(min(int(close_t[j]), horizon))
        if lo > hi or not allowed[j]:
            routing.ActiveVar(idx).SetValue(0)
            continue
        time_dim.CumulVar(idx).SetRange(lo, hi)
        if len(allowed[j]) < r_count:
            # SetAllowedVehiclesForIndex's Python binding refuses every list (OR-Tools 9.15):
            # the vehicle variable's domain says the same
            routing.VehicleVar(idx).RemoveValues(
                [r for r in range(r_count) if r not in allowed[j]])
    for r, res in enumerate(residuals):
        t0 = int(scale.time_ticks(res.t0_s, "up"))
        time_dim.CumulVar(routing.Start(r)).SetRange(t0, t0)
        if math.isfinite(res.end_by_s):
            time_dim.CumulVar(routing.End(r)).SetMax(int(scale.time_ticks(res.end_by_s, "down")))
    _departure_rule(routing, manager, time_dim, residuals, sites_all, begin_s, open_t,
                    service_t, scale, horizon, m)
    caps = [res.total_left_m for res in residuals]
    if any(math.isfinite(c) for c in caps):
        routing.AddDimensionWithVehicleCapacity(
            d_idx, 0, [int(max(int(scale.distance_ticks(c, "down")), 0)) if math.isfinite(c)
                       else UNBOUNDED_TICKS for c in caps], True, "distance")
    capped = [int(k) for k in range(inst0.n_divisions)
              if any(np.isfinite(res.div_cap_m[k]) for res in residuals) and np.any(div == k)]
    n_dims = min(max_division_dims, 4_000_000 // max(n_all ** 2, 1))
    for k in capped[:n_dims]:
        charge = np.zeros_like(dist_t)
        cols = np.concatenate([div == k, np.zeros(2 * r_count, dtype=bool)])
        charge[:, cols] = dist_t[:, cols]
        c_idx = routing.RegisterTransitMatrix(charge.tolist())
        routing.AddDimensionWithVehicleCapacity(
            c_idx, 0, [int(max(int(scale.distance_ticks(res.div_cap_m[k], "down")), 0))
                       if math.isfinite(res.div_cap_m[k]) else UNBOUNDED_TICKS
                       for res in residuals], True, f"distance_div{k}")
    solver = routing.solver()
    for a, b in np.asarray(close_pairs, dtype=np.int64).reshape(-1, 2).tolist():
        va = routing.VehicleVar(manager.NodeToIndex(a))
        vb = routing.VehicleVar(manager.NodeToIndex(b))
        solver.Add(solver.IsEqualCstVar(va, -1) + solver.IsEqualCstVar(vb, -1)
                   + solver.IsEqualVar(va, vb) >= 1)
    routing.SetArcCostEvaluatorOfAllVehicles(d_idx)
    factor = prize_factor(prizes, dist_t, m)
    for j in range(m):
        routing.AddDisjunction([manager.NodeToIndex(j)], max(int(round(prizes[j] * factor)), 0))
    routes = solve_routes(routing, manager, search_parameters(time_limit_s, solution_limit),
                          [[manager.NodeToIndex(pos_of[int(n)]) for n in route if int(n) in pos_of]
                           for route in warm])
    if routes is None:
        return None
    return [[int(node_pool[node]) for node in route] for route in routes]


def _departure_rule(routing, manager, time_dim, residuals: Sequence[Residual],
                    sites_all: np.ndarray, begin_s: np.ndarray, open_t: np.ndarray,
                    service_t: np.ndarray, scale: TickScale, horizon: int, m: int) -> None:
    """``start + service + slack >= begin(next)`` (the single model's constraint), for every
    node whose next leg may drive into a division that has not begun when it can leave."""
    if not any(res.departures_bind for res in residuals):
        return
    r_count = len(residuals)
    solver = routing.solver()
    n_all = m + 2 * r_count
    begin_all = np.concatenate([np.where(np.isfinite(begin_s), begin_s, 0.0),
                                np.zeros(2 * r_count)])
    begin_t = np.minimum(scale.time_ticks(begin_all, "up"), horizon)
    ready_t = np.concatenate([open_t + service_t[:m],
                              [int(scale.time_ticks(res.t0_s, "up")) for res in residuals],
                              np.zeros(r_count, dtype=np.int64)])
    drives = residuals[0].dist_m[np.ix_(sites_all, sites_all)] > TOLERANCE
    size = routing.Size() + routing.vehicles()
    node_of = [manager.IndexToNode(i) for i in range(size)]
    for node in range(m + r_count):  # pool nodes and starts (ends have no next)
        bound = np.where(drives[node], begin_t, 0)
        bound[m:] = 0  # into a start (never) or an end: no bound
        if not (bound > ready_t[node]).any():
            continue
        idx = manager.NodeToIndex(node) if node < m else routing.Start(node - m)
        table = [int(bound[node_of[i]]) if node_of[i] < n_all else 0 for i in range(size)]
        begins = solver.IntVar(0, int(max(table)), f"begin_after_{node}")
        solver.Add(solver.ElementEquality(table, routing.NextVar(idx), begins))
        solver.Add(time_dim.CumulVar(idx) + time_dim.SlackVar(idx) + int(service_t[node])
                   >= begins)
