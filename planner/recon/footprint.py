"""Each image's footprint on the prior: the patches it shows, lit, inside its field of view.

Structure from motion matches what two images both show, not what the OPTWIND objective rates:
an image aimed at a group of qualifying patches also shows their neighbours, patches seen too
obliquely to be rated, and the floor. The footprint of image ``i`` (node ``n``, site ``l``) is
every patch ``k`` that

- is visible from ``l`` (:mod:`planner.visibility`: line of sight, range, facing the camera),
- has its centre inside the image's field of view when the camera is aimed at
  (``image_pan_deg[i]``, ``image_tilt_deg[i]``) with no roll (:func:`planner.imaging.in_fov`),
- is lit at the node's time (no shadow, sun in front of the patch), judged at the lighting
  sample nearest the middle of the node's window when samples exist, else at its division's
  centre; or, while the sun is up, lies in shade that scattered light shows well enough to
  match (:func:`shade_shown`: under Mars's dusty sky a shaded wall gets about a sixth of the
  direct sun's light, and its images matched across sun azimuths 116 degrees apart; on the
  airless Moon shade gets a hundredth).

Returned CSR by image, patches ascending. Positions are site-frame metres; angles degrees.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planner.imaging import camera_axes
from planner.model.photometry import PhotometryParams, reflectance
from planner.problem import Instance

#: Shade counts as shown when the light scattered into it (the body's sky and the light from
#: lit rock, :func:`planner.model.photometry.reflectance` with no direct sun) is at least
#: this share of the direct sun's on a surface facing it. Set between the two bodies with a
#: sky: a shaded wall gets 0.17 on Mars, where counting its shade made the predictor call
#: the models of mars_skylight's plans (Spearman 0.32 -> 0.96 over its 7 loops, no refit),
#: and 0.095 on Earth, where counting it made the predictor join kings_bowl's greedy plan,
#: which structure from motion built in two (docs/results/objective.md).
MIN_SHADE_LIGHT = 0.12


def shade_shown(photometry: PhotometryParams, normal_z: np.ndarray) -> np.ndarray:
    """(P,) bool: the patches (up component of the normal ``normal_z``) whose shade shows
    texture to match under ``photometry`` (see :data:`MIN_SHADE_LIGHT`)."""
    nz = np.asarray(normal_z, dtype=float).reshape(-1)
    light = reflectance(photometry, np.zeros_like(nz), np.ones_like(nz),
                        np.zeros(nz.shape, dtype=bool), nz)
    return light >= MIN_SHADE_LIGHT


def _in_fov_many(directions: np.ndarray, pan_deg: np.ndarray, tilt_deg: np.ndarray,
                 fov_h_deg: float, fov_v_deg: float) -> np.ndarray:
    """(A, D) bool: direction ``d`` (D, 3) inside the image of aim ``a`` (pan, tilt (A,)).

    The test of :func:`planner.imaging.in_fov` for many aims at once.
    """
    axes = [camera_axes(float(p), float(t)) for p, t in zip(pan_deg, tilt_deg, strict=True)]
    f = np.array([a[0] for a in axes]).reshape(-1, 3)
    r = np.array([a[1] for a in axes]).reshape(-1, 3)
    u = np.array([a[2] for a in axes]).reshape(-1, 3)
    depth = f @ directions.T
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (r @ directions.T) / depth
        y = (u @ directions.T) / depth
    tx = np.tan(np.radians(fov_h_deg) / 2.0) + 1e-9
    ty = np.tan(np.radians(fov_v_deg) / 2.0) + 1e-9
    return (depth > 0) & (np.abs(x) <= tx) & (np.abs(y) <= ty)


def image_footprints(*, node_site: np.ndarray, node_image_ptr: np.ndarray,
                     image_pan_deg: np.ndarray, image_tilt_deg: np.ndarray,
                     camera_m: np.ndarray, vis_site: np.ndarray, vis_patch: np.ndarray,
                     patch_centre_m: np.ndarray, lit_rows: np.ndarray, node_lit_row: np.ndarray,
                     fov_h_deg: float, fov_v_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The footprint of every image (see the module docstring).

    Parameters
    ----------
    node_site : (N,) int
    node_image_ptr : (N + 1,) int
        Images of node ``n`` are ``node_image_ptr[n]:node_image_ptr[n + 1]``.
    image_pan_deg, image_tilt_deg : (I,) float
    camera_m : (L, 3) float
        Camera position of each site (ground point plus mast), metres.
    vis_site, vis_patch : (W,) int
        The visible (site, patch) pairs.
    patch_centre_m : (P, 3) float
    lit_rows : (R, P) bool
        Which patches are lit, one row per lighting time (division centres or samples).
    node_lit_row : (N,) int
        The row of ``lit_rows`` that holds each node's light.
    fov_h_deg, fov_v_deg : float

    Returns
    -------
    ptr : (I + 1,) int64
    patch : (F,) int64
    """
    n_images = int(np.asarray(image_pan_deg).shape[0])
    node_site = np.asarray(node_site, dtype=np.int64)
    ptr_n = np.asarray(node_image_ptr, dtype=np.int64)
    vis_site = np.asarray(vis_site, dtype=np.int64)
    vis_patch = np.asarray(vis_patch, dtype=np.int64)
    if node_lit_row.shape != node_site.shape:
        raise ValueError(f"node_lit_row has shape {node_lit_row.shape}, expected {node_site.shape}")
    image_node = np.repeat(np.arange(node_site.size), np.diff(ptr_n))
    per_image: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * n_images
    order = np.argsort(vis_site, kind="stable")
    cuts = np.searchsorted(vis_site[order], np.arange(camera_m.shape[0] + 1))
    for site in np.unique(node_site):
        seen = np.sort(vis_patch[order[cuts[site]:cuts[site + 1]]])
        images = np.flatnonzero(node_site[image_node] == site)
        if seen.size == 0 or images.size == 0:
            continue
        dirs = patch_centre_m[seen] - camera_m[site]
        inside = _in_fov_many(dirs, image_pan_deg[images], image_tilt_deg[images],
                              fov_h_deg, fov_v_deg)
        inside &= lit_rows[node_lit_row[image_node[images]]][:, seen]
        for row, i in enumerate(images):
            per_image[int(i)] = seen[inside[row]]
    counts = np.array([a.size for a in per_image], dtype=np.int64)
    ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
    patch = (np.concatenate(per_image) if n_images else np.zeros(0)).astype(np.int64)
    return ptr, patch


