"""Team routing: multi-vehicle OR-Tools rounds, then an iterated local search across routes.

The single-rover routing solver (``planner.solvers.routing``) for a team, in one time limit:

1. **A start**: the team greedy routes (:mod:`planner.team.greedy`), or a warm start (each
   rover's route cut to what still fits) when it is better.
2. **OR-Tools rounds** (:mod:`planner.team.ortools_team`): one vehicle per rover, every node
   optional at its marginal team value given the current routes, re-priced between rounds.
   They get a tenth of the time by default (``RoutingParams.ortools_fraction``), not the
   single-rover solver's fifth: on TOPTW a fifth did not pay against none, and on the team
   scenarios the rounds rarely beat the greedy start (docs/results/toptw.md, "The Python team
   ILS's rules").
3. **Iterated local search** on the true team objective, after Vansteenwegen et al. 2009
   ("Iterated local search for the team orienteering problem with time windows"). Each
   iteration perturbs one route drawn at random (a segment of ``s`` visits removed, as the
   single-rover ILS does), improves it with the single-rover moves
   (``planner.solvers.routing.ils``: insertion and replace) while the other routes stay
   fixed, then lets every other route insert what that freed. Every
   :data:`RELOCATE_EVERY` non-improving iterations come the **moves between routes**: a visit
   relocated from one route to another where it fits, after which the route it left is
   refilled and every route searched again (taken while the team's value rises). A route is
   improved *given* its team-mates' routes: its value is the team's (one scorer of the team's
   node space counts every route; an additive objective, the TOPTW's, uses prizes with the
   team-mates' nodes at zero), and the keep-out cells of its team-mates' visits and starts are
   closed to it (their gain is zero, so no move takes them). One route is perturbed per
   iteration rather than every route (Vansteenwegen's shake): an iteration is cheaper, so the
   search runs more of them, and it did better on TOPTW. With a non-additive objective
   (OPTWIND) the visits a perturbation removed may not return to their route in the same
   iteration: without that rule the route can be refilled with the very nodes just removed,
   iteration after iteration, and the search never leaves that local optimum (a small random
   team of ``tests/planner/team/test_team_routing.py`` stalled that way). Additive objectives go
   without it: it did not pay on TOPTW (the figures of these rules: docs/results/toptw.md,
   "The Python team ILS's rules"; on lacus_mortis_team: docs/results/teams.md).

A plain TOPTW (identical vehicles from one depot, one division, no caps, additive prizes, no
keep-out: :func:`planner.team.toptw.applies`, the ``skylight bench optw --vehicles`` case)
runs stage 3 compiled instead (:mod:`planner.team.toptw`, :mod:`planner.team.toptw_kernel`:
the same ILS scheme with MaxShift insertion, replace, and travel-saving moves between routes:
relocate, exchange, 2-opt*; and the best team of the routes it has seen, by set packing:
:mod:`planner.team.route_pool`), from the same start and to the same checker;
``TeamRoutingSolver(compiled=False)`` keeps the Python ILS for it.

Every route is timed by :mod:`planner.feasibility` during the search; the result passes the
team checker (:func:`planner.team.check.check_team`) or raises. With
``RoutingParams.ortools_solution_limit > 0`` and ``ils_iterations > 0`` every stage stops by
counts and the same seed gives the same plans.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planner.feasibility import Residual, insertions, residual_of, schedule, timeline
from planner.plan import Plan
from planner.scaling import scale_for
from planner.scoring import RouteScorer
from planner.solvers.base import InvalidPlanError, ProgressCallback, Reporter
from planner.solvers.routing.ils import Route, insert_all, local_search, repair, seed_route
from planner.solvers.routing.ortools_model import round_budgets_s
from planner.solvers.routing.params import RoutingParams
from planner.solvers.routing.values import AdditiveTracker, ScorerTracker
from planner.state import MissionState
from planner.team import toptw
from planner.team.check import check_team
from planner.team.greedy import team_greedy_routes
from planner.team.instance import TeamInstance, rover_states
from planner.team.keepout import occupancy
from planner.team.scoring import team_state


class _FocusTracker(ScorerTracker):
    """The Tracker of one route inside a team: a scorer of the team's node space that counts
    every route, addressed by this route's local candidates; closed candidates gain nothing."""

    def __init__(self, scorer: RouteScorer, cand: np.ndarray, closed: np.ndarray,
                 members: set[int]) -> None:
        super().__init__(scorer, cand)
        self.closed = closed
        self.members = set(members)

    def gains(self, js: np.ndarray) -> np.ndarray:
        js = np.asarray(js, dtype=np.int64)
        return np.where(self.closed[js], 0.0, super().gains(js))

    def copy(self) -> _FocusTracker:
        return _FocusTracker(self.scorer.copy(), self.cand, self.closed, self.members)


