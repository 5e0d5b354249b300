"""Compiled inner loop of the incremental scorer: new images against the counted ones.

For each new image, every footprint entry is paired with the counted entries of its patch
(the per-patch lists :class:`planner.recon.scorer.ModelScorer` keeps); the shared area and
the area-weighted sums of the rays' cosine, of the log range ratio, of the views' cosines
(for the transition tilt of the mean views) and of the smaller incidence cosine are gathered
per counted image,
and each counted image the rule of :class:`planner.recon.params.MatchParams` expects
matches with is a weighted edge. In the same pass each new entry gathers the rate
(:class:`planner.recon.params.DenseParams`) its pairs with images of one given model would
add. The arithmetic is that of :mod:`planner.recon.pairs`, in a different order of summation.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _log_transition_tilt(cos_a: float, cos_b: float, cross: float, min_cos: float) -> float:
    """:func:`planner.recon.pairs.log_transition_tilt` of one pair of (mean) views."""
    ca, cb = max(cos_a, min_cos), max(cos_b, min_cos)
    sines = math.sqrt(max(1.0 - ca * ca, 0.0) * max(1.0 - cb * cb, 0.0))
    c2 = 1.0
    if sines > 1e-12:
        c2 = min(1.0, max(-1.0, cross / sines)) ** 2
    x = (cb / ca + ca / cb) * c2 + (ca * cb + 1.0 / (ca * cb)) * (1.0 - c2)
    return math.acosh(max(0.5 * x, 1.0))


@numba.njit(cache=True, nogil=True)
def pair_sums(ea: np.ndarray, eb: np.ndarray, inv: np.ndarray, n_keys: int,
              entry_ray: np.ndarray, entry_log_range: np.ndarray, entry_cos_view: np.ndarray,
              entry_cos_incidence: np.ndarray, entry_area: np.ndarray,
              entry_grazing: np.ndarray) -> np.ndarray:
    """Per image pair ``inv`` numbers (``0..n_keys-1``), the area-weighted sums over its
    entry pairs (``ea``, ``eb``) that :func:`planner.recon.pairs.pair_features` reads, (8, K):
    the area, the rays' cosine, ``|ln range ratio|``, the first and the second view's cosine,
    the rays' cosine less the product of the views' cosines, the smaller incidence cosine and
    the larger ``entry_grazing`` (``-ln`` of the floored view cosine), each times the area."""
    out = np.zeros((8, n_keys))
    for m in range(ea.shape[0]):
        e, f, q = ea[m], eb[m], inv[m]
        w = entry_area[e]
        dot = (entry_ray[e, 0] * entry_ray[f, 0] + entry_ray[e, 1] * entry_ray[f, 1]
               + entry_ray[e, 2] * entry_ray[f, 2])
        ca, cb = entry_cos_view[e], entry_cos_view[f]
        out[0, q] += w
        out[1, q] += w * dot
        out[2, q] += w * abs(entry_log_range[e] - entry_log_range[f])
        out[3, q] += w * ca
        out[4, q] += w * cb
        out[5, q] += w * (dot - ca * cb)
        out[6, q] += w * min(entry_cos_incidence[e], entry_cos_incidence[f])
        out[7, q] += w * max(entry_grazing[e], entry_grazing[f])
    return out


@numba.njit(cache=True, nogil=True)
def scan_new_images(ents: np.ndarray, img_ptr: np.ndarray, new_imgs: np.ndarray,
                    plist: np.ndarray, pcnt: np.ndarray, entry_image: np.ndarray,
                    entry_patch: np.ndarray, entry_ray: np.ndarray, entry_log_range: np.ndarray,
                    entry_cos_view: np.ndarray, entry_cos_incidence: np.ndarray,
                    entry_grazing: np.ndarray,
                    entry_area: np.ndarray, image_area: np.ndarray, sun_az: np.ndarray,
                    sun_el: np.ndarray, comp: np.ndarray, target: int, quality: np.ndarray,
                    match: np.ndarray, dense: np.ndarray):
    """Weighted edges of new images to counted ones, and each new entry's rate with model
    ``target``.

    ``ents[img_ptr[x]:img_ptr[x + 1]]`` are the entries of new image ``new_imgs[x]``.
    ``match`` = (intercept, overlap_weight, min_overlap, view_angle_scale_deg,
    range_ratio_scale, sun_azimuth_scale_deg, sun_elevation_scale_deg, tilt_scale,
    incidence_weight, min_incidence_cosine, min_view_cosine, min_pair_inliers,
    grazing_weight); ``entry_grazing`` ``-ln`` of each entry's floored view cosine;
    ``dense`` = (pair_rate, cosine of max_angle_deg, cosine of min_angle_deg,
    sun_azimuth_scale_deg, sun_elevation_scale_deg).

    Returns (edge_new (M,), edge_old (M,), edge_inliers (M,), rate (E,)): the new and counted
    image of each edge and its expected inliers, and per entry of ``ents`` the rate of its
    pairs with counted images of ``target``.
    """
    n_img = image_area.shape[0]
    acc_w = np.zeros(n_img)
    acc_d = np.zeros(n_img)
    acc_r = np.zeros(n_img)
    acc_ca = np.zeros(n_img)
    acc_cb = np.zeros(n_img)
    acc_x = np.zeros(n_img)
    acc_i = np.zeros(n_img)
    acc_g = np.zeros(n_img)
    light = np.full(n_img, -1.0)
    touched = np.empty(n_img, dtype=np.int64)
    cap = 64 + 8 * new_imgs.shape[0]
    e_new = np.empty(cap, dtype=np.int64)
    e_old = np.empty(cap, dtype=np.int64)
    e_w = np.empty(cap)
    m = 0
    rate = np.zeros(ents.shape[0])
    to_deg = 180.0 / math.pi
    for x in range(new_imgs.shape[0]):
        j = new_imgs[x]
        n_t = 0
        for p in range(img_ptr[x], img_ptr[x + 1]):
            e = ents[p]
            k = entry_patch[e]
            w = entry_area[e]
            rx, ry, rz = entry_ray[e, 0], entry_ray[e, 1], entry_ray[e, 2]
            lr = entry_log_range[e]
            ca = entry_cos_view[e]
            ci = entry_cos_incidence[e]
            ge = entry_grazing[e]
            for q in range(pcnt[k]):
                f = plist[k, q]
                i = entry_image[f]
                if i == j:
                    continue
                dot = rx * entry_ray[f, 0] + ry * entry_ray[f, 1] + rz * entry_ray[f, 2]
                if acc_w[i] == 0.0:
                    touched[n_t] = i
                    n_t += 1
                acc_w[i] += w
                acc_d[i] += w * dot
                acc_r[i] += w * abs(lr - entry_log_range[f])
                cb = entry_cos_view[f]
                acc_ca[i] += w * ca
                acc_cb[i] += w * cb
                acc_x[i] += w * (dot - ca * cb)
                acc_i[i] += w * min(ci, entry_cos_incidence[f])
                acc_g[i] += w * max(ge, entry_grazing[f])
                if comp[i] == target and dense[1] <= dot <= dense[2]:
                    if light[i] < 0.0:
                        daz = abs(sun_az[j] - sun_az[i]) % 360.0
                        daz = min(daz, 360.0 - daz)
                        dele = abs(sun_el[j] - sun_el[i])
                        light[i] = math.exp(-(daz / dense[3]) ** 2 - (dele / dense[4]) ** 2)
                    rate[p] += dense[0] * quality[e] * quality[f] * light[i]
        for y in range(n_t):
            i = touched[y]
            sw = acc_w[i]
            overlap = sw / max(min(image_area[j], image_area[i]), 1e-300)
            daz = abs(sun_az[j] - sun_az[i]) % 360.0
            daz = min(daz, 360.0 - daz)
            dele = abs(sun_el[j] - sun_el[i])
            ang = math.acos(min(1.0, max(-1.0, acc_d[i] / sw))) * to_deg
            z = (match[0] + match[1] * math.log(overlap)
                 - (ang / match[3]) ** 2 - (acc_r[i] / sw / match[4]) ** 2
                 - (daz / match[5]) ** 2 - (dele / match[6]) ** 2
                 - (_log_transition_tilt(acc_ca[i] / sw, acc_cb[i] / sw, acc_x[i] / sw,
                                         match[10]) / match[7]) ** 2
                 + match[8] * math.log(max(acc_i[i] / sw, match[9]))
                 - match[12] * acc_g[i] / sw)
            mu = math.expm1(z) if z > 0.0 else 0.0
            if mu > 0.0 and overlap >= match[2] and mu >= match[11]:
                if m == cap:
                    cap *= 2
                    grown_n = np.empty(cap, dtype=np.int64)
                    grown_o = np.empty(cap, dtype=np.int64)
                    grown_w = np.empty(cap)
                    grown_n[:m] = e_new[:m]
                    grown_o[:m] = e_old[:m]
                    grown_w[:m] = e_w[:m]
                    e_new, e_old, e_w = grown_n, grown_o, grown_w
                e_new[m] = j
                e_old[m] = i
                e_w[m] = mu
                m += 1
            acc_w[i] = 0.0
            acc_d[i] = 0.0
            acc_r[i] = 0.0
            acc_ca[i] = 0.0
            acc_cb[i] = 0.0
            acc_x[i] = 0.0
            acc_i[i] = 0.0
            acc_g[i] = 0.0
            light[i] = -1.0
    return e_new[:m].copy(), e_old[:m].copy(), e_w[:m].copy(), rate


@numba.njit(cache=True, nogil=True)
def grow_one_group(ptr: np.ndarray, nbr: np.ndarray, weight: np.ndarray, removed: np.ndarray,
                   limit: float) -> bool:
    """Whether the vertices not ``removed`` of the weighted CSR graph (``ptr``, ``nbr``,
    ``weight``; vertices ``0..V-1``) grow into one group from the first of them, a vertex at a
    time, each with summed weight ``>= limit`` to the vertices grown before. True is exact
    for :func:`planner.recon.graph.join_groups` (the growth is a valid sequence of joins);
    False means "not shown": the rest may still be one group through joins of larger groups.
    An empty rest counts as one group."""
    n = ptr.shape[0] - 1
    seen = np.zeros(n, dtype=np.bool_)
    acc = np.zeros(n)
    stack = np.empty(n, dtype=np.int64)
    left = 0
    start = -1
    for v in range(n):
        if not removed[v]:
            left += 1
            if start < 0:
                start = v
    if left == 0:
        return True
    top = 0
    stack[0] = start
    seen[start] = True
    reached = 1
    while top >= 0:
        v = stack[top]
        top -= 1
        for q in range(ptr[v], ptr[v + 1]):
            u = nbr[q]
            if seen[u] or removed[u]:
                continue
            acc[u] += weight[q]
            if acc[u] >= limit:
                seen[u] = True
                reached += 1
                top += 1
                stack[top] = u
    return reached == left


def warm_up() -> None:
    """Load (or compile) the kernels now, so the first search that uses them does not pay
    numba's start-up inside its time limit (seconds on a loaded machine)."""
    z1 = np.zeros(1, dtype=np.int64)
    f1 = np.zeros(1)
    scan_new_images(z1[:0], np.zeros(2, dtype=np.int64), z1, np.zeros((1, 1), dtype=np.int64),
                    z1, z1, z1, np.zeros((1, 3)), f1, f1, f1, f1, f1, f1, f1, f1, z1, 0,
                    f1, np.ones(13), np.ones(5))
    grow_one_group(np.zeros(2, dtype=np.int64), z1[:0], f1[:0], np.zeros(1, dtype=np.bool_), 1.0)
    pair_sums(z1, z1, z1, 1, np.zeros((1, 3)), f1, f1, f1, f1, f1)
