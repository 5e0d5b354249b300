"""The objective as the routing search sees it: trackers that follow one route's value.

A :class:`Tracker` follows the node set of one route (local candidate indices of a
:class:`planner.feasibility.Residual`) and answers marginal values. When every patch is seen
by at most one candidate node and no stereo value is at stake the objective is additive and
:class:`AdditiveTracker` uses per-node prizes (the same numbers, faster); otherwise
:class:`ScorerTracker` wraps :class:`planner.scoring.RouteScorer`, the one scoring function.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from planner.feasibility import Residual
from planner.objective import OPTWIND, Objective, Scorer
from planner.state import MissionState


class Tracker(Protocol):
    """The value of one route's node set, kept up to date as nodes come and go."""

    members: set[int]

    @property
    def total(self) -> float:
        """The objective of the current node set (``planner.scoring`` points)."""
        ...

    def add(self, j: int) -> None:
        """Add candidate ``j`` to the set."""
        ...

    def remove(self, j: int) -> None:
        """Remove candidate ``j`` from the set."""
        ...

    def gains(self, js: np.ndarray) -> np.ndarray:
        """(J,) value each of ``js`` would add, alone."""
        ...

    def losses(self, js: list[int]) -> np.ndarray:
        """(J,) value lost by removing each of ``js`` (members), alone."""
        ...

    def copy(self) -> Tracker:
        """An independent tracker of the same set."""
        ...


class AdditiveTracker:
    """Per-node prizes: the value of a set is the sum of its members' prizes."""

    def __init__(self, prize: np.ndarray) -> None:
        self.prize = prize
        self._total = 0.0
        self.members: set[int] = set()

    @property
    def total(self) -> float:
        return self._total

    def add(self, j: int) -> None:
        self.members.add(j)
        self._total += float(self.prize[j])

    def remove(self, j: int) -> None:
        self.members.discard(j)
        self._total -= float(self.prize[j])

    def gains(self, js: np.ndarray) -> np.ndarray:
        return self.prize[js]

    def losses(self, js: list[int]) -> np.ndarray:
        return self.prize[js] if js else np.zeros(0)

    def copy(self) -> AdditiveTracker:
        c = AdditiveTracker(self.prize)
        c._total, c.members = self._total, set(self.members)
        return c


class ScorerTracker:
    """The objective's scorer (:mod:`planner.objective`) over global node ids, addressed by
    candidate."""

    def __init__(self, scorer: Scorer, cand: np.ndarray) -> None:
        self.scorer = scorer
        self.cand = cand
        self.members: set[int] = set()

    @property
    def total(self) -> float:
        return float(self.scorer.total)

    def add(self, j: int) -> None:
        self.members.add(j)
        self.scorer.add(int(self.cand[j]))

    def remove(self, j: int) -> None:
        self.members.discard(j)
        self.scorer.remove(int(self.cand[j]))

    def gains(self, js: np.ndarray) -> np.ndarray:
        return np.asarray(self.scorer.gains(self.cand[js]), dtype=float)

    def losses(self, js: list[int]) -> np.ndarray:
        # the scorer's losses: what remove would return, without its partner search (and
        # the add's to undo it), far cheaper than removing and adding back each visit
        # (docs/results/scale.md, "Timings and sizes from the code's comments")
        return np.asarray(self.scorer.losses(self.cand[js] if js else []), dtype=float)

    def copy(self) -> ScorerTracker:
        c = ScorerTracker(self.scorer.copy(), self.cand)
        c.members = set(self.members)
        return c


class Valuer:
    """Makes trackers for one residual instance: additive prizes when that is exact."""

    def __init__(self, res: Residual, state: MissionState | None,
                 objective: Objective = OPTWIND) -> None:
        inst = res.inst
        self.res = res
        self.state = state
        self.objective = objective
        m = res.m
        patches_of = [inst.view_patch[inst.views_of(int(g))] for g in res.cand]
        allp = np.concatenate(patches_of) if m else np.zeros(0, dtype=np.int64)
        seen_by_state = (np.zeros(0, dtype=np.int64) if state is None
                         else np.asarray(state.views_patch, dtype=np.int64))
        counts = np.bincount(allp, minlength=inst.n_patches)
        self.additive = bool(objective.name == "optwind" and np.all(counts <= 1)
                             and np.all(inst.score_stereo[allp] == 0)
                             and not np.isin(allp, seen_by_state).any())
        self.prize = (np.array([float(inst.score_single[np.unique(p)].sum())
                                for p in patches_of]) if self.additive else np.zeros(m))

    def value_of_all(self) -> float:
        """No route beats it: the value of visiting every candidate (the objectives are
        monotone), or the objective's own cheaper bound (:meth:`planner.objective.Objective.bound`).

        For OPTWIND it is the same number as adding every candidate to a :meth:`new_tracker`
        one by one (the prizes summed in the same order; :meth:`planner.scoring.RouteScorer.add_many`,
        which leaves the counters exactly as sequential adds do), without one search per view:
        on a 6,000-candidate instance one by one took most of a routing time limit.
        """
        if self.additive:
            total = 0.0
            for prize in self.prize.tolist():  # in order, as AdditiveTracker.add sums them
                total += prize
            return total
        return self.objective.bound(self.res.inst, self.state, self.res.cand)

    def new_tracker(self) -> Tracker:
        if self.additive:
            return AdditiveTracker(self.prize)
        return ScorerTracker(self.objective.scorer(self.res.inst, self.state), self.res.cand)


def prices(tracker: Tracker, nodes: list[int], m: int) -> np.ndarray:
    """(m,) marginal values given a route: the loss for its visits, the gain for the others."""
    out = np.zeros(m)
    if nodes:
        out[nodes] = tracker.losses(nodes)
    mask = np.ones(m, dtype=bool)
    mask[nodes] = False
    others = np.flatnonzero(mask)
    if others.size:
        out[others] = tracker.gains(others)
    return np.maximum(out, 0.0)
