"""FROZEN REFERENCE (test oracle only): planner/scoring.py as of ebbdf3e, the pair-table
scorer, kept verbatim so tests/planner/test_scoring_oracle.py can hold the current scorer to its bits.
Do not import it outside tests; do not edit it.

The OPTWIND objective (eqs. 8, 10-12) and the model-value estimate: the one judge.

Every solver's plan is re-scored here; tests compare solvers only through these functions.

The score of a route is a *set function* of the views it collects (order does not matter):

``score_k = score_single[k] * [some counted view of k]
          + score_stereo[k] * [some two counted views of k form a pair]``

where the counted views are the views of the visited nodes plus the views already accepted in
``MissionState.views_*``. Every view stored in an ``Instance`` is qualifying (eq. 10 applied at
assembly), so eq. 11 is checked between qualifying views only, as docs/formulation.md asks.
Two distinct views ``v``, ``w`` of patch ``k`` form a pair iff for every rating ``z``
``rel_min_deg[z] <= |r_vz - r_wz| <= rel_max_deg[z]``; the two views may come from the same
node (two images of one visit) or from a state view and a node view.

Nodes listed in ``MissionState.visited_nodes`` do not contribute their instance views: what was
really achieved there is in ``state.views_*`` (an image may have been rejected), and counting
both would score a rejected image.

Two implementations on purpose: :func:`score_route` scores from scratch by direct pairwise
comparison; :class:`RouteScorer` keeps counters for fast incremental search. A test checks that
they agree on random routes.

Speed: everything that depends on the instance only (views grouped by patch, the pair table)
is built once per instance and cached in a ``WeakKeyDictionary``; what depends on the state's
accepted views (their pairs among themselves and with instance views, the achievable scores)
is cached per instance under the exact bytes of those views, so the repair's several scorers
and ``score_route`` calls for one state compare the state's views once. Those comparisons and
``score_route``'s run on flat lists of candidate pairs (every two views of one patch), in
bounded chunks, with :func:`pair_matrix`'s float32 arithmetic, so results are identical to it;
the pair table, built once, uses :func:`pair_matrix` itself, patch by patch.
:meth:`RouteScorer.gains` scores many nodes in one vectorised pass.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from planner.problem import Instance
from planner.state import MissionState

#: Coverage status codes of :attr:`Score.status`.
STATUS_NONE, STATUS_SINGLE, STATUS_PAIR = 0, 1, 2


@dataclass(frozen=True, eq=False)
class Score:
    """The value of a route.

    Attributes
    ----------
    per_patch : (P,) float
        Score of each patch (``score_single`` and/or ``score_stereo`` earned).
    status : (P,) int
        Coverage of each patch: 0 no counted view, 1 single view(s) only, 2 a stereo pair.
    total : float
        ``per_patch.sum()``: the objective (eq. 8).
    max_value : float
        Sum over patches of what is achievable at all (``Instance.best_score``, raised where the
        mission state's accepted views already achieve more): the model value's denominator.
    model_value_pct : float
        ``100 * total / max_value``; 0 when ``max_value`` is 0.
    """

    per_patch: np.ndarray
    status: np.ndarray
    total: float
    max_value: float
    model_value_pct: float

    @property
    def n_zero(self) -> int:
        """Patches with no counted view."""
        return int(np.count_nonzero(self.status == STATUS_NONE))

    @property
    def n_single(self) -> int:
        """Patches with single view(s) but no stereo pair."""
        return int(np.count_nonzero(self.status == STATUS_SINGLE))

    @property
    def n_pair(self) -> int:
        """Patches with a stereo pair."""
        return int(np.count_nonzero(self.status == STATUS_PAIR))

    def summary(self) -> dict:
        """JSON-able headline figures (for ``Plan.info``, CLIs and telemetry)."""
        return {"total": self.total, "max_value": self.max_value,
                "model_value_pct": self.model_value_pct, "n_zero": self.n_zero,
                "n_single": self.n_single, "n_pair": self.n_pair}


# ----- the pair rule (eq. 11) ------------------------------------------------------------

def pair_matrix(instance: Instance, ratings_a_deg: np.ndarray,
                ratings_b_deg: np.ndarray) -> np.ndarray:
    """Which views of ``a`` form a stereo pair with which views of ``b`` (eq. 11).

    Parameters
    ----------
    instance : Instance
        Supplies ``rel_min_deg`` and ``rel_max_deg``, shape (Z,).
    ratings_a_deg, ratings_b_deg : (A, Z), (B, Z) int or float, degrees
        Ratings of two sets of qualifying views of one patch.

    Returns
    -------
    (A, B) bool
        ``True`` where every rating difference lies in ``[rel_min_deg, rel_max_deg]``. The
        caller excludes a view paired with itself.
    """
    a = np.asarray(ratings_a_deg)
    b = np.asarray(ratings_b_deg)
    ok = np.ones((a.shape[0], b.shape[0]), dtype=bool)
    for z in range(a.shape[1]):  # one rating at a time: (A, B) temporaries, not (A, B, Z)
        diff = np.abs(np.subtract.outer(a[:, z].astype(np.float32), b[:, z].astype(np.float32)))
        ok &= (diff >= instance.rel_min_deg[z]) & (diff <= instance.rel_max_deg[z])
    return ok


def _state_views(instance: Instance, state: MissionState | None) -> tuple[np.ndarray, np.ndarray]:
    """The state's accepted views as (patch (W,), ratings (W, Z)), validated."""
    if state is None or state.views_patch.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, instance.n_ratings))
    patch = np.asarray(state.views_patch, dtype=np.int64)
    ratings = np.asarray(state.views_ratings_deg, dtype=float)
    if ratings.ndim != 2 or ratings.shape[1] != instance.n_ratings:
        raise ValueError(f"MissionState.views_ratings_deg has shape {ratings.shape}, expected "
                         f"({patch.size}, {instance.n_ratings}) for ratings {instance.rating_names}")
    if patch.min() < 0 or patch.max() >= instance.n_patches:
        raise ValueError(f"MissionState.views_patch holds a patch outside 0..{instance.n_patches - 1}")
    return patch, ratings


