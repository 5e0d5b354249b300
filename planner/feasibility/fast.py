"""The fast time line of a search: one route's schedule with slack, and vectorised insertions.

The same rules as :func:`planner.feasibility.reference.schedule` (departures, windows, caps,
the return leg; all from :mod:`planner.feasibility.rules`, with its one tolerance), computed
so that a local search can ask "does node ``j`` fit into gap ``p``?" for every pair at once:

- :func:`residual_of` compiles the instance as seen from a state: the candidate nodes (local
  index ``j`` is global node ``cand[j]``), the start, the end, and the cap budgets.
- :func:`timeline` is the earliest-start schedule of a route of candidates, with, for each
  gap, the time the rover is ready to leave the site before it and the latest arrival the
  visit after it allows (backward MaxShift, Vansteenwegen et al. 2009, "Iterated local search
  for the team orienteering problem with time windows"; with the departure rule the latest
  arrival, not the wait, is what propagates).
- :func:`insertions` tests and prices inserting each of a set of candidates into each gap.

``tests/planner/feasibility/test_feasibility.py`` property-tests :func:`timeline` against ``schedule`` on random
routes, instances and states (caps exceeded included). The insertion test is exact for the
windows and caps of the legs it changes; the departure of a return leg that would cross a
division boundary is left to the full :func:`timeline`, which a search re-runs on every move
it takes.

The data budget (:mod:`planner.downlink`) is not in :func:`timeline` or :func:`insertions`:
the routing search plans time and distance, and its route is fitted to the budget afterwards
(:mod:`planner.data_fit`). :class:`Tail` (greedy appends, the repair, the exhaustive search)
does carry the downlink queue and refuses an image that would overflow the storage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.downlink import Queue, add_visit
from planner.feasibility.rules import (
    TOLERANCE,
    Start,
    departure_bound_s,
    departure_bounds_s,
    departure_rule_binds,
    departure_s,
    return_leg,
    start_of,
    within,
)
from planner.problem import Instance
from planner.state import MissionState


@dataclass
class Residual:
    """The instance seen from a state: candidate nodes, start, end and remaining budgets.

    Local candidate ``j`` is global node ``cand[j]``. Site index ``L`` (one past the last) is a
    dummy end with zero distance to everything, used when there is no end site.
    """

    inst: Instance
    cand: np.ndarray  # (m,) global node ids
    site: np.ndarray  # (m,) site of each candidate
    open_s: np.ndarray
    close_s: np.ndarray
    service_s: np.ndarray
    div: np.ndarray  # (m,) division
    begin_s: np.ndarray  # (m,) departure bound of each candidate (-inf: none; the rule)
    dist_m: np.ndarray  # (L+1, L+1), dummy end at L
    travel_s: np.ndarray  # (L+1, L+1)
    start_site: int
    t0_s: float
    end_site: int  # real site or L (dummy)
    end_by_s: float
    total_left_m: float  # budget of the total cap (inf = none), never negative
    div_cap_m: np.ndarray  # (K,) budget per division (inf = none), never negative
    has_div_caps: bool
    departures_bind: bool  # rules.departure_rule_binds: else every begin_s is -inf
    lists: dict = field(default_factory=dict)  # the arrays above as lists, for fast loops

    def __post_init__(self) -> None:
        self.lists = {"site": self.site.tolist(), "open": self.open_s.tolist(),
                      "close": self.close_s.tolist(), "service": self.service_s.tolist(),
                      "div": self.div.tolist(), "begin": self.begin_s.tolist(),
                      "travel": self.travel_s.tolist(), "dist": self.dist_m.tolist()}

    @property
    def m(self) -> int:
        return int(self.cand.shape[0])

    @property
    def has_end(self) -> bool:
        return self.end_site < self.inst.n_sites


def _shortest_from(dist_m: np.ndarray, source: int) -> np.ndarray:
    """Shortest path lengths from ``source`` over the complete graph ``dist_m`` (L,) metres."""
    d = dist_m[source].astype(float).copy()
    d[source] = 0.0
    while True:  # Bellman-Ford rounds, vectorised; a handful suffice on near-metric data
        nd = np.minimum(d, np.min(d[:, None] + dist_m, axis=0))
        if np.array_equal(nd, d):
            return d
        d = nd


def residual_of(inst: Instance, state: MissionState | None) -> Residual:
    """Compile ``inst`` from ``state`` (``ValueError`` for a state that does not fit it).

    A node is a candidate if it is new, can be reached from the start by its close and within
    the total budget, and can still get back to the end in time. Shortest paths bound any
    route's legs from below (benchmark distances are truncated, so not quite metric); a
    per-division budget bounds only one leg, never the way to a site, so it filters nothing.
    """
    start = start_of(inst, state)
    s0, t0 = start.site, start.t_s
    l_ = inst.n_sites
    dist = np.zeros((l_ + 1, l_ + 1))
    dist[:l_, :l_] = inst.distance_m
    travel = dist / inst.speed_m_per_s
    end = inst.end_site if inst.end_site >= 0 else l_
    end_by = inst.end_by_s if inst.end_site >= 0 else math.inf
    div_cap = np.array([start.division_budget_m(inst, k) for k in range(inst.n_divisions)],
                       dtype=float)
    total_left = start.total_budget_m(inst)
    n = np.arange(inst.n_nodes)
    site = inst.node_site
    from_start_m = _shortest_from(inst.distance_m, s0)
    arrive = t0 + from_start_m[site] / inst.speed_m_per_s
    begin = np.maximum(arrive, inst.node_open_s)
    ok = np.isfinite(arrive) & (begin <= inst.node_close_s + TOLERANCE)
    ok &= np.array([i not in start.visited for i in n], dtype=bool)
    ok &= from_start_m[site] <= total_left + TOLERANCE
    if inst.end_site >= 0:
        to_end_m = _shortest_from(inst.distance_m.T, inst.end_site)
        ok &= (begin + inst.node_service_s + to_end_m[site] / inst.speed_m_per_s
               <= end_by + TOLERANCE)
    cand = n[ok]
    div = inst.node_division[cand].astype(np.int64)
    return Residual(inst=inst, cand=cand, site=site[cand].astype(np.int64),
                    open_s=inst.node_open_s[cand].astype(float),
                    close_s=inst.node_close_s[cand].astype(float),
                    service_s=inst.node_service_s[cand].astype(float), div=div,
                    begin_s=departure_bounds_s(inst, div), dist_m=dist, travel_s=travel,
                    start_site=s0, t0_s=float(t0), end_site=end, end_by_s=float(end_by),
                    total_left_m=float(total_left), div_cap_m=div_cap,
                    has_div_caps=bool(np.isfinite(div_cap).any()),
                    departures_bind=departure_rule_binds(inst))


@dataclass
class Timeline:
    """Earliest-start schedule of a route plus the arrays the insertion test needs.

    Gap ``p`` in ``0..R`` is the place before route position ``p`` (``R``: before the end).
    """

    route: list[int]
    prev_site: np.ndarray  # (R+1,) site before gap p
    next_site: np.ndarray  # (R+1,) site after gap p (the end site at p = R)
    ready_s: np.ndarray  # (R+1,) when the rover may leave the site before gap p
    arrive_s: np.ndarray  # (R+1,) when it reaches the site after gap p (the end at p = R)
    latest_s: np.ndarray  # (R+1,) latest arrival there that keeps the rest feasible
    next_begin_s: np.ndarray  # (R+1,) departure bound of the leg into the visit after gap p
    next_div: np.ndarray  # (R+1,) division charged with the leg after gap p (-1: none)
    start_s: np.ndarray  # (R,) start of service
    total_m: float
    div_used_m: np.ndarray  # (K,) distance charged to each division by this route
    feasible: bool

    @property
    def end_s(self) -> float:
        """When the route is over: arrival at the end site, or the last departure (open end)."""
        return float(self.arrive_s[-1])


def timeline(res: Residual, route: list[int]) -> Timeline:
    """The time line of ``route`` (local candidate indices) from the residual's start."""
    # pure-Python floats on lists: scalar numpy indexing would be ~10x slower here
    lists = res.lists
    r = len(route)
    site_l, open_l, close_l, svc_l, div_l, begin_l = (
        lists["site"], lists["open"], lists["close"], lists["service"], lists["div"],
        lists["begin"])
    travel, dist = lists["travel"], lists["dist"]
    prev = [res.start_site] + [site_l[j] for j in route]
    ready = [0.0] * (r + 1)
    arrive = [0.0] * (r + 1)
    start = [0.0] * r
    t = res.t0_s
    feasible = True
    per_div: dict[int, float] = {}
    total = 0.0
    tol = TOLERANCE
    caps = res.has_div_caps
    waits = res.departures_bind
    for i, j in enumerate(route):
        ready[i] = t
        sj = site_l[j]
        d = dist[prev[i]][sj]
        a = t
        if waits:  # the departure rule (rules.departure_s), inlined: this loop is hot
            b = begin_l[j]
            if d > tol and t < b:
                a = b
        a += travel[prev[i]][sj]
        arrive[i] = a
        o = open_l[j]
        if a < o:
            a = o
        if a > close_l[j] + TOLERANCE:
            feasible = False
        start[i] = a
        total += d
        if caps:
            dj = div_l[j]
            per_div[dj] = per_div.get(dj, 0.0) + d
        t = a + svc_l[j]
    ready[r] = t
    end = res.end_site
    d_end = dist[prev[r]][end]
    next_div = [div_l[j] for j in route] + [-1]
    if res.has_end and res.inst.n_divisions == 1:  # OPTW: one division, nothing to wait for
        a_end = t + travel[prev[r]][end]
        next_div[r] = 0
        per_div[0] = per_div.get(0, 0.0) + d_end
        if a_end > res.end_by_s + TOLERANCE:
            feasible = False
    elif res.has_end:
        leave, a_end, end_div = return_leg(res.inst, t, d_end)
        if (waits and d_end > TOLERANCE
                and leave < departure_bound_s(res.inst, end_div) - TOLERANCE):
            feasible = False
        next_div[r] = end_div
        per_div[end_div] = per_div.get(end_div, 0.0) + d_end
        if a_end > res.end_by_s + TOLERANCE:
            feasible = False
    else:
        a_end = t  # the dummy end: zero distance
    arrive[r] = a_end
    total += d_end
    if total > res.total_left_m + TOLERANCE:  # rules.within, inlined
        feasible = False
    div_used = np.zeros(res.inst.n_divisions)
    if res.has_div_caps:
        for k_, v in per_div.items():
            div_used[k_] = v
        if np.any(div_used > res.div_cap_m + TOLERANCE):
            feasible = False
    # backward: the latest arrival at each visit that keeps every later one in its window
    latest = [0.0] * (r + 1)
    ls = res.end_by_s  # inf for the open end
    latest[r] = ls
    for i in range(r - 1, -1, -1):
        j = route[i]
        ls -= travel[prev[i + 1]][prev[i + 2] if i + 1 < r else end] + svc_l[j]
        c = close_l[j]
        if c < ls:
            ls = c
        latest[i] = ls
    prev_a = np.array(prev, dtype=np.int64)
    next_a = np.empty(r + 1, dtype=np.int64)
    next_a[:r] = prev_a[1:]
    next_a[r] = end
    next_begin = np.array([begin_l[j] for j in route] + [0.0])
    return Timeline(route=list(route), prev_site=prev_a, next_site=next_a,
                    ready_s=np.array(ready), arrive_s=np.array(arrive),
                    latest_s=np.array(latest), next_begin_s=next_begin,
                    next_div=np.array(next_div, dtype=np.int64), start_s=np.array(start),
                    total_m=total, div_used_m=div_used, feasible=feasible)


