"""Sites x patches -> visible?, range, view angles, camera pan/tilt (Embree ray casts).

The camera sits ``mast_height_m`` above each site's ground point and is aimed at the patch
centre with no roll (its horizontal axis stays horizontal). A (site, patch) pair is **valid**
when, in this order (cheap tests first, rays last):

1. the range from the camera to the patch centre lies in ``[min_range_m, max_range_m]``;
2. the patch faces the camera: ``normal . (camera - centre) > 0``;
3. the aim's pan and tilt lie inside the camera's limits;
4. all four corners lie inside the field of view when aimed at the centre
   (``|atan(x/z)| <= fov_h/2`` and ``|atan(y/z)| <= fov_v/2`` in camera axes, ``z > 0``);
5. every sample point of the patch has a clear line of sight to the camera.

Sample points (step 5). With ``s`` the patch's longest side and ``theta`` the
``ray_spread_deg``, ``n = ceil(s / (max_range_m * theta))``: the number of ray spacings needed
so that neighbouring rays land no farther apart on the patch than rays ``theta`` apart would at
the longest range. If ``n <= 1`` the samples are the centre and the 4 corners; otherwise ``n``
is rounded up to even and the samples are the ``(n + 1) x (n + 1)`` bilinear grid over the patch's
corners (which contains the corners and the centre). Every sample is pulled 2 % toward the
centre and lifted ``offset_m`` along the normal so that its ray does not graze the patch's own
or neighbouring triangles. Rays go to Embree as occlusion queries in two batched calls: the
centres of all candidate pairs, then the other samples of the pairs whose centre is clear.

View angles (degrees, signed). With ``w = camera - centre`` (the reversed viewing direction)
and ``n`` the patch normal:

- ``view_h_deg``: azimuth of ``w`` minus azimuth of ``n`` (both clockwise from north), wrapped to
  [-180, 180): the angle between them projected on the horizontal plane, positive when the
  camera lies clockwise of the normal seen from above. Two views on either side of the normal
  differ by the sum of their magnitudes. For a horizontal patch (floor) the normal has no
  azimuth, and north is the reference.
- ``view_v_deg``: elevation of ``w`` minus elevation of ``n``: positive when the camera is above
  the normal's direction. A wall patch seen from the camera's height straight across has both
  angles zero.
- ``pan_deg``: azimuth of the aim (camera -> centre), clockwise from north, in [0, 360);
  ``tilt_deg``: its elevation, negative down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from planner.lighting import CORNER_PULL, occluded
from planner.patches import Patches

#: Horizontal normals shorter than this are treated as vertical (floor patches).
_HORIZONTAL_EPS = 1e-6

#: Hits this fraction of the patch's longest side before a sample count as the patch itself
#: (see ``_lines_clear``): covers the sag of a curved wall behind a flat patch down to a pit
#: radius of about half the patch side, and is far shorter than any occluder that matters.
OWN_SURFACE_FRACTION = 0.25


@dataclass(frozen=True)
class CameraParams:
    """The mast camera and how its lines of sight are sampled.

    Parameters
    ----------
    fov_h_deg, fov_v_deg : float
        Full horizontal and vertical field of view, degrees, in (0, 180). Default: an 18 mm lens
        on an APS-C DSLR (about 63 x 45 degrees), as in the source's field work.
    mast_height_m : float
        Camera height above the site's ground point, metres (>= 0).
    min_range_m, max_range_m : float
        Allowed camera-to-patch-centre range, metres, ``0 <= min < max``.
    pan_min_deg, pan_max_deg : float or None
        Allowed aim azimuth (clockwise from north). The interval runs clockwise from min to max
        and may wrap through north (e.g. 270 to 90). Both None = unlimited.
    tilt_min_deg, tilt_max_deg : float
        Allowed aim elevation, degrees in [-90, 90], min <= max (negative = down).
    imaging_time_s : float
        Time to take one image, seconds (> 0).
    ray_spread_deg : float
        Angular spacing of line-of-sight rays at ``max_range_m`` (> 0): sets the samples per
        patch, see the module docstring.
    offset_m : float
        Lift of sample points along the patch normal, metres (> 0).
    """

    fov_h_deg: float = 63.0
    fov_v_deg: float = 45.0
    mast_height_m: float = 1.5
    min_range_m: float = 2.0
    max_range_m: float = 250.0
    pan_min_deg: float | None = None
    pan_max_deg: float | None = None
    tilt_min_deg: float = -90.0
    tilt_max_deg: float = 90.0
    imaging_time_s: float = 60.0
    ray_spread_deg: float = 1.0
    offset_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("fov_h_deg", "fov_v_deg"):
            value = getattr(self, name)
            if not 0.0 < value < 180.0:
                raise ValueError(f"CameraParams.{name} must be in (0, 180) degrees, got {value}")
        if not (math.isfinite(self.mast_height_m) and self.mast_height_m >= 0):
            raise ValueError(f"CameraParams.mast_height_m must be >= 0, got {self.mast_height_m}")
        if not (math.isfinite(self.min_range_m) and self.min_range_m >= 0):
            raise ValueError(f"CameraParams.min_range_m must be >= 0, got {self.min_range_m}")
        if not (math.isfinite(self.max_range_m) and self.max_range_m > self.min_range_m):
            raise ValueError("CameraParams.max_range_m must be finite and > min_range_m "
                             f"({self.min_range_m}), got {self.max_range_m}")
        if (self.pan_min_deg is None) != (self.pan_max_deg is None):
            raise ValueError("CameraParams.pan_min_deg and pan_max_deg must both be set or both "
                             f"be None, got {self.pan_min_deg} and {self.pan_max_deg}")
        for name in ("pan_min_deg", "pan_max_deg"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"CameraParams.{name} must be finite degrees, got {value}")
        for name in ("tilt_min_deg", "tilt_max_deg"):
            value = getattr(self, name)
            if not -90.0 <= value <= 90.0:
                raise ValueError(f"CameraParams.{name} must be in [-90, 90] degrees, got {value}")
        if self.tilt_min_deg > self.tilt_max_deg:
            raise ValueError(f"CameraParams.tilt_min_deg ({self.tilt_min_deg}) must be <= "
                             f"tilt_max_deg ({self.tilt_max_deg})")
        if not (math.isfinite(self.imaging_time_s) and self.imaging_time_s > 0):
            raise ValueError(f"CameraParams.imaging_time_s must be > 0, got {self.imaging_time_s}")
        if not (math.isfinite(self.ray_spread_deg) and 0 < self.ray_spread_deg < 90):
            raise ValueError("CameraParams.ray_spread_deg must be in (0, 90) degrees, got "
                             f"{self.ray_spread_deg}")
        if not (math.isfinite(self.offset_m) and self.offset_m > 0):
            raise ValueError(f"CameraParams.offset_m must be > 0 metres, got {self.offset_m}")

    def pan_allowed(self, pan_deg: np.ndarray) -> np.ndarray:
        """Whether each azimuth (degrees, any range) lies in the clockwise pan interval."""
        pan_deg = np.asarray(pan_deg, dtype=float)
        if self.pan_min_deg is None or self.pan_max_deg is None:
            return np.ones(pan_deg.shape, dtype=bool)
        width = (self.pan_max_deg - self.pan_min_deg) % 360.0
        if width == 0.0 and self.pan_max_deg != self.pan_min_deg:
            return np.ones(pan_deg.shape, dtype=bool)  # a full turn, written as e.g. 0..360
        return (pan_deg - self.pan_min_deg) % 360.0 <= width + 1e-9


@dataclass(frozen=True, eq=False)
class Visibility:
    """The V valid (site, patch) pairs, in site-major then patch order.

    Attributes
    ----------
    site, patch : (V,) int
        Site index into the ``site_xyz_m`` given, patch index into the patches.
    range_m : (V,) float
        Camera to patch centre, metres.
    view_h_deg, view_v_deg : (V,) float
        Signed horizontal and vertical view angles, degrees (module docstring).
    pan_deg, tilt_deg : (V,) float
        Aim at the patch centre: azimuth clockwise from north in [0, 360), elevation (down < 0).
    n_rays : int
        Line-of-sight rays cast.
    samples_per_patch : (P,) int
        Sample points (rays per pair) of each patch.
    """

    site: np.ndarray
    patch: np.ndarray
    range_m: np.ndarray
    view_h_deg: np.ndarray
    view_v_deg: np.ndarray
    pan_deg: np.ndarray
    tilt_deg: np.ndarray
    n_rays: int
    samples_per_patch: np.ndarray

    def __len__(self) -> int:
        return int(self.site.shape[0])


def _azimuth_deg(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(v[..., 0], v[..., 1]))


def _elevation_deg(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(v[..., 2], np.hypot(v[..., 0], v[..., 1])))


def _wrap180(a_deg: np.ndarray) -> np.ndarray:
    return (a_deg + 180.0) % 360.0 - 180.0


def grid_size(patches: Patches, camera: CameraParams) -> np.ndarray:
    """Ray spacings per side ``n`` of each patch (0 = centre and corners only); (P,) int."""
    corners = np.asarray(patches.corners_m, dtype=float)
    sides = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).max(axis=1)
    spacing_m = camera.max_range_m * math.radians(camera.ray_spread_deg)
    n = np.ceil(sides / spacing_m).astype(int)
    n = np.where(n <= 1, 0, n + (n % 2))
    return n


def sample_points(patches: Patches, camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Line-of-sight sample points of every patch, lifted and pulled in.

    Returns
    -------
    points_m : (S, 3) float
        All patches' samples, patch after patch, site frame; each patch's centre comes first.
    ptr : (P + 1,) int
        Samples of patch ``p`` are ``points_m[ptr[p]:ptr[p + 1]]``.
    """
    centre = np.asarray(patches.centre_m, dtype=float)
    corners = np.asarray(patches.corners_m, dtype=float)
    normal = np.asarray(patches.normal, dtype=float)
    n = grid_size(patches, camera)
    out, counts = [], np.zeros(len(centre), dtype=int)
    for size in np.unique(n):
        idx = np.flatnonzero(n == size)
        c = corners[idx]
        if size == 0:
            pts = np.concatenate([centre[idx, None, :], c], axis=1)
        else:
            u = np.linspace(0.0, 1.0, size + 1)
            uu, vv = (g.ravel()[None, :, None] for g in np.meshgrid(u, u, indexing="ij"))
            # bilinear over corners 0-1-2-3 in order around the patch
            pts = ((1 - uu) * (1 - vv) * c[:, None, 0] + uu * (1 - vv) * c[:, None, 1]
                   + uu * vv * c[:, None, 2] + (1 - uu) * vv * c[:, None, 3])
            middle = (size + 1) ** 2 // 2  # the centre of an even grid: put it first
            order = np.r_[middle, np.arange(middle), np.arange(middle + 1, (size + 1) ** 2)]
            pts = pts[:, order]
        pts = pts + CORNER_PULL * (centre[idx, None, :] - pts)
        pts = pts + camera.offset_m * normal[idx, None, :]
        out.append((idx, pts))
        counts[idx] = pts.shape[1]
    ptr = np.concatenate([[0], np.cumsum(counts)])
    points = np.empty((ptr[-1], 3))
    for idx, pts in out:
        points[ptr[idx][:, None] + np.arange(pts.shape[1])] = pts
    return points, ptr


