"""The one builder of ``planner.state.MissionState`` on the services side.

The scheduler (from the reports it applied), the journal (from a plan's journaled state) and
the mission audit (from the rover's log) all hand the planner a state built from service-side
data: Python ints and lists, ratings in degrees as floats from JSON, node ids from SQLite.
:func:`build_mission_state` is where those become the planner's types, once: views as a
``(W,)`` int64 patch array and a ``(W, Z)`` int32 ratings array in the instance's
``rating_names`` order (degrees rounded to the nearest whole degree, as the scheduler scores
them), visited nodes as a frozenset of ints.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike

from planner.feasibility import division_of
from planner.problem import Instance
from planner.state import MissionState


def reported_node_image(instance: Instance, site: int, t_s: float, pan_deg: float,
                        tilt_deg: float) -> tuple[int, int]:
    """The (node, image) an image report stands for: the node of ``t_s``'s division at
    ``site`` (a site index), and its image aimed at (pan, tilt) (``Instance.image_aimed``);
    -1 for either that the instance does not hold. The scheduler keeps the images it applies
    by this, and the mission audit recounts them from the rover's log by the same rule."""
    node = instance.node_index(division_of(instance, t_s), site)
    if node < 0:
        return -1, -1
    return node, instance.image_aimed(node, pan_deg, tilt_deg)


def build_mission_state(n_ratings: int, *, site: int, t_s: float = 0.0,
                        distance_travelled_m: float = 0.0, distance_in_division_m: float = 0.0,
                        views_patch: ArrayLike = (), views_ratings_deg: ArrayLike = (),
                        visited_nodes: Iterable[int] = (),
                        images_taken: ArrayLike = (), stored_B: float = 0.0) -> MissionState:
    """A ``MissionState`` from service-side values.

    Parameters
    ----------
    n_ratings : int
        ``Instance.n_ratings`` (>= 1): the columns of the ratings array, also with no views.
    site : int
        Site index of the rover at ``t_s``.
    t_s : float
        Mission time, seconds since mission start.
    distance_travelled_m, distance_in_division_m : float
        Distance driven in total and charged to the division of ``t_s``, metres.
    views_patch : (W,) array-like of int
        Patch of each accepted view.
    views_ratings_deg : (W, Z) array-like
        Its ratings in degrees; floats are rounded to whole degrees, integer arrays are used as
        they are (no copy: the scheduler's cached, read-only arrays stay shared).
    visited_nodes : iterable of int
        Nodes visited (or excluded) so far.
    images_taken : array-like of int
        Instance images taken and kept (the model objective's), in order.
    stored_B : float
        Bytes in the rover's storage at ``t_s``, not yet sent home (a data budget).

    Raises
    ------
    ValueError
        The ratings do not have ``n_ratings`` columns, or patches and ratings differ in length.
    """
    patch = np.asarray(views_patch, dtype=np.int64).reshape(-1)
    ratings = np.asarray(views_ratings_deg)
    if ratings.size and not np.issubdtype(ratings.dtype, np.integer):
        ratings = np.rint(ratings.astype(float))
    if ratings.size % n_ratings or (ratings.ndim == 2 and ratings.shape[1] != n_ratings):
        raise ValueError(f"view ratings of shape {ratings.shape} do not have {n_ratings} "
                         "columns (one per rating name)")
    ratings = ratings.astype(np.int32, copy=False).reshape(-1, n_ratings)
    return MissionState(t_s=float(t_s), site=int(site),
                        distance_travelled_m=float(distance_travelled_m),
                        distance_in_division_m=float(distance_in_division_m),
                        views_patch=patch, views_ratings_deg=ratings,
                        visited_nodes=frozenset(int(n) for n in visited_nodes),
                        images_taken=np.asarray(images_taken, dtype=np.int64).reshape(-1),
                        stored_B=float(stored_B))