class _OffsetAdditive(AdditiveTracker):
    """An :class:`AdditiveTracker` of one route inside a team whose objective is additive:
    prizes of candidates the team-mates visit (or the keep-out closes) are zero, and
    ``offset`` is what the other routes and the states already hold, so ``total`` is the
    team's value. Being an ``AdditiveTracker``, it gets the ILS's in-place swap move."""

    def __init__(self, prize: np.ndarray, offset: float) -> None:
        super().__init__(prize)
        self.offset = offset

    @property
    def total(self) -> float:
        return self.offset + self._total

    def copy(self) -> _OffsetAdditive:
        c = _OffsetAdditive(self.prize, self.offset)
        c._total, c.members = self._total, set(self.members)
        return c


class _AdditiveValuer:
    """New trackers of one route of an additive team objective."""

    additive = True

    def __init__(self, prize: np.ndarray, offset: float) -> None:
        self.prize, self.offset = prize, offset

    def new_tracker(self) -> _OffsetAdditive:
        return _OffsetAdditive(self.prize, self.offset)


class _FocusValuer:
    """What ``planner.solvers.routing.ils`` asks of a valuer, for one route of a team: new
    trackers start from the team's other routes (``base``, a scorer without this route)."""

    additive = False

    def __init__(self, base: RouteScorer, cand: np.ndarray, closed: np.ndarray) -> None:
        self.base, self.cand, self.closed = base, cand, closed

    def new_tracker(self) -> _FocusTracker:
        return _FocusTracker(self.base.copy(), self.cand, self.closed, set())


@dataclass
class _Team:
    """The search's view of a team: each rover's residual and candidates' team nodes, the
    keep-out cells, and the current routes (local candidates) with one team scorer."""

    team: TeamInstance
    residuals: list[Residual]
    team_cand: list[np.ndarray]  # per rover (m_r,) team node of each local candidate
    start_closed: list[np.ndarray]  # per rover (m_r,) bool: near a team-mate's start cell
    empty: RouteScorer  # the team scorer with the states' views only
    prize: np.ndarray | None  # (N_team,) node prizes when the team objective is additive
    local_of: list[dict[int, int]] = field(default_factory=list)  # team node -> local cand

    def __post_init__(self) -> None:
        self.local_of = [{int(n): j for j, n in enumerate(tc.tolist())} for tc in self.team_cand]

    def value(self, routes: list[list[int]]) -> float:
        """The team's value of ``routes`` (local candidates per rover)."""
        nodes = {int(self.team_cand[q][j]) for q in range(self.n) for j in routes[q]}
        if self.prize is not None:
            return float(self.empty.total) + float(sum(self.prize[n] for n in sorted(nodes)))
        sc = self.empty.copy()
        if nodes:
            sc.add_many(sorted(nodes))
        return float(sc.total)

    @property
    def n(self) -> int:
        return len(self.residuals)

    def cells(self, r: int, route: list[int]) -> np.ndarray:
        """(division, site) rows of rover ``r``'s route visits."""
        res = self.residuals[r]
        return np.stack([res.div[route], res.site[route]], axis=1) if route else \
            np.zeros((0, 2), dtype=np.int64)

    def closed_for(self, r: int, routes: list[list[int]]) -> np.ndarray:
        """(m_r,) bool: rover ``r``'s candidates in a cell near a team-mate's (start or visit)."""
        res = self.residuals[r]
        closed = self.start_closed[r].copy()
        close = self.team.close_sites
        if close is None:
            return closed
        for q in range(self.n):
            if q == r or not routes[q]:
                continue
            cells = self.cells(q, routes[q])
            for d, s in cells.tolist():
                closed |= (res.div == d) & close[s, res.site]
        return closed

    def scorer_of(self, routes: list[list[int]], skip: int = -1) -> RouteScorer:
        sc = self.empty.copy()
        nodes = [int(self.team_cand[q][j]) for q in range(self.n) if q != skip for j in routes[q]]
        if nodes:
            sc.add_many(nodes)
        return sc


