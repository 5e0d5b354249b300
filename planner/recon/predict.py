"""The predictor, from scratch: a set of images -> which register, what each patch gets.

1. Every two images that share footprint (:mod:`planner.recon.pairs`) get the matches the
   match rule expects of them; the pairs that expect some are the weighted edges of the view
   graph.
2. Its groups joined by ``join_inliers`` matches or more (:mod:`planner.recon.graph`) are the
   models structure from motion can build. Each model's value is ``sum_k w_k (P_k + first_view_weight * [k shown])`` over
   achievable patches ``k`` (``w_k`` their area), ``P_k`` the dense step's probability of
   reconstructing ``k`` from the stereo pairs inside that model
   (:func:`planner.recon.pairs.support_probability`). The **main model** is the one of the
   largest value (then of the most images, then of the smallest image id); images outside it
   are predicted not to register, and patches count only through it.
3. The prediction: per image, its component and whether it registers; per patch, its rate and
   probability in the main model; the value (what a search maximises) and the predicted
   coverage of the achievable wall (``100 * sum_k w_k P_k / sum_k w_k``), which is the figure
   to set beside a reconstruction's achievable coverage.

Equal image sets give equal predictions (no randomness, labels independent of order).
:class:`planner.recon.scorer.ModelScorer` keeps the same numbers incrementally.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from planner.problem import Instance
from planner.recon.graph import join_groups
from planner.recon.pairs import (
    edges_of,
    entries_of_images,
    entry_pairs,
    pair_rates,
    support_probability,
)
from planner.recon.params import ReconParams
from planner.recon.table import ViewTable, entry_quality, patch_ceiling, view_table


@dataclass(frozen=True, eq=False)
class Prediction:
    """What the predictor says about one set of images (see the module docstring).

    Attributes
    ----------
    images : (A,) int
        The instance images judged, ascending.
    component : (A,) int
        Each image's model: the smallest image id in it.
    main : int
        The main model's label (-1 when there are no images).
    registered : (A,) bool
        In the main model.
    patch_rate : (P,) float
        ``lambda_k`` in the main model.
    patch_probability : (P,) float
        Predicted probability that patch ``k`` is reconstructed (0 outside the main model).
    patch_shown : (P,) bool
        Some image of the main model holds ``k`` in its footprint.
    value : float
        The objective: the main model's value, m^2.
    predicted_m2, max_m2 : float
        ``sum_k w_k P_k`` and ``sum_k w_k`` (the achievable wall's area).
    edges : (E, 3) float
        The view graph's edges: image a, image b, expected inliers.
    component_value : dict[int, float]
        Every model's value.
    """

    images: np.ndarray
    component: np.ndarray
    main: int
    registered: np.ndarray
    patch_rate: np.ndarray
    patch_probability: np.ndarray
    patch_shown: np.ndarray
    value: float
    predicted_m2: float
    max_m2: float
    edges: np.ndarray
    component_value: dict[int, float]

    @property
    def coverage_pct(self) -> float:
        """Predicted coverage of the achievable wall, percent."""
        return 100.0 * self.predicted_m2 / self.max_m2 if self.max_m2 > 0 else 0.0

    @property
    def n_registered(self) -> int:
        return int(self.registered.sum())

    @property
    def model_sizes(self) -> list[int]:
        """Images per predicted model, largest first."""
        _, counts = np.unique(self.component, return_counts=True)
        return sorted(counts.tolist(), reverse=True)


def component_value(table: ViewTable, params: ReconParams, rate: np.ndarray,
                    shown: np.ndarray) -> float:
    """A model's value from its patches' rates and shown flags, (P,) each."""
    w = table.patch_weight_m2
    prob = support_probability(rate, params.dense, patch_ceiling(table, params.dense))
    return float(np.sum(w * (prob + params.objective.first_view_weight * shown)))


def images_of_nodes(instance: Instance, nodes: Iterable[int]) -> np.ndarray:
    """The instance images of ``nodes``, ascending."""
    arr = np.unique(np.asarray(list(nodes), dtype=np.int64))
    if arr.size and (arr[0] < 0 or arr[-1] >= instance.n_nodes):
        raise ValueError(f"node outside 0..{instance.n_nodes - 1}")
    ptr = instance.node_image_ptr
    parts = [np.arange(ptr[n], ptr[n + 1]) for n in arr]
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)


def predict(instance: Instance, images: Iterable[int], params: ReconParams) -> Prediction:
    """The prediction for the instance images ``images`` (any order; repeats ignored)."""
    table = view_table(instance)
    imgs = np.unique(np.asarray(list(images), dtype=np.int64))
    if imgs.size and (imgs[0] < 0 or imgs[-1] >= table.n_images):
        raise ValueError(f"image outside 0..{table.n_images - 1}")
    p_count = table.n_patches
    ents = entries_of_images(table, imgs)
    ea, eb = entry_pairs(table, ents)
    a, b, mu = edges_of(table, ea, eb, params.match)
    local = np.full(table.n_images, -1, dtype=np.int64)
    local[imgs] = np.arange(imgs.size)
    lab_local = join_groups(imgs.size, local[a], local[b], mu, params.match.join_inliers)
    comp = imgs[lab_local] if imgs.size else np.zeros(0, dtype=np.int64)
    comp_of = np.full(table.n_images, -1, dtype=np.int64)
    comp_of[imgs] = comp
    quality = entry_quality(table, params.dense)
    same = comp_of[table.entry_image[ea]] == comp_of[table.entry_image[eb]]
    rates = pair_rates(table, quality, ea[same], eb[same], params.dense)
    labels = np.unique(comp)
    values: dict[int, float] = {}
    rate_of: dict[int, np.ndarray] = {}
    shown_of: dict[int, np.ndarray] = {}
    pc = comp_of[table.entry_image[ea[same]]]
    ec = comp_of[table.entry_image[ents]]
    for c in labels.tolist():
        r = np.bincount(table.entry_patch[ea[same]][pc == c], weights=rates[pc == c],
                        minlength=p_count)
        s = np.zeros(p_count, dtype=bool)
        s[table.entry_patch[ents[ec == c]]] = True
        rate_of[c], shown_of[c] = r, s
        values[c] = component_value(table, params, r, s)
    size = {c: int(n) for c, n in zip(*np.unique(comp, return_counts=True), strict=True)}
    main = (max(labels.tolist(), key=lambda c: (values[c], size[c], -c)) if labels.size else -1)
    rate = rate_of.get(main, np.zeros(p_count))
    shown = shown_of.get(main, np.zeros(p_count, dtype=bool))
    p_k = support_probability(rate, params.dense, patch_ceiling(table, params.dense))
    w = table.patch_weight_m2
    return Prediction(images=imgs, component=comp, main=int(main), registered=comp == main,
                      patch_rate=rate, patch_probability=p_k, patch_shown=shown,
                      value=values.get(main, 0.0), predicted_m2=float(np.sum(w * p_k)),
                      max_m2=float(w.sum()), edges=np.column_stack([a, b, mu]).astype(float),
                      component_value=values)
