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
