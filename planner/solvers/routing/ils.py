"""The iterated local search of the routing solver, on the true objective.

After Vansteenwegen et al. 2009 ("Iterated local search for the team orienteering problem with
time windows"): insertion by the ratio ``gain**power / shift`` with the vectorised feasibility
test of :func:`planner.feasibility.insertions` (``power`` drawn per iteration from
``RoutingParams.powers`` and the ratios jittered by a random noise level); a replace move
(exchange a visit for a more valuable unvisited node in place, vectorised, else drop it and
insert that node anywhere); a perturbation that removes ``S`` consecutive visits from position
``R``, counted in site runs (consecutive visits at one site, :func:`site_runs`: one visit each
on OPTW, a whole stay where the rover images one site in several divisions). After
``ils_restart_after`` iterations without a new best the search restarts, alternately from the
best route and from an empty one: segment removals seldom move a route from one cluster of
customers to another (a clustered Solomon instance stalls without the fresh starts:
docs/results/optw.md, "Fresh starts in the Python search").

Where a total distance budget binds (OPTWIND's rover; not OPTW) the ratio's denominator also
prices the distance an insertion adds (``RoutingParams.dist_weight``): time alone prices a
detour that spends a tenth of the budget like a short wait. Moves and perturbations measured
not to pay are not here; docs/results/routing_knobs.md keeps their measurements.

Routes are lists of local candidate indices of a :class:`planner.feasibility.Residual`; every
move is re-timed by :func:`planner.feasibility.timeline` before it is taken, so a route here is
always feasible by the rules of :mod:`planner.feasibility`. All randomness comes from the
``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.feasibility import TOLERANCE, Residual, Timeline, insertions, timeline
from planner.feasibility.fast import fits
from planner.solvers.routing.params import RoutingParams
from planner.solvers.routing.values import AdditiveTracker, Tracker, Valuer


@dataclass
class Route:
    """A feasible route of local candidates, its time line and its value tracker."""

    nodes: list[int]
    tl: Timeline
    tracker: Tracker

    @property
    def value(self) -> float:
        return float(self.tracker.total)

    def copy(self) -> Route:
        return Route(list(self.nodes), self.tl, self.tracker.copy())


def make_route(res: Residual, valuer: Valuer, nodes: list[int]) -> Route | None:
    """``nodes`` as a :class:`Route`, or ``None`` if its time line is infeasible."""
    tl = timeline(res, nodes)
    if not tl.feasible:
        return None
    tr = valuer.new_tracker()
    for j in nodes:
        tr.add(j)
    return Route(list(nodes), tl, tr)


def repair(res: Residual, nodes: list[int]) -> list[int]:
    """Drop visits until the route is feasible (removals can break non-metric distances)."""
    nodes = list(nodes)
    while nodes:
        tl = timeline(res, nodes)
        if tl.feasible:
            return nodes
        # drop the first visit whose window is violated, else the last one
        bad = [i for i, j in enumerate(nodes) if tl.start_s[i] > res.close_s[j] + TOLERANCE]
        nodes.pop(bad[0] if bad else len(nodes) - 1)
    return nodes


def within_total(res: Residual, tl: Timeline, js: np.ndarray) -> np.ndarray:
    """``js`` less the candidates whose site no gap of ``tl`` can take within the total
    distance budget: the total-budget test of :func:`planner.feasibility.insertions`, in the
    same arithmetic, per site instead of per node (a few hundred sites for 12,000 nodes).

    A pure pre-filter: every candidate it drops, ``insertions`` refuses at every gap. Once a
    route has spent most of its budget, few sites are left (scale r3_7m: the greedy route
    drives 196 of 200 m).
    """
    if not math.isfinite(res.total_left_m) or js.size == 0:
        return js
    dist = res.dist_m
    ps, ns = tl.prev_site[:, None], tl.next_site[:, None]
    sites = np.arange(dist.shape[0])[None, :]
    fits_site = (tl.total_m + dist[ps, sites] + (dist[sites, ns] - dist[ps, ns])
                 <= res.total_left_m + TOLERANCE).any(axis=0)
    return js[fits_site[res.site[js]]]


def insert_all(res: Residual, route: Route, rng: np.random.Generator | None,
               noise: float, deadline: float, *, power: float = 2.0,
               dist_weight: float = 0.0) -> Route:
    """Insert by best ratio ``gain**power / shift`` until nothing fits or adds value.

    With ``dist_weight > 0`` and a finite total distance budget the denominator also prices
    the distance an insertion adds, as shares of the two resources: ``shift / horizon +
    dist_weight * added_m / budget_m`` (where the budget binds, not time, a detour that
    costs little time but much of the budget is not cheap).
    """
    m = res.m
    refused: set[int] = set()
    priced = dist_weight > 0 and math.isfinite(res.total_left_m) and res.total_left_m > 0
    if priced:
        horizon_s = max(float(res.close_s.max()) - res.t0_s, 1.0) if res.m else 1.0
    while time.monotonic() < deadline:
        members = route.tracker.members
        if len(members) == m:
            break
        mask = np.ones(m, dtype=bool)
        mask[list(members)] = False
        js = np.flatnonzero(mask)
        if refused:
            js = js[~np.isin(js, list(refused))]
        # feasibility first: the vectorised test is far cheaper than a gain, and on a dense
        # instance whose budget is nearly spent few candidates fit anywhere (timed on scale
        # r3: docs/results/scale.md, "Timings and sizes from the code's comments")
        js = within_total(res, route.tl, js)
        ok, shift = insertions(res, route.tl, js)
        fit = ok.any(axis=0)
        js, ok, shift = js[fit], ok[:, fit], shift[:, fit]
        gains = route.tracker.gains(js)
        pos = gains > 1e-12
        if not pos.any():
            break
        js, gains, ok, shift = js[pos], gains[pos], ok[:, pos], shift[:, pos]
        if priced:
            sj = res.site[js][None, :]
            ps, ns = route.tl.prev_site[:, None], route.tl.next_site[:, None]
            added_m = res.dist_m[ps, sj] + res.dist_m[sj, ns] - res.dist_m[ps, ns]
            cost = (np.maximum(shift, 0.0) / horizon_s
                    + dist_weight * np.maximum(added_m, 0.0) / res.total_left_m
                    + 1e-3 / horizon_s)
        else:
            cost = np.maximum(shift, 0.0) + 1e-3
        ratio = np.where(ok, (gains[None, :] ** power) / cost, -np.inf)
        if rng is not None and noise > 0:
            ratio = np.where(ok, ratio * (1.0 + noise * rng.random(ratio.shape)), -np.inf)
        p, c = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        j = int(js[c])
        new_nodes = route.nodes[:p] + [j] + route.nodes[p:]
        tl = timeline(res, new_nodes)
        if not tl.feasible:  # a return leg waiting for its division: the insertion test
            refused.add(j)  # leaves that to the full time line; try the next best
            continue
        route.nodes, route.tl = new_nodes, tl
        route.tracker.add(j)
    return route


def replace_visit(res: Residual, route: Route, deadline: float,
                  max_tries: int | None = 0) -> bool:
    """Try dropping one visit so that a more valuable unvisited node fits; first improvement.

    The visits are tried least valuable first, at most ``max_tries`` of them (0 or None: all;
    the solver settles None per objective first, :meth:`RoutingParams.for_objective`)."""
    m = res.m
    members = route.tracker.members
    if not route.nodes or len(members) == m:
        return False
    mask = np.ones(m, dtype=bool)
    mask[list(members)] = False
    js = np.flatnonzero(mask)
    losses = route.tracker.losses(route.nodes)
    if isinstance(route.tracker, AdditiveTracker) and swap_in_place(res, route, js, losses):
        return True
    order = np.argsort(losses, kind="stable")
    for i in order[:max_tries] if max_tries else order:
        if time.monotonic() > deadline:
            return False
        out = route.nodes[i]
        nodes = route.nodes[:i] + route.nodes[i + 1:]
        tl = timeline(res, nodes)
        if not tl.feasible:
            continue
        # feasibility first (cheaper than the gains, see insert_all)
        cand = within_total(res, tl, js)
        ok, shift = insertions(res, tl, cand)
        feas = ok.any(axis=0)
        if not feas.any():
            continue
        cand, ok, shift = cand[feas], ok[:, feas], shift[:, feas]
        tr = route.tracker.copy()
        tr.remove(out)
        gains = tr.gains(cand)
        better = gains > losses[i] + 1e-9
        if not better.any():
            continue
        cand, gains, ok, shift = cand[better], gains[better], ok[:, better], shift[:, better]
        # the most valuable node that fits, at its cheapest gap
        c = int(np.argmax(gains))
        p = int(np.argmin(np.where(ok[:, c], shift[:, c], np.inf)))
        j = int(cand[c])
        new_nodes = nodes[:p] + [j] + nodes[p:]
        new_tl = timeline(res, new_nodes)
        if not new_tl.feasible:
            continue
        tr.add(j)
        route.nodes, route.tl, route.tracker = new_nodes, new_tl, tr
        return True
    return False


def swap_in_place(res: Residual, route: Route, js: np.ndarray, losses: np.ndarray) -> bool:
    """Best exchange of a visit for a more valuable unvisited node at the same place.

    All (visit, node) pairs at once from the forward slack; additive values only (the gain of
    the new node does not depend on the visit it replaces).
    """
    r = len(route.nodes)
    gain = route.tracker.gains(js)[None, :] - losses[:, None]
    if not (gain > 1e-9).any():
        return False
    before = np.arange(r)
    ok, _, _ = fits(res, route.tl, before, before + 1, js)
    ok &= gain > 1e-9
    if not ok.any():
        return False
    score = np.where(ok, gain, -np.inf)
    # try the best few: distance caps are checked on the full time line only
    for flat in np.argsort(-score, axis=None, kind="stable")[:4]:
        i, c = np.unravel_index(int(flat), score.shape)
        if not np.isfinite(score[i, c]):
            break
        new_nodes = list(route.nodes)
        out, new_nodes[i] = new_nodes[i], int(js[c])
        new_tl = timeline(res, new_nodes)
        if new_tl.feasible:
            route.tracker.remove(out)
            route.tracker.add(int(js[c]))
            route.nodes, route.tl = new_nodes, new_tl
            return True
    return False


def local_search(res: Residual, route: Route, rng: np.random.Generator | None, noise: float,
                 deadline: float, params: RoutingParams, power: float = 2.0) -> Route:
    """Insert (ratio exponent ``power``, the ratios jittered up to ``noise``), then replace
    (``params.replace``), each followed by insertion, until it helps no more; every insertion
    prices distance by ``params.dist_weight`` (:func:`insert_all`)."""
    dist_weight = params.dist_weight
    route = insert_all(res, route, rng, noise, deadline, power=power, dist_weight=dist_weight)
    while (params.replace and time.monotonic() < deadline
           and replace_visit(res, route, deadline, params.replace_tries)):
        route = insert_all(res, route, None, 0.0, deadline, dist_weight=dist_weight)
    return route


def site_runs(res: Residual, nodes: list[int]) -> list[list[int]]:
    """Positions of ``nodes`` grouped into runs of consecutive visits at one site."""
    runs: list[list[int]] = []
    site = res.lists["site"]
    for i, j in enumerate(nodes):
        if runs and site[nodes[runs[-1][-1]]] == site[j]:
            runs[-1].append(i)
        else:
            runs.append([i])
    return runs


def shake(res: Residual, valuer: Valuer, route: Route, s: int, r: int) -> Route:
    """Remove ``s`` consecutive site runs (:func:`site_runs`) starting at run ``r``
    (cyclically).

    Where every visit is at its own site (OPTW) a run is one visit: Vansteenwegen's removal
    of ``s`` consecutive visits. Where the rover images one site in several divisions, removing
    visits one by one seldom frees any distance (the insertion puts the same site's other
    divisions straight back); removing whole stays lets the route go somewhere else.
    """
    runs = site_runs(res, route.nodes)
    n = len(runs)
    if n == 0:
        return route
    drop = {i for k in range(min(s, n)) for i in runs[(r + k) % n]}
    kept = [j for i, j in enumerate(route.nodes) if i not in drop]
    kept = repair(res, kept)
    new = make_route(res, valuer, kept)
    assert new is not None  # repair returns a feasible route
    return new


def seed_route(res: Residual, route: Route, rng: np.random.Generator, k: int) -> Route:
    """Put up to ``k`` random nodes (drawn by value) into an empty route, where they fit.

    A fresh start built by the ratio alone tends to rebuild the same route; forcing a random
    first visit or two sends the construction to other parts of the map.
    """
    m = res.m
    for _ in range(k):
        members = route.tracker.members
        js = np.array([j for j in range(m) if j not in members], dtype=np.int64)
        if js.size == 0:
            break
        gains = np.maximum(route.tracker.gains(js), 0.0)
        if gains.sum() <= 0:
            break
        j = int(rng.choice(js, p=gains / gains.sum()))
        ok, shift = insertions(res, route.tl, np.array([j]))
        if not ok.any():
            continue
        p = int(np.argmin(np.where(ok[:, 0], shift[:, 0], np.inf)))
        nodes = route.nodes[:p] + [j] + route.nodes[p:]
        tl = timeline(res, nodes)
        if tl.feasible:
            route.nodes, route.tl = nodes, tl
            route.tracker.add(j)
    return route


def ils(res: Residual, valuer: Valuer, start: Route, params: RoutingParams,
        rng: np.random.Generator, deadline: float,
        report: Callable[[float, int], None], bound: float = math.inf) -> tuple[Route, int]:
    """The ILS from ``start`` until ``deadline``, ``params.ils_iterations`` or ``bound``;
    returns the best route and the iterations run (``report(value, iteration)`` on each new
    best)."""
    best = start.copy()
    cur = start
    s, r, since_best, it = 1, 0, 0, 0
    while time.monotonic() < deadline and best.value < bound - 1e-9:
        if params.ils_iterations and it >= params.ils_iterations:
            break
        it += 1
        before = cur
        cur = shake(res, valuer, cur, s, r)
        # a fresh noise level each iteration: sometimes greedy, sometimes far from it
        # the ratio gain**power / shift: power 1 favours short detours, 3 high prizes
        power = float(rng.choice(params.powers))
        cur = local_search(res, cur, rng, params.noise * float(rng.random()), deadline,
                           params, power)
        if cur.value > best.value + 1e-9:
            best = cur.copy()
            s, since_best = 1, 0
            report(best.value, it)
            if best.value >= bound - 1e-9:
                break  # every candidate's value is collected: nothing left to find
        else:
            s += 1
            since_best += 1
            if cur.value < before.value - params.accept_drop * max(best.value, 1e-9):
                cur = before  # too much worse: perturb the previous route again instead
        n = max(len(site_runs(res, cur.nodes)), 1)  # shake's unit: a site run
        r = (r + s) % n
        if s > max(n // 2, 1):
            s = 1
        if since_best and since_best % params.ils_restart_after == 0:
            # alternate: intensify around the best, or rebuild from nothing so the search can
            # move to another region (segment removals rarely cross between clusters)
            if (since_best // params.ils_restart_after) % 2 == 1:
                cur = best.copy()
            else:
                cur = shake(res, valuer, cur, len(cur.nodes), 0)
                cur = seed_route(res, cur, rng, params.seed_nodes)
            s, r = 1, int(rng.integers(0, max(len(cur.nodes), 1)))
    return best, it
