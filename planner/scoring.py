"""The OPTWIND objective (eqs. 8, 10-12) and the model-value estimate: the one judge.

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

Speed and memory: nothing proportional to the number of view pairs is kept (a real-sized pit
has 10^8-10^9 of them). Per instance, once: the views sorted by (patch, one rating), so a
view's possible partners are one or two windows found by binary search and then tested
exactly (:func:`_partners`); and the pairs inside one node's own views. A node's partner list
is computed when the node is added or removed and kept in a bounded LRU. What depends on the
state's accepted views (their pairs among themselves and with instance views, the achievable
scores) is cached per instance under the exact bytes of those views, so the repair's several
scorers and ``score_route`` calls for one state compare the state's views once; a state whose
views extend a cached state's (a mission appends accepted views) tests only the new ones. Every test
uses :func:`pair_matrix`'s float32 arithmetic element for element, so the results are
identical to it (``tests/planner/test_scoring_oracle.py`` holds the scorer to the pair-table
implementation it replaced). :meth:`RouteScorer.gains` scores many nodes in one vectorised
pass.
"""

from __future__ import annotations

import itertools
import math
import threading
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from planner.downlink import downlink_of
from planner.feasibility import schedule_ignoring_data, start_of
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


# ----- partners without a pair list ------------------------------------------------------
#
# Two views pair only if their ratings differ by rel_min..rel_max on *every* rating, so on one
# rating ``a`` the partners of a view with value ``q`` there lie in the windows
# ``q - rel_max[a] .. q - rel_min[a]`` and ``q + rel_min[a] .. q + rel_max[a]``. With the views
# sorted by (patch, rating a) each window is one contiguous run found by binary search; the
# exact eq. 11 test (:func:`_pair_ok`) then runs on the windows' views only. Nothing
# proportional to the number of pairs is ever kept: memory is O(V), and a query costs the size
# of its windows. (A per-patch occupancy grid with prefix sums was the alternative; its memory
# is P x the rating space, ~10^4 cells per patch for two ratings and ~10^6 for three, and an
# update rewrites a whole patch grid, so the sorted windows won.)

#: Sampled same-patch view pairs used to choose the windowed rating.
_AXIS_SAMPLE = 4096


@dataclass(frozen=True, eq=False)
class _ViewIndex:
    """Per-instance index of views for partner queries (built once, O(V); never mutated
    except the lazily filled ``has_pair`` memo)."""

    axis: int  # the rating the windows search: the one fewest same-patch pairs pass
    order: np.ndarray  # (V,) int64: views by (patch, rating[axis])
    key: np.ndarray  # (V,) float64: patch * stride + rating[axis] - low, in that order
    ptr: np.ndarray  # (P + 1,) int64: patch k's views are order[ptr[k]:ptr[k + 1]]
    stride: float
    low: float  # smallest rating[axis] of an instance view
    eps: float  # window margin covering float32 rounding of a difference
    node_self_ptr: np.ndarray  # (N + 1,) int64: node n's within-node pairs are the runs ...
    self_patch_flat: np.ndarray  # (S,) int64: ... of these patches (a pair inside its views)
    self_pairs_flat: np.ndarray  # (S,) int64: ... and these within-node pair counts
    has_pair: np.ndarray  # (P,) int8 memo: -1 unknown, 0/1 some two instance views pair
    node_patch_order: np.ndarray  # (V,) int64: views by (node, patch); a node's stay its run


_INDEX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_INDEX_LOCK = threading.Lock()


def _choose_axis(instance: Instance, order: np.ndarray, ptr: np.ndarray) -> int:
    """The rating on which the fewest sampled same-patch view pairs pass eq. 11's test."""
    z_count = instance.n_ratings
    sizes = np.diff(ptr)
    big = np.flatnonzero(sizes >= 2)
    if z_count <= 1 or big.size == 0:
        return 0
    rng = np.random.default_rng(0)  # fixed: the choice (not the result) depends on it
    k = rng.choice(big, _AXIS_SAMPLE, p=sizes[big] ** 2 / np.sum(sizes[big] ** 2.0))
    a = order[ptr[k] + rng.integers(0, sizes[k])]
    b = order[ptr[k] + rng.integers(0, sizes[k])]
    r = _ratings32(instance)
    diff = np.abs(r[a] - r[b])
    passing = ((diff >= instance.rel_min_deg) & (diff <= instance.rel_max_deg)).mean(axis=0)
    return int(np.argmin(passing))


def _view_index(instance: Instance) -> _ViewIndex:
    cached = _INDEX_CACHE.get(instance)
    if cached is not None:
        return cached
    with _INDEX_LOCK:
        cached = _INDEX_CACHE.get(instance)
        if cached is None:
            cached = _INDEX_CACHE[instance] = _build_view_index(instance)
    return cached