def _build(team: TeamInstance, states: list[MissionState | None]) -> _Team:
    residuals = [residual_of(team.rovers[r], states[r]) for r in range(team.n_rovers)]
    team_cand = [team.node_map[r][res.cand] for r, res in enumerate(residuals)]
    start_closed = []
    close = team.close_sites
    starts = [occupancy(team, r, [], states[r])[0] for r in range(team.n_rovers)]
    for r, res in enumerate(residuals):
        closed = np.zeros(res.m, dtype=bool)
        if close is not None:
            for q, (d, s) in enumerate(starts):
                if q != r:
                    closed |= (res.div == d) & close[s, res.site]
        start_closed.append(closed)
    state = team_state(team, states)
    empty = RouteScorer(team.instance, state)
    return _Team(team, residuals, team_cand, start_closed, empty,
                 _additive_prizes(team, team_cand, state))


def _additive_prizes(team: TeamInstance, team_cand: list[np.ndarray],
                     state: MissionState | None) -> np.ndarray | None:
    """Per team node, its prize, when the team's objective is additive over the candidates
    (every patch seen by at most one candidate node, no stereo value at stake, no patch the
    states already cover: ``planner.solvers.routing.values.Valuer``'s test); else ``None``."""
    inst = team.instance
    pool = np.unique(np.concatenate(team_cand)) if team_cand else np.zeros(0, np.int64)
    patches_of = [inst.view_patch[inst.views_of(int(n))] for n in pool]
    allp = np.concatenate(patches_of) if patches_of else np.zeros(0, dtype=np.int64)
    seen = np.zeros(0, dtype=np.int64) if state is None else np.asarray(state.views_patch)
    if not (np.all(np.bincount(allp, minlength=inst.n_patches) <= 1)
            and np.all(inst.score_stereo[allp] == 0) and not np.isin(allp, seen).any()):
        return None
    prize = np.zeros(inst.n_nodes)
    for n, pk in zip(pool.tolist(), patches_of, strict=True):
        prize[n] = float(inst.score_single[np.unique(pk)].sum())
    return prize


@dataclass
class _Solution:
    routes: list[list[int]]  # local candidates per rover
    value: float
    removed: list[int] = field(default_factory=list)  # what the last perturbation removed

    def copy(self) -> _Solution:
        return _Solution([list(r) for r in self.routes], self.value)


def _focus(tm: _Team, sol: _Solution, r: int,
           tabu: Sequence[int] = ()) -> tuple[Route, _FocusValuer | _AdditiveValuer]:
    """Route ``r`` as a single-rover Route whose tracker counts the whole team; ``tabu``
    candidates are closed to it too (the visits a perturbation just removed)."""
    closed = tm.closed_for(r, sol.routes)
    if len(tabu):
        closed[list(tabu)] = True
    valuer: _FocusValuer | _AdditiveValuer
    if tm.prize is not None:
        others = {int(tm.team_cand[q][j]) for q in range(tm.n) if q != r for j in sol.routes[q]}
        taken = np.isin(tm.team_cand[r], np.fromiter(others, dtype=np.int64, count=len(others)))
        prize = np.where(closed | taken, 0.0, tm.prize[tm.team_cand[r]])
        valuer = _AdditiveValuer(prize, float(tm.empty.total)
                                 + float(sum(tm.prize[n] for n in sorted(others))))
    else:
        valuer = _FocusValuer(tm.scorer_of(sol.routes, skip=r), tm.team_cand[r], closed)
    tracker = valuer.new_tracker()
    for j in sol.routes[r]:
        tracker.add(j)
    tl = timeline(tm.residuals[r], sol.routes[r])
    return Route(list(sol.routes[r]), tl, tracker), valuer


