"""The per-instance arrays the predictor reads, built once from the instance's view geometry.

One *entry* per (image, patch) of every image's footprint (:mod:`planner.recon.footprint`),
in the instance's CSR order: its patch, image, unit ray from the patch centre to the camera,
range, patch area, cosines of the view and of the incidence. Per image: its node, footprint
area and the sun's azimuth and elevation at its node. Memory O(footprint entries), never a
table of image pairs.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.problem import Instance
from planner.recon.params import MIN_VIEW_COSINE, DenseParams


@dataclass(frozen=True, eq=False)
class ViewTable:
    """See the module docstring. Shapes: I images, F entries, P patches; site frame."""

    n_images: int
    n_patches: int
    foot_ptr: np.ndarray  # (I + 1,) int64: entries of image i are foot_ptr[i]:foot_ptr[i + 1]
    entry_patch: np.ndarray  # (F,) int64
    entry_image: np.ndarray  # (F,) int64
    entry_ray: np.ndarray  # (F, 3) float64, unit, patch centre -> camera
    entry_range_m: np.ndarray  # (F,) float64
    entry_log_range: np.ndarray  # (F,) float64, ln(range / 1 m)
    entry_area_m2: np.ndarray  # (F,) float64
    entry_cos_view: np.ndarray  # (F,) float64, normal . ray, clipped to [0, 1]
    entry_grazing: np.ndarray  # (F,) float64, -ln of it floored at MIN_VIEW_COSINE
    entry_cos_incidence: np.ndarray  # (F,) float64, normal . sun, clipped to [0, 1]
    image_node: np.ndarray  # (I,) int64
    image_area_m2: np.ndarray  # (I,) float64, area of the footprint
    image_sun_az_deg: np.ndarray  # (I,) float64, sun azimuth from north, clockwise
    image_sun_el_deg: np.ndarray  # (I,) float64, sun elevation
    patch_weight_m2: np.ndarray  # (P,) float64: area of the achievable patches, 0 elsewhere
    patch_foot_height_m: np.ndarray  # (P,) float64: a wall patch's centre above the lowest
    # floor patch centre, inf for the other patches (and all of an instance without floor)

    def entries_of(self, image: int) -> slice:
        return slice(int(self.foot_ptr[image]), int(self.foot_ptr[image + 1]))


_TABLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_QUALITY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_CEILING: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOCK = threading.Lock()


def view_table(instance: Instance) -> ViewTable:
    """The :class:`ViewTable` of ``instance`` (cached); ``ValueError`` without view geometry."""
    cached = _TABLES.get(instance)
    if cached is not None:
        return cached
    with _LOCK:
        cached = _TABLES.get(instance)
        if cached is None:
            cached = _TABLES[instance] = _build(instance)
    return cached


def _build(inst: Instance) -> ViewTable:
    if not inst.has_view_geometry:
        raise ValueError(f"instance {inst.name!r} has no view geometry (camera positions, patch "
                         "centres, image footprints): the model objective needs an instance "
                         "prepared from a scenario (skylight prepare) by this version")
    ptr = inst.image_foot_ptr.astype(np.int64)
    patch = inst.image_foot_patch.astype(np.int64)
    image = np.repeat(np.arange(inst.n_images, dtype=np.int64), np.diff(ptr))
    image_node = np.repeat(np.arange(inst.n_nodes, dtype=np.int64), np.diff(inst.node_image_ptr))
    cam = inst.site_camera_m[inst.node_site[image_node[image]]]
    vec = cam - inst.patch_centre_m[patch]
    rng = np.linalg.norm(vec, axis=1)
    ray = vec / np.maximum(rng, 1e-9)[:, None]
    normal = inst.patch_normal[patch]
    sun = inst.node_sun_in_site[image_node]
    cos_view = np.clip(np.einsum("ij,ij->i", normal, ray), 0.0, 1.0)
    cos_inc = np.clip(np.einsum("ij,ij->i", normal, sun[image]), 0.0, 1.0)
    area = inst.patch_area_m2[patch].astype(float)
    az = np.degrees(np.arctan2(sun[:, 0], sun[:, 1])) % 360.0
    el = np.degrees(np.arcsin(np.clip(sun[:, 2], -1.0, 1.0)))
    weight = np.where(inst.best_score > 0, inst.patch_area_m2, 0.0).astype(float)
    # the floor is the lowest floor patch's centre; without floor patches there is no foot
    # (a wall of one row, as tiny's, would otherwise be all foot)
    foot = np.full(inst.n_patches, np.inf)
    names = list(inst.patch_label_names)
    if "wall" in names and "floor" in names:
        wall = inst.patch_label == names.index("wall")
        floor = inst.patch_label == names.index("floor")
        if floor.any():
            z = inst.patch_centre_m[:, 2]
            foot[wall] = z[wall] - float(z[floor].min())
    return ViewTable(n_images=inst.n_images, n_patches=inst.n_patches, foot_ptr=ptr,
                     entry_patch=patch, entry_image=image, entry_ray=np.ascontiguousarray(ray),
                     entry_range_m=rng, entry_log_range=np.log(np.maximum(rng, 1e-9)),
                     entry_area_m2=area, entry_cos_view=cos_view,
                     entry_grazing=-np.log(np.maximum(cos_view, MIN_VIEW_COSINE)),
                     entry_cos_incidence=cos_inc, image_node=image_node,
                     image_area_m2=np.bincount(image, weights=area, minlength=inst.n_images),
                     image_sun_az_deg=az, image_sun_el_deg=el, patch_weight_m2=weight,
                     patch_foot_height_m=foot)


def _per_dense(cache: weakref.WeakKeyDictionary, table: ViewTable, dense: DenseParams,
               make: Callable[[], np.ndarray]) -> np.ndarray:
    """``make()`` for ``table`` and ``dense``, computed once and kept read-only in ``cache``."""
    per = cache.get(table)
    if per is None:
        per = cache.setdefault(table, {})
    got = per.get(dense)
    if got is None:
        got = make()
        got.setflags(write=False)
        per[dense] = got
    return got


def entry_quality(table: ViewTable, dense: DenseParams) -> np.ndarray:
    """(F,) how well each entry's image shows its patch for dense matching, in [0, 1]
    (:class:`planner.recon.params.DenseParams`); cached per table and parameters."""
    return _per_dense(_QUALITY, table, dense, lambda: (
        table.entry_cos_view ** dense.view_exponent
        * table.entry_cos_incidence ** dense.incidence_exponent
        / (1.0 + (table.entry_range_m / dense.half_quality_range_m) ** 2)))


def patch_ceiling(table: ViewTable, dense: DenseParams) -> np.ndarray:
    """(P,) the most of each patch the dense step can reconstruct, as a share of
    ``max_coverage``: ``foot_coverage`` at the foot of a wall, 1 elsewhere
    (:class:`planner.recon.params.DenseParams`); cached per table and parameters."""
    return _per_dense(_CEILING, table, dense, lambda: np.where(
        table.patch_foot_height_m < dense.foot_band_m, dense.foot_coverage, 1.0))


def sun_difference_deg(table: ViewTable, a: np.ndarray, b: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Sun azimuth difference (0..180) and elevation difference (>= 0) of images ``a``, ``b``."""
    daz = np.abs(table.image_sun_az_deg[a] - table.image_sun_az_deg[b]) % 360.0
    return np.minimum(daz, 360.0 - daz), np.abs(table.image_sun_el_deg[a] - table.image_sun_el_deg[b])


