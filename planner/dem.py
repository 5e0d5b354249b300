"""DEM GeoTIFF -> heightfield mesh in the site frame.

GeoTIFFs are read with tifffile (no GDAL): the first page's elevations, the
ModelPixelScale tag (33550: metres per pixel in x and y) and, when present, ModelTiepoint
(33922) and GDAL_NODATA (42113). Projected (metric) DEMs only: a DEM in degrees must be
reprojected first. The pit centre is the lowest cell unless given; the site frame puts it at
x, y = 0 with the surrounding level (the median height of the outer fifth round the pit) at
z = 0. The heightfield gets a skirt and a bottom, so the rock is a watertight solid.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import shapely
import trimesh
from shapely.geometry import Polygon

from planner.terrain import DemPrior, PitModel, find_rim

TAG_MODEL_PIXEL_SCALE = 33550
TAG_MODEL_TIEPOINT = 33922
TAG_GDAL_NODATA = 42113


@dataclass(frozen=True, eq=False)
class Dem:
    """A heightfield. height_m (H, W) float with nan for no data, row 0 at the north edge;
    pixel_m (x, y) metres per pixel; tiepoint_m (x, y) model coordinates of the upper-left
    corner (0, 0 when the file has no tie point)."""

    height_m: np.ndarray
    pixel_m: tuple[float, float]
    tiepoint_m: tuple[float, float] = (0.0, 0.0)


def read_geotiff(path: str | Path) -> Dem:
    """Read a single-band GeoTIFF DEM; errors name the file and what was expected."""
    import tifffile

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: DEM file not found")
    try:
        with tifffile.TiffFile(path) as tif:
            page = cast("tifffile.TiffPage", tif.pages[0])
            data = page.asarray()
            tags = {t.code: t.value for t in page.tags.values()}
    except Exception as exc:  # tifffile raises several types for a broken file
        raise ValueError(f"{path}: not a readable TIFF file ({exc})") from exc
    if data.ndim != 2:
        raise ValueError(f"{path}: DEM has shape {data.shape}; expected one band (rows, cols)")
    if min(data.shape) < 4:
        raise ValueError(f"{path}: DEM is {data.shape[0]} x {data.shape[1]} cells; expected at "
                         "least 4 x 4")
    scale = tags.get(TAG_MODEL_PIXEL_SCALE)
    if scale is None or len(scale) < 2:
        raise ValueError(f"{path}: no ModelPixelScale tag (33550); expected a GeoTIFF that says "
                         "how many metres a pixel spans")
    sx, sy = float(scale[0]), float(scale[1])
    if not (sx > 0 and sy > 0):
        raise ValueError(f"{path}: ModelPixelScale is {sx} x {sy}; expected positive metres")
    if sx < 1e-3:
        raise ValueError(f"{path}: ModelPixelScale is {sx} per pixel, which looks like degrees; "
                         "expected a projected DEM in metres (reproject it first)")
    tie = tags.get(TAG_MODEL_TIEPOINT)
    tiepoint = (float(tie[3]), float(tie[4])) if tie is not None and len(tie) >= 6 else (0., 0.)
    height = data.astype(float)
    nodata = tags.get(TAG_GDAL_NODATA)
    if nodata is not None:
        try:
            height[height == float(str(nodata).strip("\x00 "))] = np.nan
        except ValueError:
            pass  # an unparseable nodata tag marks nothing
    if np.all(np.isnan(height)):
        raise ValueError(f"{path}: DEM has no valid cells")
    return Dem(height_m=height, pixel_m=(sx, sy), tiepoint_m=tiepoint)


def _block_average(height: np.ndarray, factor: int) -> np.ndarray:
    if factor <= 1:
        return height
    h, w = (height.shape[0] // factor) * factor, (height.shape[1] // factor) * factor
    blocks = height[:h, :w].reshape(h // factor, factor, w // factor, factor)
    with np.errstate(all="ignore"):
        return np.nanmean(blocks, axis=(1, 3))


def heightfield_mesh(x_m: np.ndarray, y_m: np.ndarray, z_m: np.ndarray,
                     base_z_m: float | None = None) -> trimesh.Trimesh:
    """Triangulate a grid heightfield, normals up; closed with a skirt and bottom at
    ``base_z_m`` (None leaves the tile open at its edges).

    Parameters
    ----------
    x_m : (W,) float, increasing east.
    y_m : (H,) float, north coordinate of each row (any order).
    z_m : (H, W) float heights.
    """
    h, w = z_m.shape
    gx, gy = np.meshgrid(x_m, y_m)
    verts = [np.c_[gx.ravel(), gy.ravel(), z_m.ravel()]]
    idx = np.arange(h * w).reshape(h, w)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    if y_m[1] < y_m[0]:  # rows run south: flip so faces stay counter-clockwise from above
        faces = faces[:, ::-1]
    if base_z_m is not None:
        # Border loop, counter-clockwise seen from above.
        loop = np.r_[idx[0, :], idx[1:, -1], idx[-1, -2::-1], idx[-2:0:-1, 0]]
        if y_m[1] < y_m[0]:
            loop = loop[::-1]
        n = len(loop)
        base = h * w + np.arange(n)
        top_xy = verts[0][loop, :2]
        verts.append(np.c_[top_xy, np.full(n, base_z_m)])
        nxt = np.roll(np.arange(n), -1)
        skirt = np.r_[np.c_[loop, base[nxt], loop[nxt]], np.c_[loop, base, base[nxt]]]
        centre = h * w + n
        verts.append(np.array([[top_xy[:, 0].mean(), top_xy[:, 1].mean(), base_z_m]]))
        bottom = np.c_[np.full(n, centre), base[nxt], base]
        faces = np.r_[faces, skirt, bottom]
    return trimesh.Trimesh(np.concatenate(verts), faces, process=False)


def build_dem_model(prior: DemPrior) -> PitModel:
    """The pit model of a DEM GeoTIFF (see the module docstring for the frame)."""
    dem = read_geotiff(prior.path)
    src = str(prior.path)
    factor = int(np.ceil(np.sqrt(dem.height_m.size / prior.max_cells)))
    height = _block_average(dem.height_m, factor)
    sx, sy = dem.pixel_m[0] * factor, dem.pixel_m[1] * factor
    rows, cols = height.shape
    # Pixel centres, metres from the upper-left corner (x right, y down), as centre_xy_m is.
    col_x = (np.arange(cols) + 0.5) * sx
    row_y = (np.arange(rows) + 0.5) * sy
    if prior.centre_xy_m is None:
        # The centroid of the lowest cells: a flat floor has no single lowest point.
        lo, mid = np.nanmin(height), np.nanmedian(height)
        r, c = np.nonzero(height <= lo + 0.05 * (mid - lo))
        cx, cy = float(col_x[c].mean()), float(row_y[r].mean())
    else:
        cx, cy = map(float, prior.centre_xy_m)
        if not (col_x[0] <= cx <= col_x[-1] and row_y[0] <= cy <= row_y[-1]):
            raise ValueError(f"{src}: centre_xy_m ({cx}, {cy}) is outside the DEM (0..{cols * sx}"
                             f" x 0..{rows * sy} m from its upper-left corner)")
    x = col_x - cx
    y = cy - row_y  # north is up the rows
    extent = float(min(-x[0], x[-1], y[0], -y[-1]))
    if extent <= 2 * max(sx, sy):
        raise ValueError(f"{src}: the pit centre ({cx:.1f}, {cy:.1f}) m is at the DEM's edge; "
                         "expected the pit well inside the DEM (give centre_xy_m)")
    nan = np.isnan(height)
    filled = np.where(nan, np.nanmedian(height), height)
    z_lo, z_hi = float(filled.min()), float(filled.max())
    base = z_lo - max(5.0, 0.2 * (z_hi - z_lo))
    mesh = heightfield_mesh(x, y, filled, base_z_m=base)
    model = find_rim(mesh, extent, src)
    if nan.any():
        pit = Polygon(model.rim_xy_m).buffer(2 * max(sx, sy))
        gx, gy = np.meshgrid(x, y)
        bad = nan & shapely.contains_xy(pit, gx, gy)
        if bad.any():
            raise ValueError(f"{src}: {int(bad.sum())} no-data cells inside the pit; expected a "
                             "DEM filled over the pit and its rim")
    # Shift so the surrounding level is z = 0, as for the analytic priors.
    mesh.apply_translation([0.0, 0.0, -model.rim_z_m])
    return PitModel(mesh=mesh, rim_xy_m=model.rim_xy_m, rim_z_m=0.0, depth_m=model.depth_m,
                    surround_radius_m=extent, has_floor=True, source=src)
