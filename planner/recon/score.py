"""The model objective's score of a plan: what the predictor says, in the judge's terms.

:class:`ModelScore` answers what :class:`planner.scoring.Score` answers (``per_patch``,
``status``, ``total``, ``max_value``, ``model_value_pct``, ``summary``), so every place that
prints or logs a score takes either. Here:

- ``per_patch``: the predicted reconstructed area of each patch, m^2 (``w_k P_k``);
- ``status``: 2 where ``P_k >= 0.5`` (predicted reconstructed), 1 where the main model only
  shows the patch, 0 elsewhere;
- ``total``: the objective (the main model's value, first views included, less the cost of
  the plan's own images), m^2;
- ``max_value``: what the objective could be at most, ``sum_k w_k (1 + first_view_weight)``;
- ``model_value_pct``: the predicted coverage of the achievable wall, percent (first views
  not included): the number to set beside a reconstruction's achievable coverage.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.problem import Instance
from planner.recon.pairs import support_probability
from planner.recon.params import ReconParams
from planner.recon.predict import Prediction, images_of_nodes, predict
from planner.recon.table import ViewTable, patch_ceiling, view_table
from planner.scoring import STATUS_NONE, STATUS_PAIR, STATUS_SINGLE
from planner.state import MissionState


@dataclass(frozen=True, eq=False)
class ModelScore:
    """The model objective's score (see the module docstring)."""

    per_patch: np.ndarray
    probability: np.ndarray
    status: np.ndarray
    total: float
    max_value: float
    predicted_m2: float
    achievable_m2: float
    n_images: int
    n_registered: int
    model_sizes: list[int] = field(default_factory=list)

    @property
    def model_value_pct(self) -> float:
        return 100.0 * self.predicted_m2 / self.achievable_m2 if self.achievable_m2 > 0 else 0.0

    @property
    def n_zero(self) -> int:
        return int(np.count_nonzero(self.status == STATUS_NONE))

    @property
    def n_single(self) -> int:
        return int(np.count_nonzero(self.status == STATUS_SINGLE))

    @property
    def n_pair(self) -> int:
        return int(np.count_nonzero(self.status == STATUS_PAIR))

    def summary(self) -> dict:
        """JSON-able headline figures (for ``Plan.info``, CLIs and telemetry)."""
        return {"objective": "model", "total": self.total, "max_value": self.max_value,
                "model_value_pct": self.model_value_pct, "predicted_m2": self.predicted_m2,
                "achievable_m2": self.achievable_m2, "n_images": self.n_images,
                "n_registered": self.n_registered, "models": list(self.model_sizes[:10]),
                "n_zero": self.n_zero, "n_single": self.n_single, "n_pair": self.n_pair}


def make_model_score(table: ViewTable, params: ReconParams, *, rate: np.ndarray,
                     shown: np.ndarray, value: float, n_images: int, n_registered: int,
                     model_sizes: list[int]) -> ModelScore:
    """The :class:`ModelScore` of the main model's patch rates and shown flags, (P,) each."""
    w = table.patch_weight_m2
    prob = support_probability(rate, params.dense, patch_ceiling(table, params.dense))
    status = np.where(prob >= 0.5, STATUS_PAIR,
                      np.where(shown, STATUS_SINGLE, STATUS_NONE)).astype(np.int64)
    return ModelScore(per_patch=w * prob, probability=prob, status=status, total=float(value),
                      max_value=float(w.sum() * (1.0 + params.objective.first_view_weight)),
                      predicted_m2=float(np.sum(w * prob)), achievable_m2=float(w.sum()),
                      n_images=n_images, n_registered=n_registered, model_sizes=model_sizes)


def plan_images(instance: Instance, nodes: Sequence[int],
                state: MissionState | None = None) -> np.ndarray:
    """The images a plan's nodes and a state count: the nodes' images (those of nodes the
    state has visited excepted: what was taken there is in ``state.images_taken``) and the
    state's images, ascending."""
    counted = np.unique(np.asarray(list(nodes), dtype=np.int64))
    if counted.size and (counted[0] < 0 or counted[-1] >= instance.n_nodes):
        raise ValueError(f"route holds a node outside 0..{instance.n_nodes - 1}")
    if state is not None and state.visited_nodes:
        counted = counted[~np.isin(counted, np.fromiter(state.visited_nodes, dtype=np.int64))]
    own = images_of_nodes(instance, counted)
    taken = (np.zeros(0, dtype=np.int64) if state is None
             else np.asarray(state.images_taken, dtype=np.int64))
    return np.union1d(own, taken)


def score_model(instance: Instance, nodes: Sequence[int], params: ReconParams,
                state: MissionState | None = None) -> ModelScore:
    """The model objective's score of the visited ``nodes`` (and the state), from scratch
    (:func:`planner.recon.predict.predict`); the images the state holds cost nothing."""
    images = plan_images(instance, nodes, state)
    pred = predict(instance, images, params)
    held = 0 if state is None else int(np.isin(images, state.images_taken).sum())
    return prediction_score(instance, pred, params, n_plan_images=int(images.size) - held)


def prediction_score(instance: Instance, pred: Prediction, params: ReconParams,
                     n_plan_images: int = 0) -> ModelScore:
    """The :class:`ModelScore` of a :class:`planner.recon.predict.Prediction`, charged the cost
    of ``n_plan_images`` images (:class:`planner.recon.params.ObjectiveParams`)."""
    table = view_table(instance)
    cost = params.objective.image_cost_share * float(table.patch_weight_m2.sum())
    return make_model_score(table, params, rate=pred.patch_rate,
                            shown=pred.patch_shown, value=pred.value - cost * n_plan_images,
                            n_images=int(pred.images.size), n_registered=pred.n_registered,
                            model_sizes=pred.model_sizes)
