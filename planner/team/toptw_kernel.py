"""Compiled moves of the pure TOPTW: identical vehicles, additive prizes, windows on the start.

The team ILS (:mod:`planner.team.routing`) spends most of its time in Python and numpy calls
of a few microseconds each, so it runs few iterations in a time limit (docs/results/toptw.md,
"The Python team ILS's rules").
Where a team's problem is the plain team orienteering problem with time windows (every
vehicle alike: one start, one end, one speed, one division, no distance caps and no departure
rule; additive prizes; no keep-out; :func:`planner.team.toptw.applies` decides) this module
runs the whole iterated local search compiled by numba, after Vansteenwegen et al. 2009
("Iterated local search for the team orienteering problem with time windows") with the moves
of Gunawan et al. 2017 (SAILS, "Well-tuned algorithms for the team orienteering problem with
time windows") that free time:

- the schedule of a route with, per position, its wait and ``MaxShift`` (how much later its
  service may start without breaking a later window or the end time) so that inserting node
  ``j`` into gap ``p`` is an O(1) test (:func:`insert_ok`);
- insertion by the ratio ``prize**power / shift`` over every route and gap (:func:`insert_all`);
- replace: drop a visit so that a more valuable unvisited node fits in that route
  (:func:`replace_one`);
- travel-saving moves that keep the visited set (relocate a visit, exchange two visits
  between routes, exchange route tails, 2-opt*), taken when they shorten the total travel and
  followed by insertion into the time they free (:func:`save_travel`);
- the perturbation: ``S`` consecutive visits removed from position ``R`` of every route (or
  of one, drawn at random), then insertion again.

Positions of route ``k``: 0 is the start, ``1..n`` the visits ``rt[k, :n]``, ``n + 1`` the
end. The schedule follows :func:`planner.feasibility.schedule` for such a route (leave when
the previous imaging ends, ``start = max(arrive, open)``, ``start <= close + TOLERANCE``, the
end reached by ``end_by + TOLERANCE``); ``tests/planner/team/test_team_toptw.py`` property-tests it against
``schedule``, and every route the search returns is re-timed by ``schedule`` and the plans
verified by the team checker (:func:`planner.team.routing._finish`).
"""

from __future__ import annotations

import numba
import numpy as np

from planner.feasibility.rules import TOLERANCE

TOL = TOLERANCE
_EPS = 1e-9

# The arrays of one solution the kernels share: rt (K, n) int64 visits per route, ln (K,)
# route lengths, where (n,) route of each node (-1: unvisited, -2: refused by this insertion
# round), dep / wait / start / mshift (K, n + 2) the schedule of each route's positions.
# ``d``, passed to every kernel: (site (n,), open (n,), close (n,), service (n,), prize (n,),
# travel (L+1, L+1) s, start site, t0 s, end site, end_by s).


@numba.njit(cache=True, nogil=True)
def _site(rt, ln, k, p, site, s0, end):
    if p == 0:
        return s0
    if p == ln[k] + 1:
        return end
    return site[rt[k, p - 1]]


@numba.njit(cache=True, nogil=True)
def forward(nodes, n, site, open_s, close_s, svc, travel, s0, t0, end, end_by,
            dep, wait, start, mshift):
    """Schedule ``nodes[:n]``: departure, wait, start and MaxShift per position (0..n+1).

    Returns whether every window and the end time hold (with ``TOLERANCE``).
    """
    ok = True
    dep[0] = t0
    wait[0] = 0.0
    start[0] = t0
    prev = s0
    for p in range(1, n + 1):
        j = nodes[p - 1]
        sj = site[j]
        a = dep[p - 1] + travel[prev, sj]
        st = a if a > open_s[j] else open_s[j]
        if st > close_s[j] + TOL:
            ok = False
        wait[p] = st - a
        start[p] = st
        dep[p] = st + svc[j]
        prev = sj
    a = dep[n] + travel[prev, end]
    start[n + 1] = a
    wait[n + 1] = 0.0
    dep[n + 1] = a
    if a > end_by + TOL:
        ok = False
    mshift[n + 1] = end_by - a
    for p in range(n, 0, -1):
        j = nodes[p - 1]
        m1 = close_s[j] - start[p]
        m2 = wait[p + 1] + mshift[p + 1]
        mshift[p] = m1 if m1 < m2 else m2
    mshift[0] = wait[1] + mshift[1]
    return ok


