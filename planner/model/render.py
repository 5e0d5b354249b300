"""The renderer: what the mast camera sees of the true pit at a given sun.

Per image, two batched Embree queries: every pixel's primary ray (first hit,
distance, barycentrics), then one shadow ray per lit-facing hit toward the sun (an occlusion
query). The pixel's radiance factor is the albedo texture at the hit point (band-limited to the
pixel footprint) times the body's reflectance law (:mod:`planner.model.photometry`) with the
interpolated vertex normal; then the sensor turns it into 8 bits. Rays that leave the scene see
black sky (on Mars and Earth the sky is not imaged; it stays black so features come from rock).

Speed: the image is traced in blocks of rows on ``RENDER_THREADS`` worker threads (Embree and
the compiled steps release the GIL), each block's per-pixel work (ray directions from the
camera's cached unit rays, normal interpolation, view and sun cosines, footprints, shadow-ray
origins, the albedo noise) in numba kernels that do the arithmetic the array code did, in the
same order and precision, so the pixels do not depend on the thread count or the kernels.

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

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import trimesh

from planner.lighting import embree_intersector
from planner.model.camera import Intrinsics, Pose, camera_rays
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
#: Worker threads of :func:`render` (the machine the budgets are set for has 2 cores).
RENDER_THREADS = 2
#: Blocks of rows per worker thread: balances sky rows (cheap) against ground rows.
BLOCKS_PER_THREAD = 4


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


@numba.njit(cache=True, nogil=True)
def _site_rays(cam_dirs: np.ndarray, site_from_cam: np.ndarray,
               out: np.ndarray) -> None:  # pragma: no cover (compiled)
    """Camera-axis unit rays (N, 3) float64 turned into the site frame, written as float32."""
    r = site_from_cam
    for i in range(cam_dirs.shape[0]):
        x, y, z = cam_dirs[i, 0], cam_dirs[i, 1], cam_dirs[i, 2]
        for j in range(3):
            out[i, j] = np.float32(r[j, 0] * x + r[j, 1] * y + r[j, 2] * z)


@numba.njit(cache=True, nogil=True)
def _shade(cam_dirs: np.ndarray, site_from_cam: np.ndarray, centre: np.ndarray,
           prim: np.ndarray, geom: np.ndarray, tfar: np.ndarray, bu: np.ndarray, bv: np.ndarray,
           inv_scale: float, faces: np.ndarray, vertex_normals: np.ndarray,
           face_normals: np.ndarray, sun: np.ndarray, pixel_angle: float, lift_per_m: float,
           embree_origin: np.ndarray, embree_scale: float, hit: np.ndarray, point: np.ndarray,
           mu_out: np.ndarray, mu0_out: np.ndarray, nz_out: np.ndarray, fp_out: np.ndarray,
           shadow_origin: np.ndarray, shadow_of: np.ndarray) -> tuple[int, int]:  # pragma: no cover
    """Per pixel, what the primary hit needs: the geometry of the shading (see :func:`render`).

    Writes, for the ``n_hit`` pixels whose ray met the surface, in pixel order: their pixel
    index (``hit``), the hit point (site frame, metres), the cosines of emission and incidence
    to the interpolated vertex normal, its up component, and the pixel footprint; and for the
    ``n_cand`` of them that face the sun with both the shading normal and the facet, the
    shadow ray's origin (already in Embree's shifted and scaled frame) and the hit it belongs to.
    The arithmetic (precision and order) is the one the renderer did with whole arrays.
    """
    s0, s1, s2 = np.float32(sun[0]), np.float32(sun[1]), np.float32(sun[2])
    sun_up = sun[2] > 0
    n_hit = 0
    n_cand = 0
    one = np.float32(1.0)
    r = site_from_cam
    for i in range(prim.shape[0]):
        if geom[i] == -1:
            continue
        f = prim[i]
        u, v = bu[i], bv[i]
        w = one - u - v
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        nx = w * vertex_normals[a, 0] + u * vertex_normals[b, 0] + v * vertex_normals[c, 0]
        ny = w * vertex_normals[a, 1] + u * vertex_normals[b, 1] + v * vertex_normals[c, 1]
        nz = w * vertex_normals[a, 2] + u * vertex_normals[b, 2] + v * vertex_normals[c, 2]
        norm = np.float32(np.sqrt(nx * nx + ny * ny + nz * nz))
        norm = max(norm, np.float32(1e-9))
        nx, ny, nz = nx / norm, ny / norm, nz / norm
        x, y, z = cam_dirs[i, 0], cam_dirs[i, 1], cam_dirs[i, 2]
        d0 = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z
        d1 = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z
        d2 = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z
        dist = np.float64(tfar[i]) * inv_scale
        px, py, pz = centre[0] + d0 * dist, centre[1] + d1 * dist, centre[2] + d2 * dist
        mu = nx * -np.float32(d0) + ny * -np.float32(d1) + nz * -np.float32(d2)
        mu0 = nx * s0 + ny * s1 + nz * s2
        gx, gy, gz = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
        geo_mu0 = gx * s0 + gy * s1 + gz * s2
        hit[n_hit] = i
        point[n_hit, 0], point[n_hit, 1], point[n_hit, 2] = px, py, pz
        mu_out[n_hit] = mu
        mu0_out[n_hit] = mu0
        nz_out[n_hit] = nz
        fp_out[n_hit] = dist * pixel_angle / max(abs(mu), np.float32(0.25))
        if sun_up and mu0 > 0 and geo_mu0 > 0:
            lift = max(0.01, lift_per_m * dist)
            shadow_origin[n_cand, 0] = np.float32(
                (px + lift * gx - embree_origin[0]) * embree_scale)
            shadow_origin[n_cand, 1] = np.float32(
                (py + lift * gy - embree_origin[1]) * embree_scale)
            shadow_origin[n_cand, 2] = np.float32(
                (pz + lift * gz - embree_origin[2]) * embree_scale)
            shadow_of[n_cand] = n_hit
            n_cand += 1
        n_hit += 1
    return n_hit, n_cand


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


def _pool(threads: int) -> ThreadPoolExecutor:
    """The renderer's worker threads (one pool per size, made on first use)."""
    with _POOL_LOCK:
        if threads not in _POOLS:
            _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="render")
        return _POOLS[threads]


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOL_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class _Block:
    """What one block of pixel rows saw (hits compact, in pixel order)."""

    hit: np.ndarray      # pixel index (into the whole image) of each hit
    face: np.ndarray     # truth face of each hit
    point: np.ndarray    # (n, 3) float32 hit point
    mu: np.ndarray
    mu0: np.ndarray
    normal_z: np.ndarray
    footprint: np.ndarray
    lit: np.ndarray
    albedo: np.ndarray
    n_shadow: int
    timing_s: dict[str, float]