def _counted_nodes(instance: Instance, nodes: Iterable[int],
                   state: MissionState | None) -> np.ndarray:
    """Distinct valid node indices that contribute their views (state-visited ones do not)."""
    arr = np.unique(np.asarray(list(nodes), dtype=np.int64))
    if arr.size and (arr[0] < 0 or arr[-1] >= instance.n_nodes):
        raise ValueError(f"route holds a node outside 0..{instance.n_nodes - 1}: "
                         f"{[int(n) for n in arr if not 0 <= n < instance.n_nodes]}")
    if state is not None and state.visited_nodes:
        arr = arr[~np.isin(arr, np.fromiter(state.visited_nodes, dtype=np.int64))]
    return arr


def _status_of_views(instance: Instance, patch: np.ndarray, ratings: np.ndarray) -> np.ndarray:
    """Coverage status (P,) of a set of views given as patch (V,) and ratings (V, Z)."""
    status = np.zeros(instance.n_patches, dtype=np.int64)
    if patch.size == 0:
        return status
    order = np.argsort(patch, kind="stable")
    patch = patch[order]
    r32 = np.asarray(ratings, dtype=float)[order].astype(np.float32)
    status[patch] = STATUS_SINGLE
    paired = np.zeros(instance.n_patches, dtype=bool)
    for a, b in _upper_pairs(patch):
        ok = _pair_ok(instance, r32, a, r32, b)
        paired[patch[a[ok]]] = True
    status[paired] = STATUS_PAIR
    return status


# ----- flat pair tests -------------------------------------------------------------------

#: Candidate pairs tested per chunk: bounds the temporaries (~10 arrays of this length).
_CHUNK_PAIRS = 1 << 20


def _pair_ok(instance: Instance, ra32: np.ndarray, a: np.ndarray, rb32: np.ndarray,
             b: np.ndarray) -> np.ndarray:
    """Eq. 11 for the pairs ``(ra32[a[i]], rb32[b[i]])``, (len(a),) bool.

    ``ra32``, ``rb32`` are (., Z) float32 ratings, degrees; the arithmetic (float32 difference,
    comparison with the float64 thresholds) is :func:`pair_matrix`'s, element for element.
    """
    ok = np.ones(a.shape[0], dtype=bool)
    for z in range(ra32.shape[1]):
        diff = np.abs(ra32[a, z] - rb32[b, z])
        ok &= (diff >= instance.rel_min_deg[z]) & (diff <= instance.rel_max_deg[z])
    return ok