@numba.njit(cache=True, nogil=True)
def route_travel(nodes, n, site, travel, s0, end):
    """Total travel time of ``nodes[:n]`` from the start to the end."""
    prev = s0
    t = 0.0
    for p in range(n):
        s = site[nodes[p]]
        t += travel[prev, s]
        prev = s
    return t + travel[prev, end]


@numba.njit(cache=True, nogil=True)
def insert_ok(j, ps, ns, dep_p, wait_n, mshift_n, site, open_s, close_s, svc, travel):
    """(fits, shift) of node ``j`` between a site ``ps`` left at ``dep_p`` and the position
    after it (site ``ns``, its wait and MaxShift)."""
    sj = site[j]
    a = dep_p + travel[ps, sj]
    st = a if a > open_s[j] else open_s[j]
    if st > close_s[j] + TOL:
        return False, 0.0
    shift = travel[ps, sj] + (st - a) + svc[j] + travel[sj, ns] - travel[ps, ns]
    return shift <= wait_n + mshift_n + TOL, shift


@numba.njit(cache=True, nogil=True)
def _splice(out, rt, head, head_len, tail, tail_from, tail_len):
    """``out[:n]`` = route ``head``'s first ``head_len`` visits, then route ``tail``'s from
    ``tail_from`` to its end (``tail_len`` visits in all); returns ``n`` (2-opt*'s halves)."""
    n = 0
    for q in range(head_len):
        out[n] = rt[head, q]
        n += 1
    for q in range(tail_from, tail_len):
        out[n] = rt[tail, q]
        n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _refresh(k, rt, ln, dep, wait, start, mshift, d):
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    return forward(rt[k], ln[k], site, open_s, close_s, svc, travel, s0, t0, end, end_by,
                   dep[k], wait[k], start[k], mshift[k])


@numba.njit(cache=True, nogil=True)
def _insert_at(k, p, j, rt, ln, where):
    for q in range(ln[k], p, -1):
        rt[k, q] = rt[k, q - 1]
    rt[k, p] = j
    ln[k] += 1
    where[j] = k


@numba.njit(cache=True, nogil=True)
def _remove_at(k, p, rt, ln, where):
    j = rt[k, p]
    for q in range(p, ln[k] - 1):
        rt[k, q] = rt[k, q + 1]
    ln[k] -= 1
    where[j] = -1
    return j


@numba.njit(cache=True, nogil=True)
def _repair(k, rt, ln, where, dep, wait, start, mshift, d):
    """Drop visits of route ``k`` until it is feasible (removals can break truncated,
    non-metric distances), the first late visit first; returns the prize lost."""
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    lost = 0.0
    while not _refresh(k, rt, ln, dep, wait, start, mshift, d):
        bad = ln[k] - 1
        for p in range(ln[k]):
            if start[k, p + 1] > close_s[rt[k, p]] + TOL:
                bad = p
                break
        lost += prize[_remove_at(k, bad, rt, ln, where)]
    return lost


@numba.njit(cache=True, nogil=True)
def _best_gap(k, j, num, rt, ln, dep, wait, mshift, d, noise):
    """The best ratio ``num / shift`` of node ``j`` over the gaps of route ``k`` (-1: none
    fits) and its gap."""
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    best, bp = -1.0, -1
    for p in range(ln[k] + 1):
        if dep[k, p] > close_s[j] + TOL:
            break  # departures only grow along a route: no later gap reaches j in time
        ps = s0 if p == 0 else site[rt[k, p - 1]]
        ns = end if p == ln[k] else site[rt[k, p]]
        ok, shift = insert_ok(j, ps, ns, dep[k, p], wait[k, p + 1], mshift[k, p + 1], site,
                              open_s, close_s, svc, travel)
        if ok:
            r = num / ((shift if shift > 0.0 else 0.0) + 1e-3)
            if r > best:
                best, bp = r, p
    if bp >= 0 and noise > 0.0:
        best *= 1.0 + noise * np.random.random()
    return best, bp


