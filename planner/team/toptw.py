"""The team ILS of a plain TOPTW, compiled: when it applies, and the driver of its kernels.

A team's problem is a plain team orienteering problem with time windows when every rover sees
the same candidates from the same start, with the same speed, end and end time, one division,
no distance caps and no departure rule, the objective is additive (node prizes) and no
keep-out rule closes anything (:func:`applies`): the TOPTW benchmark (``skylight bench optw
--vehicles``). There :class:`ToptwSearch` runs the ILS of :mod:`planner.team.toptw_kernel`
instead of the Python team ILS of :mod:`planner.team.routing` (same start, same stopping
rules; the routes it returns go through the same ``schedule`` and team checker), because the
Python ILS runs too few iterations in a 10 s limit on the larger instances
(docs/results/toptw.md has what each runs and reaches). The single-route
routing solver runs the same search with one route on a plain OPTW
(:func:`planner.solvers.routing.solver.plain_optw`), with restarts that alternately rebuild
from an empty route (``ToptwSearch(rebuild=True)``).

Because such a team's routes are independent of each other, the search also keeps every
local optimum's routes in a :class:`~planner.team.route_pool.RoutePool` and, every second and
at the end, takes the most valuable team of pooled routes with no node twice when it beats
its best (ILS with set packing). That lowers the mean gap at every route count
(docs/results/toptw.md, "ILS with set packing of the route pool").
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from planner.feasibility import Residual
from planner.solvers.routing.params import RoutingParams
from planner.team import toptw_kernel as kernel
from planner.team.route_pool import RoutePool

#: Restart from the best after this many non-improving kernel iterations (the Python team
#: ILS restarts after 15; a kernel iteration is about a hundred times cheaper).
RESTART_AFTER = 100

#: The perturbation's largest ``S`` (visits removed) as a fraction of the longest route.
S_FRACTION = 0.2

#: Probability that a perturbation removes visits of one route only (else of every route).
ONE_ROUTE = 0.5

#: A timed search packs its route pool this often (s), a counted one every this many
#: iterations (:class:`ToptwSearch`).
PACK_EVERY_S = 1.0
PACK_EVERY_ITERS = 500

#: Rows of the buffer the kernel writes each iteration's routes to, drained after each call.
POOL_ROWS = 4096


def applies(residuals: Sequence[Residual], team_cand: Sequence[np.ndarray],
            prize: np.ndarray | None, keep_out: bool) -> bool:
    """Whether the team's problem is a plain TOPTW (module docstring)."""
    if prize is None or keep_out or not residuals:
        return False
    r0 = residuals[0]
    if r0.inst.n_divisions != 1 and r0.has_end:
        return False  # the return leg's division rules: left to the Python ILS
    for res, tc in zip(residuals, team_cand, strict=True):
        if (res.departures_bind or res.has_div_caps or math.isfinite(res.total_left_m)
                or res.start_site != r0.start_site or res.t0_s != r0.t0_s
                or res.end_site != r0.end_site or res.end_by_s != r0.end_by_s
                or not np.array_equal(tc, team_cand[0])
                or not np.array_equal(res.travel_s, r0.travel_s)):
            return False
        for name in ("site", "open_s", "close_s", "service_s"):
            if not np.array_equal(getattr(res, name), getattr(r0, name)):
                return False
    return True


def kernel_data(res: Residual, prize: np.ndarray) -> tuple:
    """The data tuple of the kernels for residual ``res`` and local prizes ``prize``."""
    return (res.site.astype(np.int64), res.open_s.astype(float), res.close_s.astype(float),
            res.service_s.astype(float), np.asarray(prize, dtype=float),
            np.ascontiguousarray(res.travel_s, dtype=float), int(res.start_site),
            float(res.t0_s), int(res.end_site), float(res.end_by_s))


