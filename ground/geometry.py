"""What ground draws, as typed plain arrays: the scene of a prepared scenario and its faults.

:class:`SceneGeometry` is ground's input: the services build it from their prepared scenario
(``services.pipeline.plan_io.scene_geometry``); ground never reads the services' or the planner's
types. The traverse graph comes as a predecessor matrix (the services run the shortest
paths), so a route between two sites is drawn along the drivable path, not as a chord.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np

#: Camera height above the site's ground point, metres (mast); frusta and rays start there.
MAST_HEIGHT_M = 1.5

#: scipy.sparse.csgraph's marker of "no predecessor".
NO_PREDECESSOR = -9999


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """The geometry a recording needs, as plain arrays (site frame, metres).

    Attributes
    ----------
    vertices_m : (V, 3) float
        Terrain mesh vertices (the pit and its surroundings).
    faces : (F, 3) int
        Terrain mesh triangles.
    patch_corners_m : (P, 4, 3) float
        Patch corners in order around each patch.
    patch_centre_m : (P, 3) float
    site_names : tuple of str
        L names, in instance order.
    site_xyz_m : (L, 3) float
        Ground points of the sites.
    mission_start_utc : datetime
        UTC of mission time 0 (timezone-aware).
    division_length_s : float
    sun_in_site : (K, 3) float
        Unit vector toward the sun at each division's centre.
    incidence_deg : (P, K) float, optional
        Incidence angle per patch and division; NaN where the patch is in shadow.
    score_single : (P,) float, optional
        Score of a single qualifying view per patch (default 0.5): a coverage score above it
        means a stereo pair.
    camera_fov_deg : (float, float)
        Horizontal and vertical field of view, degrees.
    patch_azimuth_deg, patch_depth_m : (P,) float, optional
        Angle around the pit axis (clockwise from north) and depth below the rim of each
        patch: the unrolled wall.
    rim_xy_m : (R, 2) float, optional
        The rim outline.
    camera_xyz_m : (L, 3) float, optional
        Camera position at each site (default: the ground point plus :data:`MAST_HEIGHT_M`).
    patch_normal : (P, 3) float, optional
        Unit normals pointing out of the rock into the open pit (default: from the corners,
        turned toward the pit axis).
    patch_on_wall : (P,) bool, optional
        False for floor patches, which have no place on the unrolled wall (default all True).
    traverse_edges : (E, 2) int, optional
        Site pairs joined by a drivable edge.
    traverse_predecessor : (L, L) int, optional
        ``traverse_predecessor[a, j]`` is the site before ``j`` on the shortest traverse path
        from ``a`` (:data:`NO_PREDECESSOR` where there is none), as
        ``scipy.sparse.csgraph.shortest_path(..., return_predecessors=True)`` gives it.
    """

    vertices_m: np.ndarray
    faces: np.ndarray
    patch_corners_m: np.ndarray
    patch_centre_m: np.ndarray
    site_names: tuple[str, ...]
    site_xyz_m: np.ndarray
    mission_start_utc: datetime
    division_length_s: float
    sun_in_site: np.ndarray
    incidence_deg: np.ndarray | None = None
    score_single: np.ndarray | None = None
    camera_fov_deg: tuple[float, float] = (63.0, 45.0)
    patch_azimuth_deg: np.ndarray | None = None
    patch_depth_m: np.ndarray | None = None
    rim_xy_m: np.ndarray | None = None
    camera_xyz_m: np.ndarray | None = None
    patch_normal: np.ndarray | None = None
    patch_on_wall: np.ndarray | None = None
    traverse_edges: np.ndarray | None = None
    traverse_predecessor: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = self.patch_corners_m.shape[0]
        if self.patch_corners_m.shape != (p, 4, 3):
            raise ValueError(f"patch_corners_m has shape {self.patch_corners_m.shape}, "
                             "expected (P, 4, 3)")
        if self.patch_centre_m.shape != (p, 3):
            raise ValueError(f"patch_centre_m has shape {self.patch_centre_m.shape}, "
                             f"expected ({p}, 3)")
        n_sites = len(self.site_names)
        if self.site_xyz_m.shape != (n_sites, 3):
            raise ValueError(f"site_xyz_m has shape {self.site_xyz_m.shape}, expected "
                             f"({n_sites}, 3)")
        if self.camera_xyz_m is not None and self.camera_xyz_m.shape != self.site_xyz_m.shape:
            raise ValueError(f"camera_xyz_m has shape {self.camera_xyz_m.shape}, expected "
                             f"{self.site_xyz_m.shape} like site_xyz_m")
        k = self.sun_in_site.shape[0]
        if self.sun_in_site.shape != (k, 3):
            raise ValueError(f"sun_in_site has shape {self.sun_in_site.shape}, expected (K, 3)")
        if self.incidence_deg is not None and self.incidence_deg.shape != (p, k):
            raise ValueError(f"incidence_deg has shape {self.incidence_deg.shape}, "
                             f"expected ({p}, {k}): patches by divisions")
        for name in ("patch_azimuth_deg", "patch_depth_m", "score_single", "patch_on_wall"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (p,):
                raise ValueError(f"{name} has shape {np.shape(value)}, expected ({p},)")
        if self.patch_normal is not None and np.shape(self.patch_normal) != (p, 3):
            raise ValueError(f"patch_normal has shape {np.shape(self.patch_normal)}, "
                             f"expected ({p}, 3)")
        if self.traverse_edges is not None and (
                np.ndim(self.traverse_edges) != 2 or np.shape(self.traverse_edges)[1] != 2):
            raise ValueError(f"traverse_edges has shape {np.shape(self.traverse_edges)}, "
                             "expected (E, 2)")
        if (self.traverse_predecessor is not None
                and np.shape(self.traverse_predecessor) != (n_sites, n_sites)):
            raise ValueError(f"traverse_predecessor has shape "
                             f"{np.shape(self.traverse_predecessor)}, expected "
                             f"({n_sites}, {n_sites})")
        if self.division_length_s <= 0:
            raise ValueError(f"division_length_s must be > 0, got {self.division_length_s}")
        if self.mission_start_utc.tzinfo is None:
            raise ValueError("mission_start_utc must be timezone-aware (UTC)")

    @property
    def n_patches(self) -> int:
        return int(self.patch_corners_m.shape[0])

    @property
    def n_divisions(self) -> int:
        return int(self.sun_in_site.shape[0])

    @property
    def mission_length_s(self) -> float:
        return self.n_divisions * self.division_length_s

    @property
    def extent_m(self) -> float:
        """Horizontal radius of the patches around the pit axis (sets arrow and frustum sizes)."""
        r = np.linalg.norm(self.patch_centre_m[:, :2], axis=1)
        return float(r.max()) if r.size else 10.0

    @property
    def rim_radius_m(self) -> float:
        """Largest distance of the rim outline from the pit axis (else :attr:`extent_m`)."""
        if self.rim_xy_m is not None and len(self.rim_xy_m):
            return float(np.linalg.norm(np.asarray(self.rim_xy_m)[:, :2], axis=1).max())
        return self.extent_m

    def rim_box_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre (2,) and half sizes (2,) of the rim outline's east/north bounding box (of
        the patch centres without a rim)."""
        xy = (np.asarray(self.rim_xy_m, dtype=float)[:, :2]
              if self.rim_xy_m is not None and len(self.rim_xy_m)
              else self.patch_centre_m[:, :2])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        return (lo + hi) / 2, np.maximum((hi - lo) / 2, 1.0)

    @property
    def depth_m(self) -> float:
        """Depth of the deepest patch below the rim."""
        if self.patch_depth_m is not None and len(self.patch_depth_m):
            return float(np.max(self.patch_depth_m))
        return float(max(-np.min(self.patch_corners_m[..., 2]), 1.0))

    def site_index(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.site_names)}

    def eye_m(self, site: int) -> np.ndarray:
        """Camera position (3,) at site index ``site``."""
        if self.camera_xyz_m is not None:
            return np.asarray(self.camera_xyz_m[site], dtype=float)
        return self.site_xyz_m[site] + np.array([0.0, 0.0, MAST_HEIGHT_M])

    def normals(self) -> np.ndarray:
        """(P, 3) unit patch normals out of the rock (given, or from the corners)."""
        if self.patch_normal is not None:
            n = np.asarray(self.patch_normal, dtype=float)
        else:
            c = self.patch_corners_m
            n = np.cross(c[:, 2] - c[:, 0], c[:, 3] - c[:, 1])
            toward_axis = -self.patch_centre_m * np.array([1.0, 1.0, 0.0])
            flip = np.einsum("ij,ij->i", n, toward_axis) < 0
            n[flip] *= -1
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(length > 0, length, 1.0)

    def on_wall(self) -> np.ndarray:
        """(P,) bool: the patches of the unrolled wall."""
        if self.patch_on_wall is None:
            return np.ones(self.n_patches, dtype=bool)
        return np.asarray(self.patch_on_wall, dtype=bool)

    def site_path(self, a: int, b: int) -> list[int]:
        """Site indices along the shortest traverse path from ``a`` to ``b`` (both included).

        Without a traverse graph, or where ``b`` cannot be reached, the straight ``[a, b]``.
        """
        if a == b:
            return [a]
        pred = self.traverse_predecessor
        if pred is None:
            return [a, b]
        out = [b]
        j = b
        for _ in range(len(self.site_names)):
            j = int(pred[a, j])
            if j == NO_PREDECESSOR or j < 0:
                return [a, b]
            out.append(j)
            if j == a:
                return out[::-1]
        return [a, b]

    def route_path(self, sites: list[int]) -> list[int]:
        """Site indices of a route through ``sites`` in order, along the traverse graph."""
        out: list[int] = []
        for s in sites:
            if not out:
                out.append(int(s))
            elif int(s) != out[-1]:
                out.extend(self.site_path(out[-1], int(s))[1:])
        return out


@dataclass(frozen=True)
class FaultWindow:
    """A fault the mission's script injects, for the timeline tracks.

    ``kind`` is the fault script's kind (``blackout``, ``rover_stuck``, ...); ``end_s`` equals
    ``start_s`` for an instantaneous fault.
    """

    kind: str
    start_s: float
    end_s: float
    text: str = ""

    def __post_init__(self) -> None:
        if not self.end_s >= self.start_s:
            raise ValueError(f"fault {self.kind!r}: end_s {self.end_s} is before start_s "
                             f"{self.start_s}")


def crop_mesh(vertices_m: np.ndarray, faces: np.ndarray,
              radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The faces of a mesh whose vertices all lie within ``radius_m`` of the vertical axis,
    with their vertices renumbered: the pit and its rim without a kilometre of plain."""
    v = np.asarray(vertices_m, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    inside = np.linalg.norm(v[:, :2], axis=1) <= radius_m
    keep = inside[f].all(axis=1)
    used = np.unique(f[keep])
    new_index = np.full(len(v), -1, dtype=np.int64)
    new_index[used] = np.arange(len(used))
    return v[used], new_index[f[keep]]