@numba.njit(cache=True, nogil=True)
def insert_all(rt, ln, where, dep, wait, start, mshift, d, power, noise):
    """Insert by the best ``prize**power / shift`` (jittered by ``noise``) over every route
    and gap until nothing fits; returns the prize added.

    The best gap of each (route, node) is kept, and after an insertion only the changed
    route's are recomputed (a route's gaps do not depend on the others), only for the nodes
    that fitted it before.
    """
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    n = site.shape[0]
    kk = rt.shape[0]
    added = 0.0
    rat = np.full((kk, n), -1.0)
    gap = np.full((kk, n), -1, dtype=np.int64)
    num = np.zeros(n)
    for j in range(n):
        if where[j] == -1 and prize[j] > 0.0:
            num[j] = prize[j] ** power
            for k in range(kk):
                rat[k, j], gap[k, j] = _best_gap(k, j, num[j], rt, ln, dep, wait, mshift, d,
                                                 noise)
    while True:
        best, bj, bk = -1.0, -1, -1
        for k in range(kk):
            for j in range(n):
                if rat[k, j] > best:
                    best, bj, bk = rat[k, j], j, k
        if bj < 0:
            return added
        bp = gap[bk, bj]
        for k in range(kk):
            rat[k, bj] = -1.0
        _insert_at(bk, bp, bj, rt, ln, where)
        if _refresh(bk, rt, ln, dep, wait, start, mshift, d):
            added += prize[bj]
        else:  # rounding at a boundary: undo, and never try it again this round
            _remove_at(bk, bp, rt, ln, where)
            _refresh(bk, rt, ln, dep, wait, start, mshift, d)
            where[bj] = -2
        for j in range(n):
            # an insertion only delays the visits after it and takes slack from those before
            # (on metric travel times): a node that fitted nowhere in route bk still does not
            if where[j] == -1 and rat[bk, j] >= 0.0:
                rat[bk, j], gap[bk, j] = _best_gap(bk, j, num[j], rt, ln, dep, wait, mshift,
                                                   d, noise)
    return added


@numba.njit(cache=True, nogil=True)
def _clear_refused(where):
    for j in range(where.shape[0]):
        if where[j] == -2:
            where[j] = -1


#: Gaps on either side of a dropped visit where the replace move tries the new node.
REACH = 2


@numba.njit(cache=True, nogil=True)
def replace_one(rt, ln, where, dep, wait, start, mshift, d, order, tmp_nodes, tdep, twait,
                tstart, tmshift):
    """Drop one visit so that a more valuable unvisited node fits into that route: first the
    exchange in place (O(1) per pair), else the visit dropped and the node inserted at a gap
    within :data:`REACH` of it; first improvement over the visits (routes and visits from a random place), for each
    the most valuable node that fits (``order``: nodes by decreasing prize). Returns the
    prize gained (0: none)."""
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    kk = rt.shape[0]
    total = 0
    for k in range(kk):
        total += ln[k]
    if total == 0:
        return 0.0
    top = -1.0  # the most valuable unvisited prize: a visit worth as much is never replaced
    for q in range(order.shape[0]):
        if where[order[q]] < 0:
            top = prize[order[q]]
            break
    first = np.random.randint(total)
    for pass_ in range(2):
        for t in range(total):
            flat = (first + t) % total
            k = 0
            while flat >= ln[k]:
                flat -= ln[k]
                k += 1
            i = flat
            out = rt[k, i]
            if prize[out] + _EPS >= top:
                continue
            ps = _site(rt, ln, k, i, site, s0, end)
            ns = _site(rt, ln, k, i + 2, site, s0, end)
            c = 0
            if pass_ == 1:
                for q in range(ln[k]):
                    if q != i:
                        tmp_nodes[c] = rt[k, q]
                        c += 1
                if not forward(tmp_nodes, c, site, open_s, close_s, svc, travel, s0, t0, end,
                               end_by, tdep, twait, tstart, tmshift):
                    continue
            for q in range(order.shape[0]):
                j = order[q]
                if prize[j] <= prize[out] + _EPS:
                    break
                if where[j] >= 0:
                    continue
                bp = -1
                if pass_ == 0:
                    if _swap_ok(j, ps, ns, dep[k, i], start[k, i + 2] - wait[k, i + 2],
                                wait[k, i + 2], mshift[k, i + 2], d):
                        bp = i
                else:  # the gaps next to the dropped visit: where its time is freed
                    for p in range(max(i - REACH, 0), min(i + REACH, c) + 1):
                        if tdep[p] > close_s[j] + TOL:
                            break
                        pp = s0 if p == 0 else site[tmp_nodes[p - 1]]
                        nn = end if p == c else site[tmp_nodes[p]]
                        ok, _ = insert_ok(j, pp, nn, tdep[p], twait[p + 1], tmshift[p + 1],
                                          site, open_s, close_s, svc, travel)
                        if ok:
                            bp = p
                            break
                if bp < 0:
                    continue
                _remove_at(k, i, rt, ln, where)
                _insert_at(k, bp, j, rt, ln, where)
                if _refresh(k, rt, ln, dep, wait, start, mshift, d):
                    return prize[j] - prize[out]
                _remove_at(k, bp, rt, ln, where)  # rounding: undo
                _insert_at(k, i, out, rt, ln, where)
                _refresh(k, rt, ln, dep, wait, start, mshift, d)
                if pass_ == 1:
                    forward(tmp_nodes, c, site, open_s, close_s, svc, travel, s0, t0, end,
                            end_by, tdep, twait, tstart, tmshift)
    return 0.0


