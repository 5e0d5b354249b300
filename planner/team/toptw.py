"""The team ILS of a plain TOPTW, compiled: when it applies, and the driver of its kernels.

A team's problem is a plain team orienteering problem with time windows when every rover sees
the same candidates from the same start, with the same speed, end and end time, one division,
no distance caps and no departure rule, the objective is additive (node prizes) and no
keep-out rule closes anything (:func:`applies`): the TOPTW benchmark (``skylight bench optw
--vehicles``). There :class:`ToptwSearch` runs the ILS of :mod:`planner.team.toptw_kernel`
instead of the Python team ILS of :mod:`planner.team.routing` (same start, same stopping
rules; the routes it returns go through the same ``schedule`` and team checker). On pr05 with
3 routes (10 s) the Python ILS ran about 1,100 iterations; see
``benchmarks/results/toptw_team.md`` for what the kernel runs and reaches.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from planner.feasibility import Residual
from planner.solvers.routing.params import RoutingParams
from planner.team import toptw_kernel as kernel

#: Restart from the best after this many non-improving kernel iterations (the Python team
#: ILS restarts after 15; a kernel iteration is about a hundred times cheaper).
RESTART_AFTER = 100

#: The perturbation's largest ``S`` (visits removed) as a fraction of the longest route.
S_FRACTION = 0.2

#: Probability that a perturbation removes visits of one route only (else of every route).
ONE_ROUTE = 0.5

#: From this many routes on, a timed search is two independent searches of half the time each
#: (different seeds), the better kept: at 4 routes one case's result moves by about 3 points
#: between seeds.
SPLIT_FROM = 4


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
    """

    def __init__(self, res: Residual, prize: np.ndarray, n_routes: int, params: RoutingParams,
                 seed: int) -> None:
        self.d = kernel_data(res, prize)
        self.m = res.m
        self.n_routes = n_routes
        self.params = params
        self.seed = seed
        self.knobs = np.array([RESTART_AFTER, ONE_ROUTE, params.noise, params.accept_drop,
                               1.0 if params.replace else 0.0, 1.0, S_FRACTION], dtype=float)

    def run(self, routes: list[list[int]], deadline: float,
            report: Callable[[float], None], bound: float) -> tuple[list[list[int]], int]:
        """The ILS from ``routes`` (local candidates, feasible) until ``deadline`` (or the
        iteration count) or ``bound`` (the prize of every candidate); the best routes found
        and the iterations run. ``report(prize)`` on each new best, between kernel calls."""
        now = time.monotonic()
        if self.n_routes >= SPLIT_FROM and not self.params.ils_iterations and deadline > now:
            # two independent searches of half the time each, the better kept
            half = now + (deadline - now) / 2.0
            a, va, ia = self._search(routes, half, report, bound, self.seed, -math.inf)
            if va >= bound - 1e-9:
                return a, ia
            b, vb, ib = self._search(routes, deadline, report, bound, self.seed + 1, va)
            return (b if vb > va + 1e-9 else a), ia + ib
        out, _, its = self._search(routes, deadline, report, bound, self.seed, -math.inf)
        return out, its

    def _search(self, routes: list[list[int]], deadline: float,
                report: Callable[[float], None], bound: float, seed: int,
                known: float) -> tuple[list[list[int]], float, int]:
        """One ILS from ``routes`` (:meth:`run`); the best routes, their prize and the
        iterations; ``report`` only for a prize above ``known``."""
        cap = max(self.m, 1)
        rt = np.zeros((self.n_routes, cap), dtype=np.int64)
        ln = np.zeros(self.n_routes, dtype=np.int64)
        for k, route in enumerate(routes):
            rt[k, :len(route)] = route
            ln[k] = len(route)
        brt, bln = rt.copy(), ln.copy()
        prize = self.d[4]
        best = np.array([float(sum(prize[j] for r in routes for j in r))])
        counters = np.array([1, 0, 0, 0], dtype=np.int64)
        powers = np.asarray(self.params.powers, dtype=float)
        kernel.seed_rng(seed)
        total = self.params.ils_iterations
        chunk = 1
        while best[0] < bound - 1e-9:
            if total:
                if counters[3] >= total:
                    break
                chunk = min(chunk, total - int(counters[3]))
            elif time.monotonic() >= deadline:
                break
            before = best[0]
            t0 = time.monotonic()
            kernel.ils(rt, ln, brt, bln, self.d, chunk, counters, best, powers, self.knobs)
            took = time.monotonic() - t0
            if best[0] > before and best[0] > known:
                report(float(best[0]))
            # calls of about 20 ms: the deadline is checked often, the call overhead is small
            left = deadline - time.monotonic()
            per = max(took / chunk, 1e-6)
            chunk = int(max(1, min(chunk * 4, 0.02 / per, left / per if not total else 1e9)))
        return ([brt[k, :bln[k]].tolist() for k in range(self.n_routes)], float(best[0]),
                int(counters[3]))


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
               np.array([RESTART_AFTER, ONE_ROUTE, 0.5, 1.0, 1.0, 1.0, S_FRACTION]))
