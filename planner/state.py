"""Mission state: what has been done so far, for planning the rest of a mission.

A solver given a state plans from ``site`` at ``t_s``; the views already accepted count toward
patch scores; distance already travelled counts against the caps; nodes already visited are
not visited again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class MissionState:
    """The rover's situation at ``t_s`` (seconds since mission start).

    Attributes
    ----------
    t_s : float
        Now. Nothing may be planned to start before it.
    site : int
        Site index where the rover is (or will be, once its current leg ends) at ``t_s``.
    distance_travelled_m : float
        Total distance driven so far; counts against ``max_total_distance_m``.
    distance_in_division_m : float
        Distance already charged to the division that contains ``t_s``.
    views_patch : (W,) int
        Patch of each accepted image-patch view so far.
    views_ratings_deg : (W, Z) int
        Achieved ratings of each accepted view, in the instance's ``rating_names`` order.
    visited_nodes : frozenset[int]
        Nodes already visited (or in progress and committed); solvers do not return to them.
    images_taken : (A,) int
        Instance images taken and kept so far (an image whose every patch was rejected is
        not among them): the model objective (:mod:`planner.recon`) joins them to a plan's
        images; the OPTWIND objective reads only the views.
    stored_B : float
        Bytes of images in the rover's storage at ``t_s``, not yet sent home: the downlink
        queue's backlog ahead of everything a plan takes (:mod:`planner.downlink`; ignored by
        an instance without a data budget).
    """

    t_s: float = 0.0
    site: int = 0
    distance_travelled_m: float = 0.0
    distance_in_division_m: float = 0.0
    views_patch: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    views_ratings_deg: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int32))
    visited_nodes: frozenset[int] = frozenset()
    images_taken: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stored_B: float = 0.0

    def __post_init__(self) -> None:
        if not self.stored_B >= 0:
            raise ValueError(f"MissionState.stored_B must be >= 0 bytes, got {self.stored_B}")
        if self.t_s < 0:
            raise ValueError(f"MissionState.t_s must be >= 0 (seconds since mission start), got {self.t_s}")
        if self.distance_travelled_m < 0 or self.distance_in_division_m < 0:
            raise ValueError("MissionState distances must be >= 0")
        if self.views_patch.shape[0] != self.views_ratings_deg.shape[0]:
            raise ValueError("MissionState.views_patch and views_ratings_deg differ in length")
        if np.asarray(self.images_taken).ndim != 1:
            raise ValueError("MissionState.images_taken must be a 1-D array of image ids")


def initial_state(start_site: int, n_ratings: int) -> MissionState:
    """The state at mission start: at ``start_site``, nothing done."""
    return MissionState(site=start_site,
                        views_ratings_deg=np.zeros((0, n_ratings), dtype=np.int32))