@numba.njit(cache=True, nogil=True)
def save_travel(rt, ln, where, dep, wait, start, mshift, d, tmp_a, tmp_b, tdep, twait,
                tstart, tmshift):
    """One move that keeps the visited set and shortens the total travel, first found in
    the order: relocate a visit (within or between routes), exchange two visits of two
    routes, exchange the tails of two routes (2-opt*). True if one was taken."""
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    kk = rt.shape[0]
    # relocate visit i of route a into gap p of route b (b may be a)
    for a in range(kk):
        na = ln[a]
        for i in range(na):
            u = rt[a, i]
            su = site[u]
            pa = _site(rt, ln, a, i, site, s0, end)
            nx = _site(rt, ln, a, i + 2, site, s0, end)
            save = travel[pa, su] + travel[su, nx] - travel[pa, nx]
            if save <= _EPS:
                continue
            rest = 0  # 0: a without u not yet timed, 1: feasible, -1: not
            for b in range(kk):
                nb = ln[b]
                for p in range(nb + 1):
                    if b == a and (p == i or p == i + 1):
                        continue
                    ps = _site(rt, ln, b, p, site, s0, end)
                    ns = _site(rt, ln, b, p + 1, site, s0, end)
                    cost = travel[ps, su] + travel[su, ns] - travel[ps, ns]
                    if cost >= save - _EPS:
                        continue
                    if b != a:
                        ok, _ = insert_ok(u, ps, ns, dep[b, p], wait[b, p + 1],
                                          mshift[b, p + 1], site, open_s, close_s, svc,
                                          travel)
                        if not ok:
                            continue
                    # build the new route(s) and time them
                    c = 0
                    if b == a:
                        for q in range(na + 1):
                            if q == p:
                                tmp_a[c] = u
                                c += 1
                            if q < na and q != i:
                                tmp_a[c] = rt[a, q]
                                c += 1
                        if forward(tmp_a, c, site, open_s, close_s, svc, travel, s0, t0, end,
                                   end_by, tdep, twait, tstart, tmshift):
                            for q in range(c):
                                rt[a, q] = tmp_a[q]
                            _refresh(a, rt, ln, dep, wait, start, mshift, d)
                            return True
                        continue
                    if rest == 0:
                        for q in range(na):
                            if q != i:
                                tmp_a[c] = rt[a, q]
                                c += 1
                        rest = 1 if forward(tmp_a, c, site, open_s, close_s, svc, travel, s0,
                                            t0, end, end_by, tdep, twait, tstart,
                                            tmshift) else -1
                    if rest < 0:
                        continue
                    _remove_at(a, i, rt, ln, where)
                    _insert_at(b, p, u, rt, ln, where)
                    if _refresh(b, rt, ln, dep, wait, start, mshift, d):
                        _refresh(a, rt, ln, dep, wait, start, mshift, d)
                        return True
                    _remove_at(b, p, rt, ln, where)  # rounding: undo
                    _insert_at(a, i, u, rt, ln, where)
                    _refresh(b, rt, ln, dep, wait, start, mshift, d)
                    _refresh(a, rt, ln, dep, wait, start, mshift, d)
    # exchange visit i of route a with visit j of route b
    for a in range(kk):
        for b in range(a + 1, kk):
            for i in range(ln[a]):
                u = rt[a, i]
                su = site[u]
                pa = _site(rt, ln, a, i, site, s0, end)
                na_ = _site(rt, ln, a, i + 2, site, s0, end)
                for j in range(ln[b]):
                    v = rt[b, j]
                    sv = site[v]
                    pb = _site(rt, ln, b, j, site, s0, end)
                    nb_ = _site(rt, ln, b, j + 2, site, s0, end)
                    delta = (travel[pa, sv] + travel[sv, na_] - travel[pa, su] - travel[su, na_]
                             + travel[pb, su] + travel[su, nb_] - travel[pb, sv]
                             - travel[sv, nb_])
                    if delta >= -_EPS:
                        continue
                    if not _swap_ok(v, pa, na_, dep[a, i], start[a, i + 2] - wait[a, i + 2],
                                    wait[a, i + 2], mshift[a, i + 2], d):
                        continue
                    if not _swap_ok(u, pb, nb_, dep[b, j], start[b, j + 2] - wait[b, j + 2],
                                    wait[b, j + 2], mshift[b, j + 2], d):
                        continue
                    rt[a, i], rt[b, j] = v, u
                    where[v], where[u] = a, b
                    if (_refresh(a, rt, ln, dep, wait, start, mshift, d)
                            & _refresh(b, rt, ln, dep, wait, start, mshift, d)):
                        return True
                    rt[a, i], rt[b, j] = u, v  # rounding: undo
                    where[u], where[v] = a, b
                    _refresh(a, rt, ln, dep, wait, start, mshift, d)
                    _refresh(b, rt, ln, dep, wait, start, mshift, d)
    # 2-opt*: route a's visits from i on and route b's from j on change places
    for a in range(kk):
        for b in range(a + 1, kk):
            for i in range(ln[a] + 1):
                pa = _site(rt, ln, a, i, site, s0, end)
                xa = _site(rt, ln, a, i + 1, site, s0, end)
                for j in range(ln[b] + 1):
                    if (i == ln[a] and j == ln[b]) or (i == 0 and j == 0):
                        continue
                    pb = _site(rt, ln, b, j, site, s0, end)
                    xb = _site(rt, ln, b, j + 1, site, s0, end)
                    delta = travel[pa, xb] + travel[pb, xa] - travel[pa, xa] - travel[pb, xb]
                    if delta >= -_EPS:
                        continue
                    ca = _splice(tmp_a, rt, a, i, b, j, ln[b])
                    if not forward(tmp_a, ca, site, open_s, close_s, svc, travel, s0, t0, end,
                                   end_by, tdep, twait, tstart, tmshift):
                        continue
                    cb = _splice(tmp_b, rt, b, j, a, i, ln[a])
                    if not forward(tmp_b, cb, site, open_s, close_s, svc, travel, s0, t0, end,
                                   end_by, tdep, twait, tstart, tmshift):
                        continue
                    for q in range(ca):
                        rt[a, q] = tmp_a[q]
                        where[tmp_a[q]] = a
                    for q in range(cb):
                        rt[b, q] = tmp_b[q]
                        where[tmp_b[q]] = b
                    ln[a], ln[b] = ca, cb
                    _refresh(a, rt, ln, dep, wait, start, mshift, d)
                    _refresh(b, rt, ln, dep, wait, start, mshift, d)
                    return True
    return False


