"""The renderer: what the mast camera sees of the true pit at a given sun.

Owner: model. Per image, two batched Embree queries: every pixel's primary ray (first hit,
distance, barycentrics), then one shadow ray per lit-facing hit toward the sun (an occlusion
query). The pixel's radiance factor is the albedo texture at the hit point (band-limited to the
pixel footprint) times the body's reflectance law (:mod:`planner.model.photometry`) with the
interpolated vertex normal; then the sensor turns it into 8 bits. Rays that leave the scene see
black sky (on Mars and Earth the sky is not imaged; it stays black so features come from rock).

Use::

    scene = RenderScene.from_truth(truth)                  # once per truth (builds Embree)
    intr = Intrinsics.from_fov(40, 30, 1024, 768)
    pose = Pose.from_aim(camera_xyz_m, pan_deg, tilt_deg)
    out = render(scene, pose, intr, sun_in_site, PhotometryParams.for_body("moon"),
                 SensorParams(), seed=7)
    out.image        # (H, W) uint8
    out.face         # (H, W) int, truth face hit, -1 = sky
    out.point_m      # (H, W, 3) float32 hit point, site frame, NaN = sky
    out.lit          # (H, W) bool, hit point sees the sun
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from planner.lighting import embree_intersector
from planner.model.camera import Intrinsics, Pose, pixel_rays
from planner.model.photometry import (
    AlbedoTexture,
    PhotometryParams,
    SensorParams,
    albedo_at,
    expose,
    reflectance,
)
from planner.model.truth import Truth

#: Shadow-ray origins are lifted off the surface by this share of the range (at least 1 cm):
#: clears float32 rounding in Embree at the scene's scale.
SHADOW_LIFT_PER_M = 2e-4


@dataclass(frozen=True, eq=False)
class RenderScene:
    """A truth mesh ready to ray trace: its Embree scene, normals and albedo texture."""

    mesh: trimesh.Trimesh
    vertex_normals: np.ndarray
    face_normals: np.ndarray
    texture: AlbedoTexture
    faces: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3), np.int64))
    embree: Any = field(repr=False, default=None)

    @classmethod
    def from_truth(cls, truth: Truth) -> RenderScene:
        return cls.from_mesh(truth.mesh, AlbedoTexture(
            albedo=truth.albedo, contrast=truth.albedo_contrast, scale_m=truth.albedo_scale_m,
            seed=truth.seed))

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, texture: AlbedoTexture) -> RenderScene:
        # the Embree scene and plain arrays are kept here: every access through trimesh's
        # cached properties hashes the mesh (a second per image on a million faces)
        return cls(mesh, np.asarray(mesh.vertex_normals, dtype=np.float32),
                   np.asarray(mesh.face_normals, dtype=np.float32), texture,
                   faces=np.array(mesh.faces, dtype=np.int64),
                   embree=embree_intersector(mesh)._scene)


@dataclass(frozen=True, eq=False)
class Rendered:
    """One rendered image and what each pixel saw.

    Attributes
    ----------
    image : (H, W) uint8
    radiance : (H, W) float32
        Radiance factor I/F before the sensor.
    albedo : (H, W) float32
        Albedo at the hit (0 for sky).
    face : (H, W) int64
        Truth face index hit, -1 where the ray left the scene.
    point_m : (H, W, 3) float32
        Hit point, site frame, metres; NaN where nothing was hit.
    lit : (H, W) bool
        The hit point sees the sun.
    incidence_deg, emission_deg : (H, W) float32
        Sun and view angles to the shading normal at the hit (NaN for sky).
    footprint_m : (H, W) float32
        Size of the pixel on the surface, metres (what the albedo is filtered to; NaN for sky).
    exposure : float
        Electrons per unit radiance factor used.
    n_rays : int
        Primary plus shadow rays cast.
    timing_s : dict
        Seconds per step (primary, shading, shadow, texture, sensor).
    """

    image: np.ndarray
    radiance: np.ndarray
    albedo: np.ndarray
    face: np.ndarray
    point_m: np.ndarray
    lit: np.ndarray
    incidence_deg: np.ndarray
    emission_deg: np.ndarray
    footprint_m: np.ndarray
    exposure: float
    n_rays: int
    timing_s: dict[str, float] = field(default_factory=dict)


def _dot3(vectors: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) dot products with one direction, column by column: a threaded BLAS matrix-vector
    product on (N, 3) is many times slower on a loaded machine."""
    return (vectors[:, 0] * np.float32(d[0]) + vectors[:, 1] * np.float32(d[1])
            + vectors[:, 2] * np.float32(d[2]))