def lit_rows_of(incidence_deg: np.ndarray, sun_up: np.ndarray,
                sample_incidence_deg: np.ndarray | None, sample_times_s: np.ndarray | None,
                node_division: np.ndarray, node_open_s: np.ndarray, node_close_s: np.ndarray,
                node_service_s: np.ndarray, shade: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """``lit_rows`` and ``node_lit_row`` for :func:`image_footprints`.

    With samples (``(K, S + 1, P)`` incidences at ``sample_times_s`` ``(K, S + 1)``), a node's
    row is the sample nearest the middle of its window (open to close plus imaging); without,
    its division's centre (``incidence_deg`` (K, P), NaN where unlit, and ``sun_up`` (K,)).
    ``shade`` (P,) bool (:func:`shade_shown`) adds those patches to every row in which the
    sun lights some patch.
    """
    div = np.asarray(node_division, dtype=np.int64)
    if sample_incidence_deg is None or sample_times_s is None:
        rows = np.isfinite(incidence_deg) & np.asarray(sun_up, dtype=bool)[:, None]
        return _with_shade(rows, shade), div
    k_, s1, p_ = sample_incidence_deg.shape
    rows = np.isfinite(sample_incidence_deg).reshape(k_ * s1, p_)
    middle = (np.asarray(node_open_s) + np.asarray(node_close_s) + np.asarray(node_service_s)) / 2
    nearest = np.argmin(np.abs(sample_times_s[div] - middle[:, None]), axis=1)
    return _with_shade(rows, shade), div * s1 + nearest


def _with_shade(rows: np.ndarray, shade: np.ndarray | None) -> np.ndarray:
    if shade is None or not np.any(shade):
        return rows
    # a row without a lit patch is night (or the sun below the pit's horizon): no light to
    # scatter into the shade either
    return rows | (rows.any(axis=1, keepdims=True) & np.asarray(shade, dtype=bool)[None, :])


def with_view_geometry(instance: Instance, *, camera_m: np.ndarray, patch_centre_m: np.ndarray,
                       patch_normal: np.ndarray, patch_area_m2: np.ndarray,
                       node_sun_in_site: np.ndarray, foot_ptr: np.ndarray,
                       foot_patch: np.ndarray) -> Instance:
    """``instance`` with its view geometry (the arrays :mod:`planner.recon` reads) set."""
    sun = np.asarray(node_sun_in_site, dtype=float).reshape(-1, 3)
    norm = np.linalg.norm(sun, axis=1, keepdims=True)
    sun = np.divide(sun, norm, out=np.zeros_like(sun), where=norm > 0)
    return replace(instance, site_camera_m=np.asarray(camera_m, dtype=float).reshape(-1, 3),
                   patch_centre_m=np.asarray(patch_centre_m, dtype=float).reshape(-1, 3),
                   patch_normal=np.asarray(patch_normal, dtype=float).reshape(-1, 3),
                   patch_area_m2=np.asarray(patch_area_m2, dtype=float).reshape(-1),
                   node_sun_in_site=sun, image_foot_ptr=np.asarray(foot_ptr, dtype=np.int64),
                   image_foot_patch=np.asarray(foot_patch, dtype=np.int64))