def _trace_block(scene: RenderScene, cam_dirs: np.ndarray, first: int, rot: np.ndarray,
                 centre: np.ndarray, sun: np.ndarray, pixel_angle: float) -> _Block:
    """Primary rays, shading geometry, shadow rays and albedo of the pixels ``cam_dirs`` (the
    rows from pixel index ``first`` on). Holds the GIL only between its compiled steps."""
    timing = {}
    t0 = time.perf_counter()
    wrap = scene.embree
    n = cam_dirs.shape[0]
    # Embree gets rays in its own frame (trimesh shifts and scales the mesh for float32
    # precision): one origin for all, the directions unchanged by the shift and scale
    dirs32 = np.empty((n, 3), dtype=np.float32)
    _site_rays(cam_dirs, rot, dirs32)
    origins32 = np.empty((n, 3), dtype=np.float32)
    origins32[:] = ((centre - wrap.origin) * wrap.scale).astype(np.float32)
    out = wrap.scene.run(origins32, dirs32, output=1)
    t1 = time.perf_counter()
    timing["primary"] = t1 - t0

    hit = np.empty(n, dtype=np.int64)
    point = np.empty((n, 3), dtype=np.float64)
    mu, mu0, normal_z, footprint = (np.empty(n, dtype=np.float32) for _ in range(4))
    shadow_o = np.empty((n, 3), dtype=np.float32)
    shadow_of = np.empty(n, dtype=np.int64)
    prim = out["primID"]
    n_hit, n_cand = _shade(
        cam_dirs, rot, centre, prim, out["geomID"], out["tfar"], out["u"], out["v"],
        1.0 / wrap.scale, scene.faces, scene.vertex_normals, scene.face_normals, sun,
        pixel_angle, SHADOW_LIFT_PER_M, np.asarray(wrap.origin, dtype=np.float64),
        float(wrap.scale), hit, point, mu, mu0, normal_z, footprint, shadow_o, shadow_of)
    hit = hit[:n_hit]
    t2 = time.perf_counter()
    timing["shading"] = t2 - t1

    # shadow rays only where the sun is up and in front of both the facet and the shading
    # normal (the candidates _shade picked)
    lit = np.zeros(n_hit, dtype=bool)
    if n_cand:
        blocked = wrap.scene.run(shadow_o[:n_cand], np.broadcast_to(
            sun.astype(np.float32), (n_cand, 3)), query="OCCLUDED")
        lit[shadow_of[:n_cand]] = np.asarray(blocked) == -1
    t3 = time.perf_counter()
    timing["shadow"] = t3 - t2

    point32 = point[:n_hit].astype(np.float32)
    footprint = footprint[:n_hit]
    alb = albedo_at(scene.texture, point32, footprint)
    timing["texture"] = time.perf_counter() - t3
    return _Block(hit + first, prim[hit].astype(np.int64), point32, mu[:n_hit], mu0[:n_hit],
                  normal_z[:n_hit], footprint, lit, alb, n_cand, timing)