_INNER: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def node_inner_pairs(table: ViewTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The entry pairs among each node's own images, grouped by node (cached):
    ``ptr`` (N + 1,), ``a``, ``b`` (M,) entry ids; node ``n``'s are ``ptr[n]:ptr[n + 1]``."""
    cached = _INNER.get(table)
    if cached is not None:
        return cached
    node = table.image_node[table.entry_image]
    n_nodes = int(table.image_node.max(initial=-1)) + 1
    key = node * table.n_patches + table.entry_patch
    order = np.lexsort((table.entry_image, key))
    k = key[order]
    cuts = np.flatnonzero(np.diff(k)) + 1
    end = np.repeat(np.r_[cuts, k.size], np.diff(np.r_[0, cuts, k.size]))
    pos = np.arange(k.size)
    count = end - pos - 1
    i = np.repeat(pos, count)
    j = i + 1 + (np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count))
    a, b = order[i], order[j]
    by_node = np.argsort(node[a], kind="stable")
    a, b = a[by_node], b[by_node]
    ptr = np.searchsorted(node[a], np.arange(n_nodes + 1)).astype(np.int64)
    cached = _INNER[table] = (ptr, a.astype(np.int64), b.astype(np.int64))
    return cached


_NODE_PATCHES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: Largest (nodes x patches) for which :func:`node_patches` marks a boolean table (one byte
#: each) instead of sorting the footprint entries: on scale r3_7m (31 M cells, 23,765 images)
#: marking takes a fraction of the 1.7 s the sort took, the first plan's largest cost.
NODE_PATCH_TABLE_MAX_CELLS = 1 << 26


def node_patches(table: ViewTable) -> tuple[np.ndarray, np.ndarray]:
    """Each node's footprint patches (the union over its images), CSR (cached): ``ptr``
    (N + 1,), ``patch``; node ``n``'s are ``patch[ptr[n]:ptr[n + 1]]``, ascending."""
    cached = _NODE_PATCHES.get(table)
    if cached is not None:
        return cached
    n_nodes = int(table.image_node.max(initial=-1)) + 1
    node = table.image_node[table.entry_image]
    key = node * table.n_patches + table.entry_patch
    cells = n_nodes * table.n_patches
    if cells <= NODE_PATCH_TABLE_MAX_CELLS:  # the sorted distinct keys, without a sort
        mark = np.zeros(cells, dtype=bool)
        mark[key] = True
        key = np.flatnonzero(mark)
    else:
        key = np.unique(key)
    ptr = np.searchsorted(key // table.n_patches, np.arange(n_nodes + 1)).astype(np.int64)
    cached = _NODE_PATCHES[table] = (ptr, (key % table.n_patches).astype(np.int64))
    return cached
