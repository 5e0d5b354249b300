"""The model objective, incrementally: what a search asks as it adds and removes nodes.

:class:`ModelScorer` answers what :class:`planner.scoring.RouteScorer` answers (``gain``,
``gains``, ``loss``, ``losses``, ``add``, ``add_many``, ``remove``, ``total``, ``score``) for
the model objective, and its ``total`` equals :func:`planner.recon.score.score_model`'s of
the same nodes (to rounding: sums taken in another order). It holds the visited nodes, the
cost of their images (:class:`planner.recon.params.ObjectiveParams`) and the gains computed
so far; the models of the counted images are a :class:`planner.recon.models.ModelGraph`, and
the many-at-once gains and losses are :mod:`planner.recon.batch`'s.

A node's cached gain stays valid while no patch of its footprint changed (the graph stamps
every change, :attr:`planner.recon.models.ModelGraph.patch_version`) and the main model is
the same one; the main model's value, which changes with every node, is applied when the
gain is read.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from planner.problem import Instance
from planner.recon.arrays import union
from planner.recon.batch import entries_of_images_range, fast_gains, fast_losses
from planner.recon.models import ModelGraph
from planner.recon.pairs import support_probability
from planner.recon.params import ReconParams
from planner.recon.score import ModelScore, make_model_score
from planner.recon.table import node_patches
from planner.state import MissionState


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
        self.g = ModelGraph(instance, params,
                            None if state is None else np.asarray(state.images_taken))
        self.table = self.g.table
        self._excluded = frozenset(state.visited_nodes) if state is not None else frozenset()
        self._excluded_mask = np.zeros(instance.n_nodes, dtype=bool)
        if self._excluded:
            ex = np.fromiter(self._excluded, dtype=np.int64)
            self._excluded_mask[ex[(ex >= 0) & (ex < instance.n_nodes)]] = True
        self._visited = np.zeros(instance.n_nodes, dtype=bool)
        self._image_cost = (params.objective.image_cost_share
                            * float(self.table.patch_weight_m2.sum()))
        self._n_plan_images = 0
        # gains kept between calls (the main model's gain and the best model of the node's
        # own images), valid while their footprint's patches are unchanged
        self._cached_at = np.full(instance.n_nodes, -1, dtype=np.int64)
        self._cached_delta = np.zeros(instance.n_nodes)
        self._cached_own = np.zeros(instance.n_nodes)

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
        return self.g.value

    @property
    def total(self) -> float:
        """The objective: the main model's value less the cost of the plan's own images."""
        return self.gross_total - self._image_cost * self._n_plan_images

    def _cost_of(self, imgs: np.ndarray) -> float:
        """What ``imgs`` (images of one node) cost the plan (the state's images: nothing)."""
        if self._image_cost == 0.0:
            return 0.0
        n = sum(1 for i in imgs.tolist() if i not in self.g.fixed)
        return self._image_cost * n

    @property
    def counted_images(self) -> np.ndarray:
        """The counted images (the state's and the nodes'), ascending."""
        return self.g.counted_images

    def score(self) -> ModelScore:
        """The full :class:`planner.recon.score.ModelScore` of the counted set."""
        imgs = self.counted_images
        main = self.g.models.get(self.g.main)
        labels = self.g.comp[imgs]
        sizes = sorted((len(m.members) for m in self.g.models.values()), reverse=True)
        p_count = self.table.n_patches
        return make_model_score(self.table, self.params,
                                rate=main.rate if main else np.zeros(p_count),
                                shown=(main.shown > 0) if main else np.zeros(p_count, bool),
                                value=self.total, n_images=int(imgs.size),
                                n_registered=int(np.sum(labels == self.g.main)) if main else 0,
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
        imgs = imgs[self.g.comp[imgs] < 0]
        if imgs.size == 0:
            return 0.0
        return self.g.value_after(self.g.plan_add(imgs)[0]) - self.gross_total - self._cost_of(imgs)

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
        main = self.g.models.get(self.g.main)
        fresh = self._cache_valid(uniq) if main is not None else np.zeros(uniq.size, bool)
        if main is not None and fresh.any():
            hit = uniq[fresh]
            out[fresh] = (np.maximum(main.value + self._cached_delta[hit], self._cached_own[hit])
                          - main.value)
        todo = np.flatnonzero(~fresh)
        if todo.size:
            fast, slow = fast_gains(self, uniq[todo])
            out[todo] = fast
            for i in todo[slow].tolist():
                imgs = self.images_of(int(uniq[i]))
                out[i] = self.gain(int(uniq[i])) + self._cost_of(imgs[self.g.comp[imgs] < 0])
        return out

    def _cache_valid(self, nodes: np.ndarray) -> np.ndarray:
        """(len,) bool: the cached gain parts of ``nodes`` still hold."""
        at = self._cached_at[nodes]
        ok = at >= self.g.main_version
        if not ok.any():
            return ok
        ptr, patch = node_patches(self.table)
        lo, hi = ptr[nodes], ptr[nodes + 1]
        newest = np.zeros(nodes.size, dtype=np.int64)
        has = hi > lo
        if has.any():
            vals = self.g.patch_version[patch[entries_of_images_range(lo[has], hi[has])]]
            starts = np.r_[0, np.cumsum(hi[has] - lo[has])[:-1]]
            newest[has] = np.maximum.reduceat(vals, starts)
        return ok & (newest <= at)

    def improved_patches(self, node: int) -> np.ndarray:
        """Patches whose predicted probability or shown flag ``node`` would raise, sorted."""
        if not self._open(node):
            return np.zeros(0, dtype=np.int64)
        imgs = self.images_of(node)
        imgs = imgs[self.g.comp[imgs] < 0]
        if imgs.size == 0:
            return np.zeros(0, dtype=np.int64)
        groups = self.g.plan_add(imgs)[0]
        main = self.g.models.get(self.g.main)
        best = max(groups, key=lambda g: g.value, default=None)
        if best is None or (main is not None and best.value <= main.value):
            return np.zeros(0, dtype=np.int64)
        old_rate = main.rate if main is not None else np.zeros(self.table.n_patches)
        old_shown = main.shown if main is not None else np.zeros(self.table.n_patches, np.int64)
        ceil = self.g.ceiling
        better = ((support_probability(best.rate, self.params.dense, ceil)
                   > support_probability(old_rate, self.params.dense, ceil) + 1e-12)
                  | ((best.shown > 0) & (old_shown == 0)))
        return np.flatnonzero(better & (self.table.patch_weight_m2 > 0))

    def loss(self, node: int) -> float:
        """Value that removing ``node`` would lose, without changing anything."""
        if not self._visited[node]:
            return 0.0
        imgs = self.images_of(node)
        pieces = self.g.plan_remove(imgs)
        return (self.gross_total - self.g.value_after_remove(pieces)
                - self._cost_of(imgs[self.g.comp[imgs] >= 0]))

    def losses(self, nodes: Iterable[int]) -> np.ndarray:
        """:meth:`loss` of each of ``nodes``, (len,) float (to rounding), in one pass where it
        can (:func:`planner.recon.batch.fast_losses`)."""
        return fast_losses(self, nodes)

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
        imgs = imgs[self.g.comp[imgs] < 0]
        if imgs.size:
            self.g.commit(self.g.plan_add(imgs), imgs)
        self._n_plan_images += sum(1 for i in imgs.tolist() if i not in self.g.fixed)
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
        new = new[self.g.comp[new] < 0]
        self.g.rebuild(union(self.counted_images, new))
        self._n_plan_images += sum(1 for i in new.tolist() if i not in self.g.fixed)
        return self.total - before

    def remove(self, node: int) -> float:
        """Uncount ``node``'s images; returns the loss (>= 0). Removing an absent node is 0."""
        if not self._visited[node]:
            return 0.0
        before = self.total
        imgs = self.images_of(node)
        pieces = self.g.plan_remove(imgs)
        self._visited[node] = False
        self._n_plan_images -= sum(1 for i in imgs.tolist()
                                   if self.g.comp[i] >= 0 and i not in self.g.fixed)
        self.g.commit_remove(imgs, pieces)
        return before - self.total

    def copy(self) -> ModelScorer:
        """An independent scorer with the same counted set."""
        other = object.__new__(ModelScorer)
        other.__dict__.update(self.__dict__)
        other.g = self.g.copy()
        for name in ("_visited", "_cached_at", "_cached_delta", "_cached_own"):
            setattr(other, name, getattr(self, name).copy())
        return other