def _expand(first: np.ndarray, count: np.ndarray, chunk: int | None = None):
    """Yield ``(item, candidate)`` index arrays: item ``i`` with ``first[i] + t`` for
    ``t < count[i]``, items in order, at most about ``chunk`` (default
    :data:`_CHUNK_PAIRS`) pairs at a time; one item's run is never split."""
    chunk = _CHUNK_PAIRS if chunk is None else chunk
    count = np.asarray(count, dtype=np.int64)
    cum = np.cumsum(count)
    n, lo, done = count.size, 0, 0
    while lo < n:
        hi = max(int(np.searchsorted(cum, done + chunk, side="right")), lo + 1)
        c = count[lo:hi]
        total = int(c.sum())
        if total:
            item = np.repeat(np.arange(lo, hi), c)
            start = np.cumsum(c) - c
            cand = np.repeat(first[lo:hi] - start, c) + np.arange(total)
            yield item, cand
        done = int(cum[hi - 1])
        lo = hi


def _upper_pairs(sorted_patch: np.ndarray, chunk: int | None = None):
    """Yield ``(i, j)`` position arrays, ``i < j``, of every two items of one patch in a
    patch-sorted array, in chunks."""
    n = sorted_patch.size
    if n < 2:
        return
    cuts = np.flatnonzero(np.diff(sorted_patch)) + 1
    group_end = np.repeat(np.r_[cuts, n], np.diff(np.r_[0, cuts, n]))
    pos = np.arange(n)
    yield from _expand(pos + 1, group_end - pos - 1, chunk)


def _per_patch(instance: Instance, status: np.ndarray) -> np.ndarray:
    return (instance.score_single * (status >= STATUS_SINGLE)
            + instance.score_stereo * (status == STATUS_PAIR))


_BY_PATCH_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _views_by_patch(instance: Instance) -> tuple[np.ndarray, np.ndarray]:
    """Instance views grouped by patch: the views of ``k`` are ``order[ptr[k]:ptr[k + 1]]``."""
    cached = _BY_PATCH_CACHE.get(instance)
    if cached is None:
        order = np.argsort(instance.view_patch, kind="stable")
        ptr = np.r_[0, np.cumsum(np.bincount(instance.view_patch, minlength=instance.n_patches))]
        cached = _BY_PATCH_CACHE[instance] = (order, ptr.astype(np.int64))
    return cached


@dataclass(frozen=True, eq=False)
class _StateIndex:
    """What a state's accepted views contribute, for one instance (shared: never mutate)."""

    n_views: np.ndarray  # (P,) int64, accepted views per patch
    n_pairs: np.ndarray  # (P,) int64, stereo pairs among the accepted views of each patch
    partner_count: np.ndarray  # (V,) int64, accepted views each instance view pairs with
    achievable: np.ndarray  # (P,) float, achievable_per_patch(instance, state)


#: Distinct states kept per instance: a repair builds several scorers from one state.
_STATE_CACHE_SIZE = 8
_STATE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_STATE_LOCK = threading.Lock()


def _state_index(instance: Instance, s_patch: np.ndarray, s_rat: np.ndarray) -> _StateIndex:
    """The cached :class:`_StateIndex` of validated state views (patch (W,), ratings (W, Z)).

    Keyed by the views' exact bytes, not the state object: equal views give equal results,
    and a state whose arrays were changed in place can never hit a stale entry.
    """
    s_patch = np.ascontiguousarray(s_patch, dtype=np.int64)
    s_rat = np.ascontiguousarray(s_rat, dtype=float)
    key = (s_rat.shape, s_patch.tobytes(), s_rat.tobytes())
    with _STATE_LOCK:
        per_inst = _STATE_CACHE.setdefault(instance, {})
        hit = per_inst.pop(key, None)
        if hit is not None:
            per_inst[key] = hit  # most recently used last
            return hit
    built = _build_state_index(instance, s_patch, s_rat)
    with _STATE_LOCK:
        per_inst = _STATE_CACHE.setdefault(instance, {})
        per_inst[key] = built
        while len(per_inst) > _STATE_CACHE_SIZE:
            del per_inst[next(iter(per_inst))]
    return built