def render(scene: RenderScene, pose: Pose, intr: Intrinsics, sun_in_site: np.ndarray,
           photometry: PhotometryParams, sensor: SensorParams, seed: int = 0,
           threads: int = RENDER_THREADS) -> Rendered:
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
    threads : int
        Worker threads tracing blocks of rows (1 = all in the calling thread). The image does
        not depend on it.
    """
    if threads < 1:
        raise ValueError(f"render: threads must be >= 1, got {threads}")
    t0 = time.perf_counter()
    h, w = intr.height_px, intr.width_px
    sun = np.asarray(sun_in_site, dtype=float).reshape(3)
    sun = sun / np.linalg.norm(sun)
    cam_dirs = camera_rays(intr)
    n = cam_dirs.shape[0]
    rot = np.ascontiguousarray(pose.site_from_cam, dtype=np.float64)
    centre = np.asarray(pose.centre_m, dtype=np.float64).reshape(3)
    # blocks of whole rows, several per thread: sky rows are cheap, ground rows dear
    n_blocks = 1 if threads == 1 else BLOCKS_PER_THREAD * threads
    edges = [w * (h * k // n_blocks) for k in range(n_blocks + 1)]

    def trace(k: int) -> _Block:
        return _trace_block(scene, cam_dirs[edges[k]:edges[k + 1]], edges[k], rot, centre, sun,
                            intr.pixel_angle_rad)

    if threads == 1:
        blocks = [trace(0)]
    else:
        blocks = list(_pool(threads).map(trace, range(n_blocks)))
    timing: dict[str, float] = {"trace": time.perf_counter() - t0}
    for name in ("primary", "shading", "shadow", "texture"):
        timing[name] = sum(b.timing_s[name] for b in blocks)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(b, name) for b in blocks])

    hit, alb, lit_hit = cat("hit"), cat("albedo"), cat("lit")
    mu, mu0, footprint = cat("mu"), cat("mu0"), cat("footprint")

    t4 = time.perf_counter()
    refl = reflectance(photometry, mu0, mu, lit_hit, cat("normal_z"))
    radiance = np.zeros(n, dtype=np.float32)
    radiance[hit] = alb * refl
    valid = np.zeros(n, dtype=bool)
    valid[hit] = True
    rng = np.random.default_rng(seed)
    image, gain = expose(radiance.reshape(h, w), valid.reshape(h, w), sensor, rng)
    timing["sensor"] = time.perf_counter() - t4

    def full(values: np.ndarray, fill: float, dtype: type) -> np.ndarray:
        res: np.ndarray = np.full((n,) + values.shape[1:], fill, dtype=dtype)
        res[hit] = values
        return res.reshape((h, w) + values.shape[1:])

    face = np.full(n, -1, dtype=np.int64)
    face[hit] = cat("face")
    lit = np.zeros(n, dtype=bool)
    lit[hit] = lit_hit
    return Rendered(
        image=image, radiance=radiance.reshape(h, w), albedo=full(alb, 0.0, np.float32),
        face=face.reshape(h, w), point_m=full(cat("point"), np.nan, np.float32),
        lit=lit.reshape(h, w),
        incidence_deg=full(np.degrees(np.arccos(np.clip(mu0, -1, 1))), np.nan, np.float32),
        emission_deg=full(np.degrees(np.arccos(np.clip(mu, -1, 1))), np.nan, np.float32),
        footprint_m=full(footprint, np.nan, np.float32),
        exposure=gain, n_rays=int(n + sum(b.n_shadow for b in blocks)), timing_s=timing)
