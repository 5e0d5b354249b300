"""The predictor, incrementally: the model objective as a search adds and removes nodes.

:class:`ModelScorer` answers what :class:`planner.scoring.RouteScorer` answers (``gain``,
``gains``, ``loss``, ``add``, ``add_many``, ``remove``, ``total``, ``score``) for the model
objective, and its ``total`` equals :func:`planner.recon.predict.predict`'s value of the same
images (to rounding: sums taken in another order).

What it keeps, none of it quadratic in the instance:

- per patch, the footprint entries of the counted images that hold it (a small list each);
- per counted image, its model (component) and its matching neighbours (the view graph's
  edges among counted images);
- per model, its members, each patch's rate ``lambda`` and how many members show it, and
  its value.

Adding a node finds its images' entry pairs with the counted entries of the same patches
(:mod:`planner.recon.pairs` rules), hence its edges; the models those edges touch merge with
the node's images. One model touched: its rates gain the new pairs only. Several: the merged
model's rates are recomputed from its members' entries. Removing a node takes its pairs off
its model when the rest stays connected (a search through the stored edges), and recomputes
each piece when the rest falls apart. ``gains`` prices many nodes in one vectorised pass where
a node joins the main model alone (the usual case) and falls back to the general rule
otherwise.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.problem import Instance
from planner.recon.arrays import distinct, union
from planner.recon.graph import components, connected_pieces
from planner.recon.kernels import scan_new_images, stays_connected
from planner.recon.pairs import (
    angle_window,
    edge_log_odds_limit,
    entries_of_images,
    entry_pairs,
    match_log_odds,
    pair_features,
    pair_rates,
    support_probability,
)
from planner.recon.params import ReconParams
from planner.recon.score import ModelScore, make_model_score
from planner.recon.table import (
    ViewTable,
    entry_quality,
    node_inner_pairs,
    node_patches,
    view_table,
)
from planner.state import MissionState


@dataclass
class _Model:
    """One connected component of counted images."""

    members: set[int]
    rate: np.ndarray  # (P,) float
    shown: np.ndarray  # (P,) int64, members holding the patch
    value: float

    def key(self) -> tuple[float, int, int]:
        """The main model is the one of the largest key."""
        return (self.value, len(self.members), -min(self.members))

    def copy(self) -> _Model:
        return _Model(set(self.members), self.rate.copy(), self.shown.copy(), self.value)


@dataclass
class _Group:
    """What a set of new images makes with the models it touches: one future model."""

    images: list[int]
    absorbed: list[int]  # labels of the models it merges
    rate: np.ndarray
    shown: np.ndarray
    value: float
    changed: np.ndarray | None = None  # patches whose rate or shown changed (None: all)


class ModelScorer:
    """Incremental model objective of a set of visited nodes (see the module docstring).

    Parameters
    ----------
    instance : Instance
        With view geometry (:attr:`planner.problem.Instance.has_view_geometry`).
    params : ReconParams
    state : MissionState, optional
        Its ``images_taken`` are counted from the start (and cannot be removed); its
        ``visited_nodes`` cannot be added.
    """

    def __init__(self, instance: Instance, params: ReconParams,
                 state: MissionState | None = None) -> None:
        self.instance = instance
        self.params = params
        self.table: ViewTable = view_table(instance)
        self.quality = entry_quality(self.table, params.dense)
        t = self.table
        self._excluded = frozenset(state.visited_nodes) if state is not None else frozenset()
        self._excluded_mask = np.zeros(instance.n_nodes, dtype=bool)
        if self._excluded:
            ex = np.fromiter(self._excluded, dtype=np.int64)
            self._excluded_mask[ex[(ex >= 0) & (ex < instance.n_nodes)]] = True
        self._visited = np.zeros(instance.n_nodes, dtype=bool)
        self._comp = np.full(t.n_images, -1, dtype=np.int64)
        self._models: dict[int, _Model] = {}
        self._adj: dict[int, set[int]] = {}
        self._next_label = 0
        per_patch = np.bincount(t.entry_patch, minlength=t.n_patches)
        self._cap = max(4, int(min(per_patch.max(initial=0), 16)))
        self._plist = np.full((t.n_patches, self._cap), -1, dtype=np.int64)
        self._pcnt = np.zeros(t.n_patches, dtype=np.int64)
        self._ppos = np.full(t.entry_patch.size, -1, dtype=np.int64)
        self._main: int = -1
        self._image_cost = (params.objective.image_cost_share
                            * float(self.table.patch_weight_m2.sum()))
        self._n_plan_images = 0
        # gains kept between calls: node n's entry is valid while no patch of its footprint
        # (and not the main model as a whole) changed since it was computed
        self._version = 0
        self._patch_version = np.zeros(t.n_patches, dtype=np.int64)
        self._main_version = 0
        self._cached_at = np.full(instance.n_nodes, -1, dtype=np.int64)
        self._cached_delta = np.zeros(instance.n_nodes)
        self._cached_own = np.zeros(instance.n_nodes)
        mp, dp = params.match, params.dense
        self._match_args = np.array([mp.intercept, mp.overlap_weight, mp.min_overlap,
                                     mp.view_angle_scale_deg, mp.range_ratio_scale,
                                     mp.sun_azimuth_scale_deg, mp.sun_elevation_scale_deg,
                                     edge_log_odds_limit(mp)], dtype=float)
        cos_lo, cos_hi = angle_window(dp)
        self._dense_args = np.array([dp.pair_rate, cos_lo, cos_hi, dp.sun_azimuth_scale_deg,
                                     dp.sun_elevation_scale_deg], dtype=float)
        taken = (np.zeros(0, dtype=np.int64) if state is None
                 else distinct(np.asarray(state.images_taken, dtype=np.int64)))
        if taken.size and (taken[0] < 0 or taken[-1] >= t.n_images):
            raise ValueError(f"MissionState.images_taken holds an image outside "
                             f"0..{t.n_images - 1}")
        self._fixed = frozenset(int(i) for i in taken)
        if taken.size:
            self._commit(self._plan_add(taken), taken)

    # ----- queries ---------------------------------------------------------------------
    @property
    def nodes(self) -> list[int]:
        """The counted nodes, ascending."""
        return [int(n) for n in np.flatnonzero(self._visited)]

    def __contains__(self, node: int) -> bool:
        return bool(self._visited[node])

    @property
    def gross_total(self) -> float:
        """The main model's value, before the plan's image cost."""
        return self._models[self._main].value if self._main >= 0 else 0.0

    @property
    def total(self) -> float:
        """The objective: the main model's value less the cost of the plan's own images."""
        return self.gross_total - self._image_cost * self._n_plan_images

    def _cost_of(self, imgs: np.ndarray) -> float:
        """What ``imgs`` (images of one node) cost the plan (the state's images: nothing)."""
        if self._image_cost == 0.0:
            return 0.0
        n = sum(1 for i in imgs.tolist() if i not in self._fixed)
        return self._image_cost * n

    @property
    def counted_images(self) -> np.ndarray:
        """The counted images (the state's and the nodes'), ascending."""
        return np.flatnonzero(self._comp >= 0)

    def score(self) -> ModelScore:
        """The full :class:`planner.recon.score.ModelScore` of the counted set."""
        imgs = self.counted_images
        main = self._models.get(self._main)
        labels = self._comp[imgs]
        sizes = sorted((len(m.members) for m in self._models.values()), reverse=True)
        p_count = self.table.n_patches
        return make_model_score(self.table, self.params,
                                rate=main.rate if main else np.zeros(p_count),
                                shown=(main.shown > 0) if main else np.zeros(p_count, bool),
                                value=self.total, n_images=int(imgs.size),
                                n_registered=int(np.sum(labels == self._main)) if main else 0,
                                model_sizes=sizes)

    @property
    def status(self) -> np.ndarray:
        return self.score().status

    def images_of(self, node: int) -> np.ndarray:
        ptr = self.instance.node_image_ptr
        return np.arange(ptr[node], ptr[node + 1], dtype=np.int64)

    def _open(self, node: int) -> bool:
        return not (self._visited[node] or node in self._excluded)

    def gain(self, node: int) -> float:
        """Value that adding ``node`` would add (0 if it is counted already or excluded)."""
        if not self._open(node):
            return 0.0
        imgs = self.images_of(node)
        imgs = imgs[self._comp[imgs] < 0]
        if imgs.size == 0:
            return 0.0
        return self._value_after(self._plan_add(imgs)[0]) - self.gross_total - self._cost_of(imgs)

    def gains(self, nodes: Iterable[int]) -> np.ndarray:
        """:meth:`gain` of each of ``nodes``, (len,) float (to rounding)."""
        arr = np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                         dtype=np.int64).reshape(-1)
        if arr.size == 0:
            return np.zeros(0, dtype=float)
        uniq, back = np.unique(arr, return_inverse=True)
        out = self._gross_gains(uniq)
        if self._image_cost:
            ptr = self.instance.node_image_ptr
            open_ = ~(self._visited[uniq] | self._excluded_mask[uniq])
            out -= np.where(open_, self._image_cost * (ptr[uniq + 1] - ptr[uniq]), 0.0)
        return out[back]

    def _gross_gains(self, uniq: np.ndarray) -> np.ndarray:
        """The main model's gain of each of the distinct ``uniq`` (image cost left out)."""
        out = np.zeros(uniq.size)
        main = self._models.get(self._main)
        fresh = self._cache_valid(uniq) if main is not None else np.zeros(uniq.size, bool)
        if main is not None and fresh.any():
            hit = uniq[fresh]
            out[fresh] = (np.maximum(main.value + self._cached_delta[hit], self._cached_own[hit])
                          - main.value)
        todo = np.flatnonzero(~fresh)
        if todo.size:
            fast, slow = self._gains_fast(uniq[todo])
            out[todo] = fast
            for i in todo[slow].tolist():
                imgs = self.images_of(int(uniq[i]))
                out[i] = self.gain(int(uniq[i])) + self._cost_of(imgs[self._comp[imgs] < 0])
        return out

    def _cache_valid(self, nodes: np.ndarray) -> np.ndarray:
        """(len,) bool: the cached gain parts of ``nodes`` still hold."""
        at = self._cached_at[nodes]
        ok = at >= self._main_version
        if not ok.any():
            return ok
        ptr, patch = node_patches(self.table)
        lo, hi = ptr[nodes], ptr[nodes + 1]
        newest = np.zeros(nodes.size, dtype=np.int64)
        has = hi > lo
        if has.any():
            vals = self._patch_version[patch[entries_of_images_range(lo[has], hi[has])]]
            starts = np.r_[0, np.cumsum(hi[has] - lo[has])[:-1]]
            newest[has] = np.maximum.reduceat(vals, starts)
        return ok & (newest <= at)

    def _touch(self, entries: np.ndarray) -> None:
        """The patches of ``entries`` changed: gains cached before are stale there."""
        self._version += 1
        self._patch_version[self.table.entry_patch[entries]] = self._version

    def _touch_all(self) -> None:
        self._version += 1
        self._main_version = self._version

    def improved_patches(self, node: int) -> np.ndarray:
        """Patches whose predicted probability or shown flag ``node`` would raise, sorted."""
        if not self._open(node):
            return np.zeros(0, dtype=np.int64)
        imgs = self.images_of(node)
        imgs = imgs[self._comp[imgs] < 0]
        if imgs.size == 0:
            return np.zeros(0, dtype=np.int64)
        groups = self._plan_add(imgs)[0]
        main = self._models.get(self._main)
        best = max(groups, key=lambda g: g.value, default=None)
        if best is None or (main is not None and best.value <= main.value):
            return np.zeros(0, dtype=np.int64)
        old_rate = main.rate if main is not None else np.zeros(self.table.n_patches)
        old_shown = main.shown if main is not None else np.zeros(self.table.n_patches, np.int64)
        better = ((support_probability(best.rate, self.params.dense)
                   > support_probability(old_rate, self.params.dense) + 1e-12)
                  | ((best.shown > 0) & (old_shown == 0)))
        return np.flatnonzero(better & (self.table.patch_weight_m2 > 0))

    def loss(self, node: int) -> float:
        """Value that removing ``node`` would lose, without changing anything."""
        if not self._visited[node]:
            return 0.0
        imgs = self.images_of(node)
        pieces = self._plan_remove(imgs)
        return (self.gross_total - self._value_after_remove(pieces)
                - self._cost_of(imgs[self._comp[imgs] >= 0]))

    def losses(self, nodes: Iterable[int]) -> np.ndarray:
        """:meth:`loss` of each of ``nodes``, (len,) float (to rounding), in one pass where a
        node's images are all in the main model and the rest of it stays connected."""
        arr = np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                         dtype=np.int64).reshape(-1)
        out = np.zeros(arr.size)
        main = self._models.get(self._main)
        if arr.size == 0 or main is None:
            return out
        t = self.table
        ptr = self.instance.node_image_ptr
        visited = self._visited[arr]
        lo, hi = ptr[arr], ptr[arr + 1]
        imgs = entries_of_images_range(lo, hi)
        owner = np.repeat(np.arange(arr.size), hi - lo)
        fixed = np.isin(imgs, np.fromiter(self._fixed, dtype=np.int64)) if self._fixed else \
            np.zeros(imgs.size, dtype=bool)
        in_main = (self._comp[imgs] == self._main) & ~fixed
        n_in = np.bincount(owner, weights=in_main, minlength=arr.size)
        n_counted = np.bincount(owner, weights=(self._comp[imgs] >= 0) & ~fixed,
                                minlength=arr.size)
        # none of its images in the main model: the main model keeps its value (0); some in
        # it, some in another model: the general rule
        fast = visited & (n_in > 0) & (n_in == n_counted)
        slow = visited & (n_in > 0) & ~fast
        # the rest of the main model must stay connected
        members = np.array(sorted(main.members), dtype=np.int64)
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[members] = np.arange(members.size)
        a_ptr, a_nbr = self._adjacency_csr(members, local)
        for x in np.flatnonzero(fast).tolist():
            removed = np.zeros(members.size, dtype=np.bool_)
            removed[local[imgs[owner == x]]] = True
            if not stays_connected(a_ptr, a_nbr, removed):
                fast[x] = False
                slow[x] = True
        if fast.any():
            f_imgs = imgs[fast[owner]]
            f_owner = owner[fast[owner]]
            _, _, ents, rate = self._scan(f_imgs, self._main)
            own = np.full(t.n_images, -1, dtype=np.int64)
            own[f_imgs] = f_owner
            e_owner = own[t.entry_image[ents]]
            p_count = t.n_patches
            key = e_owner * p_count + t.entry_patch[ents]
            keys, inv = np.unique(key, return_inverse=True)
            removed_rate = np.bincount(inv, weights=rate, minlength=keys.size)
            lost_shown = np.bincount(inv, minlength=keys.size)
            # pairs among a node's own images were met from both sides: add one back
            iptr, inner_a, inner_b = node_inner_pairs(t)
            nodes_f = arr[distinct(f_owner)]
            sel = entries_of_images_range(iptr[nodes_f], iptr[nodes_f + 1])
            ia, ib = inner_a[sel], inner_b[sel]
            both = (own[t.entry_image[ia]] >= 0) & (own[t.entry_image[ib]] >= 0)
            ia, ib = ia[both], ib[both]
            if ia.size:
                back = pair_rates(t, self.quality, ia, ib, self.params.dense)
                np.add.at(removed_rate, np.searchsorted(keys, own[t.entry_image[ia]] * p_count
                                                        + t.entry_patch[ia]), -back)
            k = keys % p_count
            rate_new = np.maximum(main.rate[k] - removed_rate, 0.0)
            shown_new = main.shown[k] - lost_shown
            eps = self.params.objective.first_view_weight
            d = t.patch_weight_m2[k] * (
                support_probability(rate_new, self.params.dense)
                - support_probability(main.rate[k], self.params.dense)
                + eps * ((shown_new > 0).astype(float) - (main.shown[k] > 0)))
            delta = np.bincount(keys // p_count, weights=d, minlength=arr.size)
            others = max((m.value for c, m in self._models.items() if c != self._main),
                         default=0.0)
            out[fast] = self.gross_total - np.maximum(main.value + delta[fast], others)
        if self._image_cost:  # a node removed saves its images' cost
            for x in np.flatnonzero(visited & ~slow).tolist():
                imgs = self.images_of(int(arr[x]))
                out[x] -= self._cost_of(imgs[self._comp[imgs] >= 0])
        for x in np.flatnonzero(slow).tolist():
            out[x] = self.loss(int(arr[x]))
        return out

    def _adjacency_csr(self, members: np.ndarray, local: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The view graph among ``members`` as CSR over their local indices."""
        nbrs = [np.array([local[v] for v in self._adj.get(int(i), ()) if local[v] >= 0],
                         dtype=np.int64) for i in members.tolist()]
        ptr = np.r_[0, np.cumsum([x.size for x in nbrs])].astype(np.int64)
        nbr = np.concatenate(nbrs) if nbrs else np.zeros(0, dtype=np.int64)
        return ptr, nbr.astype(np.int64)

    # ----- updates ---------------------------------------------------------------------
    def add(self, node: int) -> float:
        """Count ``node``'s images; returns the gain. Adding a counted node is a no-op (0)."""
        if node in self._excluded:
            raise ValueError(f"node {node} was already visited (MissionState.visited_nodes)")
        if self._visited[node]:
            return 0.0
        before = self.total
        self._visited[node] = True
        imgs = self.images_of(node)
        imgs = imgs[self._comp[imgs] < 0]
        if imgs.size:
            self._commit(self._plan_add(imgs), imgs)
        self._n_plan_images += sum(1 for i in imgs.tolist() if i not in self._fixed)
        return self.total - before

    def add_many(self, nodes: Iterable[int]) -> float:
        """Count all of ``nodes``; returns the gain. The models are rebuilt from all counted
        images at once (one pass over their entry pairs, not one per node)."""
        arr = np.unique(np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                                   dtype=np.int64))
        if arr.size and (arr[0] < 0 or arr[-1] >= self.instance.n_nodes):
            raise ValueError(f"node outside 0..{self.instance.n_nodes - 1}")
        if arr.size and self._excluded_mask[arr].any():
            bad = int(arr[self._excluded_mask[arr]][0])
            raise ValueError(f"node {bad} was already visited (MissionState.visited_nodes)")
        arr = arr[~self._visited[arr]]
        if arr.size <= 2:
            before = self.total
            for n in arr.tolist():
                self.add(int(n))
            return self.total - before
        before = self.total
        self._visited[arr] = True
        ptr = self.instance.node_image_ptr
        new = np.concatenate([np.arange(ptr[n], ptr[n + 1]) for n in arr]).astype(np.int64)
        new = new[self._comp[new] < 0]
        self._rebuild(union(self.counted_images, new))
        self._n_plan_images += sum(1 for i in new.tolist() if i not in self._fixed)
        return self.total - before

    def remove(self, node: int) -> float:
        """Uncount ``node``'s images; returns the loss (>= 0). Removing an absent node is 0."""
        if not self._visited[node]:
            return 0.0
        before = self.total
        imgs = self.images_of(node)
        pieces = self._plan_remove(imgs)
        self._visited[node] = False
        self._n_plan_images -= sum(1 for i in imgs.tolist()
                                   if self._comp[i] >= 0 and i not in self._fixed)
        self._commit_remove(imgs, pieces)
        return before - self.total

    def copy(self) -> ModelScorer:
        """An independent scorer with the same counted set."""
        other = object.__new__(ModelScorer)
        other.__dict__.update(self.__dict__)
        for name in ("_visited", "_comp", "_plist", "_pcnt", "_ppos", "_patch_version",
                     "_cached_at", "_cached_delta", "_cached_own"):
            setattr(other, name, getattr(self, name).copy())
        other._models = {k: m.copy() for k, m in self._models.items()}
        other._adj = {k: set(v) for k, v in self._adj.items()}
        return other

    # ----- counted entries per patch ---------------------------------------------------
    def _counted_partners(self, entries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every (new entry, counted entry) on one patch: (M,), (M,) entry ids."""
        t = self.table
        k = t.entry_patch[entries]
        cnt = self._pcnt[k]
        total = int(cnt.sum())
        if total == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        new = np.repeat(entries, cnt)
        off = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        old = self._plist[np.repeat(k, cnt), off]
        return new, old

    def _scan(self, imgs: np.ndarray, target: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Edges of the uncounted ``imgs`` to counted images (new, old), their entries, and
        each entry's rate with the counted images of model ``target``
        (:func:`planner.recon.kernels.scan_new_images`)."""
        t = self.table
        ptr = t.foot_ptr
        counts = ptr[imgs + 1] - ptr[imgs]
        ents = entries_of_images(t, imgs)
        img_ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
        e_new, e_old, rate = scan_new_images(
            ents, img_ptr, imgs.astype(np.int64), self._plist, self._pcnt, t.entry_image,
            t.entry_patch, t.entry_ray, t.entry_log_range, t.entry_area_m2, t.image_area_m2,
            t.image_sun_az_deg, t.image_sun_el_deg, self._comp, int(target), self.quality,
            self._match_args, self._dense_args)
        return e_new, e_old, ents, rate

    def _insert_entries(self, entries: np.ndarray) -> None:
        t = self.table
        k = t.entry_patch[entries]
        need = int(np.bincount(k, minlength=t.n_patches).max(initial=0) + self._pcnt.max())
        if need > self._cap:
            cap = max(need, 2 * self._cap)
            grown = np.full((t.n_patches, cap), -1, dtype=np.int64)
            grown[:, :self._cap] = self._plist
            self._plist, self._cap = grown, cap
        order = np.argsort(k, kind="stable")
        ks, es = k[order], entries[order]
        first = np.r_[0, np.flatnonzero(np.diff(ks)) + 1]
        rank = np.arange(ks.size) - np.repeat(first, np.diff(np.r_[first, ks.size]))
        pos = self._pcnt[ks] + rank
        self._plist[ks, pos] = es
        self._ppos[es] = pos
        np.add.at(self._pcnt, ks, 1)

    def _drop_entries(self, entries: np.ndarray) -> None:
        t = self.table
        for e in entries.tolist():
            k = int(t.entry_patch[e])
            pos = int(self._ppos[e])
            last = int(self._pcnt[k]) - 1
            moved = int(self._plist[k, last])
            self._plist[k, pos] = moved
            self._ppos[moved] = pos
            self._plist[k, last] = -1
            self._ppos[e] = -1
            self._pcnt[k] = last

    # ----- the general rule --------------------------------------------------------------
    def _edges(self, ea: np.ndarray, eb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The image pairs among entry pairs that pass the match rule."""
        if ea.size == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        a, b, f = pair_features(self.table, ea, eb)
        p = self.params.match
        z = match_log_odds(f["overlap"], f["view_angle_deg"], f["ln_range_ratio"],
                           f["sun_az_deg"], f["sun_el_deg"], p)
        ok = (z >= edge_log_odds_limit(p)) & (f["overlap"] >= p.min_overlap)
        return a[ok], b[ok]

    def _rates(self, ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
        """(P,) the rates the entry pairs add."""
        t = self.table
        if ea.size == 0:
            return np.zeros(t.n_patches)
        return np.bincount(t.entry_patch[ea], weights=pair_rates(t, self.quality, ea, eb,
                                                                 self.params.dense),
                           minlength=t.n_patches)

    def _shown(self, images: np.ndarray) -> np.ndarray:
        t = self.table
        ents = entries_of_images(t, images)
        return np.bincount(t.entry_patch[ents], minlength=t.n_patches).astype(np.int64)

    def _value(self, rate: np.ndarray, shown: np.ndarray) -> float:
        w = self.table.patch_weight_m2
        prob = support_probability(rate, self.params.dense)
        return float(np.sum(w * (prob + self.params.objective.first_view_weight * (shown > 0))))

    def _scratch(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rates and shown counts of a model of ``images``, from nothing."""
        ents = entries_of_images(self.table, images)
        ea, eb = entry_pairs(self.table, ents)
        return self._rates(ea, eb), self._shown(images)

    def _plan_add(self, imgs: np.ndarray) -> tuple[list[_Group], tuple[np.ndarray, np.ndarray]]:
        """The models the uncounted images ``imgs`` would make with the counted ones, and the
        edges they would add (pairs of image ids)."""
        t = self.table
        new_e, old_e, ents, rate_main = self._scan(imgs, self._main)
        ia, ib = entry_pairs(t, ents)  # among the new images themselves
        ja, jb = self._edges(ia, ib)
        n_new = imgs.size
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[imgs] = np.arange(n_new)
        touched = distinct(self._comp[old_e])
        tok = n_new + np.searchsorted(touched, self._comp[old_e])
        lab = components(n_new + touched.size, np.r_[local[new_e], local[ja]],
                         np.r_[tok, local[jb]])
        ent_lab = lab[local[t.entry_image[ents]]]
        inner_lab = lab[local[t.entry_image[ia]]]
        inner_ok = inner_lab == lab[local[t.entry_image[ib]]]
        touched_lab = lab[n_new:]
        groups: list[_Group] = []
        for g in distinct(lab[:n_new]).tolist():
            g_imgs = imgs[lab[:n_new] == g]
            absorbed = touched[touched_lab == g].tolist()
            inner = inner_ok & (inner_lab == g)
            if not absorbed:
                rate = self._rates(ia[inner], ib[inner])
                shown = self._shown(g_imgs)
                groups.append(_Group(g_imgs.tolist(), [], rate, shown, self._value(rate, shown)))
                continue
            base_label = max(absorbed, key=lambda c: len(self._models[c].members))
            base = self._models[base_label]
            pa, pb = [ia[inner]], [ib[inner]]
            add_shown = self._shown(g_imgs)
            add_rate_parts = []
            mine = ent_lab == g
            if len(absorbed) == 1 and base_label == self._main:
                add_rate_parts.append(np.bincount(t.entry_patch[ents[mine]],
                                                  weights=rate_main[mine],
                                                  minlength=t.n_patches))
            else:  # pairs with every absorbed model, found again
                na, nb = self._counted_partners(ents[mine])
                sel = np.isin(self._comp[t.entry_image[nb]], absorbed)
                pa.append(na[sel])
                pb.append(nb[sel])
            if len(absorbed) > 1:  # the smaller models' own rates and their cross pairs
                small = [c for c in absorbed if c != base_label]
                s_imgs = np.fromiter((i for c in small for i in self._models[c].members),
                                     dtype=np.int64)
                s_ents = entries_of_images(t, s_imgs)
                xa, xb = self._counted_partners(s_ents)
                ca, cb = self._comp[t.entry_image[xa]], self._comp[t.entry_image[xb]]
                keep = (ca != cb) & np.isin(cb, absorbed)
                # two smaller models' pairs are met from both sides: keep one
                keep &= (cb == base_label) | (t.entry_image[xa] < t.entry_image[xb])
                pa.append(xa[keep])
                pb.append(xb[keep])
                for c in small:
                    add_rate_parts.append(self._models[c].rate)
                    add_shown = add_shown + self._models[c].shown
            add_rate = self._rates(np.concatenate(pa), np.concatenate(pb))
            for part in add_rate_parts:
                add_rate = add_rate + part
            rate = base.rate + add_rate
            shown = base.shown + add_shown
            changed = np.flatnonzero((add_rate != 0) | (add_shown != 0))
            w = t.patch_weight_m2[changed]
            eps = self.params.objective.first_view_weight
            prob_new = support_probability(rate[changed], self.params.dense)
            prob_old = support_probability(base.rate[changed], self.params.dense)
            delta = float(np.sum(w * (prob_new - prob_old
                                      + eps * ((shown[changed] > 0).astype(float)
                                               - (base.shown[changed] > 0)))))
            groups.append(_Group(g_imgs.tolist(), absorbed, rate, shown, base.value + delta,
                                 changed))
        return groups, (np.r_[new_e, ja], np.r_[old_e, jb])

    def _value_after(self, groups: list[_Group]) -> float:
        absorbed = {c for g in groups for c in g.absorbed}
        best = max((m.value for c, m in self._models.items() if c not in absorbed), default=0.0)
        return max([best, *(g.value for g in groups)])

    def _commit(self, planned: tuple[list[_Group], tuple[np.ndarray, np.ndarray]],
                imgs: np.ndarray) -> None:
        """Apply :meth:`_plan_add`'s outcome for the new images ``imgs``."""
        t = self.table
        groups, (ea_, eb_) = planned
        ents = entries_of_images(t, imgs)
        old_main = self._models.get(self._main)
        old_members = old_main.members if old_main is not None else set()
        changed = [ents]
        for a, b in zip(ea_.tolist(), eb_.tolist(), strict=True):
            self._adj.setdefault(a, set()).add(b)
            self._adj.setdefault(b, set()).add(a)
        for g in groups:
            members = set(g.images)
            for c in g.absorbed:
                gone = self._models.pop(c).members
                if c != self._main and len(g.absorbed) > 1:
                    changed.append(entries_of_images(t, np.fromiter(gone, dtype=np.int64)))
                members |= gone
            label = self._next_label
            self._next_label += 1
            self._models[label] = _Model(members, g.rate, g.shown, g.value)
            self._comp[np.fromiter(members, dtype=np.int64)] = label
        self._insert_entries(ents)
        self._pick_main()
        self._touch(np.concatenate(changed))
        if not old_members <= self._models[self._main].members:
            self._touch_all()

    def _pick_main(self) -> None:
        self._main = (max(self._models, key=lambda c: self._models[c].key())
                      if self._models else -1)

    def _plan_remove(self, imgs: np.ndarray) -> dict[int, list[tuple[list[int], np.ndarray,
                                                                      np.ndarray, float]]]:
        """Per model that loses images: its pieces after the loss (members, rate, shown, value)."""
        t = self.table
        imgs = np.array([i for i in imgs.tolist() if self._comp[i] >= 0 and i not in self._fixed],
                        dtype=np.int64)
        out: dict[int, list[tuple[list[int], np.ndarray, np.ndarray, float]]] = {}
        gone = set(imgs.tolist())
        for c in sorted({int(self._comp[i]) for i in imgs.tolist()}):
            model = self._models[c]
            rest = [i for i in model.members if i not in gone]
            lost = np.array(sorted(model.members & gone), dtype=np.int64)
            if not rest:
                out[c] = []
                continue
            pieces = connected_pieces(rest, self._adj)
            if len(pieces) == 1:
                ents = entries_of_images(t, lost)
                na, nb = self._counted_partners(ents)
                keep = (self._comp[t.entry_image[nb]] == c)
                # pairs inside the lost images are met twice (once from each side): keep one
                lost_b = np.isin(t.entry_image[nb], lost)
                keep &= ~lost_b | (t.entry_image[na] < t.entry_image[nb])
                rate = np.maximum(model.rate - self._rates(na[keep], nb[keep]), 0.0)
                shown = model.shown - self._shown(lost)
                out[c] = [(pieces[0], rate, shown, self._value(rate, shown))]
            else:
                got = []
                for piece in pieces:
                    rate, shown = self._scratch(np.array(piece, dtype=np.int64))
                    got.append((piece, rate, shown, self._value(rate, shown)))
                out[c] = got
        return out

    def _value_after_remove(self, pieces: dict) -> float:
        best = max((m.value for c, m in self._models.items() if c not in pieces), default=0.0)
        vals = [v for got in pieces.values() for (_, _, _, v) in got]
        return max([best, *vals])

    def _commit_remove(self, imgs: np.ndarray, pieces: dict) -> None:
        t = self.table
        imgs = np.array([i for i in imgs.tolist() if self._comp[i] >= 0 and i not in self._fixed],
                        dtype=np.int64)
        old_main = self._models.get(self._main)
        kept = (old_main.members - set(imgs.tolist())) if old_main is not None else set()
        for c, got in pieces.items():
            del self._models[c]
            for members, rate, shown, value in got:
                label = self._next_label
                self._next_label += 1
                self._models[label] = _Model(set(members), rate, shown, value)
                self._comp[np.array(members, dtype=np.int64)] = label
        for i in imgs.tolist():
            for nb in self._adj.pop(i, set()):
                self._adj.get(nb, set()).discard(i)
        self._comp[imgs] = -1
        ents = entries_of_images(t, imgs)
        self._drop_entries(ents)
        self._pick_main()
        self._touch(ents)
        new_main = self._models.get(self._main)
        if new_main is None or new_main.members != kept:
            self._touch_all()

    def _rebuild(self, images: np.ndarray) -> None:
        """Every model from nothing, for the counted images ``images``."""
        t = self.table
        ents = entries_of_images(t, images)
        ea, eb = entry_pairs(t, ents)
        a, b = self._edges(ea, eb)
        self._adj = {}
        for x, y in zip(a.tolist(), b.tolist(), strict=True):
            self._adj.setdefault(x, set()).add(y)
            self._adj.setdefault(y, set()).add(x)
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[images] = np.arange(images.size)
        lab = components(images.size, local[a], local[b])
        self._comp[:] = -1
        self._models = {}
        for g in distinct(lab).tolist():
            members = images[lab == g]
            rate, shown = self._scratch(members)
            label = self._next_label
            self._next_label += 1
            self._models[label] = _Model(set(members.tolist()), rate, shown,
                                         self._value(rate, shown))
            self._comp[members] = label
        self._plist[:] = -1
        self._pcnt[:] = 0
        self._ppos[:] = -1
        self._insert_entries(ents)
        self._pick_main()
        self._touch_all()

    # ----- many gains at once ------------------------------------------------------------
    def _gains_fast(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gains of the nodes whose images all join the main model alone (every edge they
        have goes to it, directly or through another of their images), in one pass; and a
        mask of the others, for :meth:`gain`."""
        t = self.table
        m = nodes.size
        out = np.zeros(m, dtype=float)
        slow = np.zeros(m, dtype=bool)
        is_open = ~(self._visited[nodes] | self._excluded_mask[nodes])
        main = self._models.get(self._main)
        ptr = self.instance.node_image_ptr
        cand = np.flatnonzero(is_open)
        if cand.size == 0:
            return out, slow
        if main is None:
            return self._gains_from_nothing(nodes, cand)
        imgs = entries_of_images_range(ptr[nodes[cand]], ptr[nodes[cand] + 1])
        owner = np.repeat(cand, ptr[nodes[cand] + 1] - ptr[nodes[cand]])
        fresh = self._comp[imgs] < 0
        imgs, owner = imgs[fresh], owner[fresh]
        if imgs.size == 0:
            return out, slow
        owner_of_img = np.full(t.n_images, -1, dtype=np.int64)
        owner_of_img[imgs] = owner
        new_e, old_e, ents, rate_main = self._scan(imgs, self._main)
        # pairs among each node's own images
        iptr, inner_a, inner_b = node_inner_pairs(t)
        sel = entries_of_images_range(iptr[nodes[cand]], iptr[nodes[cand] + 1])
        ia, ib = inner_a[sel], inner_b[sel]
        fresh_pair = (self._comp[t.entry_image[ia]] < 0) & (self._comp[t.entry_image[ib]] < 0)
        ia, ib = ia[fresh_pair], ib[fresh_pair]
        ja, jb = self._inner_edges(nodes[cand], self._comp < 0)
        other = self._comp[old_e] != self._main
        linked = np.zeros(t.n_images, dtype=bool)
        linked[new_e[~other]] = True
        # images joined to a linked image of their node are linked too
        if ja.size:
            for _ in range(int(np.max(np.bincount(owner, minlength=m), initial=1))):
                grow = linked[ja] != linked[jb]
                if not grow.any():
                    break
                linked[ja[grow]] = True
                linked[jb[grow]] = True
        links_main = np.zeros(m, dtype=bool)
        links_main[owner[linked[imgs]]] = True
        # what a node's images outside the main model could be worth at most: the models
        # they touch plus every patch they show, certain and shown; below the main model's
        # value they change nothing, else (or when they merge another model into the main
        # one) the general rule decides
        other_best = np.zeros(m)
        np.maximum.at(other_best, owner_of_img[new_e[other]],
                      np.array([self._models[int(c)].value for c in self._comp[old_e[other]]]))
        touches_other = np.zeros(m, dtype=bool)
        touches_other[owner_of_img[new_e[other]]] = True
        loose = ~linked[t.entry_image[ents]]
        reach = np.bincount(owner_of_img[t.entry_image[ents[loose]]],
                            weights=t.patch_weight_m2[t.entry_patch[ents[loose]]], minlength=m)
        cap = self.params.objective.first_view_weight + self.params.dense.max_coverage
        # the images not joined to the main model, where they touch no other model, make
        # models of their own: the best of them exactly
        plain = is_open & ~touches_other
        loose_img = np.zeros(t.n_images, dtype=bool)
        loose_img[imgs[~linked[imgs]]] = True
        own, own_slow = self._gains_from_nothing(nodes, np.flatnonzero(plain), loose_img)
        slow |= (touches_other & links_main) | (touches_other
                                                & (other_best + cap * reach >= main.value))
        slow[plain] = own_slow[plain]
        slow &= is_open
        ok_ent = ~slow[owner_of_img[t.entry_image[ents]]] & linked[t.entry_image[ents]]
        ok_in = (~slow[owner_of_img[t.entry_image[ia]]] & linked[t.entry_image[ia]]
                 & linked[t.entry_image[ib]])
        pa = np.r_[ents[ok_ent], ia[ok_in]]
        rates = np.r_[rate_main[ok_ent],
                      pair_rates(t, self.quality, ia[ok_in], ib[ok_in], self.params.dense)]
        p_count = t.n_patches
        key_rate = owner_of_img[t.entry_image[pa]] * p_count + t.entry_patch[pa]
        key_shown = (owner_of_img[t.entry_image[ents[ok_ent]]] * p_count
                     + t.entry_patch[ents[ok_ent]])
        keys = union(key_rate, key_shown)
        if keys.size:
            add_rate = np.zeros(keys.size)
            np.add.at(add_rate, np.searchsorted(keys, key_rate), rates)
            k = keys % p_count
            prob_new = support_probability(main.rate[k] + add_rate, self.params.dense)
            prob_old = support_probability(main.rate[k], self.params.dense)
            eps = self.params.objective.first_view_weight
            first = (main.shown[k] == 0).astype(float)  # each key's patch: shown by its node
            np.add.at(out, keys // p_count,
                      t.patch_weight_m2[k] * (prob_new - prob_old + eps * first))
        # the main model grown by the node, or the best model its other images make
        store = is_open & ~slow & ~touches_other
        self._cached_at[nodes[store]] = self._version
        self._cached_delta[nodes[store]] = out[store]
        self._cached_own[nodes[store]] = own[store]
        out = np.maximum(main.value + out, own) - main.value
        out[slow | ~is_open] = 0.0
        return out, slow

    def _inner_edges(self, nodes: np.ndarray, keep: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The edges among each of ``nodes``' own images (both images with ``keep``), from
        the instance's list of them (:func:`inner_edges`): an edge depends on its two images
        alone."""
        ptr, a, b = inner_edges(self.table, self.params.match)
        sel = entries_of_images_range(ptr[nodes], ptr[nodes + 1])
        a, b = a[sel], b[sel]
        if keep is not None:
            ok = keep[a] & keep[b]
            a, b = a[ok], b[ok]
        return a, b

    def _gains_from_nothing(self, nodes: np.ndarray, cand: np.ndarray,
                            keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The best model each node's images make alone (the pieces their own edges join),
        in one pass: the gains with nothing counted; and a mask of the nodes left to
        :meth:`gain` (none). ``keep`` (I,) bool: only those images of the nodes count."""
        t = self.table
        m = nodes.size
        out = np.zeros(m, dtype=float)
        slow = np.zeros(m, dtype=bool)
        ptr = self.instance.node_image_ptr
        lo, hi = ptr[nodes[cand]], ptr[nodes[cand] + 1]
        imgs = entries_of_images_range(lo, hi)
        owner = np.repeat(cand, hi - lo)
        iptr, inner_a, inner_b = node_inner_pairs(t)
        sel = entries_of_images_range(iptr[nodes[cand]], iptr[nodes[cand] + 1])
        ia, ib = inner_a[sel], inner_b[sel]
        if keep is not None:
            owner, imgs = owner[keep[imgs]], imgs[keep[imgs]]
            both = keep[t.entry_image[ia]] & keep[t.entry_image[ib]]
            ia, ib = ia[both], ib[both]
        ja, jb = self._inner_edges(nodes[cand], keep)
        owner_of_img = np.full(t.n_images, -1, dtype=np.int64)
        owner_of_img[imgs] = owner
        # each image's group: the connected pieces of its node's images under their edges
        group = np.full(t.n_images, -1, dtype=np.int64)
        group[imgs] = imgs  # no edge: every image alone
        if ja.size:  # the edges join images of one node only: components of them all at once
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components

            local = np.full(t.n_images, -1, dtype=np.int64)
            local[imgs] = np.arange(imgs.size)
            graph = coo_matrix((np.ones(ja.size), (local[ja], local[jb])),
                               shape=(imgs.size, imgs.size))
            _, lab = connected_components(graph, directed=False)
            first = np.full(int(lab.max()) + 1, np.iinfo(np.int64).max, dtype=np.int64)
            np.minimum.at(first, lab, imgs)
            group[imgs] = first[lab]
        ents = entries_of_images(t, imgs)
        eps = self.params.objective.first_view_weight
        g_ent = group[t.entry_image[ents]]
        keys = distinct(g_ent * t.n_patches + t.entry_patch[ents])
        same = group[t.entry_image[ia]] == group[t.entry_image[ib]]
        rates = pair_rates(t, self.quality, ia[same], ib[same], self.params.dense)
        r = np.zeros(keys.size)
        np.add.at(r, np.searchsorted(keys, group[t.entry_image[ia[same]]] * t.n_patches
                                     + t.entry_patch[ia[same]]), rates)
        k = keys % t.n_patches
        val = t.patch_weight_m2[k] * (support_probability(r, self.params.dense) + eps)
        g_of_key = keys // t.n_patches
        ug, inv = np.unique(g_of_key, return_inverse=True)
        g_val = np.bincount(inv, weights=val, minlength=ug.size)
        np.maximum.at(out, owner_of_img[ug], g_val)
        return out, slow


_INNER_EDGES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def inner_edges(table: ViewTable, match: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every edge of the view graph between two images of one node, grouped by node
    (cached per table and match parameters): ``ptr`` (N + 1,), image ``a``, image ``b``."""
    per = _INNER_EDGES.setdefault(table, {})
    got = per.get(match)
    if got is None:
        iptr, ia, ib = node_inner_pairs(table)
        a, b, f = pair_features(table, ia, ib)
        z = match_log_odds(f["overlap"], f["view_angle_deg"], f["ln_range_ratio"],
                           f["sun_az_deg"], f["sun_el_deg"], match)
        ok = (z >= edge_log_odds_limit(match)) & (f["overlap"] >= match.min_overlap)
        a, b = a[ok], b[ok]
        node = table.image_node[a]
        order = np.argsort(node, kind="stable")
        a, b = a[order], b[order]
        n_nodes = int(table.image_node.max(initial=-1)) + 1
        ptr = np.searchsorted(node[order], np.arange(n_nodes + 1)).astype(np.int64)
        got = per[match] = (ptr, a, b)
    return got


def entries_of_images_range(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(lo[i], hi[i])``."""
    counts = np.asarray(hi, dtype=np.int64) - np.asarray(lo, dtype=np.int64)
    return (np.repeat(np.asarray(lo, dtype=np.int64) - np.cumsum(counts) + counts, counts)
            + np.arange(int(counts.sum())))
