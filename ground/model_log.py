"""Rerun logging of a model check: what each camera saw, and the model beside the truth.

Inputs are plain arrays (the caller reads ``cameras.json``, the images and the
evaluation's aligned points); everything goes through a :class:`ground.sink.TelemetrySink`.

- ``world/model/cameras/<name>``: each rendered image under its camera (pinhole + transform,
  at the image's mission time), so the ground team sees what the camera saw.
- ``world/model/truth``: the true pit (mesh, static).
- ``world/model/cloud``: the reconstructed cloud aligned to the site frame, coloured by its
  distance to the truth (green on the surface, through yellow, to red at ``far_m`` and beyond).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from ground.sink import TelemetrySink

ROOT = "world/model"
CAMERAS = f"{ROOT}/cameras"
TRUTH = f"{ROOT}/truth"
CLOUD = f"{ROOT}/cloud"


def distance_colors(distance_m: np.ndarray, far_m: float) -> np.ndarray:
    """(N, 3) uint8: green at 0, yellow at ``far_m / 2``, red at ``far_m`` and beyond."""
    t = np.clip(np.asarray(distance_m, float) / max(far_m, 1e-9), 0.0, 1.0)
    r = np.clip(2.0 * t, 0.0, 1.0)
    g = np.clip(2.0 * (1.0 - t), 0.0, 1.0)
    return (np.c_[r, g, np.zeros_like(t)] * 255).astype(np.uint8)


def log_camera_images(sink: TelemetrySink, cameras: Iterable[dict[str, Any]],
                      images: Iterable[np.ndarray], focal_px: float) -> int:
    """Log each image under its camera at its mission time; returns how many were logged.

    ``cameras`` are the records of ``cameras.json`` (``name``, ``t_s``, ``centre_m``,
    ``site_from_cam``), in the order of ``images``.
    """
    n = 0
    for cam, image in zip(cameras, images, strict=True):
        sink.set_time(mission_s=float(cam["t_s"]))
        safe = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in
                       str(cam["name"]).rsplit(".", 1)[0])
        sink.log_camera_image(f"{CAMERAS}/{safe}", np.asarray(cam["centre_m"], float),
                              np.asarray(cam["site_from_cam"], float), image, focal_px=focal_px)
        n += 1
    return n


def log_model_vs_truth(sink: TelemetrySink, truth_vertices_m: np.ndarray, truth_faces: np.ndarray,
                       cloud_m: np.ndarray, distance_m: np.ndarray, *, voxel_m: float = 0.2,
                       max_points: int = 500_000, seed: int = 0) -> None:
    """The truth mesh and the aligned cloud coloured by distance (red beyond two voxels)."""
    sink.log_mesh(TRUTH, truth_vertices_m, truth_faces, color=np.array([150, 150, 160]),
                  static=True)
    cloud_m = np.asarray(cloud_m, float).reshape(-1, 3)
    distance_m = np.asarray(distance_m, float).reshape(-1)
    if cloud_m.shape[0] != distance_m.shape[0]:
        raise ValueError(f"{cloud_m.shape[0]} points but {distance_m.shape[0]} distances")
    if cloud_m.shape[0] > max_points:  # a viewer draws a few hundred thousand points well
        keep = np.random.default_rng(seed).choice(cloud_m.shape[0], max_points, replace=False)
        cloud_m, distance_m = cloud_m[keep], distance_m[keep]
    sink.log_points(CLOUD, cloud_m, colors=distance_colors(distance_m, 2.0 * voxel_m),
                    radii_m=0.5 * voxel_m, static=True)
