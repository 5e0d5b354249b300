"""Mesh -> surface patches: centre, plane-fit normal, corners, area, label.

One method for every prior: the wall is parametrised by azimuth around the pit axis (the
vertical line through the site origin) and depth below the rim. For each row of depth, a fan of
horizontal rays cast outward from the axis finds the wall; the row is cut into cells of equal
arc length along the wall (so patches keep their target size round an elongated pit). The
floor, and any slope gentler than ``split_slope_deg`` (ramps, funnels), is a square grid of
downward rays inside the rim: seen from the side a gentle slope would give patches stretched
by 1 / sin(slope), seen from above only by 1 / cos(slope). Each patch's normal is an SVD plane fit
to a small grid of ray hits inside it, oriented toward the open side the rays came from; its
corners are the corner rays' intersections with that plane, so each patch is a planar quad.
Labels follow the fitted slope: ``floor`` at or below ``floor_max_slope_deg``, ``wall`` at or
above ``wall_min_slope_deg`` (overhang undersides included), ``ramp`` between.

Parts of the wall that cannot be seen from the axis (behind a bend of a very irregular
outline) are not tiled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from planner.terrain import PitModel

LABELS = ("wall", "floor", "ramp")
WALL, FLOOR, RAMP = 0, 1, 2


@dataclass(frozen=True)
class PatchParams:
    size_m: float = 5.0
    include_floor: bool = True
    max_depth_m: float | None = None  # tile the wall only down to here (None = to the floor)
    floor_max_slope_deg: float = 15.0  # fitted slope at or below this is floor
    wall_min_slope_deg: float = 60.0  # at or above this is wall; between the two is ramp
    samples_per_side: int = 3  # plane-fit samples per patch: this squared
    scan_rays_per_row: int = 0  # azimuth rays to trace each row's wall; 0 = automatic
    split_slope_deg: float = 45.0  # steeper: tiled by the wall scan; gentler: from above

    def __post_init__(self) -> None:
        if not (np.isfinite(self.size_m) and self.size_m > 0):
            raise ValueError(f"PatchParams: size_m must be > 0, got {self.size_m}")
        if self.max_depth_m is not None and not self.max_depth_m > 0:
            raise ValueError(f"PatchParams: max_depth_m must be > 0 or None, got "
                             f"{self.max_depth_m}")
        if not 0 <= self.floor_max_slope_deg < self.wall_min_slope_deg <= 90:
            raise ValueError("PatchParams: need 0 <= floor_max_slope_deg < wall_min_slope_deg "
                             f"<= 90, got {self.floor_max_slope_deg} and "
                             f"{self.wall_min_slope_deg}")
        if not self.floor_max_slope_deg < self.split_slope_deg <= self.wall_min_slope_deg:
            raise ValueError("PatchParams: split_slope_deg must lie in (floor_max_slope_deg, "
                             f"wall_min_slope_deg], got {self.split_slope_deg}")
        if self.samples_per_side < 2:
            raise ValueError(f"PatchParams: samples_per_side must be >= 2, got "
                             f"{self.samples_per_side}")
        if self.scan_rays_per_row < 0:
            raise ValueError(f"PatchParams: scan_rays_per_row must be >= 0, got "
                             f"{self.scan_rays_per_row}")


@dataclass(frozen=True, eq=False)
class Patches:
    """P patches, site frame.

    centre_m (P, 3); normal (P, 3) unit, pointing out of the rock into the open pit;
    corners_m (P, 4, 3) in order around the patch, counter-clockwise seen from the open side
    (so ``(c1 - c0) x (c2 - c1)`` points along the normal); area_m2 (P,); label (P,) int into
    LABELS; azimuth_deg (P,) angle of the patch around the pit axis, clockwise from north;
    depth_m (P,) below the rim. The last two are for the unrolled-wall picture.
    """

    centre_m: np.ndarray
    normal: np.ndarray
    corners_m: np.ndarray
    area_m2: np.ndarray
    label: np.ndarray
    azimuth_deg: np.ndarray
    depth_m: np.ndarray

    def __len__(self) -> int:
        return int(self.centre_m.shape[0])

    @property
    def label_names(self) -> tuple[str, ...]:
        return LABELS


def make_patches(model: PitModel, params: PatchParams) -> Patches:
    """Tile the wall (and the floor) of ``model`` into patches of about ``params.size_m``.

    Parameters
    ----------
    model : PitModel
        The pit mesh in the site frame; the pit axis is the vertical through the origin.
    params : PatchParams

    Returns
    -------
    Patches
        Steep (wall scan) patches first, row by row from the rim down, then the ones seen
        from above (floor and gentle ramps) in grid order.
    """
    parts = _wall_patches(model, params)
    grid = _floor_patches(model, params)
    drop = grid["label"] == FLOOR if not params.include_floor else np.zeros(
        len(grid["label"]), bool)
    if params.max_depth_m is not None:  # gentle slopes below the limit go with the wall
        drop |= (grid["label"] != FLOOR) & (grid["depth_m"] > params.max_depth_m)
    parts.append({k: v[~drop] for k, v in grid.items()})
    return _concat(parts)


# ----- wall ------------------------------------------------------------------------------


def _first_hits(model: PitModel, origins: np.ndarray,
                dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, 3) first hit points (nan where the ray misses) and (R,) hit mask."""
    locs, index_ray, _ = model.mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    hit = np.full(origins.shape, np.nan)
    hit[index_ray] = locs
    return hit, np.isfinite(hit[:, 0])