def _build_state_index(instance: Instance, s_patch: np.ndarray, s_rat: np.ndarray) -> _StateIndex:
    p_count, v_count = instance.n_patches, instance.n_views
    n_views = np.bincount(s_patch, minlength=p_count).astype(np.int64)
    s32 = s_rat.astype(np.float32)
    # pairs among the accepted views themselves
    n_pairs = np.zeros(p_count, dtype=np.int64)
    by_patch = np.argsort(s_patch, kind="stable")
    for i, j in _upper_pairs(s_patch[by_patch]):
        a, b = by_patch[i], by_patch[j]
        ok = _pair_ok(instance, s32, a, s32, b)
        n_pairs += np.bincount(s_patch[a[ok]], minlength=p_count)
    # pairs of an accepted view with an instance view of its patch
    order, ptr = _views_by_patch(instance)
    v32 = _ratings32(instance)
    partner_count = np.zeros(v_count, dtype=np.int64)
    cross = np.zeros(p_count, dtype=bool)
    for w, pos in _expand(ptr[s_patch], ptr[s_patch + 1] - ptr[s_patch]):
        v = order[pos]
        ok = _pair_ok(instance, v32, v, s32, w)
        partner_count += np.bincount(v[ok], minlength=v_count)
        cross[s_patch[w[ok]]] = True
    has_pair = cross | (n_pairs > 0) | _pair_table(instance).patch_has_pair
    value = instance.score_single + np.where(has_pair, instance.score_stereo, 0.0)
    achievable = np.array(instance.best_score, dtype=float)
    held = n_views > 0  # only patches the state holds views of can change
    achievable[held] = np.maximum(achievable[held], value[held])
    return _StateIndex(n_views=n_views, n_pairs=n_pairs, partner_count=partner_count,
                       achievable=achievable)


_R32_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _ratings32(instance: Instance) -> np.ndarray:
    """``view_ratings_deg`` as float32, (V, Z), cached (the pair tests' operand type)."""
    cached = _R32_CACHE.get(instance)
    if cached is None:
        cached = _R32_CACHE[instance] = instance.view_ratings_deg.astype(np.float32)
    return cached


def achievable_per_patch(instance: Instance, state: MissionState | None = None) -> np.ndarray:
    """What each patch can score at all, (P,): ``best_score`` raised to what the state's views
    together with every view of the instance could give (so model value never exceeds 100 %)."""
    s_patch, s_rat = _state_views(instance, state)
    if s_patch.size == 0:
        return np.array(instance.best_score, dtype=float)
    return _state_index(instance, s_patch, s_rat).achievable.copy()


def _make_score(instance: Instance, status: np.ndarray, max_value: float) -> Score:
    per_patch = _per_patch(instance, status)
    total = float(per_patch.sum())
    pct = 100.0 * total / max_value if max_value > 0 else 0.0
    return Score(per_patch=per_patch, status=status, total=total, max_value=max_value,
                 model_value_pct=pct)


def score_route(instance: Instance, nodes: Sequence[int],
                state: MissionState | None = None) -> Score:
    """Score the set of visited ``nodes`` (plus the state's accepted views), from scratch.

    Parameters
    ----------
    instance : Instance
    nodes : sequence of int
        Visited node indices; order and repetition do not matter (the checker judges those).
    state : MissionState, optional
        Its ``views_*`` count as collected views; its ``visited_nodes`` contribute nothing more.

    Returns
    -------
    Score
    """
    counted = _counted_nodes(instance, nodes, state)
    idx = (np.concatenate([np.arange(instance.node_view_ptr[n], instance.node_view_ptr[n + 1])
                           for n in counted]) if counted.size else np.zeros(0, dtype=np.int64))
    s_patch, s_rat = _state_views(instance, state)
    patch = np.r_[instance.view_patch[idx], s_patch].astype(np.int64)
    ratings = np.vstack([instance.view_ratings_deg[idx].astype(float), s_rat])
    status = _status_of_views(instance, patch, ratings)
    return _make_score(instance, status, float(achievable_per_patch(instance, state).sum()))


def score_plan(instance: Instance, plan, state: MissionState | None = None) -> Score:
    """Score a :class:`planner.plan.Plan` (its visited nodes; times are the checker's business)."""
    return score_route(instance, plan.nodes, state)