@numba.njit(cache=True, nogil=True)
def _swap_ok(j, ps, ns, dep_p, arrive_n, wait_n, mshift_n, d):
    """Node ``j`` in place of the visit between site ``ps`` (left at ``dep_p``) and the
    position after it (site ``ns``, reached at ``arrive_n``, its wait and MaxShift)."""
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    sj = site[j]
    a = dep_p + travel[ps, sj]
    st = a if a > open_s[j] else open_s[j]
    if st > close_s[j] + TOL:
        return False
    return st + svc[j] + travel[sj, ns] - arrive_n <= wait_n + mshift_n + TOL


@numba.njit(cache=True, nogil=True)
def value_of(where, prize):
    """The prize of every visited node."""
    v = 0.0
    for j in range(where.shape[0]):
        if where[j] >= 0:
            v += prize[j]
    return v


@numba.njit(cache=True, nogil=True)
def shake(rt, ln, where, dep, wait, start, mshift, d, s, r, only):
    """Remove ``s`` consecutive visits from position ``r`` (cyclically) of every route, or of
    route ``only`` if it is >= 0 (Vansteenwegen's perturbation); the routes are re-timed
    (and repaired where a removal breaks a non-metric leg)."""
    kk = rt.shape[0]
    for k in range(kk):
        if only >= 0 and k != only:
            continue
        n = ln[k]
        if n == 0:
            continue
        cnt = s if s < n else n
        r0 = r % n
        c = 0
        for q in range(n):
            off = (q - r0) % n
            if off < cnt:
                where[rt[k, q]] = -1
            else:
                rt[k, c] = rt[k, q]
                c += 1
        ln[k] = c
        _repair(k, rt, ln, where, dep, wait, start, mshift, d)


