"""The unrolled wall as a raster: azimuth around the pit (x) against depth below the rim (y).

One raster of patch indices is made once per scene (:func:`wall_raster`); colouring it by
coverage or lighting is then a lookup (:meth:`WallRaster.paint`), cheap enough to log a
picture at every coverage change. Pixels between neighbouring cells (the cells of a curved
wall do not tile a rectangle exactly) take the nearest patch, so there are no white gaps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

#: Background of the wall picture where there is no wall (RGB).
NO_WALL_COLOR = np.array([18, 18, 22], dtype=np.uint8)


def cells_from_corners(corners_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell width (degrees of azimuth around the pit axis) and height (m) of each patch.

    ``corners_m`` (P, 4, 3) site frame; azimuth is measured about the vertical axis through
    the site origin (the pit centre), clockwise from north, unwrapped around each patch.
    """
    az = np.degrees(np.arctan2(corners_m[..., 0], corners_m[..., 1]))
    ref = az[:, :1]
    unwrapped = (az - ref + 180.0) % 360.0 - 180.0
    width = unwrapped.max(axis=1) - unwrapped.min(axis=1)
    height = corners_m[..., 2].max(axis=1) - corners_m[..., 2].min(axis=1)
    return width, height


@dataclass(frozen=True, eq=False)
class WallRaster:
    """Patch index per pixel of the unrolled wall.

    Attributes
    ----------
    label : (H, W) int
        Patch index of each pixel, -1 where there is no wall. Row 0 is the rim; column 0 is
        north, azimuth growing clockwise (east at W/4).
    depth_max_m : float
        Depth of the bottom row's lower edge below the rim.
    """

    label: np.ndarray
    depth_max_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.label.shape[0]), int(self.label.shape[1])

    def paint(self, patch_rgb: np.ndarray, background: np.ndarray = NO_WALL_COLOR) -> np.ndarray:
        """(H, W, 3) uint8 picture with each pixel in its patch's colour (P, 3)."""
        rgb = np.asarray(patch_rgb, dtype=np.uint8)
        table = np.vstack([rgb, np.asarray(background, dtype=np.uint8)[None, :]])
        return table[self.label]  # -1 picks the background row


def wall_raster(azimuth_deg: np.ndarray, depth_m: np.ndarray, width_deg: np.ndarray,
                height_m: np.ndarray, on_wall: np.ndarray | None = None, *,
                width_px: int = 360, max_height_px: int = 160) -> WallRaster:
    """Rasterise the wall patches: centre azimuth (P,) degrees and depth (P,) m, cell width
    (P,) degrees and height (P,) m (:func:`cells_from_corners`).

    The depth scale keeps cells roughly square, but a shallow pit is stretched to at least a
    sixth of the picture's width so that it reads as a wall, not a line. Gaps narrower than
    the largest cell take the nearest patch, wider ones stay background.
    """
    p = len(azimuth_deg)
    on = np.ones(p, bool) if on_wall is None else np.asarray(on_wall, bool)
    idx = np.flatnonzero(on)
    if idx.size == 0:
        return WallRaster(np.full((1, width_px), -1, dtype=np.int64), 1.0)
    width_deg, height_m = np.asarray(width_deg, dtype=float), np.asarray(height_m, dtype=float)
    az = np.asarray(azimuth_deg, dtype=float)[idx] % 360.0
    depth = np.asarray(depth_m, dtype=float)[idx]
    w = np.clip(width_deg[idx], 0.05, 90.0)
    h = np.clip(height_m[idx], 0.05, None)
    depth_max = float((depth + h / 2).max())
    # square cells: metres of depth per pixel like metres of wall per degree at the rim
    px_per_deg = width_px / 360.0
    cell_px_w = float(np.median(w)) * px_per_deg
    m_per_px = float(np.median(h)) / max(cell_px_w, 1.0)
    height_px = int(np.clip(np.ceil(depth_max / m_per_px), width_px // 6, max_height_px))
    m_per_px = depth_max / height_px
    label = np.full((height_px, width_px), -1, dtype=np.int64)
    # paint larger cells first, so small cells stay visible on top
    order = np.argsort(-(w * h))
    for k in order:
        x0 = int(np.floor((az[k] - w[k] / 2) * px_per_deg))
        x1 = max(int(np.ceil((az[k] + w[k] / 2) * px_per_deg)), x0 + 1)
        y0 = max(int(np.floor((depth[k] - h[k] / 2) / m_per_px)), 0)
        y1 = min(max(int(np.ceil((depth[k] + h[k] / 2) / m_per_px)), y0 + 1), height_px)
        cols = np.arange(x0, x1) % width_px  # a cell may straddle north
        label[y0:y1, cols] = idx[k]
    empty = label < 0
    if empty.any() and (~empty).any():
        dist, (iy, ix) = ndimage.distance_transform_edt(empty, return_indices=True)
        reach = max(cell_px_w, float(np.median(h)) / m_per_px)
        fill = empty & (dist <= reach)
        label[fill] = label[iy[fill], ix[fill]]
    return WallRaster(label, depth_max)
