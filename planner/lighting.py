"""Patches x divisions -> incidence angle and lit/shadowed (Embree ray casts).

A patch is lit in a division when all three hold:

1. the sun is above the local horizon (elevation > 0; the site frame's horizontal plane),
2. the sun is above the patch's plane (``normal . sun > 0``; edge-on counts as not), and
3. a shadow ray from the patch centre, lifted ``offset_m`` along the normal, toward the sun
   hits nothing in the mesh.

The decision uses the **centre only**: ``lit`` is the centre's state, and the incidence angle
is that of the sun to the plane-fit normal. With ``LightingParams(corner_samples=True)`` the four
corners (pulled 2 % toward the centre, so their rays do not graze neighbouring triangles) are
cast too and ``lit_fraction`` holds the lit share of the five points; ``lit`` is unchanged.

All shadow rays of all divisions go to Embree in one call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from planner.patches import Patches

#: Share of the way from a corner to the centre that corner samples are pulled in.
CORNER_PULL = 0.02
#: Cosines at or below this count as edge-on (a plane fit of a vertical wall leaves ~1e-15).
EDGE_ON_COS = 1e-9


@dataclass(frozen=True)
class LightingParams:
    """How shadow rays are cast.

    Parameters
    ----------
    offset_m : float
        Lift of the ray origin along the patch normal, metres: clears the patch's own triangles
        (a plane-fit centre lies a little off a curved wall).
    corner_samples : bool
        Also cast from the four corners and report ``lit_fraction``.
    """

    offset_m: float = 0.1
    corner_samples: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.offset_m) and self.offset_m > 0):
            raise ValueError(f"LightingParams.offset_m must be > 0 metres, got {self.offset_m}")


@dataclass(frozen=True, eq=False)
class Lighting:
    """Lighting of P patches in K divisions.

    Attributes
    ----------
    incidence_deg : (K, P) float
        Angle between the sun direction and the patch normal, degrees in [0, 90); NaN where the
        patch is not lit.
    lit : (K, P) bool
        Sun above the horizon, in front of the patch, and the centre's shadow ray unblocked.
    n_rays : int
        Shadow rays cast (candidates only: sun up and in front of the patch).
    lit_fraction : (K, P) float or None
        With corner sampling, the lit share of centre + 4 corners (0 where the sun is down or
        behind the patch); else None.
    """

    incidence_deg: np.ndarray
    lit: np.ndarray
    n_rays: int
    lit_fraction: np.ndarray | None = None


def embree_intersector(mesh: trimesh.Trimesh):
    """The mesh's Embree intersector; ValueError if trimesh fell back to its slow backend.

    Returns ``trimesh.ray.ray_pyembree.RayMeshIntersector`` (cached on the mesh).
    """
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    ray = mesh.ray
    if not isinstance(ray, RayMeshIntersector):
        raise ValueError(f"trimesh is not using Embree (got {type(ray).__module__}); "
                         "install embreex")
    return ray


def occluded(mesh: trimesh.Trimesh, origins_m: np.ndarray, directions: np.ndarray,
             max_distance_m: np.ndarray | float = np.inf) -> np.ndarray:
    """Whether each ray hits the mesh before ``max_distance_m`` (one Embree occlusion query).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres.
    origins_m : (R, 3) float
        Ray origins, site frame, metres.
    directions : (R, 3) float
        Ray directions (normalised here).
    max_distance_m : (R,) float or float
        Hits farther than this along the ray do not count (``inf`` = any hit).

    Returns
    -------
    (R,) bool
    """
    origins_m = np.asarray(origins_m, dtype=float).reshape(-1, 3)
    if origins_m.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    directions = np.asarray(directions, dtype=float).reshape(-1, 3)
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    # trimesh's Embree wrapper shifts and scales the scene for float32 precision; the query
    # goes through that same wrapper so origins are transformed identically. It is used
    # directly (not intersects_first) because only it exposes Embree's occlusion query with a
    # per-ray far limit.
    scene = embree_intersector(mesh)._scene
    far = np.broadcast_to(np.asarray(max_distance_m, dtype=float), origins_m.shape[:1])
    far_scaled = np.minimum(far * scene.scale, np.finfo(np.float32).max).astype(np.float32)
    hit = scene.run(origins_m, directions.astype(np.float32), dists=far_scaled,
                    query="OCCLUDED")
    return np.asarray(hit) != -1


def _unit_suns(sun_in_site: np.ndarray) -> np.ndarray:
    sun = np.asarray(sun_in_site, dtype=float).reshape(-1, 3)
    norms = np.linalg.norm(sun, axis=1, keepdims=True)
    if np.any(~np.isfinite(norms)) or np.any(norms == 0):
        raise ValueError("sun_in_site must be finite, non-zero (K, 3) directions")
    return sun / norms


def incidence_of_pairs(mesh: trimesh.Trimesh, centre_m: np.ndarray, normal: np.ndarray,
                       sun_in_site: np.ndarray, offset_m: float = LightingParams().offset_m
                       ) -> np.ndarray:
    """Incidence angle of R (patch, sun) pairs, each with its own sun; NaN where unlit.

    The rule of :func:`compute_lighting` (sun above the horizon, in front of the patch, the
    centre's shadow ray unblocked), for pairs instead of a full patches x divisions grid: what
    a judge of single images at their own times needs.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres.
    centre_m, normal : (R, 3) float
        Patch centre (site frame, metres) and unit normal (into the open pit) of each pair.
    sun_in_site : (R, 3) float
        Direction toward the sun of each pair, site frame (normalised here).
    offset_m : float
        Lift of the shadow ray's origin along the normal, metres (``LightingParams.offset_m``).

    Returns
    -------
    (R,) float
        Degrees in [0, 90), NaN where the pair is not lit.
    """
    sun = _unit_suns(sun_in_site)
    centre_m = np.asarray(centre_m, dtype=float).reshape(-1, 3)
    normal = np.asarray(normal, dtype=float).reshape(-1, 3)
    if not centre_m.shape == normal.shape == sun.shape:
        raise ValueError(f"centre_m, normal and sun_in_site must all be (R, 3), got "
                         f"{centre_m.shape}, {normal.shape} and {sun.shape}")
    cos_inc = np.einsum("ij,ij->i", sun, normal)
    candidate = np.flatnonzero((sun[:, 2] > 0) & (cos_inc > EDGE_ON_COS))
    origins = centre_m[candidate] + offset_m * normal[candidate]
    blocked = occluded(mesh, origins, sun[candidate])
    lit = candidate[~blocked]
    out = np.full(sun.shape[0], np.nan)
    out[lit] = np.degrees(np.arccos(np.clip(cos_inc[lit], -1.0, 1.0)))
    return out


def compute_lighting(mesh: trimesh.Trimesh, patches: Patches, sun_in_site: np.ndarray,
                     params: LightingParams | None = None) -> Lighting:
    """Incidence angle and lit state of every patch in every division.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres; the same mesh the patches were cut from.
    patches : Patches
        P patches (``centre_m``, unit ``normal`` pointing into the open pit, ``corners_m``).
    sun_in_site : (K, 3) float
        Direction toward the sun per division, site frame (normalised here).
    params : LightingParams, optional

    Returns
    -------
    Lighting
    """
    params = params or LightingParams()
    sun = _unit_suns(sun_in_site)
    normal = np.asarray(patches.normal, dtype=float)
    cos_inc = sun @ normal.T  # (K, P)
    candidate = (sun[:, 2:3] > 0) & (cos_inc > EDGE_ON_COS)
    k_idx, p_idx = np.nonzero(candidate)

    if params.corner_samples:
        centre = patches.centre_m[:, None, :]
        corners = patches.corners_m + CORNER_PULL * (centre - patches.corners_m)
        points = np.concatenate([centre, corners], axis=1)  # (P, 5, 3)
    else:
        points = patches.centre_m[:, None, :]
    points = points + params.offset_m * normal[:, None, :]
    n_pts = points.shape[1]
    origins = points[p_idx].reshape(-1, 3)
    dirs = np.repeat(sun[k_idx], n_pts, axis=0)
    blocked = occluded(mesh, origins, dirs).reshape(-1, n_pts)

    lit = np.zeros(candidate.shape, dtype=bool)
    lit[k_idx, p_idx] = ~blocked[:, 0]
    incidence = np.full(candidate.shape, np.nan)
    incidence[lit] = np.degrees(np.arccos(np.clip(cos_inc[lit], -1.0, 1.0)))
    fraction = None
    if params.corner_samples:
        fraction = np.zeros(candidate.shape)
        fraction[k_idx, p_idx] = (~blocked).mean(axis=1)
    return Lighting(incidence_deg=incidence, lit=lit, n_rays=int(origins.shape[0]),
                    lit_fraction=fraction)