def _build_view_index(instance: Instance) -> _ViewIndex:
    p_count, n_count = instance.n_patches, instance.n_nodes
    by_patch, ptr = _views_by_patch(instance)
    axis = _choose_axis(instance, by_patch, ptr)
    r32 = _ratings32(instance)
    val = (r32[:, axis].astype(np.float64) if instance.n_ratings
           else np.zeros(instance.n_views))
    low = float(val.min()) if val.size else 0.0
    high = float(val.max()) if val.size else 0.0
    stride = high - low + 1.0
    order = np.lexsort((val, instance.view_patch)).astype(np.int64)
    key = instance.view_patch[order] * stride + (val[order] - low)
    eps = 1e-5 * (1.0 + max(abs(low), abs(high)))
    # pairs inside one node's own views, counted per (node, patch): views of a node are
    # contiguous, so group them by (node, patch) and test only within groups
    view_node = np.repeat(np.arange(n_count, dtype=np.int64), np.diff(instance.node_view_ptr))
    np_key = view_node * p_count + instance.view_patch
    srt = np.argsort(np_key, kind="stable")
    hits = []
    for i, j in _upper_pairs(np_key[srt]):
        ok = _pair_ok(instance, r32, srt[i], r32, srt[j])
        hits.append(np_key[srt[i[ok]]])
    u, c = np.unique(np.concatenate(hits) if hits else np.zeros(0, dtype=np.int64),
                     return_counts=True)
    cut = np.searchsorted(u // p_count, np.arange(n_count + 1)) if p_count else \
        np.zeros(n_count + 1, dtype=np.int64)
    return _ViewIndex(axis=axis, order=order, key=key, ptr=ptr, stride=stride, low=low,
                      eps=eps, node_self_ptr=cut.astype(np.int64),
                      self_patch_flat=(u % p_count).astype(np.int64) if p_count else u,
                      self_pairs_flat=c.astype(np.int64),
                      has_pair=np.full(p_count, -1, dtype=np.int8),
                      node_patch_order=srt.astype(np.int64))


def _partners(instance: Instance, q_patch: np.ndarray, q32: np.ndarray,
              exclude: np.ndarray | None = None):
    """Yield ``(query, view)`` index arrays, in chunks: every instance view ``view`` of patch
    ``q_patch[query]`` that pairs (eq. 11) with the query ratings ``q32[query]``, except
    ``exclude[query]`` (the query itself, when the queries are instance views).

    ``q32`` is (Q, Z) float32; the test is :func:`_pair_ok`'s arithmetic, so the pairs are
    exactly those :func:`pair_matrix` accepts. Each pair is yielded once.
    """
    if q_patch.size == 0 or instance.n_views == 0 or instance.n_ratings == 0:
        return
    idx = _view_index(instance)
    a = idx.axis
    lo, hi = float(instance.rel_min_deg[a]), float(instance.rel_max_deg[a])
    q = q32[:, a].astype(np.float64)
    eps = idx.eps + 1e-5 * np.abs(q)
    base = q_patch * idx.stride - idx.low + q
    p_lo, p_hi = idx.ptr[q_patch], idx.ptr[q_patch + 1]

    def window(off_lo: np.ndarray, off_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.searchsorted(idx.key, base + off_lo, side="left"), p_lo, p_hi)
        e = np.clip(np.searchsorted(idx.key, base + off_hi, side="right"), s, p_hi)
        return s, e

    s1, e1 = window(-hi - eps, (-lo if lo > 0 else hi) + eps)
    if lo > 0:  # two windows, the second starting where the first ends (no view twice)
        s2, e2 = window(lo - eps, hi + eps)
        s2 = np.maximum(s2, e1)
        e2 = np.maximum(e2, s2)
        first, count = np.r_[s1, s2], np.r_[e1 - s1, e2 - s2]
    else:
        first, count = s1, e1 - s1
    n_q = q_patch.size
    r32 = _ratings32(instance)
    for item, pos in _expand(first, count):
        qi = item % n_q if lo > 0 else item
        view = idx.order[pos]
        ok = _pair_ok(instance, q32, qi, r32, view)
        if exclude is not None:
            ok &= view != exclude[qi]
        if ok.any():
            yield qi[ok], view[ok]


#: Partner entries (int32) kept per instance by :func:`_node_partners`' LRU: 32 MiB, so a
#: search's few hundred nodes in and out of a route are computed once, while memory stays
#: bounded whatever the instance's number of pairs.
_PARTNER_CACHE_ENTRIES = 1 << 23


class _PartnerCache:
    """Least-recently-used node -> partner list, bounded by total entries (thread-safe)."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.size = 0
        self.lists: dict[int, np.ndarray] = {}
        self.lock = threading.Lock()

    def get(self, node: int) -> np.ndarray | None:
        with self.lock:
            hit = self.lists.pop(node, None)
            if hit is not None:
                self.lists[node] = hit  # most recently used last
            return hit

    def put(self, node: int, partners: np.ndarray) -> None:
        if partners.size > self.budget:
            return
        with self.lock:
            if node in self.lists:
                return
            self.lists[node] = partners
            self.size += partners.size
            while self.size > self.budget:
                self.size -= self.lists.pop(next(iter(self.lists))).size


_NODE_PARTNER_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _node_partners(instance: Instance, node: int) -> np.ndarray:
    """Every instance view pairing with a view of ``node`` (with multiplicity: once per
    pairing view of the node), int32; cached in a bounded LRU per instance."""
    cache = _NODE_PARTNER_CACHE.get(instance)
    if cache is None:
        cache = _NODE_PARTNER_CACHE.setdefault(instance, _PartnerCache(_PARTNER_CACHE_ENTRIES))
    hit = cache.get(node)
    if hit is not None:
        return hit
    sl = instance.views_of(node)
    views = np.arange(sl.start, sl.stop, dtype=np.int64)
    got = [v for _, v in _partners(instance, instance.view_patch[sl].astype(np.int64),
                                   _ratings32(instance)[sl], exclude=views)]
    out = np.concatenate(got).astype(np.int32) if got else np.zeros(0, dtype=np.int32)
    out.setflags(write=False)
    cache.put(node, out)
    return out


def _patch_has_pair(instance: Instance, patches: np.ndarray) -> np.ndarray:
    """Whether some two instance views of each of ``patches`` pair, (len,) bool (memoised)."""
    idx = _view_index(instance)
    patches = np.asarray(patches, dtype=np.int64)
    todo = np.unique(patches[idx.has_pair[patches] < 0])
    if todo.size:
        by_patch, ptr = _views_by_patch(instance)
        found = np.zeros(instance.n_patches, dtype=bool)
        for _, pos in _expand(ptr[todo], ptr[todo + 1] - ptr[todo]):
            views = by_patch[pos]
            for qi, _v in _partners(instance, instance.view_patch[views].astype(np.int64),
                                    _ratings32(instance)[views], exclude=views):
                found[instance.view_patch[views[qi]]] = True
        idx.has_pair[todo] = found[todo]
    return idx.has_pair[patches] > 0


# ----- partner counts of many views at once: an occupancy grid over the rating space --------
#
# Adding many nodes at once (a whole plan, or every candidate for a bound) would cost one window
# search per view. Instance ratings are small integers, so the partners of a view are instead
# *counted*: per patch, an occupancy grid of the added views over the integer rating space,
# its prefix sums, and for each view the sum over the (at most 2^Z) boxes of its pair region
# (inclusion-exclusion on the prefix sums). Cost O(V + patches x cells), memory bounded by
# chunking the patches; exact, because integer differences are exact in float32.

#: Grid cells (prefix sums, int64) held at once by :func:`_grid_partner_counts`.
_GRID_CELLS = 1 << 22


def _grid_dims(instance: Instance) -> tuple[np.ndarray, np.ndarray] | None:
    """(lowest rating, cells) per rating for the occupancy grid, or None if ratings are not
    integers or the grid of one patch would exceed :data:`_GRID_CELLS`."""
    r = instance.view_ratings_deg
    if r.size == 0 or not np.issubdtype(r.dtype, np.integer):
        return None
    low = r.min(axis=0).astype(np.int64)
    dims = (r.max(axis=0).astype(np.int64) - low + 1)
    if float(np.prod(dims.astype(float) + 1.0)) > _GRID_CELLS:
        return None
    return low, dims


def _pair_offsets(instance: Instance) -> list[list[tuple[int, int]]]:
    """Per rating, the integer difference intervals (one or two) in which a pair's lies."""
    out: list[list[tuple[int, int]]] = []
    for z in range(instance.n_ratings):
        lo = math.ceil(float(instance.rel_min_deg[z]))
        top = float(instance.rel_max_deg[z])
        hi = math.floor(top) if math.isfinite(top) else 1 << 40
        if lo > hi:
            out.append([])
        elif lo <= 0:
            out.append([(-hi, hi)])
        else:
            out.append([(-hi, -lo), (lo, hi)])
    return out


def _grid_pays(instance: Instance, views: np.ndarray) -> bool:
    """Whether counting the partners of ``views`` on the grid is cheaper than searching them
    view by view: the grid costs its cells and every view of each touched patch, a search
    about the views of its patch per added view (its windows' candidates, at most)."""
    dims_of = _grid_dims(instance)
    if dims_of is None:
        return False
    _, ptr = _views_by_patch(instance)
    sizes = np.diff(ptr)
    pk = instance.view_patch[views]
    touched = np.unique(pk)
    cells = float(np.prod(dims_of[1].astype(float) + 1.0))
    # weights from timings on lacus_mortis and r2_10m (30 to 300 nodes): a cell ~ a candidate
    grid_cost = touched.size * cells + 4.0 * float(sizes[touched].sum())
    search_cost = 2.0 * float(sizes[pk].sum())
    return grid_cost < search_cost


def _grid_partner_counts(instance: Instance, views: np.ndarray) -> np.ndarray | None:
    """For every instance view, how many of ``views`` (distinct instance views) pair with it,
    itself excepted: (V,) int64; None when the grid does not apply (see :func:`_grid_dims`)."""
    dims_of = _grid_dims(instance)
    if dims_of is None:
        return None
    low, dims = dims_of
    z_count = instance.n_ratings
    out = np.zeros(instance.n_views, dtype=np.int64)
    offsets = _pair_offsets(instance)
    if views.size == 0 or any(not o for o in offsets):
        return out
    by_patch, ptr = _views_by_patch(instance)
    cell = instance.view_ratings_deg.astype(np.int64) - low  # (V, Z) grid coordinates
    is_new = np.zeros(instance.n_views, dtype=bool)
    is_new[views] = True
    zero_inside = all(o[0][0] <= 0 <= o[0][1] for o in offsets)
    patches = np.unique(instance.view_patch[views])
    padded = dims + 1
    per_patch = int(np.prod(padded))
    chunk = max(1, _GRID_CELLS // per_patch)
    strides = np.r_[np.cumprod(padded[::-1])[::-1][1:], 1].astype(np.int64)

    for c0 in range(0, patches.size, chunk):
        ks = patches[c0:c0 + chunk]
        local = np.full(instance.n_patches, -1, dtype=np.int64)
        local[ks] = np.arange(ks.size)
        grid = np.zeros((ks.size, *padded), dtype=np.int64)  # index 0 of each axis: padding
        nv = views[local[instance.view_patch[views]] >= 0]
        np.add.at(grid, (local[instance.view_patch[nv]], *(cell[nv] + 1).T), 1)
        for ax in range(1, z_count + 1):
            np.cumsum(grid, axis=ax, out=grid)
        flat = grid.reshape(-1)
        # every view of these patches asks its boxes
        q = np.concatenate([by_patch[ptr[k]:ptr[k + 1]] for k in ks])
        base = local[instance.view_patch[q]] * per_patch
        total = np.zeros(q.size, dtype=np.int64)
        for box in itertools.product(*offsets):
            lo_c = np.column_stack([np.clip(cell[q, z] + box[z][0], 0, dims[z])
                                    for z in range(z_count)])
            hi_c = np.column_stack([np.clip(cell[q, z] + box[z][1] + 1, 0, dims[z])
                                    for z in range(z_count)])
            hi_c = np.maximum(hi_c, lo_c)  # empty boxes sum to 0
            for corner in itertools.product((0, 1), repeat=z_count):
                idx = base.copy()
                for z in range(z_count):
                    idx += (hi_c[:, z] if corner[z] else lo_c[:, z]) * strides[z]
                sign = 1 if (z_count - sum(corner)) % 2 == 0 else -1
                total += sign * flat[idx]
        if zero_inside:
            total -= is_new[q]
        out[q] = total
    return out


def views_with_a_partner(instance: Instance) -> np.ndarray:
    """(V,) bool: which instance views pair (eq. 11) with at least one other instance view.

    Counted on the occupancy grid when the ratings allow it, else found by window search;
    O(V) memory either way (``planner.bound`` uses it for the pair terms of its relaxation).
    """
    counts = _grid_partner_counts(instance, np.arange(instance.n_views))
    if counts is not None:
        return counts > 0
    has = np.zeros(instance.n_views, dtype=bool)
    views = np.arange(instance.n_views, dtype=np.int64)
    for qi, _v in _partners(instance, instance.view_patch.astype(np.int64),
                            _ratings32(instance), exclude=views):
        has[qi] = True
    return has


@dataclass(frozen=True, eq=False)
class _StateIndex:
    """What a state's accepted views contribute, for one instance (shared: never mutate)."""

    patch: np.ndarray  # (W,) int64, the accepted views' patches (a private copy)
    ratings: np.ndarray  # (W, Z) float, their ratings (a private copy)
    n_views: np.ndarray  # (P,) int64, accepted views per patch
    n_pairs: np.ndarray  # (P,) int64, stereo pairs among the accepted views of each patch
    partner_count: np.ndarray  # (V,) int64, accepted views each instance view pairs with
    cross: np.ndarray  # (P,) bool, an accepted view of the patch pairs with an instance view
    has_pair: np.ndarray  # (P,) bool, exact where a view is held and the answer matters
    achievable: np.ndarray  # (P,) float, achievable_per_patch(instance, state)


#: Distinct states kept per instance: a repair builds several scorers from one state.
_STATE_CACHE_SIZE = 8
_STATE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_STATE_LOCK = threading.Lock()


def _state_index(instance: Instance, s_patch: np.ndarray, s_rat: np.ndarray) -> _StateIndex:
    """The cached :class:`_StateIndex` of validated state views (patch (W,), ratings (W, Z)).

    Keyed by the views' exact bytes, not the state object: equal views give equal results,
    and a state whose arrays were changed in place can never hit a stale entry. On a miss,
    the cached entry whose views are the longest prefix of these is extended by the views
    after it (a mission only ever appends accepted views, so each new state costs its new
    views, not all of them); with no such entry the index is built from nothing.
    """
    s_patch = np.array(s_patch, dtype=np.int64, order="C")  # copies: kept in the entry
    s_rat = np.array(s_rat, dtype=float, order="C")
    key = (s_rat.shape, s_patch.tobytes(), s_rat.tobytes())
    with _STATE_LOCK:
        per_inst = _STATE_CACHE.setdefault(instance, {})
        hit = per_inst.pop(key, None)
        if hit is not None:
            per_inst[key] = hit  # most recently used last
            return hit
        base = _longest_prefix(per_inst.values(), s_patch, s_rat)
    if base is None:
        built = _build_state_index(instance, s_patch, s_rat)
    else:
        built = _extend_state_index(instance, base, s_patch, s_rat)
    with _STATE_LOCK:
        per_inst = _STATE_CACHE.setdefault(instance, {})
        per_inst[key] = built
        while len(per_inst) > _STATE_CACHE_SIZE:
            del per_inst[next(iter(per_inst))]
    return built


def _longest_prefix(entries: Iterable[_StateIndex], s_patch: np.ndarray,
                    s_rat: np.ndarray) -> _StateIndex | None:
    """The entry with the most views whose views (byte for byte) begin ``s_patch``/``s_rat``."""
    best: _StateIndex | None = None
    for e in entries:
        w0 = e.patch.size
        if (0 < w0 < s_patch.size and (best is None or w0 > best.patch.size)
                and e.ratings.shape[1:] == s_rat.shape[1:]
                and e.patch.tobytes() == s_patch[:w0].tobytes()
                and e.ratings.tobytes() == s_rat[:w0].tobytes()):
            best = e
    return best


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
    partner_count = np.zeros(v_count, dtype=np.int64)
    cross = np.zeros(p_count, dtype=bool)
    for w, v in _partners(instance, s_patch, s32):
        np.add.at(partner_count, v, 1)
        cross[s_patch[w]] = True
    return _finish_state_index(instance, s_patch, s_rat, n_views, n_pairs, partner_count,
                               cross, np.zeros(p_count, dtype=bool), None)


def _extend_state_index(instance: Instance, base: _StateIndex, s_patch: np.ndarray,
                        s_rat: np.ndarray) -> _StateIndex:
    """:func:`_build_state_index` of views that begin with ``base``'s, from ``base``: only the
    views after them are tested (among themselves, against ``base``'s views of their patches,
    and against the instance's). The counters are integers and every pair test is
    :func:`_pair_ok`'s (symmetric in its operands), so the result equals a rebuild exactly."""
    p_count = instance.n_patches
    w0 = base.patch.size
    new_patch, new32 = s_patch[w0:], s_rat[w0:].astype(np.float32)
    n_views = base.n_views + np.bincount(new_patch, minlength=p_count)
    n_pairs = base.n_pairs.copy()
    by_patch = np.argsort(new_patch, kind="stable")
    for i, j in _upper_pairs(new_patch[by_patch]):
        a, b = by_patch[i], by_patch[j]
        ok = _pair_ok(instance, new32, a, new32, b)
        n_pairs += np.bincount(new_patch[a[ok]], minlength=p_count)
    # each new view against the base's views of its patch
    old32 = base.ratings.astype(np.float32)
    old_order = np.argsort(base.patch, kind="stable")
    old_ptr = np.r_[0, np.cumsum(np.bincount(base.patch, minlength=p_count))].astype(np.int64)
    first = old_ptr[new_patch]
    for item, pos in _expand(first, old_ptr[new_patch + 1] - first):
        ok = _pair_ok(instance, new32, item, old32, old_order[pos])
        n_pairs += np.bincount(new_patch[item[ok]], minlength=p_count)
    partner_count = base.partner_count.copy()
    cross = base.cross.copy()
    for w, v in _partners(instance, new_patch, new32):
        np.add.at(partner_count, v, 1)
        cross[new_patch[w]] = True
    return _finish_state_index(instance, s_patch, s_rat, n_views, n_pairs, partner_count,
                               cross, base.has_pair, base.n_views > 0)


def _finish_state_index(instance: Instance, s_patch: np.ndarray, s_rat: np.ndarray,
                        n_views: np.ndarray, n_pairs: np.ndarray, partner_count: np.ndarray,
                        cross: np.ndarray, had_pair: np.ndarray,
                        was_held: np.ndarray | None) -> _StateIndex:
    """The :class:`_StateIndex` of the counters; ``had_pair``/``was_held`` are a prefix
    index's answers (exact for the patches it held), so only newly held patches are asked."""
    held = n_views > 0  # only patches the state holds views of can change
    single, stereo = instance.score_single, instance.score_stereo
    best = np.asarray(instance.best_score, dtype=float)
    known = cross | (n_pairs > 0)
    # whether the instance alone has a pair changes the value only where best_score is below
    # both candidate values; elsewhere max(best, value) is best either way
    moot = (best >= single + stereo) & (best >= single + 0.0)
    asked = held & ~moot if was_held is None else (held & ~moot & ~was_held)
    has_pair = had_pair | known
    ask = np.flatnonzero(asked & ~has_pair)
    if ask.size:
        has_pair[ask] = _patch_has_pair(instance, ask)
    value = single + np.where(has_pair, stereo, 0.0)
    achievable = np.array(instance.best_score, dtype=float)
    achievable[held] = np.maximum(achievable[held], value[held])
    return _StateIndex(patch=s_patch, ratings=s_rat, n_views=n_views, n_pairs=n_pairs,
                       partner_count=partner_count, cross=cross, has_pair=has_pair,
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

    With a data budget (:mod:`planner.downlink`) and ``nodes`` a route in the given order
    (feasible by time and distance), only the views of images that arrive home by the mission
    end count (the images' times from the route's earliest-start time line,
    :func:`planner.feasibility.schedule_ignoring_data`):
    the ground's model can use nothing else. A set of nodes that is no route has no time
    line, and all its views count (the estimate the incremental :class:`RouteScorer` makes
    too).
    """
    counted = _counted_nodes(instance, nodes, state)
    idx = (np.concatenate([np.arange(instance.node_view_ptr[n], instance.node_view_ptr[n + 1])
                           for n in counted]) if counted.size else np.zeros(0, dtype=np.int64))
    if instance.has_data_budget and idx.size:
        arrived = arrived_images(instance, nodes, state)
        if arrived is not None:
            idx = idx[np.isin(instance.view_image[idx], arrived)]
    s_patch, s_rat = _state_views(instance, state)
    patch = np.r_[instance.view_patch[idx], s_patch].astype(np.int64)
    ratings = np.vstack([instance.view_ratings_deg[idx].astype(float), s_rat])
    status = _status_of_views(instance, patch, ratings)
    return _make_score(instance, status, float(achievable_per_patch(instance, state).sum()))


def arrived_images(instance: Instance, nodes: Sequence[int],
                   state: MissionState | None = None) -> np.ndarray | None:
    """The images of route ``nodes`` that arrive home by the mission end, sorted (global
    indices), or ``None`` when ``nodes`` is no route by the rules of time and distance (no
    time line to send by). A route that overflows the storage is scored by what its queue
    would send (the checker refuses it; the searches compare such routes before the fit)."""
    timed = schedule_ignoring_data(instance, [int(n) for n in nodes], state)
    if timed is None:
        return None
    start = start_of(instance, state)
    dl = downlink_of(instance, timed.visits, t0_s=start.t_s,
                     backlog_B=float(state.stored_B) if state is not None else 0.0)
    return np.sort(dl.image[dl.arrived])


def score_plan(instance: Instance, plan, state: MissionState | None = None) -> Score:
    """Score a :class:`planner.plan.Plan` (its visited nodes; times are the checker's business)."""
    return score_route(instance, plan.nodes, state)


# ----- incremental scoring ---------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _PairTable:
    """Every pair of views, as CSR by view: O(pairs) memory, so only for small instances (the
    exact solver's model enumerates pairs anyway); the scorer never builds it."""

    partner_ptr: np.ndarray  # (V + 1,) int64
    partner: np.ndarray  # (sum,) int32, views pairing with each view (same patch, != self), ascending


_PAIR_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _pair_table(instance: Instance) -> _PairTable:
    """The :class:`_PairTable` of ``instance`` (cached)."""
    cached = _PAIR_CACHE.get(instance)
    if cached is not None:
        return cached
    views = np.arange(instance.n_views, dtype=np.int64)
    rows, cols = [], []
    for qi, v in _partners(instance, instance.view_patch.astype(np.int64), _ratings32(instance),
                           exclude=views):
        rows.append(qi)
        cols.append(v)
    row = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    col = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    srt = np.lexsort((col, row))
    ptr = np.r_[0, np.cumsum(np.bincount(row, minlength=instance.n_views))].astype(np.int64)
    table = _PAIR_CACHE[instance] = _PairTable(partner_ptr=ptr,
                                               partner=col[srt].astype(np.int32))
    return table


#: Up to this many nodes, :meth:`RouteScorer.add_many` adds them one by one.
_ADD_MANY_MIN = 16

#: Up to this many nodes, :meth:`RouteScorer.gains` loops over :meth:`RouteScorer.gain`.
_GAINS_LOOP_MAX = 4


def _sum_of(values: np.ndarray) -> float:
    """``values.sum()`` as :func:`_sum_by_item` adds one item's run (``np.add.reduceat``
    rounds differently from ``np.sum``), so ``gain`` and ``gains`` agree exactly."""
    return float(np.add.reduceat(values, [0])[0]) if values.size else 0.0


def _sum_by_item(keys: list, weight: np.ndarray, m: int, p_count: int,
                 presorted: bool = False) -> np.ndarray:
    """Per item ``i < m``: the sum of ``weight[k]`` over distinct keys ``i * p_count + k``.

    ``presorted``: the concatenated keys are already ascending (repeats allowed), so distinct
    keys come from dropping adjacent repeats, not from a hash ``np.unique``; the distinct
    keys, hence the sums, are the same either way.
    """
    out = np.zeros(m, dtype=float)
    u = np.concatenate(keys) if keys else np.zeros(0, dtype=np.int64)
    if presorted:
        u = u[np.r_[True, u[1:] != u[:-1]]] if u.size else u
    else:
        u = np.unique(u)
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
        self._index = _view_index(instance)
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
    def _self_pairs(self, node: int) -> tuple[np.ndarray, np.ndarray]:
        """Patches with a pair inside ``node``'s own views, and how many such pairs each."""
        ix = self._index
        lo, hi = int(ix.node_self_ptr[node]), int(ix.node_self_ptr[node + 1])
        return ix.self_patch_flat[lo:hi], ix.self_pairs_flat[lo:hi]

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
        self_patch, _ = self._self_pairs(node)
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
        newly cover are found as distinct ``position * P + patch`` keys, which come out sorted
        from the views in (node, patch) order (:attr:`_ViewIndex.node_patch_order`).
        """
        nodes = np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                           dtype=np.int64).reshape(-1)
        m = nodes.size
        if m <= _GAINS_LOOP_MAX:  # the vectorised pass costs ~5 gain() calls of set-up
            return np.array([self.gain(int(n)) for n in nodes], dtype=float)
        inst, tab, p_count = self.instance, self._index, self.instance.n_patches
        open_ = ~(self._visited[nodes] | self._excluded_mask[nodes])
        vptr, sptr = inst.node_view_ptr, tab.node_self_ptr
        single_keys, pair_keys = [], []
        # views in (node, patch) order: every item's keys come out ascending, in item order
        for item, pos in _expand(vptr[nodes], np.where(open_, vptr[nodes + 1] - vptr[nodes], 0)):
            v = tab.node_patch_order[pos]
            pk = inst.view_patch[v].astype(np.int64)
            first = self._n_views[pk] == 0
            single_keys.append(item[first] * p_count + pk[first])
            cand = (self._n_pairs[pk] == 0) & (self._partner_count[v] > 0)
            pair_keys.append(item[cand] * p_count + pk[cand])
        for item, j in _expand(sptr[nodes], np.where(open_, sptr[nodes + 1] - sptr[nodes], 0)):
            sp = tab.self_patch_flat[j]
            cand = self._n_pairs[sp] == 0
            pair_keys.append(item[cand] * p_count + sp[cand])
        return (_sum_by_item(single_keys, inst.score_single, m, p_count, presorted=True)
                + _sum_by_item(pair_keys, inst.score_stereo, m, p_count,
                               presorted=tab.self_patch_flat.size == 0))

    def loss(self, node: int) -> float:
        """Value that removing ``node`` would lose, equal bit for bit to what :meth:`remove`
        returns, without changing anything and without the partner search ``remove`` needs.

        Removing a node takes from each of its patches its views and the pairs they are in:
        the pairs of its view ``v`` are ``partner_count[v]``, which counts ``v``'s partners
        among the node's own views too, so the node's own pairs (:meth:`_self_pairs`) are in
        that sum twice and are taken off once. Only those patches are re-valued (as
        :meth:`_refresh`), on a copy of the per-patch values.
        """
        if not self._visited[node]:
            return 0.0
        inst = self.instance
        sl = inst.views_of(node)
        pk = inst.view_patch[sl]
        if pk.size == 0:
            return 0.0
        up, inv = np.unique(pk, return_inverse=True)
        views_lost = np.bincount(inv, minlength=up.size)
        pairs_lost = np.zeros(up.size, dtype=np.int64)
        np.add.at(pairs_lost, inv, self._partner_count[sl])
        patches, pairs = self._self_pairs(node)
        if patches.size:
            np.add.at(pairs_lost, np.searchsorted(up, patches), -pairs)
        has_pair = self._n_pairs[up] - pairs_lost > 0
        has_view = self._n_views[up] - views_lost > 0
        value = self._value.copy()
        value[up] = (inst.score_single[up] * (has_pair | has_view)
                     + inst.score_stereo[up] * has_pair)
        return self.total - float(value.sum())

    def losses(self, nodes: Iterable[int]) -> np.ndarray:
        """:meth:`loss` of each of ``nodes``, (len,) float."""
        return np.array([self.loss(int(n)) for n in nodes], dtype=float)

    # ----- updates ---------------------------------------------------------------------
    def add(self, node: int) -> float:
        """Count ``node``'s views; returns the gain. Adding a counted node is a no-op (0)."""
        if node in self._excluded:
            raise ValueError(f"node {node} was already visited (MissionState.visited_nodes)")
        if self._visited[node]:
            return 0.0
        before = self.total
        inst = self.instance
        sl = inst.views_of(node)
        pk = inst.view_patch[sl]
        np.add.at(self._n_pairs, pk, self._partner_count[sl])
        np.add.at(self._n_pairs, *self._self_pairs(node))
        np.add.at(self._partner_count, _node_partners(inst, node), 1)
        np.add.at(self._n_views, pk, 1)
        self._visited[node] = True
        self._refresh(pk)
        return self.total - before

    def add_many(self, nodes: Iterable[int]) -> float:
        """Count all of ``nodes`` at once; returns the gain. The counters end exactly as after
        adding the nodes one by one, but the partners of the new views are *counted* on an
        occupancy grid (:func:`_grid_partner_counts`) instead of searched view by view, so a
        whole plan or every node costs O(V), not one search per view."""
        arr = np.unique(np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                                   dtype=np.int64))
        if arr.size and (arr[0] < 0 or arr[-1] >= self.instance.n_nodes):
            raise ValueError(f"node outside 0..{self.instance.n_nodes - 1}")
        if arr.size and self._excluded_mask[arr].any():
            bad = int(arr[self._excluded_mask[arr]][0])
            raise ValueError(f"node {bad} was already visited (MissionState.visited_nodes)")
        arr = arr[~self._visited[arr]]
        inst = self.instance
        ptr = inst.node_view_ptr
        views = (np.concatenate([np.arange(ptr[n], ptr[n + 1]) for n in arr]) if arr.size
                 else np.zeros(0, dtype=np.int64))
        delta = (_grid_partner_counts(inst, views)
                 if arr.size > _ADD_MANY_MIN and _grid_pays(inst, views) else None)
        if delta is None:  # few nodes, or ratings the grid cannot hold: one by one
            before = self.total
            for n in arr:
                self.add(int(n))
            return self.total - before
        before = self.total
        pk = inst.view_patch[views]
        # pairs of a new view with a counted one, plus pairs among the new views (each twice)
        np.add.at(self._n_pairs, pk, self._partner_count[views])
        within = np.zeros(inst.n_patches, dtype=np.int64)
        np.add.at(within, pk, delta[views])
        self._n_pairs += within // 2
        self._partner_count += delta
        np.add.at(self._n_views, pk, 1)
        self._visited[arr] = True
        self._refresh(np.unique(pk))
        return self.total - before

    def remove(self, node: int) -> float:
        """Uncount ``node``'s views; returns the loss (>= 0). Removing an absent node is 0."""
        if not self._visited[node]:
            return 0.0
        before = self.total
        inst = self.instance
        sl = inst.views_of(node)
        pk = inst.view_patch[sl]
        np.add.at(self._partner_count, _node_partners(inst, node), -1)
        np.add.at(self._n_pairs, pk, -self._partner_count[sl])
        patches, pairs = self._self_pairs(node)
        np.add.at(self._n_pairs, patches, -pairs)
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
    scorer.add_many(nodes)
    return scorer
