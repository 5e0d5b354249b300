"""What the rover believes its camera poses were: the true poses with a localisation error.

A mission aligns its model with what it has: the rover's own estimate of where
each image was taken (wheel odometry, visual odometry, sun sensing, corrected against orbital
images), never the true poses. Errors of such estimates are per stop: every image taken at
one site shares the rover's position and heading error, and the mast's pan/tilt encoders add
a small error per image. So, per site (seeded):

- position: a horizontal error of ``position_error_m`` RMS per axis (east, north) and a
  vertical one of ``vertical_error_m``;
- attitude: a heading (yaw) error of ``heading_error_deg`` RMS and a tilt (roll, pitch) error
  of ``tilt_error_deg`` RMS (an inclinometer levels the rover far better than it knows north);

and per image a pointing error of ``pointing_error_deg`` RMS about each camera axis.
Defaults are of the order planetary rovers have reported between absolute localisations
(a metre or two and a degree or two over a drive of some hundred metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class PoseErrorParams:
    """RMS errors of the rover's own pose estimates (see the module docstring).

    Parameters
    ----------
    position_error_m : float
        Horizontal position error per site, per axis, metres.
    vertical_error_m : float
    heading_error_deg : float
        Heading error per site, degrees.
    tilt_error_deg : float
        Roll and pitch error per site, degrees.
    pointing_error_deg : float
        Mast pointing error per image about each camera axis, degrees.
    seed : int
    """

    position_error_m: float = 1.0
    vertical_error_m: float = 0.3
    heading_error_deg: float = 1.5
    tilt_error_deg: float = 0.3
    pointing_error_deg: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("position_error_m", "vertical_error_m", "heading_error_deg",
                     "tilt_error_deg", "pointing_error_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PoseErrorParams.{name} must be >= 0, got {v}")


def estimated_poses(centres_m: np.ndarray, cam_from_site: np.ndarray, site: np.ndarray,
                    params: PoseErrorParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The rover's estimates of camera poses: (centres (C, 3), cam_from_site (C, 3, 3)).

    Parameters
    ----------
    centres_m : (C, 3) float
        True camera centres, site frame.
    cam_from_site : (C, 3, 3) float
        True camera-from-site rotations.
    site : (C,) hashable
        The site (stop) of each image: images of one site share its error.
    """
    params = params or PoseErrorParams()
    c = np.asarray(centres_m, float).reshape(-1, 3)
    r = np.asarray(cam_from_site, float).reshape(-1, 3, 3)
    keys = list(dict.fromkeys(np.asarray(site).tolist()))
    index = {k: i for i, k in enumerate(keys)}
    per_site = np.array([index[k] for k in np.asarray(site).tolist()], dtype=np.int64)
    rng = np.random.default_rng(params.seed)
    n = len(keys)
    offset = np.c_[rng.normal(0.0, params.position_error_m, (n, 2)),
                   rng.normal(0.0, params.vertical_error_m, n)]
    # the rover's attitude error about the site's own point: a rotation of the site frame
    # about the up axis (heading), then small roll and pitch
    euler = np.c_[rng.normal(0.0, params.heading_error_deg, n),
                  rng.normal(0.0, params.tilt_error_deg, (n, 2))]
    site_rot = Rotation.from_euler("zyx", euler, degrees=True)
    point = Rotation.from_euler("xyz", rng.normal(0.0, params.pointing_error_deg,
                                                  (c.shape[0], 3)), degrees=True)
    # believed site_from_cam = attitude error applied to the true one, then the mast's error
    site_from_cam = np.transpose(r, (0, 2, 1))
    believed = (site_rot[per_site].as_matrix() @ site_from_cam @ point.as_matrix())
    return c + offset[per_site], np.transpose(believed, (0, 2, 1))
