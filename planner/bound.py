"""An upper bound on the best plan's value, tighter than the achievable maximum, for any size.

The achievable maximum (``Instance.max_value``) counts every patch any node could cover; once
plans stop reaching it, it says nothing about how far from optimal they are, and the exact
solver cannot run on a real-sized pit. This module bounds the optimum from above with two
relaxations and reports the smaller:

1. **Reachable views.** A node whose site lies farther from the start than the total
   distance cap (shortest traverse paths) cannot be visited; the value of visiting *every*
   other node at once bounds any route (the objective is monotone in the visited set).
2. **Sites on one drive.** An aggregated CP-SAT model over rim sites, not nodes: ``u_s`` =
   some visit at site ``s``; two sites no drive within the cap can both reach
   (``min(d0s, d0t) + dst > cap``, plus the way to the end site if there is one) exclude each
   other; patch ``k`` earns ``score_single`` if a chosen site sees it and ``score_stereo``
   if two chosen sites hold views of ``k`` that pair with some view at all, or one whose own
   views of ``k`` may pair among themselves (not ruled out by a rating spread below
   ``rel_min``). Time, divisions
   and the per-division caps are dropped (relaxed), so every real plan's site set is a
   feasible point of it with at least the plan's value. Weights are rounded *up* to
   integer milli-points and CP-SAT's proven bound is used (``best_objective_bound``), so the
   figure stays an upper bound even when the time limit stops the search.

The tests hold the result to exact's optimum on the tiny scenarios (bound >= optimum).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from planner.problem import Instance

#: Integer units per point of value in the CP-SAT model (weights round up: a bound stays one).
_UNITS_PER_POINT = 1000


@dataclass(frozen=True)
class UpperBound:
    """An upper bound on the value of any feasible plan (no mission state).

    Attributes
    ----------
    value : float
        The bound: the smallest of the achievable maximum and the relaxations below.
    method : str
        Which relaxation gave ``value`` (``achievable``, ``reachable`` or ``sites``).
    parts : dict
        Each relaxation's figure (``sites`` absent when CP-SAT was not run or found nothing),
        whether CP-SAT proved its bound optimal, and the seconds spent.
    """

    value: float
    method: str
    parts: dict = field(default_factory=dict)

    def gap_pct(self, plan_value: float) -> float:
        """How far ``plan_value`` is below the bound, in percent of the bound."""
        return 100.0 * (self.value - plan_value) / self.value if self.value > 0 else 0.0

    def summary(self) -> dict:
        return {"value": self.value, "method": self.method, **self.parts}


def _shortest_paths(distance_m: np.ndarray) -> np.ndarray:
    """All-pairs shortest traverse lengths over ``distance_m`` (inf = no direct leg)."""
    from scipy.sparse.csgraph import shortest_path

    d = np.asarray(distance_m, dtype=float)
    graph = np.where(np.isfinite(d), d, 0.0)
    graph[np.isfinite(d) & (d == 0.0)] = 1e-12  # a zero-length leg is still a leg
    np.fill_diagonal(graph, 0.0)
    out = shortest_path(graph, method="D", directed=True)
    np.fill_diagonal(out, 0.0)
    return out


def _reachable_sites(instance: Instance, sp: np.ndarray) -> np.ndarray:
    """(L,) bool: sites some route within the total cap can visit (and still end)."""
    cap = instance.max_total_distance_m
    d0 = sp[instance.start_site]
    need = d0 + (sp[:, instance.end_site] if instance.end_site >= 0 else 0.0)
    return np.isfinite(need) & (need <= cap + 1e-9)


def upper_bound(instance: Instance, *, time_limit_s: float = 10.0) -> UpperBound:
    """An upper bound on the value of any feasible plan of ``instance`` from its start.

    Parameters
    ----------
    instance : Instance
    time_limit_s : float
        CP-SAT's budget for the site model (0 skips it: the reachable bound only).

    Returns
    -------
    UpperBound
    """
    from planner.scoring import scorer_for

    t0 = time.perf_counter()
    best = float(instance.max_value)
    parts: dict = {"achievable": best}
    sp = _shortest_paths(instance.distance_m)
    site_ok = _reachable_sites(instance, sp)
    ok_nodes = np.flatnonzero(site_ok[instance.node_site]
                              & (instance.node_open_s <= instance.node_close_s + 1e-9))
    reach = float(scorer_for(instance, ok_nodes).total)
    parts["reachable"] = reach
    values = {"achievable": best, "reachable": reach}
    if time_limit_s > 0 and ok_nodes.size:
        got = _site_model(instance, sp, site_ok, ok_nodes, time_limit_s)
        if got is not None:
            values["sites"], parts["sites_proved_optimal"] = got
            parts["sites"] = values["sites"]
    method = min(values, key=lambda k: (values[k], k != "sites"))
    parts["seconds"] = time.perf_counter() - t0
    return UpperBound(value=values[method], method=method, parts=parts)


def _site_model(instance: Instance, sp: np.ndarray, site_ok: np.ndarray, ok_nodes: np.ndarray,
                time_limit_s: float) -> tuple[float, bool] | None:
    """The aggregated site model's proven bound (points) and whether it is optimal."""
    from ortools.sat.python import cp_model

    from planner.scoring import views_with_a_partner

    l_, p_count = instance.n_sites, instance.n_patches
    view_node = np.repeat(np.arange(instance.n_nodes), np.diff(instance.node_view_ptr))
    in_ok = np.zeros(instance.n_nodes, dtype=bool)
    in_ok[ok_nodes] = True
    keep = in_ok[view_node]
    v_site = instance.node_site[view_node[keep]].astype(np.int64)
    v_patch = instance.view_patch[keep].astype(np.int64)
    partnered = views_with_a_partner(instance)[keep]
    sees = np.unique(v_site * p_count + v_patch)
    pairs = np.unique(v_site[partnered] * p_count + v_patch[partnered])
    # (site, patch) groups whose own views may pair: not ruled out by a rating whose spread
    # inside the group is below its rel_min (a sufficient test, so the set is a superset)
    key = v_site * p_count + v_patch
    grp, inv = np.unique(key, return_inverse=True)
    r = instance.view_ratings_deg[keep].astype(float)
    alone_ok = np.ones(grp.size, dtype=bool)
    for z in range(instance.n_ratings):
        lo_z = np.full(grp.size, np.inf)
        hi_z = np.full(grp.size, -np.inf)
        np.minimum.at(lo_z, inv, r[:, z])
        np.maximum.at(hi_z, inv, r[:, z])
        alone_ok &= (hi_z - lo_z) >= float(instance.rel_min_deg[z]) - 1e-4  # float32 slack
    self_pair = set(grp[alone_ok].tolist())
    md = cp_model.CpModel()
    sites = np.flatnonzero(site_ok)
    u = {int(s): md.new_bool_var(f"u{s}") for s in sites}
    cap = instance.max_total_distance_m
    if math.isfinite(cap):
        d0 = sp[instance.start_site]
        to_end = sp[:, instance.end_site] if instance.end_site >= 0 else np.zeros(l_)
        sub = sites
        # both s and t on one drive: start -> s -> t -> end or start -> t -> s -> end
        need = np.minimum(d0[sub][:, None] + sp[np.ix_(sub, sub)] + to_end[sub][None, :],
                          d0[sub][None, :] + sp[np.ix_(sub, sub)].T + to_end[sub][:, None])
        for i, j in zip(*np.nonzero(np.triu(need > cap + 1e-9, k=1)), strict=True):
            md.add_bool_or([u[int(sub[i])].Not(), u[int(sub[j])].Not()])
    terms = []
    for keys, weight, name in ((sees, instance.score_single, "y"),
                               (pairs, instance.score_stereo, "p")):
        if keys.size == 0:
            continue
        k_of, s_of = keys % p_count, keys // p_count
        order = np.argsort(k_of, kind="stable")
        k_sorted, s_sorted = k_of[order], s_of[order]
        cut = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
        for a, b in zip(cut, [*cut[1:], keys.size], strict=True):
            k = int(k_sorted[a])
            w = math.ceil(float(weight[k]) * _UNITS_PER_POINT - 1e-9)
            if w <= 0:
                continue
            var = md.new_bool_var(f"{name}{k}")
            if name == "y":
                md.add_bool_or([u[int(s)] for s in s_sorted[a:b]] + [var.Not()])
            else:  # a pair needs two chosen sites, or one whose own views may pair
                md.add(2 * var <= sum((2 if int(s) * p_count + k in self_pair else 1) * u[int(s)]
                                      for s in s_sorted[a:b]))
            terms.append(w * var)
    if not terms:
        return 0.0, True
    md.maximize(sum(terms))
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = float(time_limit_s)
    solver.parameters.num_workers = 1
    status = solver.solve(md)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return None
    return float(solver.best_objective_bound) / _UNITS_PER_POINT, status == cp_model.OPTIMAL
