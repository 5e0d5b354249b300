"""The mast camera as a pinhole: pose from site, pan and tilt; intrinsics from FOV and size.

Camera axes follow OpenCV and COLMAP: x right, y down, z forward (the optical
axis). The aim has no roll: ``pan_deg`` is its azimuth clockwise from north, ``tilt_deg`` its
elevation (negative down), the same angles :mod:`planner.visibility` gives each image. Pixels
are square; the focal length is the larger of the two that fit the scenario's horizontal and
vertical FOV into the image, so the rendered image covers at least the planned FOV both ways.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera, pixels.

    Parameters
    ----------
    width_px, height_px : int
    focal_px : float
        Focal length, pixels (square pixels).
    cx_px, cy_px : float
        Principal point, pixels (image centre by default: pixel centres at integer + 0.5).
    """

    width_px: int
    height_px: int
    focal_px: float
    cx_px: float
    cy_px: float

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise ValueError(f"Intrinsics: image at least 8 x 8 pixels, got {self.width_px} x "
                             f"{self.height_px}")
        if not (math.isfinite(self.focal_px) and self.focal_px > 0):
            raise ValueError(f"Intrinsics.focal_px must be > 0, got {self.focal_px}")

    @classmethod
    def from_fov(cls, fov_h_deg: float, fov_v_deg: float, width_px: int,
                 height_px: int) -> Intrinsics:
        """The camera whose image covers both FOVs (the shorter focal of the two)."""
        if not (0 < fov_h_deg < 180 and 0 < fov_v_deg < 180):
            raise ValueError(f"Intrinsics: FOVs in (0, 180) degrees, got {fov_h_deg}, {fov_v_deg}")
        f_h = 0.5 * width_px / math.tan(math.radians(fov_h_deg) / 2.0)
        f_v = 0.5 * height_px / math.tan(math.radians(fov_v_deg) / 2.0)
        return cls(int(width_px), int(height_px), min(f_h, f_v), width_px / 2.0, height_px / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) K."""
        return np.array([[self.focal_px, 0.0, self.cx_px], [0.0, self.focal_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    @property
    def pixel_angle_rad(self) -> float:
        """Angle one pixel subtends at the image centre, radians."""
        return 1.0 / self.focal_px


def site_from_camera(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """(3, 3) rotation whose columns are the camera's x (right), y (down), z (forward) axes in
    the site frame (ENU), for an aim of ``pan_deg`` (clockwise from north) and ``tilt_deg``."""
    pan, tilt = math.radians(pan_deg), math.radians(tilt_deg)
    forward = np.array([math.sin(pan) * math.cos(tilt), math.cos(pan) * math.cos(tilt),
                        math.sin(tilt)])
    right = np.array([math.cos(pan), -math.sin(pan), 0.0])
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


@dataclass(frozen=True)
class Pose:
    """Where the camera is and where it looks.

    Parameters
    ----------
    centre_m : (3,) float
        Camera centre, site frame, metres.
    site_from_cam : (3, 3) float
        Rotation taking camera-axis vectors to the site frame.
    """

    centre_m: np.ndarray
    site_from_cam: np.ndarray

    @classmethod
    def from_aim(cls, centre_m: np.ndarray, pan_deg: float, tilt_deg: float) -> Pose:
        return cls(np.asarray(centre_m, dtype=float), site_from_camera(pan_deg, tilt_deg))

    @property
    def cam_from_site(self) -> np.ndarray:
        """(3, 4) [R | t] mapping site points to camera coordinates."""
        r = self.site_from_cam.T
        return np.c_[r, -r @ self.centre_m]


@lru_cache(maxsize=8)
def camera_rays(intr: Intrinsics) -> np.ndarray:
    """(H * W, 3) unit ray directions in camera axes through every pixel centre, row-major.

    Cached per intrinsics (read-only): every image of a camera shares them, only the pose turns
    them (:func:`pixel_rays`).
    """
    u = np.arange(intr.width_px, dtype=np.float64) + 0.5
    v = np.arange(intr.height_px, dtype=np.float64) + 0.5
    uu, vv = np.meshgrid(u, v)
    d = np.stack([((uu - intr.cx_px) / intr.focal_px).ravel(),
                  ((vv - intr.cy_px) / intr.focal_px).ravel(), np.ones(uu.size)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.flags.writeable = False
    return d


def pixel_rays(intr: Intrinsics, pose: Pose, stride: int = 1) -> np.ndarray:
    """(H * W, 3) unit ray directions in the site frame through every pixel centre, row-major.

    ``stride`` > 1 takes every ``stride``-th pixel each way (for previews and tests).
    """
    c = camera_rays(intr)
    if stride > 1:
        c = c.reshape(intr.height_px, intr.width_px, 3)[::stride, ::stride].reshape(-1, 3)
    r = pose.site_from_cam
    # column by column: (N, 3) @ (3, 3) through a threaded BLAS is slow on a loaded machine
    return np.stack([r[j, 0] * c[:, 0] + r[j, 1] * c[:, 1] + r[j, 2] * c[:, 2]
                     for j in range(3)], axis=1)


def project(intr: Intrinsics, pose: Pose, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and depth along the optical axis (N,) of site-frame points."""
    p = np.asarray(points_m, dtype=float).reshape(-1, 3)
    c = (p - pose.centre_m) @ pose.site_from_cam
    z = c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.c_[intr.focal_px * c[:, 0] / z + intr.cx_px, intr.focal_px * c[:, 1] / z + intr.cy_px]
    return uv, z