def _improve_each(tm: _Team, sol: _Solution, rng: np.random.Generator | None, noise: float,
                  deadline: float, p: RoutingParams, power: float = 2.0) -> _Solution:
    """The single-rover local search on each route in turn, the others fixed."""
    order = list(range(tm.n))
    if rng is not None:
        rng.shuffle(order)
    for r in order:
        if time.monotonic() >= deadline:
            break
        route, _ = _focus(tm, sol, r)
        route = local_search(tm.residuals[r], route, rng, noise, deadline, p, power)
        sol.routes[r] = list(route.nodes)
        sol.value = route.value
    return sol


#: Non-improving ILS iterations between two rounds of moves between routes (relocations).
RELOCATE_EVERY = 5


def _improve_one(tm: _Team, sol: _Solution, r: int, rng: np.random.Generator | None,
                 noise: float, deadline: float, p: RoutingParams, power: float = 2.0,
                 tabu: Sequence[int] = ()) -> _Solution:
    """The single-rover local search on route ``r``, the others fixed, ``tabu`` closed."""
    route, _ = _focus(tm, sol, r, tabu)
    route = local_search(tm.residuals[r], route, rng, noise, deadline, p, power)
    sol.routes[r] = list(route.nodes)
    sol.value = route.value
    return sol


def _insert_one(tm: _Team, sol: _Solution, r: int, deadline: float) -> _Solution:
    """Insertion only on route ``r`` (what another route's change left free), the others fixed."""
    route, _ = _focus(tm, sol, r)
    route = insert_all(tm.residuals[r], route, None, 0.0, deadline)
    sol.routes[r] = list(route.nodes)
    sol.value = route.value
    return sol


def _relocate(tm: _Team, sol: _Solution, rng: np.random.Generator, deadline: float) -> bool:
    """Move one visit to another route where it fits, if refilling the route it left then
    raises the team's value; first improvement, in random order. True if a move was taken."""
    pairs = [(a, b) for a in range(tm.n) for b in range(tm.n) if a != b and sol.routes[a]]
    rng.shuffle(pairs)
    for a, b in pairs:
        res_a, res_b = tm.residuals[a], tm.residuals[b]
        order = rng.permutation(len(sol.routes[a]))
        closed_b = tm.closed_for(b, [[] if q == a else sol.routes[q] for q in range(tm.n)])
        tl_b = timeline(res_b, sol.routes[b])
        for i in order.tolist():
            if time.monotonic() >= deadline:
                return False
            node = int(tm.team_cand[a][sol.routes[a][i]])
            jb = tm.local_of[b].get(node)
            if jb is None or closed_b[jb] or jb in sol.routes[b]:
                continue
            # a's other visits in that division near the node would now conflict with b
            rest_a = sol.routes[a][:i] + sol.routes[a][i + 1:]
            cells_a = tm.cells(a, rest_a)
            close = tm.team.close_sites
            if close is not None and cells_a.size and np.any(
                    (cells_a[:, 0] == res_b.div[jb]) & close[cells_a[:, 1], res_b.site[jb]]):
                continue
            ok, shift = insertions(res_b, tl_b, np.array([jb]))
            if not ok.any():
                continue
            pos = int(np.argmin(np.where(ok[:, 0], shift[:, 0], np.inf)))
            new_b = sol.routes[b][:pos] + [jb] + sol.routes[b][pos:]
            if not timeline(res_b, new_b).feasible or not timeline(res_a, rest_a).feasible:
                continue
            trial = sol.copy()
            trial.routes[a], trial.routes[b] = rest_a, new_b
            route, _ = _focus(tm, trial, a)
            route = insert_all(res_a, route, None, 0.0, deadline)
            if route.value > sol.value + 1e-9:
                trial.routes[a] = list(route.nodes)
                sol.routes, sol.value = trial.routes, route.value
                return True
    return False


