"""Two images: how well they match (an edge of the view graph), and what stereo they give a patch.

The rules are :class:`planner.recon.params.MatchParams` and
:class:`planner.recon.params.DenseParams`. Everything here works on *entry pairs*: two
footprint entries (:mod:`planner.recon.table`) of one patch from two different images. The
pairs of a set of images are enumerated patch by patch (their number is the sum over patches
of the squared number of images showing it), never over all image pairs of an instance.
"""

from __future__ import annotations

import math

import numpy as np

from planner.recon.kernels import pair_sums
from planner.recon.params import (
    MIN_INCIDENCE_COSINE,
    MIN_VIEW_COSINE,
    DenseParams,
    MatchParams,
)
from planner.recon.table import ViewTable, sun_difference_deg


def entries_of_images(table: ViewTable, images: np.ndarray) -> np.ndarray:
    """Every footprint entry of ``images`` (distinct image ids), (E,) int64."""
    images = np.asarray(images, dtype=np.int64)
    if images.size == 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = table.foot_ptr[images], table.foot_ptr[images + 1]
    counts = hi - lo
    return np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))


def entry_pairs(table: ViewTable, entries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every two of ``entries`` on one patch, (M,), (M,) entry ids, the first of the lower
    image. Entries of one image never share a patch, so both images always differ."""
    entries = np.asarray(entries, dtype=np.int64)
    if entries.size < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    order = np.lexsort((table.entry_image[entries], table.entry_patch[entries]))
    e = entries[order]
    patch = table.entry_patch[e]
    cuts = np.flatnonzero(np.diff(patch)) + 1
    end = np.repeat(np.r_[cuts, e.size], np.diff(np.r_[0, cuts, e.size]))
    pos = np.arange(e.size)
    count = end - pos - 1
    a = np.repeat(pos, count)
    b = a + 1 + (np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count))
    return e[a], e[b]


def ray_cosine(table: ViewTable, ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
    """Cosine of the angle between the two entries' viewing rays to their patch."""
    return np.einsum("ij,ij->i", table.entry_ray[ea], table.entry_ray[eb])


def ray_angle_deg(table: ViewTable, ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
    """Angle between the two entries' viewing rays to their patch, degrees."""
    return np.degrees(np.arccos(np.clip(ray_cosine(table, ea, eb), -1.0, 1.0)))


def angle_window(p: DenseParams) -> tuple[float, float]:
    """The ray cosines of ``p``'s triangulation angles: a pair counts when its cosine lies
    in ``[cos(max_angle_deg), cos(min_angle_deg)]``."""
    return math.cos(math.radians(p.max_angle_deg)), math.cos(math.radians(p.min_angle_deg))


def log_transition_tilt(cos_view_a: np.ndarray, cos_view_b: np.ndarray, cross: np.ndarray
                        ) -> np.ndarray:
    """``ln`` of the transition tilt between two views of a plane (Morel and Yu, ASIFT),
    from each view's cosine to the plane's normal and ``cross``, the cosine between the two
    rays less the product of those two cosines.

    With tilts ``t = 1 / cos_a``, ``s = 1 / cos_b`` and ``phi`` the angle between the rays'
    projections on the plane (``cross = sin_a sin_b cos phi``), the transition tilt ``tau``
    solves ``tau + 1 / tau = (t / s + s / t) cos^2 phi + (t s + 1 / (t s)) sin^2 phi``: 1
    for two views alike, ``t`` against a square-on view, ``t s`` for two grazing views at
    right angles. :func:`pair_features` takes it of the two images' mean views of the wall
    they share (the area-weighted means of the cosines and of ``cross``): a wall's patches
    shared by two images face about one way, and the means keep a transcendental function
    out of the scorer's loop over patch pairs."""
    ca = np.maximum(np.asarray(cos_view_a, dtype=float), MIN_VIEW_COSINE)
    cb = np.maximum(np.asarray(cos_view_b, dtype=float), MIN_VIEW_COSINE)
    sines = np.sqrt(np.maximum(1.0 - ca * ca, 0.0) * np.maximum(1.0 - cb * cb, 0.0))
    # a view along the normal has no direction on the plane: then phi does not matter
    cos_phi = np.where(sines > 1e-12, np.asarray(cross, dtype=float) / np.maximum(sines, 1e-12),
                       1.0)
    c2 = np.clip(cos_phi, -1.0, 1.0) ** 2
    x = (cb / ca + ca / cb) * c2 + (ca * cb + 1.0 / (ca * cb)) * (1.0 - c2)
    return np.arccosh(np.maximum(0.5 * x, 1.0))


def match_log_inliers(f: dict[str, np.ndarray], p: MatchParams) -> np.ndarray:
    """``ln(1 + mu)`` of :class:`MatchParams` (``mu`` the expected inliers) for pair features
    ``f`` of :func:`pair_features`; ``-inf`` where nothing is shared."""
    with np.errstate(divide="ignore"):
        lo = np.log(np.asarray(f["overlap"], dtype=float))
    return (p.intercept + p.overlap_weight * lo
            - (np.asarray(f["view_angle_deg"]) / p.view_angle_scale_deg) ** 2
            - (np.asarray(f["ln_range_ratio"]) / p.range_ratio_scale) ** 2
            - (np.asarray(f["sun_az_deg"]) / p.sun_azimuth_scale_deg) ** 2
            - (np.asarray(f["sun_el_deg"]) / p.sun_elevation_scale_deg) ** 2
            - (np.asarray(f["ln_tilt"]) / p.tilt_scale) ** 2
            + p.incidence_weight * np.asarray(f["ln_incidence"])
            - p.grazing_weight * np.asarray(f["grazing"]))


def expected_inliers(log_inliers: np.ndarray) -> np.ndarray:
    """``mu`` from :func:`match_log_inliers`: ``exp(z) - 1``, 0 where ``z <= 0``."""
    z = np.asarray(log_inliers, dtype=float)
    return np.where(z > 0, np.expm1(np.maximum(z, 0.0)), 0.0)


def pair_features(table: ViewTable, ea: np.ndarray, eb: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Per image pair among the entry pairs: (image a, image b, features).

    Features (each (Q,)): ``overlap`` (shared area over the smaller footprint's area),
    ``view_angle_deg`` (the angle whose cosine is the area-weighted mean cosine between the
    two rays over the shared patches), ``ln_range_ratio`` (the area-weighted mean of
    ``|ln(range_a / range_b)|``), ``ln_tilt`` (:func:`log_transition_tilt` of the two
    images' mean views of the shared patches), ``ln_incidence`` (the log of the area-weighted
    mean of the smaller incidence cosine, floored at :data:`MIN_INCIDENCE_COSINE`),
    ``grazing`` (the area-weighted mean of ``-ln`` of the smaller view cosine, floored at
    :data:`MIN_VIEW_COSINE`), ``sun_az_deg``, ``sun_el_deg`` (differences), ``shared_m2``.
    """
    ia, ib = table.entry_image[ea], table.entry_image[eb]
    lo, hi = np.minimum(ia, ib), np.maximum(ia, ib)
    key = lo * table.n_images + hi
    uk, inv = np.unique(key, return_inverse=True)
    # one compiled pass, not a bincount per sum
    shared, dot, rho, cos_a, cos_b, cross, inc, grazing = pair_sums(
        np.asarray(ea, dtype=np.int64), np.asarray(eb, dtype=np.int64), inv.astype(np.int64),
        uk.size, table.entry_ray, table.entry_log_range, table.entry_cos_view,
        table.entry_cos_incidence, table.entry_area_m2, table.entry_grazing)
    a, b = uk // table.n_images, uk % table.n_images
    smaller = np.minimum(table.image_area_m2[a], table.image_area_m2[b])
    daz, dele = sun_difference_deg(table, a, b)
    safe = np.maximum(shared, 1e-300)
    return a, b, {"overlap": shared / np.maximum(smaller, 1e-300),
                  "view_angle_deg": np.degrees(np.arccos(np.clip(dot / safe, -1.0, 1.0))),
                  "ln_range_ratio": rho / safe,
                  "ln_tilt": log_transition_tilt(cos_a / safe, cos_b / safe, cross / safe),
                  "ln_incidence": np.log(np.maximum(inc / safe, MIN_INCIDENCE_COSINE)),
                  "grazing": grazing / safe,
                  "sun_az_deg": daz, "sun_el_deg": dele, "shared_m2": shared}


def edges_of(table: ViewTable, ea: np.ndarray, eb: np.ndarray, p: MatchParams
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The view graph's weighted edges among the entry pairs: (image a, image b, expected
    inliers), for the pairs that share ``min_overlap`` and expect at least
    ``min_pair_inliers`` (and some)."""
    a, b, f = pair_features(table, ea, eb)
    mu = expected_inliers(match_log_inliers(f, p))
    ok = (mu > 0) & (mu >= p.min_pair_inliers) & (f["overlap"] >= p.min_overlap)
    return a[ok], b[ok], mu[ok]


def light_factor(table: ViewTable, ia: np.ndarray, ib: np.ndarray, p: DenseParams) -> np.ndarray:
    """``light_ij`` of :class:`DenseParams` for image pairs (ia, ib)."""
    daz, dele = sun_difference_deg(table, ia, ib)
    return np.exp(-(daz / p.sun_azimuth_scale_deg) ** 2 - (dele / p.sun_elevation_scale_deg) ** 2)


def pair_rates(table: ViewTable, quality: np.ndarray, ea: np.ndarray, eb: np.ndarray,
               p: DenseParams) -> np.ndarray:
    """(M,) each entry pair's addition to its patch's rate ``lambda`` (0 outside the angles)."""
    lo, hi = angle_window(p)
    dot = ray_cosine(table, ea, eb)
    ok = (dot >= lo) & (dot <= hi)
    ia, ib = table.entry_image[ea], table.entry_image[eb]
    return np.where(ok, p.pair_rate * quality[ea] * quality[eb] * light_factor(table, ia, ib, p),
                    0.0)


def support_probability(rate: np.ndarray, p: DenseParams,
                        ceiling: np.ndarray | None = None) -> np.ndarray:
    """``max_coverage * P(Poisson(rate) >= support_pairs)``, elementwise, times ``ceiling``
    (the patches' :func:`planner.recon.table.patch_ceiling`, same shape as ``rate``) if given."""
    lam = np.maximum(np.asarray(rate, dtype=float), 0.0)
    term = np.exp(-lam)
    below = term.copy()
    for m in range(1, p.support_pairs):
        term = term * lam / m
        below = below + term
    prob = p.max_coverage * np.clip(1.0 - below, 0.0, 1.0)
    return prob if ceiling is None else prob * ceiling