@numba.njit(cache=True, nogil=True)
def local_search(rt, ln, where, dep, wait, start, mshift, d, power, noise, use_replace,
                 use_save, scratch, order):
    """Insert, then replace and travel-saving moves (each followed by insertion) until none
    applies; ``scratch`` is (6, n + 2) float64 work space."""
    tmp_a = np.empty(scratch.shape[1], dtype=np.int64)
    tmp_b = np.empty(scratch.shape[1], dtype=np.int64)
    tdep, twait, tstart, tmshift = scratch[0], scratch[1], scratch[2], scratch[3]
    insert_all(rt, ln, where, dep, wait, start, mshift, d, power, noise)
    while True:
        if use_replace and replace_one(rt, ln, where, dep, wait, start, mshift, d, order, tmp_a,
                                       tdep, twait, tstart, tmshift) > 0.0:
            insert_all(rt, ln, where, dep, wait, start, mshift, d, power, 0.0)
            continue
        if use_save and save_travel(rt, ln, where, dep, wait, start, mshift, d, tmp_a, tmp_b,
                                    tdep, twait, tstart, tmshift):
            insert_all(rt, ln, where, dep, wait, start, mshift, d, power, 0.0)
            continue
        break
    _clear_refused(where)


@numba.njit(cache=True, nogil=True)
def seed_rng(seed):
    """Seed numba's own generator (the kernels' randomness)."""
    np.random.seed(seed)


@numba.njit(cache=True, nogil=True)
def seed_random(rt, ln, where, dep, wait, start, mshift, d, count):
    """Put up to ``count`` unvisited nodes, each drawn with probability proportional to its
    prize, at their cheapest feasible gap over every route (none where a drawn node fits
    nowhere): the start of a rebuilt solution, sent to other parts of the map than the ratio
    alone would go (:func:`planner.solvers.routing.ils.seed_route`'s rule)."""
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    n = site.shape[0]
    kk = rt.shape[0]
    for _ in range(count):
        total = 0.0
        for j in range(n):
            if where[j] == -1 and prize[j] > 0.0:
                total += prize[j]
        if total <= 0.0:
            return
        x = np.random.random() * total
        pick = -1
        for j in range(n):
            if where[j] == -1 and prize[j] > 0.0:
                pick = j
                x -= prize[j]
                if x < 0.0:
                    break
        best, bk, bp = np.inf, -1, -1
        for k in range(kk):
            for p in range(ln[k] + 1):
                ps = s0 if p == 0 else site[rt[k, p - 1]]
                ns = end if p == ln[k] else site[rt[k, p]]
                ok, shift = insert_ok(pick, ps, ns, dep[k, p], wait[k, p + 1],
                                      mshift[k, p + 1], site, open_s, close_s, svc, travel)
                if ok and shift < best:
                    best, bk, bp = shift, k, p
        if bk < 0:
            continue
        _insert_at(bk, bp, pick, rt, ln, where)
        if not _refresh(bk, rt, ln, dep, wait, start, mshift, d):  # rounding: undo
            _remove_at(bk, bp, rt, ln, where)
            _refresh(bk, rt, ln, dep, wait, start, mshift, d)


@numba.njit(cache=True, nogil=True)
def _restore(rt, ln, where, dep, wait, start, mshift, d, brt, bln):
    kk = rt.shape[0]
    where[:] = -1
    for k in range(kk):
        ln[k] = bln[k]
        for q in range(bln[k]):
            rt[k, q] = brt[k, q]
            where[brt[k, q]] = k
        _refresh(k, rt, ln, dep, wait, start, mshift, d)