def fits(res: Residual, tl: Timeline, before: np.ndarray | None, after: np.ndarray | None,
         js: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times of putting each of ``js`` between the site before gap ``before[g]`` and the visit
    after gap ``after[g]`` (an insertion: ``before == after``, ``None`` for every gap; a swap:
    ``after = before + 1``).

    Returns
    -------
    ok : (G, J) bool
        Its window holds and the visit after it can still be reached by its latest arrival.
    start_s : (G, J) float
        Its start of service.
    arrive_next_s : (G, J) float
        The new arrival at the visit (or end) after it.
    """
    travel, dist = res.travel_s, res.dist_m

    def at(a: np.ndarray, gaps: np.ndarray | None) -> np.ndarray:
        return a if gaps is None else a[gaps]

    ps, ns = at(tl.prev_site, before)[:, None], at(tl.next_site, after)[:, None]
    sj = res.site[js][None, :]
    ready = at(tl.ready_s, before)[:, None]
    begin = res.begin_s[js][None, :]
    if res.departures_bind:
        leave = np.where((dist[ps, sj] > TOLERANCE) & (ready < begin), begin, ready)
    else:
        leave = ready
    st = np.maximum(leave + travel[ps, sj], res.open_s[js][None, :])
    ok = st <= res.close_s[js][None, :] + TOLERANCE
    done = st + res.service_s[js][None, :]
    if res.departures_bind:
        nb = at(tl.next_begin_s, after)[:, None]
        done = np.where((dist[sj, ns] > TOLERANCE) & (done < nb), nb, done)
    arrive_next = done + travel[sj, ns]
    ok &= arrive_next <= at(tl.latest_s, after)[:, None] + TOLERANCE
    return ok, st, arrive_next


def insertions(res: Residual, tl: Timeline, js: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feasibility and time shift of inserting each of ``js`` into each gap of ``tl``.

    The same tests as :func:`fits` for every gap, written out so that each (gap, node) array
    is gathered once (this is the search's innermost call), plus the distance budgets.

    Returns
    -------
    ok : (R+1, J) bool
        Windows, the latest arrivals after it, and the distance budgets all hold.
    shift_s : (R+1, J) float
        The time the insertion adds at the gap (its wait, drive and imaging, less the leg it
        replaces): the denominator of the insertion ratio.
    """
    travel = res.travel_s
    ps, ns = tl.prev_site[:, None], tl.next_site[:, None]
    sj = res.site[js][None, :]
    ready = tl.ready_s[:, None]
    t_in, t_out = travel[ps, sj], travel[sj, ns]
    several = res.departures_bind  # else no departure waits for its division
    needs_dist = several or math.isfinite(res.total_left_m) or res.has_div_caps
    if needs_dist:
        dist = res.dist_m
        d_in, d_out = dist[ps, sj], dist[sj, ns]
    if several:
        begin = res.begin_s[js][None, :]
        leave = np.where((d_in > TOLERANCE) & (ready < begin), begin, ready)
    else:
        leave = ready
    st = np.maximum(leave + t_in, res.open_s[js][None, :])
    ok = st <= res.close_s[js][None, :] + TOLERANCE
    done = st + res.service_s[js][None, :]
    # the time the visit adds before the next leg could leave: its own wait, drive and
    # imaging, less the leg it replaces. Not the change in the next visit's arrival: that
    # nets out a wait for the next leg's division and so prices visits inserted before a
    # division boundary as nearly free; on lacus_mortis (25 ILS iterations, 4 seeds) that
    # measure found 552.5 three times where this one finds 556-558, as before the move
    # (tests/planner/solvers/routing/test_routing.py::test_counted_search_quality_on_the_reference_scenario)
    shift = done + t_out - (ready + travel[ps, ns])
    if several:
        nb = tl.next_begin_s[:, None]
        done = np.where((d_out > TOLERANCE) & (done < nb), nb, done)
    ok &= done + t_out <= tl.latest_s[:, None] + TOLERANCE
    if math.isfinite(res.total_left_m) or res.has_div_caps:
        d_delta_next = d_out - dist[ps, ns]
        if math.isfinite(res.total_left_m):
            ok &= tl.total_m + d_in + d_delta_next <= res.total_left_m + TOLERANCE
        if res.has_div_caps:
            dj = res.div[js][None, :]
            dn = tl.next_div[:, None]
            same = dj == dn
            cap = res.div_cap_m
            used = tl.div_used_m
            ok &= used[dj] + d_in + np.where(same, d_delta_next, 0.0) <= cap[dj] + TOLERANCE
            has_next = dn >= 0
            dn_c = np.where(has_next, dn, 0)
            ok &= ~has_next | (used[dn_c] + d_delta_next + np.where(same, d_in, 0.0)
                               <= cap[dn_c] + TOLERANCE)
    return ok, shift


@dataclass(frozen=True)
class Tail:
    """The end of a time line: where and when the rover is ready, and what it has driven.

    Appending is O(1): the rules of ``schedule`` for one more visit (the return leg, if the
    instance has an end site, is left to ``schedule``).
    """

    start: Start
    site: int
    ready_s: float
    driven_m: float
    driven_div: tuple[tuple[int, float], ...]
    queue: Queue | None = None  # the downlink queue, with a data budget (planner.downlink)

    @staticmethod
    def begin(instance: Instance, state: MissionState | None) -> Tail:
        s = start_of(instance, state)
        queue = (Queue(s.t_s, float(state.stored_B) if state is not None else 0.0)
                 if instance.has_data_budget else None)
        return Tail(s, s.site, s.t_s, 0.0, (), queue)

    def append(self, instance: Instance, n: int) -> Tail | None:
        """The tail after visiting node ``n`` next, or ``None`` if that breaks a rule."""
        site = int(instance.node_site[n])
        leg = float(instance.distance_m[self.site, site])
        d = int(instance.node_division[n])
        leave = departure_s(self.ready_s, leg, departure_bound_s(instance, d))
        begin = max(leave + leg / instance.speed_m_per_s, float(instance.node_open_s[n]))
        if not begin <= instance.node_close_s[n] + TOLERANCE:
            return None
        driven = self.driven_m + leg
        per = dict(self.driven_div)
        per[d] = per.get(d, 0.0) + leg
        if not (within(driven, self.start.total_budget_m(instance))
                and within(per[d], self.start.division_budget_m(instance, d))):
            return None
        queue = self.queue
        if queue is not None:
            queue = add_visit(instance, queue, n, begin)
            if queue is None:
                return None
        return Tail(self.start, site, begin + float(instance.node_service_s[n]), driven,
                    tuple(per.items()), queue)