# ----- incremental scoring ---------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _PairTable:
    """Per-instance view pairing, computed once: which views pair with which (CSR by view)."""

    partner_ptr: np.ndarray  # (V + 1,) int
    partner: np.ndarray  # (sum,) int32, view indices pairing with each view (same patch, != self)
    node_partner_ptr: np.ndarray  # (N + 1,) int: a node's views' partners are one run of partner
    node_self_patch: list  # per node: patches with a pair inside that node's own views
    node_self_pairs: list  # per node: number of within-node pairs for each of those patches
    node_self_ptr: np.ndarray  # (N + 1,) int: the same per-node lists as CSR runs of ...
    self_patch_flat: np.ndarray  # (sum,) int64: ... these patches
    self_pairs_flat: np.ndarray  # (sum,) int64: ... and these within-node pair counts
    patch_has_pair: np.ndarray  # (P,) bool: some two instance views of the patch pair


_PAIR_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _pair_table(instance: Instance) -> _PairTable:
    cached = _PAIR_CACHE.get(instance)
    if cached is not None:
        return cached
    v_count, p_count = instance.n_views, instance.n_patches
    order, ptr = _views_by_patch(instance)
    # one (n_k, n_k) matrix per patch: outer differences of contiguous columns beat flat
    # gathers here (measured 130 vs 200 ms on lacus_mortis)
    rows, cols = [], []
    for k in np.flatnonzero(np.diff(ptr) >= 2):
        vs = order[ptr[k]:ptr[k + 1]]
        ok = pair_matrix(instance, instance.view_ratings_deg[vs], instance.view_ratings_deg[vs])
        np.fill_diagonal(ok, False)
        a, b = np.nonzero(ok)
        rows.append(vs[a])
        cols.append(vs[b])
    row = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    col = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    # np.nonzero emits each view's partners as one run, ascending, so sorting the runs (not
    # the elements, which may be millions) orders the table by view
    if row.size:
        run_start = np.r_[0, np.flatnonzero(np.diff(row)) + 1]
        run_len = np.diff(np.r_[run_start, row.size])
        by_view = np.argsort(row[run_start], kind="stable")
        offsets = np.cumsum(run_len[by_view]) - run_len[by_view]
        srt = (np.repeat(run_start[by_view] - offsets, run_len[by_view])
               + np.arange(row.size))
        row, col = row[srt], col[srt]
    deg = np.bincount(row, minlength=v_count)
    ptr_v = np.r_[0, np.cumsum(deg)].astype(np.int64)
    # views of a node are contiguous, so a node's partner list is one contiguous run of `col`
    node_ptr = ptr_v[instance.node_view_ptr]
    view_node = np.repeat(np.arange(instance.n_nodes), np.diff(instance.node_view_ptr))
    inside = view_node[row] == view_node[col]
    # within-node pairs, counted per (node, patch); each appears twice (both directions)
    key = view_node[row[inside]] * p_count + instance.view_patch[row[inside]]
    u, c = np.unique(key, return_counts=True)
    u_node, u_patch = u // p_count, u % p_count
    cut = np.searchsorted(u_node, np.arange(instance.n_nodes + 1))
    u_patch, n_self = u_patch.astype(np.int64), (c // 2).astype(np.int64)
    self_patch = [u_patch[cut[n]:cut[n + 1]] for n in range(instance.n_nodes)]
    self_pairs = [n_self[cut[n]:cut[n + 1]] for n in range(instance.n_nodes)]
    has_pair = np.bincount(instance.view_patch[deg > 0], minlength=p_count) > 0
    table = _PairTable(partner_ptr=ptr_v, partner=col.astype(np.int32), node_partner_ptr=node_ptr,
                       node_self_patch=self_patch, node_self_pairs=self_pairs,
                       node_self_ptr=cut.astype(np.int64), self_patch_flat=u_patch,
                       self_pairs_flat=n_self, patch_has_pair=has_pair)
    _PAIR_CACHE[instance] = table
    return table


#: Up to this many nodes, :meth:`RouteScorer.gains` loops over :meth:`RouteScorer.gain`.
_GAINS_LOOP_MAX = 4


def _sum_of(values: np.ndarray) -> float:
    """``values.sum()`` as :func:`_sum_by_item` adds one item's run (``np.add.reduceat``
    rounds differently from ``np.sum``), so ``gain`` and ``gains`` agree exactly."""
    return float(np.add.reduceat(values, [0])[0]) if values.size else 0.0


def _sum_by_item(keys: list, weight: np.ndarray, m: int, p_count: int) -> np.ndarray:
    """Per item ``i < m``: the sum of ``weight[k]`` over distinct keys ``i * p_count + k``."""
    out = np.zeros(m, dtype=float)
    u = np.unique(np.concatenate(keys)) if keys else np.zeros(0, dtype=np.int64)
    if u.size:
        item = u // p_count
        starts = np.flatnonzero(np.r_[True, item[1:] != item[:-1]])
        out[item[starts]] = np.add.reduceat(weight[u % p_count], starts)
    return out


class RouteScorer:
    """Incremental score of a growing or shrinking set of visited nodes.

    Keeps, per patch, the number of counted views (``n_views``) and of counted stereo pairs
    (``n_pairs``), and per instance view the number of counted views it pairs with; a node's
    gain is then a vectorised look-up over its own views. ``total`` always equals
    ``score_route(instance, nodes, state).total`` for the same node set.

    Parameters
    ----------
    instance : Instance
    state : MissionState, optional
        Its accepted views are counted from the start; its visited nodes cannot be added.
    """

    def __init__(self, instance: Instance, state: MissionState | None = None) -> None:
        self.instance = instance
        self._table = _pair_table(instance)
        self._excluded = frozenset(state.visited_nodes) if state is not None else frozenset()
        self._excluded_mask = np.zeros(instance.n_nodes, dtype=bool)  # shared by copies
        if self._excluded:
            ex = np.fromiter(self._excluded, dtype=np.int64)
            self._excluded_mask[ex[(ex >= 0) & (ex < instance.n_nodes)]] = True
        s_patch, s_rat = _state_views(instance, state)
        if s_patch.size:
            si = _state_index(instance, s_patch, s_rat)
            self._n_views = si.n_views.copy()
            self._n_pairs = si.n_pairs.copy()
            self._partner_count = si.partner_count.copy()
            self._max_value = float(si.achievable.sum())
        else:
            self._n_views = np.zeros(instance.n_patches, dtype=np.int64)
            self._n_pairs = np.zeros(instance.n_patches, dtype=np.int64)
            self._partner_count = np.zeros(instance.n_views, dtype=np.int64)
            self._max_value = float(np.sum(np.asarray(instance.best_score, dtype=float)))
        self._visited = np.zeros(instance.n_nodes, dtype=bool)
        # per-patch value kept up to date for the patches each add/remove touches, so
        # ``total`` is one sum, not a pass over every patch's counters
        self._value = _per_patch(instance, self.status)
        self._total: float | None = None

    # ----- queries ---------------------------------------------------------------------
    @property
    def nodes(self) -> list[int]:
        """The counted nodes, ascending."""
        return [int(n) for n in np.flatnonzero(self._visited)]

    def __contains__(self, node: int) -> bool:
        return bool(self._visited[node])

    @property
    def status(self) -> np.ndarray:
        """(P,) coverage status, as :attr:`Score.status`."""
        return np.where(self._n_pairs > 0, STATUS_PAIR,
                        np.where(self._n_views > 0, STATUS_SINGLE, STATUS_NONE))

    @property
    def total(self) -> float:
        if self._total is None:
            self._total = float(self._value.sum())
        return self._total

    def score(self) -> Score:
        """The full :class:`Score` of the counted set."""
        return _make_score(self.instance, self.status, self._max_value)

    def _new_coverage(self, node: int) -> tuple[np.ndarray, np.ndarray]:
        """Patches that ``node`` would give a first view, and a first stereo pair."""
        empty = np.zeros(0, dtype=np.int64)
        if self._visited[node] or node in self._excluded:
            return empty, empty
        sl = self.instance.views_of(node)
        pk = self.instance.view_patch[sl]
        if pk.size == 0:
            return empty, empty
        new_single = np.unique(pk[self._n_views[pk] == 0])
        cand = pk[(self._n_pairs[pk] == 0) & (self._partner_count[sl] > 0)]
        self_patch = self._table.node_self_patch[node]
        if self_patch.size:
            cand = np.r_[cand, self_patch[self._n_pairs[self_patch] == 0]]
        return new_single, np.unique(cand)

    def gain(self, node: int) -> float:
        """Value that adding ``node`` would add (0 if it is counted already or excluded)."""
        new_single, new_pair = self._new_coverage(node)
        inst = self.instance
        return _sum_of(inst.score_single[new_single]) + _sum_of(inst.score_stereo[new_pair])

    def improved_patches(self, node: int) -> np.ndarray:
        """Patches whose coverage ``node`` would raise (a first view or a first pair), sorted."""
        return np.union1d(*self._new_coverage(node))

    def gains(self, nodes: Iterable[int]) -> np.ndarray:
        """:meth:`gain` of each of ``nodes``, (len,) float, equal to it bit for bit.

        One pass over all the nodes' views at once: the (node, patch) pairs a node would
        newly cover are found with one ``np.unique`` over ``position * P + patch`` keys.
        """
        nodes = np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                           dtype=np.int64).reshape(-1)
        m = nodes.size
        if m <= _GAINS_LOOP_MAX:  # the vectorised pass costs ~5 gain() calls of set-up
            return np.array([self.gain(int(n)) for n in nodes], dtype=float)
        inst, tab, p_count = self.instance, self._table, self.instance.n_patches
        open_ = ~(self._visited[nodes] | self._excluded_mask[nodes])
        vptr, sptr = inst.node_view_ptr, tab.node_self_ptr
        single_keys, pair_keys = [], []
        for item, v in _expand(vptr[nodes], np.where(open_, vptr[nodes + 1] - vptr[nodes], 0)):
            pk = inst.view_patch[v].astype(np.int64)
            first = self._n_views[pk] == 0
            single_keys.append(item[first] * p_count + pk[first])
            cand = (self._n_pairs[pk] == 0) & (self._partner_count[v] > 0)
            pair_keys.append(item[cand] * p_count + pk[cand])
        for item, j in _expand(sptr[nodes], np.where(open_, sptr[nodes + 1] - sptr[nodes], 0)):
            sp = tab.self_patch_flat[j]
            cand = self._n_pairs[sp] == 0
            pair_keys.append(item[cand] * p_count + sp[cand])
        return (_sum_by_item(single_keys, inst.score_single, m, p_count)
                + _sum_by_item(pair_keys, inst.score_stereo, m, p_count))

    # ----- updates ---------------------------------------------------------------------
    def add(self, node: int) -> float:
        """Count ``node``'s views; returns the gain. Adding a counted node is a no-op (0)."""
        if node in self._excluded:
            raise ValueError(f"node {node} was already visited (MissionState.visited_nodes)")
        if self._visited[node]:
            return 0.0
        before = self.total
        inst, tab = self.instance, self._table
        sl = inst.views_of(node)
        pk = inst.view_patch[sl]
        np.add.at(self._n_pairs, pk, self._partner_count[sl])
        np.add.at(self._n_pairs, tab.node_self_patch[node], tab.node_self_pairs[node])
        np.add.at(self._partner_count,
                  tab.partner[tab.node_partner_ptr[node]:tab.node_partner_ptr[node + 1]], 1)
        np.add.at(self._n_views, pk, 1)
        self._visited[node] = True
        self._refresh(pk)
        return self.total - before

    def remove(self, node: int) -> float:
        """Uncount ``node``'s views; returns the loss (>= 0). Removing an absent node is 0."""
        if not self._visited[node]:
            return 0.0
        before = self.total
        inst, tab = self.instance, self._table
        sl = inst.views_of(node)
        pk = inst.view_patch[sl]
        np.add.at(self._partner_count,
                  tab.partner[tab.node_partner_ptr[node]:tab.node_partner_ptr[node + 1]], -1)
        np.add.at(self._n_pairs, pk, -self._partner_count[sl])
        np.add.at(self._n_pairs, tab.node_self_patch[node], -tab.node_self_pairs[node])
        np.add.at(self._n_views, pk, -1)
        self._visited[node] = False
        self._refresh(pk)
        return before - self.total

    def _refresh(self, pk: np.ndarray) -> None:
        """Re-value patches ``pk`` (every patch whose counters changed), as :func:`_per_patch`."""
        inst, pairs = self.instance, self._n_pairs[pk] > 0
        self._value[pk] = (inst.score_single[pk] * (pairs | (self._n_views[pk] > 0))
                           + inst.score_stereo[pk] * pairs)
        self._total = None

    def copy(self) -> RouteScorer:
        """An independent scorer with the same counted set."""
        other = object.__new__(RouteScorer)
        other.__dict__.update(self.__dict__)
        for name in ("_n_views", "_n_pairs", "_partner_count", "_visited", "_value"):
            setattr(other, name, getattr(self, name).copy())
        return other


def scorer_for(instance: Instance, nodes: Iterable[int],
               state: MissionState | None = None) -> RouteScorer:
    """A :class:`RouteScorer` with ``nodes`` already added."""
    scorer = RouteScorer(instance, state)
    for n in nodes:
        scorer.add(int(n))
    return scorer