class ToptwSearch:
    """The compiled team ILS on one plain TOPTW (local candidates of one shared residual).

    Every local optimum's routes go into a :class:`~planner.team.route_pool.RoutePool`;
    every :data:`PACK_EVERY_S` seconds (:data:`PACK_EVERY_ITERS` iterations when counted) and
    at the end the most valuable team of pooled routes with no node twice replaces the best
    when it is worth more, and the search goes on from it.

    Parameters
    ----------
    res : Residual
        The residual every rover shares.
    prize : (m,) float
        Each local candidate's prize (the team's additive objective, less what the states
        already hold).
    n_routes : int
        Rovers.
    params : RoutingParams
        ``powers``, ``noise``, ``accept_drop``, ``replace`` and ``ils_iterations`` (> 0: stop
        after that many iterations, not by time) are used.
    seed : int
        Seed of the kernels' generator: the same seed and counts give the same routes.
    pack : bool
        Whether to pack the route pool (off: the ILS alone, to measure what packing adds).
    rebuild : bool
        Every second restart rebuilds from empty routes seeded with ``params.seed_nodes``
        random nodes (as the single-route Python ILS does), else every restart goes back to
        the best.
    restart_after : int
        Non-improving kernel iterations before a restart.
    """

    def __init__(self, res: Residual, prize: np.ndarray, n_routes: int, params: RoutingParams,
                 seed: int, pack: bool = True, rebuild: bool = False,
                 restart_after: int = RESTART_AFTER) -> None:
        self.d = kernel_data(res, prize)
        self.m = res.m
        self.n_routes = n_routes
        self.params = params
        self.seed = seed
        self.pack = pack
        self.knobs = np.array([restart_after, ONE_ROUTE, params.noise, params.accept_drop,
                               1.0 if params.replace else 0.0, 1.0, S_FRACTION,
                               float(params.seed_nodes) if rebuild else 0.0], dtype=float)
        self.pool = RoutePool(self.d[4], seed)
        self.packs = 0  # packings that beat the search's best
        self._pack_s = 0.0  # the longest packing so far: kept free before the deadline

    def run(self, routes: list[list[int]], deadline: float,
            report: Callable[[float], None], bound: float) -> tuple[list[list[int]], int]:
        """The ILS from ``routes`` (local candidates, feasible) until ``deadline`` (or the
        iteration count) or ``bound`` (the prize of every candidate), then the pool packed
        once more; the best routes found and the iterations run. ``report(prize)`` on each
        new best, between kernel calls."""
        # One search, not two half-time searches of two seeds kept best: that split paid at 4
        # routes without the pool, and gains nothing with it (docs/results/toptw.md, "ILS
        # with set packing of the route pool").
        out, value, its = self._search(routes, deadline, report, bound)
        packed, packed_value = self._packed(value)
        if packed is not None:
            report(packed_value)
            return packed, its
        return out, its

    def _packed(self, value: float) -> tuple[list[list[int]] | None, float]:
        """The pool's best team if it beats ``value`` (routes padded to ``n_routes``)."""
        if not self.pack:
            return None, value
        t0 = time.monotonic()
        team, _ = self.pool.best_team(self.n_routes, value)
        self._pack_s = max(self._pack_s, time.monotonic() - t0)
        if team is None:
            return None, value
        self.packs += 1
        team = team + [[] for _ in range(self.n_routes - len(team))]
        return team, self._prize_of(team)

    def _prize_of(self, routes: Sequence[Sequence[int]]) -> float:
        prize = self.d[4]
        return float(sum(prize[j] for r in routes for j in r))

    def _search(self, routes: list[list[int]], deadline: float,
                report: Callable[[float], None],
                bound: float) -> tuple[list[list[int]], float, int]:
        """The ILS from ``routes`` (:meth:`run`), the pool packed as it goes; the best routes,
        their prize and the iterations."""
        cap = max(self.m, 1)
        rt = np.zeros((self.n_routes, cap), dtype=np.int64)
        ln = np.zeros(self.n_routes, dtype=np.int64)
        _load(rt, ln, routes)
        brt, bln = rt.copy(), ln.copy()
        best = np.array([self._prize_of(routes)])
        counters = np.array([1, 0, 0, 0], dtype=np.int64)
        powers = np.asarray(self.params.powers, dtype=float)
        pool_rt = np.zeros((POOL_ROWS, cap), dtype=np.int64)
        pool_ln = np.zeros(POOL_ROWS, dtype=np.int64)
        pool_n = np.zeros(1, dtype=np.int64)
        self.pool.add(rt, ln)
        per_call = max(POOL_ROWS // self.n_routes, 1)  # iterations whose routes fit the buffer
        kernel.seed_rng(self.seed)
        total = self.params.ils_iterations
        next_pack_it = PACK_EVERY_ITERS
        next_pack_t = time.monotonic() + PACK_EVERY_S
        chunk = 1
        while best[0] < bound - 1e-9:
            if total:
                if counters[3] >= total:
                    break
                chunk = min(chunk, total - int(counters[3]), next_pack_it - int(counters[3]))
            elif time.monotonic() >= deadline - self._pack_s:
                break  # the last packing (in run) gets the time it took before
            chunk = min(chunk, per_call)
            before = best[0]
            t0 = time.monotonic()
            kernel.ils(rt, ln, brt, bln, self.d, chunk, counters, best, powers, self.knobs,
                       pool_rt, pool_ln, pool_n)
            took = time.monotonic() - t0
            self.pool.add(pool_rt[:pool_n[0]], pool_ln[:pool_n[0]])
            pool_n[0] = 0
            now = time.monotonic()
            # a timed search leaves a packing due near the deadline to the last one (in run),
            # which has the time the longest packing took kept free
            if (counters[3] >= next_pack_it if total
                    else next_pack_t <= now < deadline - 2.0 * self._pack_s):
                team, value = self._packed(float(best[0]))
                if team is not None:
                    _load(rt, ln, team)  # the search goes on from the packed team
                    brt[:], bln[:] = rt, ln
                    best[0] = value
                    counters[0], counters[2] = 1, 0
                next_pack_it = int(counters[3]) + PACK_EVERY_ITERS
                next_pack_t = time.monotonic() + PACK_EVERY_S
            if best[0] > before:
                report(float(best[0]))
            # calls of about 20 ms: the deadline is checked often, the call overhead is small
            left = deadline - self._pack_s - time.monotonic()
            per = max(took / chunk, 1e-6)
            chunk = int(max(1, min(chunk * 4, 0.02 / per, left / per if not total else 1e9)))
        return ([brt[k, :bln[k]].tolist() for k in range(self.n_routes)], float(best[0]),
                int(counters[3]))


def _load(rt: np.ndarray, ln: np.ndarray, routes: Sequence[Sequence[int]]) -> None:
    """Routes into the kernels' arrays (``rt`` zero past each route's end)."""
    rt[:] = 0
    ln[:] = 0
    for k, route in enumerate(routes):
        rt[k, :len(route)] = route
        ln[k] = len(route)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the kernels, on a three-customer TOPTW.

    The first compilation takes tens of seconds; a benchmark calls this before its clock
    starts, as it would load any compiled solver (PyVRP's is compiled at install).
    """
    travel = np.array([[0.0, 1.0, 2.0, 1.0], [1.0, 0.0, 1.0, 1.0], [2.0, 1.0, 0.0, 1.0],
                       [1.0, 1.0, 1.0, 0.0]])
    d = (np.arange(1, 4, dtype=np.int64), np.zeros(3), np.full(3, 10.0), np.ones(3),
         np.array([1.0, 2.0, 3.0]), travel, 0, 0.0, 0, 10.0)
    rt = np.zeros((2, 3), dtype=np.int64)
    ln = np.zeros(2, dtype=np.int64)
    kernel.seed_rng(0)
    kernel.ils(rt, ln, rt.copy(), ln.copy(), d, 2, np.array([1, 0, 0, 0], dtype=np.int64),
               np.zeros(1), np.array([1.0, 2.0]),
               np.array([RESTART_AFTER, ONE_ROUTE, 0.5, 1.0, 1.0, 1.0, S_FRACTION, 1.0]),
               np.zeros((8, 3), dtype=np.int64), np.zeros(8, dtype=np.int64),
               np.zeros(1, dtype=np.int64))
    pool = RoutePool(d[4])
    pool.add(np.array([[0, 1, 0], [2, 0, 0]]), np.array([2, 1]))
    pool.best_team(2, 0.0)