def _shake(tm: _Team, sol: _Solution, s: int, r0: int, only: int = -1) -> _Solution:
    """Remove ``s`` consecutive visits of every route (or route ``only``) from position
    ``r0`` (cyclically); ``removed`` of the result lists route ``only``'s removed visits."""
    out = sol.copy()
    removed: list[int] = []
    for r in range(tm.n):
        if only >= 0 and r != only:
            continue
        nodes = out.routes[r]
        n = len(nodes)
        if n == 0:
            continue
        drop = {(r0 + i) % n for i in range(min(s, n))}
        if r == only:
            removed = [j for i, j in enumerate(nodes) if i in drop]
        out.routes[r] = repair(tm.residuals[r], [j for i, j in enumerate(nodes) if i not in drop])
    out.value = tm.value(out.routes)
    out.removed = removed
    return out


def _keep_out_repair(tm: _Team, routes: list[list[int]]) -> list[list[int]]:
    """Drop visits until no two rovers' visits conflict (later rovers give way)."""
    routes = [list(r) for r in routes]
    for r in range(tm.n):
        while True:
            closed = tm.closed_for(r, [routes[q] if q < r else [] for q in range(tm.n)])
            bad = [j for j in routes[r] if closed[j]]
            if not bad:
                break
            routes[r] = repair(tm.residuals[r], [j for j in routes[r] if not closed[j]])
    return routes


def _ortools_stage(tm: _Team, best: _Solution, p: RoutingParams, t_start: float,
                   time_limit_s: float, info: dict, report) -> _Solution:
    from planner.team.ortools_team import team_ortools_round

    rounds = 0
    pool = np.unique(np.concatenate(tm.team_cand)) if tm.n else np.zeros(0, dtype=np.int64)
    if not (p.ortools_fraction > 0 and p.ortools_rounds > 0 and pool.size):
        info["ortools_rounds"] = 0
        return best
    scale = scale_for(tm.team.rovers[0])
    pos_of = {int(n): i for i, n in enumerate(pool.tolist())}
    inst = tm.team.instance
    close = tm.team.close_sites
    pairs = []
    if close is not None:
        div, site = inst.node_division[pool], inst.node_site[pool]
        for k in np.unique(div).tolist():
            idx = np.flatnonzero(div == k)
            cc = close[np.ix_(site[idx], site[idx])]
            a, b = np.nonzero(np.triu(cc, 1))
            pairs += list(zip(idx[a].tolist(), idx[b].tolist(), strict=True))
    close_pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    closed = []
    for r in range(tm.n):
        mask = np.ones(pool.size, dtype=bool)  # not a candidate of r: closed
        p_r = np.array([pos_of[int(n)] for n in tm.team_cand[r].tolist()], dtype=np.int64)
        mask[p_r] = tm.start_closed[r]
        closed.append(mask)
    cur = best.copy()
    for k, round_s in round_budgets_s(p, t_start, time_limit_s):
        rounds = k  # the rounds begun, for info
        scorer = tm.scorer_of(cur.routes)
        in_route = {int(tm.team_cand[r][j]) for r in range(tm.n) for j in cur.routes[r]}
        prizes = np.asarray(scorer.gains(pool), dtype=float)
        for n in in_route:
            prizes[pos_of[n]] = scorer.loss(n)
        warm = [[int(tm.team_cand[r][j]) for j in cur.routes[r]] for r in range(tm.n)]
        got = team_ortools_round(tm.residuals, tm.team_cand, pool, np.maximum(prizes, 0.0),
                                 close_pairs, closed, warm, scale, round_s,
                                 p.ortools_solution_limit)
        if got is None:
            break
        routes = []
        for r in range(tm.n):
            local = [tm.local_of[r][n] for n in got[r] if n in tm.local_of[r]]
            routes.append(repair(tm.residuals[r], local))
        routes = _keep_out_repair(tm, routes)
        new = _Solution(routes, tm.value(routes))
        same = new.routes == cur.routes
        cur = new
        if cur.value > best.value + 1e-9:
            best = cur.copy()
            report(best.value)
        if same:
            break
    info["ortools_rounds"] = rounds
    info["ortools_value"] = cur.value
    return best


#: Non-improving ILS iterations after which an additive team objective (TOPTW) goes back to
#: the best solution; it is never rebuilt from nothing. On TOPTW it did no worse than the
#: single-rover rule (every 30, best and rebuild in turn) or other restart periods, within
#: one run's noise (docs/results/toptw.md, "The Python team ILS's rules").
ADDITIVE_RESTART_AFTER = 15


