"""An instance whose images are a given set, so the predictor can judge images no planner chose.

The predictor (:mod:`planner.recon`) reads images as an instance's: each belongs to a node (a
site at a time), and has a footprint on the prior and the sun of its node. The full view set
(:mod:`planner.full_view_set`, the source's protocol) is imaged at stations, pans and tilts of
its own, not at the instance's candidate images, so its images have no ids there. Built here
as the nodes of an instance of their own, one node per image, the predictor scores them as it
scores a plan, and the loop's outcome of the full view set can join a calibration.

Such an instance keeps the pit (sites, traverse, patches, scores, thresholds) and has no
qualifying views: nothing plans on it. It has no data budget either (the full view set is the
protocol, not a plan fitted to bytes).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planner.problem import Instance


def instance_of_images(instance: Instance, *, image_site: np.ndarray, image_t_s: np.ndarray,
                       image_division: np.ndarray,
                       image_pan_deg: np.ndarray, image_tilt_deg: np.ndarray,
                       image_sun_in_site: np.ndarray, foot_ptr: np.ndarray,
                       foot_patch: np.ndarray, service_s: float) -> Instance:
    """``instance`` with one node per given image and no other node.

    Parameters
    ----------
    instance : Instance
        With view geometry (its cameras, patch centres, normals and areas are kept).
    image_site : (I,) int
        Site of each image.
    image_t_s : (I,) float
        Mission time each image is taken, s (its node opens and closes then).
    image_division : (I,) int
        The division of each image's time (:func:`planner.feasibility.division_of`, as its
        footprint's light was taken).
    image_pan_deg, image_tilt_deg : (I,) float
    image_sun_in_site : (I, 3) float
        Unit sun direction at each image's time, site frame.
    foot_ptr : (I + 1,) int, foot_patch : (F,) int
        Each image's footprint (:func:`planner.recon.footprint.image_footprints`).
    service_s : float
        Imaging time of one image, s.

    ``ValueError`` names the array that does not fit.
    """
    if not instance.has_view_geometry:
        raise ValueError(f"instance {instance.name!r} has no view geometry: the images' "
                         "footprints need the prior's cameras and patches")
    site = np.asarray(image_site, dtype=np.int64).reshape(-1)
    n = site.size
    t_s = np.asarray(image_t_s, dtype=float).reshape(-1)
    pan = np.asarray(image_pan_deg, dtype=float).reshape(-1)
    tilt = np.asarray(image_tilt_deg, dtype=float).reshape(-1)
    sun = np.asarray(image_sun_in_site, dtype=float).reshape(-1, 3)
    division = np.asarray(image_division, dtype=np.int64).reshape(-1)
    for name, arr in (("image_t_s", t_s), ("image_division", division),
                      ("image_pan_deg", pan), ("image_tilt_deg", tilt),
                      ("image_sun_in_site", sun)):
        if arr.shape[0] != n:
            raise ValueError(f"{name} holds {arr.shape[0]} rows for {n} images")
    if n and (site.min() < 0 or site.max() >= instance.n_sites):
        raise ValueError(f"image_site out of range 0..{instance.n_sites - 1}")
    if not np.all(np.isfinite(t_s)):
        raise ValueError("image_t_s must be finite mission times")
    if n and (division.min() < 0 or division.max() >= instance.n_divisions):
        raise ValueError(f"image_division out of range 0..{instance.n_divisions - 1}")
    norm = np.linalg.norm(sun, axis=1, keepdims=True)
    sun = np.divide(sun, norm, out=np.zeros_like(sun), where=norm > 0)
    z = instance.n_ratings
    return replace(
        instance, node_division=division, node_site=site, node_open_s=t_s.copy(),
        node_close_s=t_s.copy(), node_service_s=np.full(n, float(service_s)),
        node_image_ptr=np.arange(n + 1, dtype=np.int64), image_pan_deg=pan,
        image_tilt_deg=tilt, node_view_ptr=np.zeros(n + 1, dtype=np.int64),
        view_patch=np.zeros(0, dtype=np.int64), view_ratings_deg=np.zeros((0, z), np.int32),
        view_image=np.zeros(0, dtype=np.int64), node_sun_in_site=sun,
        image_foot_ptr=np.asarray(foot_ptr, dtype=np.int64),
        image_foot_patch=np.asarray(foot_patch, dtype=np.int64),
        image_size_B=np.zeros(0), storage_B=float("inf"), downlink_start_s=np.zeros(0),
        downlink_end_s=np.zeros(0), downlink_rate_B_per_s=np.zeros(0),
        downlink_via=np.zeros(0, dtype=np.int64),
        meta={**instance.meta, "images_of": "a given image set (planner.recon.image_set)"})