def _wall_patches(model: PitModel, params: PatchParams) -> list[dict[str, np.ndarray]]:
    size = params.size_m
    wall_depth = model.depth_m if params.max_depth_m is None else min(model.depth_m,
                                                                      params.max_depth_m)
    n_rows = max(1, int(round(wall_depth / size)))
    row_h = wall_depth / n_rows
    rim_perimeter = Polygon(model.rim_xy_m).exterior.length
    n_scan = params.scan_rays_per_row or int(np.clip(rim_perimeter / (size / 8), 720, 20000))
    s = params.samples_per_side
    frac = (np.arange(s) + 0.5) / s - 0.5  # sample offsets across a cell, in cell units
    out = []
    for i in range(n_rows):
        d_top, d_bot = i * row_h, (i + 1) * row_h
        d_mid = 0.5 * (d_top + d_bot)
        phi_scan = np.linspace(0.0, 2 * np.pi, n_scan, endpoint=False)
        pts, ok = _horizontal_hits(model, phi_scan, np.full(n_scan, d_mid))
        if ok.sum() < 3:
            continue
        phi_ok, pts_ok = phi_scan[ok], pts[ok]
        seg = np.linalg.norm(np.diff(np.vstack([pts_ok, pts_ok[:1]]), axis=0), axis=1)
        # Jumps where a ray passes from a lip to a recess are not wall length.
        seg = np.minimum(seg, 2 * np.pi / n_scan * np.hypot(*pts_ok[:, :2].T).max() * 4)
        arc = np.r_[0.0, np.cumsum(seg)]
        total = arc[-1]
        n_cells = max(3, int(round(total / size)))
        bounds = np.interp(np.linspace(0.0, total, n_cells + 1), arc,
                           np.r_[phi_ok, phi_ok[0] + 2 * np.pi])
        phi_lo, phi_hi = bounds[:-1], bounds[1:]
        out.append(_fit_cells_wall(model, params, phi_lo, phi_hi, d_top, d_bot, frac))
    return out