def cast_primary(scene: RenderScene, origins_m: np.ndarray,
                 directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hit of each ray: face (R,) int (-1 none), distance (R,) m, barycentrics (R, 2)."""
    wrap = scene.embree
    out = wrap.run(origins_m, directions.astype(np.float32), output=1)
    face = np.asarray(out["primID"], dtype=np.int64)
    face[np.asarray(out["geomID"]) == -1] = -1
    dist = np.asarray(out["tfar"], dtype=np.float64) / wrap.scale
    uv = np.c_[np.asarray(out["u"], dtype=np.float32), np.asarray(out["v"], dtype=np.float32)]
    return face, dist, uv


def render(scene: RenderScene, pose: Pose, intr: Intrinsics, sun_in_site: np.ndarray,
           photometry: PhotometryParams, sensor: SensorParams, seed: int = 0) -> Rendered:
    """Render one image (see the module docstring).

    Parameters
    ----------
    scene : RenderScene
    pose : Pose
        Camera centre and orientation, site frame.
    intr : Intrinsics
    sun_in_site : (3,) float
        Direction toward the sun, site frame (normalised here).
    photometry : PhotometryParams
    sensor : SensorParams
    seed : int
        Seeds the sensor noise of this image.
    """
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    h, w = intr.height_px, intr.width_px
    sun = np.asarray(sun_in_site, dtype=float).reshape(3)
    sun = sun / np.linalg.norm(sun)
    dirs = pixel_rays(intr, pose)
    n = dirs.shape[0]
    origins = np.broadcast_to(pose.centre_m, dirs.shape)
    face, dist, uv = cast_primary(scene, origins, dirs)
    hit = np.nonzero(face >= 0)[0]
    timing["primary"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    f = face[hit]
    tri = scene.faces[f]
    bu, bv = uv[hit, 0:1], uv[hit, 1:2]
    vn = scene.vertex_normals
    normal = (1.0 - bu - bv) * vn[tri[:, 0]] + bu * vn[tri[:, 1]] + bv * vn[tri[:, 2]]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    point = pose.centre_m + dirs[hit] * dist[hit, None]
    view = -dirs[hit].astype(np.float32)
    mu = (normal * view).sum(axis=1)
    mu0 = _dot3(normal, sun)
    geo_mu0 = _dot3(scene.face_normals[f], sun)
    timing["shading"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    # shadow rays only where the sun is up and in front of both the facet and the shading normal
    cand = np.nonzero((sun[2] > 0) & (mu0 > 0) & (geo_mu0 > 0))[0]
    lift = np.maximum(0.01, SHADOW_LIFT_PER_M * dist[hit[cand]])[:, None]
    origin_s = point[cand] + lift * scene.face_normals[f[cand]]
    blocked = scene.embree.run(
        origin_s, np.broadcast_to(sun.astype(np.float32), origin_s.shape), query="OCCLUDED")
    lit_hit = np.zeros(hit.size, dtype=bool)
    lit_hit[cand] = np.asarray(blocked) == -1
    timing["shadow"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    footprint = dist[hit] * intr.pixel_angle_rad / np.maximum(np.abs(mu), 0.25)
    alb = albedo_at(scene.texture, point, footprint)
    timing["texture"] = time.perf_counter() - t3

    t4 = time.perf_counter()
    refl = reflectance(photometry, mu0, mu, lit_hit, normal[:, 2])
    radiance = np.zeros(n, dtype=np.float32)
    radiance[hit] = alb * refl
    valid = np.zeros(n, dtype=bool)
    valid[hit] = True
    rng = np.random.default_rng(seed)
    image, gain = expose(radiance.reshape(h, w), valid.reshape(h, w), sensor, rng)
    timing["sensor"] = time.perf_counter() - t4

    def full(values: np.ndarray, fill: float, dtype: type) -> np.ndarray:
        out: np.ndarray = np.full((n,) + values.shape[1:], fill, dtype=dtype)
        out[hit] = values
        return out.reshape((h, w) + values.shape[1:])

    lit = np.zeros(n, dtype=bool)
    lit[hit] = lit_hit
    return Rendered(
        image=image, radiance=radiance.reshape(h, w), albedo=full(alb, 0.0, np.float32),
        face=face.reshape(h, w), point_m=full(point.astype(np.float32), np.nan, np.float32),
        lit=lit.reshape(h, w),
        incidence_deg=full(np.degrees(np.arccos(np.clip(mu0, -1, 1))), np.nan, np.float32),
        emission_deg=full(np.degrees(np.arccos(np.clip(mu, -1, 1))), np.nan, np.float32),
        footprint_m=full(footprint.astype(np.float32), np.nan, np.float32),
        exposure=gain, n_rays=int(n + cand.size), timing_s=timing)
