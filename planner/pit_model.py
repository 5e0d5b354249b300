"""The pit model: a site-frame mesh and what later stages need to know about the pit's shape.

Every prior ends here: the analytic ones (:mod:`planner.terrain`), a user's mesh file
(:mod:`planner.mesh_file`) and a DEM (:mod:`planner.dem`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from shapely.geometry import Polygon


@dataclass(frozen=True, eq=False)
class PitModel:
    """The mesh plus what later stages need to know about the pit's shape.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres. Pit, walls, floor and the surrounding surface. Face normals
        point out of the rock into the open air.
    rim_xy_m : (M, 2) float
        The rim outline (a simple polygon, counter-clockwise) in the site frame: site
        generation keeps out of it.
    rim_z_m : float
        Height of the surrounding surface at the rim (0 for analytic priors).
    depth_m : float
        Rim to lowest floor point.
    surround_radius_m : float
        Radius about the pit axis out to which the mesh models the surrounding surface.
    has_floor : bool
        False for a bottomless shaft (rays fall through).
    """

    mesh: trimesh.Trimesh
    rim_xy_m: np.ndarray
    rim_z_m: float
    depth_m: float
    surround_radius_m: float = 0.0
    has_floor: bool = True
    source: str = ""

    @property
    def rim_polygon(self) -> Polygon:
        return Polygon(self.rim_xy_m)


def ground_z_m(model: PitModel, xy_m: np.ndarray) -> np.ndarray:
    """(N,) height of the first surface below each (N, 2) point (nan where there is none)."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros(0)
    top = float(model.mesh.bounds[1, 2]) + 10.0
    origins = np.c_[xy, np.full(len(xy), top)]
    down = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    locs, index_ray, _ = model.mesh.ray.intersects_location(origins, down, multiple_hits=False)
    z = np.full(len(xy), np.nan)
    z[index_ray] = locs[:, 2]
    return z