def _horizontal_hits(model: PitModel, phi: np.ndarray,
                     depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = model.rim_z_m - depth_m
    origins = np.c_[np.zeros_like(phi), np.zeros_like(phi), z]
    dirs = np.c_[np.cos(phi), np.sin(phi), np.zeros_like(phi)]
    return _first_hits(model, origins, dirs)


def _fit_cells_wall(model: PitModel, params: PatchParams, phi_lo: np.ndarray,
                    phi_hi: np.ndarray, d_top: float, d_bot: float,
                    frac: np.ndarray) -> dict[str, np.ndarray]:
    c = len(phi_lo)
    s = len(frac)
    fu, fv = np.meshgrid(frac, frac, indexing="ij")
    phi_s = (0.5 * (phi_lo + phi_hi))[:, None] + (phi_hi - phi_lo)[:, None] * fu.ravel()
    d_s = 0.5 * (d_top + d_bot) + (d_bot - d_top) * np.broadcast_to(fv.ravel(), phi_s.shape)
    pts, ok = _horizontal_hits(model, phi_s.ravel(), d_s.ravel())
    pts, ok = pts.reshape(c, s * s, 3), ok.reshape(c, s * s)
    phi_c = 0.5 * (phi_lo + phi_hi)
    centre, c_ok = _horizontal_hits(model, phi_c, np.full(c, 0.5 * (d_top + d_bot)))
    dirs_c = np.c_[np.cos(phi_c), np.sin(phi_c), np.zeros(c)]
    normal = _plane_normals(pts, ok, toward=-dirs_c)
    keep = c_ok & ok.all(axis=1) & np.isfinite(normal[:, 0])
    # Corner rays meet the fitted plane: (phi_lo, top), (phi_hi, top), (phi_hi, bot), (phi_lo, bot)
    corner_phi = np.c_[phi_lo, phi_hi, phi_hi, phi_lo]
    corner_z = model.rim_z_m - np.array([d_top, d_top, d_bot, d_bot])
    dirs = np.stack([np.cos(corner_phi), np.sin(corner_phi), np.zeros_like(corner_phi)], -1)
    origins = np.zeros_like(dirs)
    origins[..., 2] = corner_z
    denom = np.einsum("cij,cj->ci", dirs, normal)
    keep &= np.all(np.abs(denom) > 0.05, axis=1)  # rays near-parallel to the patch plane
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("cj,cj->c", centre, normal)[:, None] - np.einsum(
            "cij,cj->ci", origins, normal)
        t = t / denom
    corners = origins + t[..., None] * dirs
    return _finish(model, params, centre[keep], normal[keep], corners[keep], from_wall=True)


def _plane_normals(pts: np.ndarray, ok: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """(C, 3) unit normals of SVD plane fits to ``pts`` (C, S, 3), flipped to face ``toward``."""
    normal = np.full((pts.shape[0], 3), np.nan)
    good = ok.sum(axis=1) >= 3
    if not good.any():
        return normal
    p = np.where(ok[..., None], pts, np.nan)[good]
    centred = p - np.nanmean(p, axis=1, keepdims=True)
    centred = np.nan_to_num(centred)  # missing samples contribute nothing to the fit
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    n = vt[:, -1, :]
    n *= np.where(np.einsum("cj,cj->c", n, toward[good]) < 0, -1.0, 1.0)[:, None]
    normal[good] = n
    return normal


# ----- floor -----------------------------------------------------------------------------


def _floor_patches(model: PitModel, params: PatchParams) -> dict[str, np.ndarray]:
    size = params.size_m
    rim = Polygon(model.rim_xy_m)
    x0, y0, x1, y1 = rim.bounds
    # Grid aligned on the pit axis so that a symmetric pit gets a symmetric floor tiling.
    ix = np.arange(np.floor(x0 / size), np.ceil(x1 / size))
    iy = np.arange(np.floor(y0 / size), np.ceil(y1 / size))
    gx, gy = np.meshgrid(ix * size, iy * size, indexing="ij")
    lo = np.c_[gx.ravel(), gy.ravel()]
    inside = shapely.contains(rim, shapely.box(lo[:, 0], lo[:, 1], lo[:, 0] + size,
                                               lo[:, 1] + size))
    lo = lo[inside]
    c = len(lo)
    if c == 0:
        return _finish(model, params, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4, 3)),
                       from_wall=False)
    s = params.samples_per_side
    frac = (np.arange(s) + 0.5) / s
    fu, fv = np.meshgrid(frac, frac, indexing="ij")
    xs = lo[:, 0:1] + size * fu.ravel()
    ys = lo[:, 1:2] + size * fv.ravel()
    z_top = model.rim_z_m + 1.0 + model.depth_m  # above any rim: rays start in the open air
    origins = np.c_[xs.ravel(), ys.ravel(), np.full(xs.size, z_top)]
    down = np.tile([0.0, 0.0, -1.0], (xs.size, 1))
    pts, ok = _first_hits(model, origins, down)
    pts, ok = pts.reshape(c, s * s, 3), ok.reshape(c, s * s)
    up = np.tile([0.0, 0.0, 1.0], (c, 1))
    normal = _plane_normals(pts, ok, toward=up)
    mid = lo + 0.5 * size
    centre, c_ok = _first_hits(model, np.c_[mid, np.full(c, z_top)], np.tile([0, 0, -1.0], (c, 1)))
    keep = c_ok & ok.all(axis=1) & np.isfinite(normal[:, 0])
    keep &= np.abs(normal[:, 2]) > 0.05
    cx = lo[:, 0:1] + size * np.array([0.0, 1.0, 1.0, 0.0])
    cy = lo[:, 1:2] + size * np.array([0.0, 0.0, 1.0, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        # z on the fitted plane through the centre hit: n . (p - centre) = 0
        cz = centre[:, 2:3] - (normal[:, 0:1] * (cx - centre[:, 0:1])
                               + normal[:, 1:2] * (cy - centre[:, 1:2])) / normal[:, 2:3]
    corners = np.stack([cx, cy, cz], axis=-1)
    return _finish(model, params, centre[keep], normal[keep], corners[keep], from_wall=False)


# ----- assembly --------------------------------------------------------------------------


def _finish(model: PitModel, params: PatchParams, centre: np.ndarray, normal: np.ndarray,
            corners: np.ndarray, from_wall: bool) -> dict[str, np.ndarray]:
    slope_deg = np.degrees(np.arccos(np.clip(normal[:, 2], -1.0, 1.0)))
    label = np.where(slope_deg >= params.wall_min_slope_deg, WALL,
                     np.where(slope_deg > params.floor_max_slope_deg, RAMP, FLOOR))
    # The wall scan owns the steep surfaces, the grid from above the gentle ones: no patch twice.
    steep = slope_deg >= params.split_slope_deg
    keep = steep if from_wall else ~steep
    centre, normal, corners, label = centre[keep], normal[keep], corners[keep], label[keep]
    diag = np.cross(corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 1])
    area = 0.5 * np.linalg.norm(diag, axis=1)
    azimuth = np.degrees(np.arctan2(centre[:, 0], centre[:, 1])) % 360.0
    return {"centre_m": centre, "normal": normal, "corners_m": corners, "area_m2": area,
            "label": label.astype(np.int64), "azimuth_deg": azimuth,
            "depth_m": model.rim_z_m - centre[:, 2]}


def _concat(parts: list[dict[str, np.ndarray]]) -> Patches:
    shapes = {"centre_m": (0, 3), "normal": (0, 3), "corners_m": (0, 4, 3), "area_m2": (0,),
              "label": (0,), "azimuth_deg": (0,), "depth_m": (0,)}
    cols = {}
    for name, shape in shapes.items():
        arrays = [d[name] for d in parts]
        dtype = np.int64 if name == "label" else float
        cols[name] = (np.concatenate(arrays).astype(dtype) if arrays
                      else np.zeros(shape, dtype=dtype))
    return Patches(**cols)


__all__ = ["LABELS", "PatchParams", "Patches", "make_patches"]