def _camera_axes(aim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and up axes of a no-roll camera aimed along unit ``aim`` (M, 3)."""
    right = np.cross(aim, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(right, axis=1, keepdims=True)
    straight = norm[:, 0] < 1e-9  # aimed straight up or down: keep image x along east
    right = np.where(straight[:, None], [1.0, 0.0, 0.0], right / np.where(norm > 0, norm, 1))
    up = np.cross(right, aim)
    return right, up


def _lines_clear(mesh: trimesh.Trimesh, cam_m: np.ndarray, points_m: np.ndarray,
                 first: np.ndarray, count: np.ndarray,
                 own_surface_m: np.ndarray) -> tuple[np.ndarray, int]:
    """For each of M pairs, whether ``points_m[first[m]:first[m] + count[m]]`` all see
    ``cam_m[m]`` (one occlusion query); also the number of rays cast.

    A hit within ``own_surface_m[m]`` metres before a sample is the patch's own surface, not
    an occluder: a patch is flat but the wall it stands for may be curved, and on a small pit
    the plane's corners lie behind the real surface by about ``side**2 / (8 * radius)``."""
    if len(first) == 0:
        return np.ones(0, dtype=bool), 0
    if np.all(count == 1):  # the centre pass: one ray per pair, no gathering needed
        pair_of_ray = np.arange(len(first))
        targets = points_m[first]
    else:
        pair_of_ray = np.repeat(np.arange(len(first)), count)
        start = np.cumsum(count) - count
        targets = points_m[first[pair_of_ray] + np.arange(pair_of_ray.size) - start[pair_of_ray]]
    origins = cam_m[pair_of_ray]
    to_target = targets - origins
    dist = np.sqrt(np.einsum("rk,rk->r", to_target, to_target))
    far = np.maximum(dist * (1.0 - 1e-6) - own_surface_m[pair_of_ray], 0.0)
    blocked = occluded(mesh, origins, to_target, far)
    n_blocked = np.bincount(pair_of_ray[blocked], minlength=len(first))
    return n_blocked == 0, int(pair_of_ray.size)


def compute_visibility(mesh: trimesh.Trimesh, patches: Patches, site_xyz_m: np.ndarray,
                       camera: CameraParams) -> Visibility:
    """Every valid (site, patch) pair with its range, view angles and camera aim.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres; occluders for the lines of sight.
    patches : Patches
        P patches (``centre_m``, unit ``normal`` into the open pit, ``corners_m`` in order).
    site_xyz_m : (L, 3) float
        Site ground points, site frame, metres (the camera is ``mast_height_m`` above).
    camera : CameraParams

    Returns
    -------
    Visibility
    """
    sites = np.asarray(site_xyz_m, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(sites)):
        raise ValueError("site_xyz_m must be finite (L, 3) metres")
    cam = sites + np.array([0.0, 0.0, camera.mast_height_m])
    centre = np.asarray(patches.centre_m, dtype=float)
    normal = np.asarray(patches.normal, dtype=float)
    corners = np.asarray(patches.corners_m, dtype=float)

    # 1-2. range and facing, for all L x P pairs at once
    w = cam[:, None, :] - centre[None, :, :]  # (L, P, 3) patch -> camera
    rng = np.linalg.norm(w, axis=2)
    facing = np.einsum("lpk,pk->lp", w, normal) > 0
    ok = facing & (rng >= camera.min_range_m) & (rng <= camera.max_range_m)
    s_idx, p_idx = np.nonzero(ok)

    # 3. aim limits
    aim = -w[s_idx, p_idx] / rng[s_idx, p_idx, None]
    pan = np.mod(_azimuth_deg(aim), 360.0)
    tilt = _elevation_deg(aim)
    keep = (camera.pan_allowed(pan) & (tilt >= camera.tilt_min_deg - 1e-9)
            & (tilt <= camera.tilt_max_deg + 1e-9))

    # 4. corners in the field of view of a no-roll camera aimed at the centre. A corner within
    # r of the centre is at most asin(r / range) off the aim, and each image-axis angle is at
    # most that: pairs inside this bound need no corner test.
    s_idx, p_idx, aim, pan, tilt = s_idx[keep], p_idx[keep], aim[keep], pan[keep], tilt[keep]
    radius_m = np.linalg.norm(corners - centre[:, None, :], axis=2).max(axis=1)
    half_fov_rad = math.radians(min(camera.fov_h_deg, camera.fov_v_deg) / 2)
    near = radius_m[p_idx] > rng[s_idx, p_idx] * math.sin(half_fov_rad)
    check = np.flatnonzero(near)
    right, up = _camera_axes(aim[check])
    v = corners[p_idx[check]] - cam[s_idx[check], None, :]  # (C, 4, 3)
    z = np.einsum("mck,mk->mc", v, aim[check])
    x = np.einsum("mck,mk->mc", v, right)
    y = np.einsum("mck,mk->mc", v, up)
    in_fov = ((z > 0) & (np.abs(x) <= z * math.tan(math.radians(camera.fov_h_deg / 2)))
              & (np.abs(y) <= z * math.tan(math.radians(camera.fov_v_deg / 2))))
    keep = np.ones(len(p_idx), dtype=bool)
    keep[check] = in_fov.all(axis=1)
    s_idx, p_idx, pan, tilt = s_idx[keep], p_idx[keep], pan[keep], tilt[keep]

    # 5. line of sight: the centres first (one Embree call), then the other samples of the
    # pairs whose centre is clear (a second call); most blocked pairs cost one ray.
    points, ptr = sample_points(patches, camera)
    counts = np.diff(ptr)
    side_m = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).max(axis=1)
    own_m = OWN_SURFACE_FRACTION * side_m[p_idx]
    clear, n_rays = _lines_clear(mesh, cam[s_idx], points, ptr[p_idx], np.ones_like(p_idx),
                                 own_m)
    rest = np.flatnonzero(clear)
    clear_rest, n_more = _lines_clear(mesh, cam[s_idx[rest]], points, ptr[p_idx[rest]] + 1,
                                      counts[p_idx[rest]] - 1, own_m[rest])
    clear[rest] = clear_rest
    n_rays += n_more

    s_idx, p_idx, pan, tilt = s_idx[clear], p_idx[clear], pan[clear], tilt[clear]
    w_v = w[s_idx, p_idx]
    n_v = normal[p_idx]
    horizontal = np.hypot(n_v[:, 0], n_v[:, 1]) < _HORIZONTAL_EPS
    n_az = np.where(horizontal, 0.0, _azimuth_deg(n_v))
    view_h = _wrap180(_azimuth_deg(w_v) - n_az)
    view_v = _elevation_deg(w_v) - _elevation_deg(n_v)
    return Visibility(site=s_idx, patch=p_idx, range_m=rng[s_idx, p_idx], view_h_deg=view_h,
                      view_v_deg=view_v, pan_deg=pan, tilt_deg=tilt,
                      n_rays=n_rays, samples_per_patch=counts)