@numba.njit(cache=True, nogil=True)
def ils(rt, ln, brt, bln, d, iters, counters, best_value, powers, knobs, pool_rt, pool_ln,
        pool_n):
    """``iters`` ILS iterations from the current routes ``rt``/``ln``, the best kept in
    ``brt``/``bln`` (value ``best_value[0]``).

    Every route of each iteration's local optimum is written to ``pool_rt``/``pool_ln`` from
    row ``pool_n[0]`` on (``pool_n[0]`` advanced) while rows are left: the driver drains them
    into its :class:`planner.team.route_pool.RoutePool`.

    ``counters`` (int64: S, R, non-improving iterations, iterations) carry the search's
    state from one call to the next; ``knobs`` (float64): restart after this many
    non-improving iterations, the probability of perturbing one route (else all), the
    largest insertion noise, the acceptance drop (as ``RoutingParams.accept_drop``), use the
    replace move (> 0), use the travel-saving moves (> 0), the largest ``S`` as a fraction
    of the longest route, and the random nodes of a rebuilt solution (> 0: every second
    restart rebuilds from empty routes seeded by :func:`seed_random`, else every restart goes
    back to the best).
    """
    site, open_s, close_s, svc, prize, travel, s0, t0, end, end_by = d
    n = site.shape[0]
    kk = rt.shape[0]
    cap = rt.shape[1]
    where = np.full(n, -1, dtype=np.int64)
    dep = np.empty((kk, cap + 2))
    wait = np.empty((kk, cap + 2))
    start = np.empty((kk, cap + 2))
    mshift = np.empty((kk, cap + 2))
    scratch = np.empty((4, cap + 2))
    prt = rt.copy()
    pln = ln.copy()
    order = np.argsort(-prize, kind="mergesort")
    _restore(rt, ln, where, dep, wait, start, mshift, d, rt.copy(), ln.copy())
    restart_after = int(knobs[0])
    one_route, noise_max, accept_drop = knobs[1], knobs[2], knobs[3]
    use_replace, use_save = knobs[4] > 0.0, knobs[5] > 0.0
    s_frac = knobs[6]
    rebuild = int(knobs[7])
    s, r, since, it = counters[0], counters[1], counters[2], counters[3]
    cur_v = value_of(where, prize)
    for _ in range(iters):
        it += 1
        prt[:, :] = rt
        pln[:] = ln
        before = cur_v
        only = -1
        if kk > 1 and np.random.random() < one_route:
            only = np.random.randint(kk)
        shake(rt, ln, where, dep, wait, start, mshift, d, s, r, only)
        power = powers[np.random.randint(powers.shape[0])]
        local_search(rt, ln, where, dep, wait, start, mshift, d, power,
                     noise_max * np.random.random(), use_replace, use_save, scratch, order)
        cur_v = value_of(where, prize)
        for k in range(kk):
            if ln[k] > 0 and pool_n[0] < pool_rt.shape[0]:
                pool_rt[pool_n[0], :ln[k]] = rt[k, :ln[k]]
                pool_ln[pool_n[0]] = ln[k]
                pool_n[0] += 1
        if cur_v > best_value[0] + _EPS:
            best_value[0] = cur_v
            brt[:, :] = rt
            bln[:] = ln
            s, since = 1, 0
        else:
            s += 1
            since += 1
            if cur_v < before - accept_drop * max(best_value[0], 1e-9):
                _restore(rt, ln, where, dep, wait, start, mshift, d, prt, pln)
                cur_v = before
        small, large = cap, 1
        for k in range(kk):
            if ln[k] < small:
                small = ln[k]
            if ln[k] > large:
                large = ln[k]
        small = max(small, 1)
        r += s
        if r >= small:
            r = r % small
        if s > max(int(large * s_frac), 1):
            s = 1
        if since > 0 and since % restart_after == 0:
            if rebuild > 0 and (since // restart_after) % 2 == 0:
                # alternately a rebuild: segment removals seldom move a route from one
                # cluster of customers to another
                ln[:] = 0
                where[:] = -1
                for k in range(kk):
                    _refresh(k, rt, ln, dep, wait, start, mshift, d)
                seed_random(rt, ln, where, dep, wait, start, mshift, d, rebuild)
                cur_v = value_of(where, prize)
            else:
                _restore(rt, ln, where, dep, wait, start, mshift, d, brt, bln)
                cur_v = best_value[0]
            s, r = 1, np.random.randint(max(large, 1))
    counters[0], counters[1], counters[2], counters[3] = s, r, since, it
