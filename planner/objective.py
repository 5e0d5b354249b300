"""What the solvers maximise: the source's OPTWIND objective or the predicted model.

An :class:`Objective` makes the incremental scorer a search uses and scores a finished plan;
every solver takes one (``objective=``) and stays blind to which it is, so the searches are
objective-agnostic:

- :class:`OptwindObjective` (``"optwind"``): eqs. 8-12 (:mod:`planner.scoring`), unchanged.
- :class:`ModelObjective` (``"model"``): the predictor of reconstruction (:mod:`planner.recon`):
  the predicted reconstructed area of the achievable wall in the main model the plan's images
  build, plus a small first-view term (:class:`planner.recon.params.ObjectiveParams`).

Both scorers answer the same questions (:class:`Scorer`). OPTWIND is monotone (a node more never
lowers the value); the model objective is too before the cost of its images
(:class:`planner.recon.params.ObjectiveParams`), and :meth:`Objective.bound` leaves that cost
out, so the searches' bounds hold.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from planner.problem import Instance
from planner.state import MissionState

#: The objectives by name, as ``--objective`` takes them.
OBJECTIVE_NAMES = ("optwind", "model")


@runtime_checkable
class Scorer(Protocol):
    """An incremental objective over a set of visited nodes."""

    @property
    def total(self) -> float: ...

    @property
    def nodes(self) -> list[int]: ...

    def __contains__(self, node: int) -> bool: ...

    def gain(self, node: int) -> float: ...

    def gains(self, nodes: Iterable[int]) -> np.ndarray: ...

    def loss(self, node: int) -> float: ...

    def losses(self, nodes: Iterable[int]) -> np.ndarray: ...

    def add(self, node: int) -> float: ...

    def add_many(self, nodes: Iterable[int]) -> float: ...

    def remove(self, node: int) -> float: ...

    def improved_patches(self, node: int) -> np.ndarray: ...

    def copy(self) -> Any: ...

    def score(self) -> Any: ...


class Objective(Protocol):
    """Makes scorers and scores plans for one objective."""

    @property
    def name(self) -> str: ...

    def scorer(self, instance: Instance, state: MissionState | None = None) -> Scorer: ...

    def score(self, instance: Instance, nodes: Sequence[int],
              state: MissionState | None = None) -> Any: ...

    def achievable(self, instance: Instance, state: MissionState | None = None) -> np.ndarray: ...

    def bound(self, instance: Instance, state: MissionState | None,
              nodes: Sequence[int] | np.ndarray) -> float: ...

    def warm(self, instance: Instance) -> None: ...


@dataclass(frozen=True)
class OptwindObjective:
    """The source's objective (eqs. 8-12), :mod:`planner.scoring`."""

    name: str = "optwind"

    def scorer(self, instance: Instance, state: MissionState | None = None) -> Scorer:
        from planner.scoring import RouteScorer

        return RouteScorer(instance, state)

    def score(self, instance: Instance, nodes: Sequence[int],
              state: MissionState | None = None) -> Any:
        from planner.scoring import score_route

        return score_route(instance, nodes, state)

    def achievable(self, instance: Instance, state: MissionState | None = None) -> np.ndarray:
        """What each patch can score at all, (P,)."""
        from planner.scoring import achievable_per_patch

        return achievable_per_patch(instance, state)

    def bound(self, instance: Instance, state: MissionState | None,
              nodes: Sequence[int] | np.ndarray) -> float:
        """No route of ``nodes`` is worth more: the value of them all (the objective is
        monotone), counted in one pass (:meth:`planner.scoring.RouteScorer.add_many`)."""
        from planner.scoring import RouteScorer

        scorer = RouteScorer(instance, state)
        scorer.add_many(nodes)
        return float(scorer.total)

    def warm(self, instance: Instance) -> None:
        """Nothing to build ahead: OPTWIND's scorer needs no per-instance table."""


@dataclass(frozen=True)
class ModelObjective:
    """The predicted model (:mod:`planner.recon`) with its parameters."""

    params: Any  # planner.recon.params.ReconParams
    name: str = "model"

    def scorer(self, instance: Instance, state: MissionState | None = None) -> Scorer:
        from planner.recon.scorer import ModelScorer

        return ModelScorer(instance, self.params, state)

    def score(self, instance: Instance, nodes: Sequence[int],
              state: MissionState | None = None) -> Any:
        """The :class:`planner.recon.score.ModelScore` of the nodes' images (plus the state's
        images; state-visited nodes add nothing), from scratch."""
        from planner.recon.score import score_model

        return score_model(instance, nodes, self.params, state)

    def achievable(self, instance: Instance, state: MissionState | None = None) -> np.ndarray:
        """What each patch can be worth at most, (P,): its area, certain and shown."""
        from planner.recon.table import view_table

        w = view_table(instance).patch_weight_m2
        return w * (self.params.dense.max_coverage + self.params.objective.first_view_weight)

    def bound(self, instance: Instance, state: MissionState | None,
              nodes: Sequence[int] | np.ndarray) -> float:
        """No route is worth more: every achievable patch certain and shown (the value of
        all nodes at once would build every pair of their images)."""
        return float(self.achievable(instance, state).sum())

    def warm(self, instance: Instance) -> None:
        """Build the instance's cached tables now (the view table, each node's footprint
        patches: about a second on a million-view pit), so that a scheduler's first plan,
        which has a budget of its own, does not pay for them."""
        from planner.recon.table import node_patches, view_table

        node_patches(view_table(instance))

    def with_match(self, match: Any) -> ModelObjective:
        """The same objective with another match rule
        (:class:`planner.recon.params.MatchParams`: a pit's own, moved by a tune_match
        command from :func:`planner.recon.calibrate.adapt_intercept`'s figures)."""
        return ModelObjective(replace(self.params, match=match))


OPTWIND = OptwindObjective()


def objective_of(name: str, params: Any = None) -> Objective:
    """The objective called ``name``; ``model`` needs its
    :class:`planner.recon.params.ReconParams`. ``ValueError`` names the known ones."""
    if name == "optwind":
        return OPTWIND
    if name == "model":
        if params is None:
            raise ValueError("the model objective needs the predictor's parameters "
                             "(a reconstructability file)")
        from planner.recon.kernels import warm_up

        warm_up()  # numba's start-up here, not inside the first search's time limit
        return ModelObjective(params)
    raise ValueError(f"unknown objective {name!r}; expected one of {', '.join(OBJECTIVE_NAMES)}")