def team_ils(tm: _Team, start: _Solution, p: RoutingParams, rng: np.random.Generator,
             deadline: float, report, bound: float) -> tuple[_Solution, int, int]:
    """The team ILS (module docstring) from ``start``; the best solution, the iterations run
    and the relocations taken."""
    best = start.copy()
    cur = start.copy()
    s, r0, since_best, it, moved = 1, 0, 0, 0, 0
    # additive (TOPTW): back to the best more often, never rebuilt from nothing (see
    # ADDITIVE_RESTART_AFTER); OPTWIND: the single-rover rule, best and rebuild in turn
    restart_after = ADDITIVE_RESTART_AFTER if tm.prize is not None else p.ils_restart_after
    while time.monotonic() < deadline and best.value < bound - 1e-9:
        if p.ils_iterations and it >= p.ils_iterations:
            break
        it += 1
        before = cur
        power = float(rng.choice(p.powers))
        noise = p.noise * float(rng.random())
        r = int(rng.integers(tm.n))
        cur = _shake(tm, cur, s, r0, only=r)
        # OPTWIND: the visits just removed may not come straight back into their route (they
        # may go to another); TOPTW (additive prizes): they may (see the module docstring)
        cur = _improve_one(tm, cur, r, rng, noise, deadline, p, power,
                           cur.removed if tm.prize is None else ())
        for q in range(tm.n):
            if q != r:
                cur = _insert_one(tm, cur, q, deadline)
        do_relocate = since_best % RELOCATE_EVERY == RELOCATE_EVERY - 1
        for _ in range(tm.n if do_relocate else 0):  # moves between routes, then a search
            if not (tm.n > 1 and _relocate(tm, cur, rng, deadline)):
                break
            moved += 1
            cur = _improve_each(tm, cur, None, 0.0, deadline, p)
        if cur.value > best.value + 1e-9:
            best = cur.copy()
            s, since_best = 1, 0
            report(best.value)
        else:
            s += 1
            since_best += 1
            if cur.value < before.value - p.accept_drop * max(best.value, 1e-9):
                cur = before
        n = max(max((len(x) for x in cur.routes), default=1), 1)
        r0 = (r0 + s) % n
        if s > max(n // 2, 1):
            s = 1
        if since_best and since_best % restart_after == 0:
            if tm.prize is not None or (since_best // restart_after) % 2 == 1:
                cur = best.copy()
            else:  # rebuild from nothing, seeded at random, so the search can move elsewhere
                cur = _Solution([[] for _ in range(tm.n)], float(tm.empty.total))
                for r in range(tm.n):
                    route, _ = _focus(tm, cur, r)
                    route = seed_route(tm.residuals[r], route, rng, p.seed_nodes)
                    cur.routes[r], cur.value = list(route.nodes), route.value
                cur = _improve_each(tm, cur, rng, 0.0, deadline, p)
            s, r0 = 1, int(rng.integers(0, n))
    return best, it, moved


@dataclass
class TeamRoutingSolver:
    """Team routing: OR-Tools with one vehicle per rover, then the ILS across routes."""

    params: RoutingParams = field(default_factory=lambda: RoutingParams(ortools_fraction=0.1))
    name: str = "routing"
    compiled: bool = True  # a plain TOPTW goes to the compiled ILS (planner.team.toptw)
    pack: bool = True  # and there packs the routes it has seen (planner.team.route_pool)

    def solve(self, team: TeamInstance, *, states: Sequence[MissionState | None] | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Sequence[Plan | Sequence[int]] | None = None) -> tuple[Plan, ...]:
        """One plan per rover within ``time_limit_s``; ``info`` of the first plan holds the
        stages' values, the ILS iterations and the relocations between routes."""
        reporter = Reporter(on_progress, time_limit_s)
        t_start = time.monotonic()
        deadline = t_start + time_limit_s
        # the team's insertions are priced by time alone (RoutingParams.dist_weight is the
        # single rover's: tuned on scale r3_7m, docs/results/scale.md, never on a team)
        p = replace(self.params, dist_weight=0.0)
        states = rover_states(team, states)
        tm = _build(team, states)
        rng = np.random.default_rng(seed)
        info: dict = {"candidates": [res.m for res in tm.residuals]}

        def report(value: float) -> None:
            reporter.report(value)

        greedy = team_greedy_routes(team, states)
        routes = [[tm.local_of[r][int(team.node_map[r][n])] for n in route
                   if int(team.node_map[r][n]) in tm.local_of[r]] for r, route in enumerate(greedy)]
        best = _Solution(routes, tm.value(routes))
        best = _improve_each(tm, best, None, 0.0, deadline, p)
        info["greedy_value"] = best.value
        if warm_start is not None:
            warm = []
            for r, w in enumerate(warm_start):
                nodes = w.nodes if isinstance(w, Plan) else [int(n) for n in w]
                local = [tm.local_of[r][int(team.node_map[r][n])] for n in nodes
                         if 0 <= n < team.rovers[r].n_nodes
                         and int(team.node_map[r][n]) in tm.local_of[r]]
                warm.append(repair(tm.residuals[r], local))
            warm = _keep_out_repair(tm, warm)
            start = _improve_each(tm, _Solution(warm, tm.value(warm)), None,
                                  0.0, deadline, p)
            info["warm_value"] = start.value
            if start.value > best.value + 1e-9:
                best = start
        report(best.value)
        all_nodes = np.unique(np.concatenate(tm.team_cand)) if tm.n else np.zeros(0, np.int64)
        bound_sc = tm.empty.copy()
        bound_sc.add_many(all_nodes)
        bound = float(bound_sc.total)
        info["upper_bound"] = bound
        best = _ortools_stage(tm, best, p, t_start, time_limit_s, info, report)
        if self.compiled and toptw.applies(tm.residuals, tm.team_cand, tm.prize,
                                           tm.team.close_sites is not None):
            best, iters, packs = _compiled_ils(tm, best, p, seed, deadline, report, bound,
                                               self.pack)
            info.update(ils_iterations=iters, compiled=True, packings_taken=packs)
        else:
            best, iters, moved = team_ils(tm, best, p, rng, deadline, report, bound)
            info.update(ils_iterations=iters, relocations=moved)
        return _finish(tm, states, best, self.name, time.monotonic() - t_start, info)


def _compiled_ils(tm: _Team, start: _Solution, p: RoutingParams, seed: int, deadline: float,
                  report, bound: float, pack: bool = True) -> tuple[_Solution, int, int]:
    """The ILS of a plain TOPTW in compiled kernels (:mod:`planner.team.toptw`) from
    ``start``: the best solution, the iterations run and how many times the pool's packing
    beat the search's best."""
    assert tm.prize is not None
    offset = float(tm.empty.total)
    search = toptw.ToptwSearch(tm.residuals[0], tm.prize[tm.team_cand[0]], tm.n, p, seed,
                               pack=pack)
    routes, iters = search.run([list(r) for r in start.routes], deadline,
                               lambda v: report(offset + v), bound - offset)
    sol = _Solution(routes, tm.value(routes))
    return (sol if sol.value >= start.value - 1e-9 else start), iters, search.packs


def _finish(tm: _Team, states: list[MissionState | None], sol: _Solution, solver: str,
            elapsed_s: float, info: dict) -> tuple[Plan, ...]:
    """Each route timed by ``schedule``, the whole verified by the team checker."""
    plans = []
    for r, route in enumerate(sol.routes):
        nodes = [int(tm.residuals[r].cand[j]) for j in route]
        plan = schedule(tm.team.rovers[r], nodes, states[r])
        if plan is None:
            raise InvalidPlanError(f"team solver {solver!r}: rover {tm.team.rover_ids[r]!r}'s "
                                   f"route {nodes} is refused by planner.feasibility.schedule")
        plans.append(Plan(visits=plan.visits, solver=solver, solve_time_s=elapsed_s,
                          info=info if r == 0 else {}))
    problems = check_team(tm.team, plans, states)
    if problems:
        raise InvalidPlanError(f"team solver {solver!r} returned invalid plans: "
                               + "; ".join(problems))
    return tuple(plans)

