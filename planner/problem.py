"""The OPTWIND instance: nodes (division, site), windows, qualifying views, distances, limits.

This is the one data structure every solver, the scorer, the checker, the scheduler and the
ground tools read. It holds arrays only (no geometry, no meshes) so that it saves to one
compact ``.npz`` and loads in milliseconds. Definitions follow docs/formulation.md.

Conventions
-----------
- Time ``t_s`` is seconds since mission start. Node ``n`` has an earliest start of service
  ``node_open_s[n]`` and a latest start of service ``node_close_s[n]``; its service (imaging)
  takes ``node_service_s[n]``. For OPTWIND nodes the latest start is chosen so that imaging
  ends inside the division: ``close = (t + 1) T - service`` (eqs. 6-7, 13).
- The travel time of a leg between sites ``a`` and ``b`` is ``distance_m[a, b] / speed_m_per_s``.
- A leg's distance is charged to the division of the visit it leads to; the sum charged to
  one division is capped by ``max_distance_per_division_m`` (``inf`` = no cap).
- Only *qualifying* views are stored: node-patch pairs whose every rating lies inside the
  absolute thresholds (eq. 10 already applied, shadowed patches already removed). Ratings are
  integer degrees, one column per name in ``rating_names``.
- Views are stored CSR-style by node: the views of node ``n`` are
  ``view_*[node_view_ptr[n]:node_view_ptr[n + 1]]``. Images likewise via ``node_image_ptr``;
  ``view_image[v]`` is the global index of the image that serves view ``v``.
- Patch ``k`` earns ``score_single[k]`` for its first qualifying view and a further
  ``score_stereo[k]`` for a pair of qualifying views whose rating differences all lie in
  ``[rel_min_deg, rel_max_deg]`` (eqs. 8, 11, 12). ``best_score[k]`` is what the whole
  instance could give it at all (the model value's denominator).
- ``end_site >= 0`` adds a return leg that must arrive by ``end_by_s`` (the classic OPTW's
  depot); OPTWIND has no end site (``-1``).
- The view geometry (``site_camera_m`` to ``image_foot_patch``) is what the predictor of
  reconstruction (:mod:`planner.recon`) reads: camera positions, patch centres, normals and
  areas, the sun at each node, and each image's footprint on the prior (CSR by image: the
  patches of ``image_foot_patch[image_foot_ptr[i]:image_foot_ptr[i + 1]]``, ascending, are
  those visible from the image's site, inside its field of view and lit at its node). An
  instance built without it (the OPTW benchmarks, synthetic instances) holds empty arrays
  there, and :attr:`Instance.has_view_geometry` is False.
- The data budget (``image_size_B`` to ``downlink_via``, :mod:`planner.downlink`): each image's
  bytes, the rover's storage and the downlink windows in mission seconds. An instance without
  one holds empty arrays and an infinite storage (:attr:`Instance.has_data_budget` is False),
  and a file saved before the budget existed loads as such.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from planner.downlink import Link

#: Bumped whenever the saved layout changes, so stale caches are rebuilt rather than misread.
INSTANCE_FORMAT_VERSION = 2


@dataclass(frozen=True, eq=False)
class Instance:
    """An OPTWIND instance. See the module docstring for the conventions."""

    name: str
    mission_start_utc: str  # ISO-8601 UTC of t_s = 0
    division_length_s: float
    n_divisions: int
    division_sun_up: np.ndarray  # (K,) bool: sun above the local horizon at the division centre

    site_names: tuple[str, ...]
    site_xyz_m: np.ndarray  # (L, 3) float, site frame (ENU, metres), ground point (not mast)
    distance_m: np.ndarray  # (L, L) float, shortest traverse path lengths, inf if unreachable
    start_site: int
    speed_m_per_s: float
    max_total_distance_m: float  # inf = no cap (eq. 4)
    max_distance_per_division_m: float  # inf = no cap

    node_division: np.ndarray  # (N,) int
    node_site: np.ndarray  # (N,) int
    node_open_s: np.ndarray  # (N,) float, earliest start of service
    node_close_s: np.ndarray  # (N,) float, latest start of service
    node_service_s: np.ndarray  # (N,) float, imaging duration of the visit

    node_image_ptr: np.ndarray  # (N + 1,) int
    image_pan_deg: np.ndarray  # (I,) float, camera azimuth from north, clockwise
    image_tilt_deg: np.ndarray  # (I,) float, camera elevation, negative = down

    node_view_ptr: np.ndarray  # (N + 1,) int
    view_patch: np.ndarray  # (V,) int
    view_ratings_deg: np.ndarray  # (V, Z) int32
    view_image: np.ndarray  # (V,) int, global image index

    n_patches: int
    patch_label: np.ndarray  # (P,) int code into patch_label_names
    patch_label_names: tuple[str, ...]
    score_single: np.ndarray  # (P,) float
    score_stereo: np.ndarray  # (P,) float, added on top of score_single for a pair
    best_score: np.ndarray  # (P,) float, achievable at all in this instance

    rating_names: tuple[str, ...]  # e.g. ("view_h_deg", "incidence_deg") [+ "view_v_deg"]
    abs_min_deg: np.ndarray  # (Z,) float, absolute thresholds (already applied to views)
    abs_max_deg: np.ndarray  # (Z,)
    rel_min_deg: np.ndarray  # (Z,) float, relative (stereo pair) thresholds
    rel_max_deg: np.ndarray  # (Z,)

    end_site: int = -1
    end_by_s: float = float("inf")
    input_hash: str = ""
    meta: dict = field(default_factory=dict)  # JSON-able extras (stage timings, source)

    # view geometry for planner.recon (empty arrays: not built; see the module docstring)
    site_camera_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (L, 3)
    patch_centre_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (P, 3)
    patch_normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (P, 3) unit
    patch_area_m2: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (P,)
    node_sun_in_site: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) unit
    image_foot_ptr: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    image_foot_patch: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    # the data budget (planner.downlink; empty image_size_B: no budget, every rule as before)
    image_size_B: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (I,) bytes stored
    storage_B: float = float("inf")  # onboard storage for images, bytes
    downlink_start_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (W,) sorted
    downlink_end_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (W,) disjoint
    downlink_rate_B_per_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (W,)
    downlink_via: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # (W,)

    def __post_init__(self) -> None:
        problems = validate_instance(self)
        if problems:
            raise ValueError(f"invalid OPTWIND instance {self.name!r}: " + "; ".join(problems))

    # ----- sizes -----------------------------------------------------------------------
    @property
    def n_sites(self) -> int:
        return len(self.site_names)

    @property
    def n_nodes(self) -> int:
        return int(self.node_division.shape[0])

    @property
    def n_views(self) -> int:
        return int(self.view_patch.shape[0])

    @property
    def n_images(self) -> int:
        return int(self.image_pan_deg.shape[0])

    @property
    def n_ratings(self) -> int:
        return len(self.rating_names)

    @property
    def has_view_geometry(self) -> bool:
        """Whether the view geometry :mod:`planner.recon` needs was built with the instance."""
        return self.image_foot_ptr.shape[0] == self.n_images + 1 and self.patch_centre_m.size > 0

    @property
    def has_data_budget(self) -> bool:
        """Whether images have sizes, the rover a storage and the mission downlink windows
        (:mod:`planner.downlink`); without, no rule or score looks at bytes."""
        return self.image_size_B.size > 0

    @property
    def max_value(self) -> float:
        """The model value's denominator: the sum of what each patch can achieve at all."""
        return float(self.best_score.sum())

    # ----- per-node slices -------------------------------------------------------------
    def views_of(self, node: int) -> slice:
        return slice(int(self.node_view_ptr[node]), int(self.node_view_ptr[node + 1]))

    def images_of(self, node: int) -> slice:
        return slice(int(self.node_image_ptr[node]), int(self.node_image_ptr[node + 1]))

    def image_aimed(self, node: int, pan_deg: float, tilt_deg: float,
                    tol_deg: float = 1.0) -> int:
        """The image of ``node`` aimed nearest (pan, tilt) within ``tol_deg`` in each angle,
        or -1 if none (an image the instance does not hold). The scheduler and the mission
        audit both map a rover's image report to the instance's image by this."""
        sl = self.images_of(node)
        if sl.stop == sl.start:
            return -1
        dpan = np.abs((self.image_pan_deg[sl] - pan_deg + 180.0) % 360.0 - 180.0)
        d = np.maximum(dpan, np.abs(self.image_tilt_deg[sl] - tilt_deg))
        k = int(np.argmin(d))
        return sl.start + k if d[k] <= tol_deg else -1

    def travel_time_s(self, site_a: int, site_b: int) -> float:
        return float(self.distance_m[site_a, site_b]) / self.speed_m_per_s

    def node_index(self, division: int, site: int) -> int:
        """The node of (division, site), or -1 if that pair has no node."""
        hits = np.flatnonzero((self.node_division == division) & (self.node_site == site))
        return int(hits[0]) if hits.size else -1


def validate_instance(inst: Instance) -> list[str]:
    """Every structural invariant of an instance, as human-readable problems (empty = valid)."""
    p: list[str] = []
    n, l_, k = inst.node_division.shape[0], len(inst.site_names), inst.n_divisions
    if inst.division_length_s <= 0:
        p.append(f"division_length_s must be > 0, got {inst.division_length_s}")
    if inst.speed_m_per_s <= 0:
        p.append(f"speed_m_per_s must be > 0, got {inst.speed_m_per_s}")
    if inst.division_sun_up.shape != (k,):
        p.append(f"division_sun_up has shape {inst.division_sun_up.shape}, expected ({k},)")
    if inst.site_xyz_m.shape != (l_, 3):
        p.append(f"site_xyz_m has shape {inst.site_xyz_m.shape}, expected ({l_}, 3)")
    if inst.distance_m.shape != (l_, l_):
        p.append(f"distance_m has shape {inst.distance_m.shape}, expected ({l_}, {l_})")
    if not 0 <= inst.start_site < l_:
        p.append(f"start_site {inst.start_site} is not a site index (0..{l_ - 1})")
    if not -1 <= inst.end_site < l_:
        p.append(f"end_site {inst.end_site} is neither -1 nor a site index")
    for name in ("node_site", "node_open_s", "node_close_s", "node_service_s"):
        if getattr(inst, name).shape != (n,):
            p.append(f"{name} has shape {getattr(inst, name).shape}, expected ({n},)")
    if n and (inst.node_division.min() < 0 or inst.node_division.max() >= k):
        p.append("node_division out of range 0..n_divisions-1")
    if n and (inst.node_site.min() < 0 or inst.node_site.max() >= l_):
        p.append("node_site out of range 0..n_sites-1")
    for ptr_name, total in (("node_view_ptr", inst.view_patch.shape[0]),
                            ("node_image_ptr", inst.image_pan_deg.shape[0])):
        ptr = getattr(inst, ptr_name)
        if ptr.shape != (n + 1,) or ptr[0] != 0 or ptr[-1] != total or np.any(np.diff(ptr) < 0):
            p.append(f"{ptr_name} is not a CSR pointer of length {n + 1} ending at {total}")
    z = len(inst.rating_names)
    if inst.view_ratings_deg.shape != (inst.view_patch.shape[0], z):
        p.append(f"view_ratings_deg has shape {inst.view_ratings_deg.shape}, expected (V, {z})")
    if inst.view_patch.size and (inst.view_patch.min() < 0 or inst.view_patch.max() >= inst.n_patches):
        p.append("view_patch out of range 0..n_patches-1")
    if inst.view_image.size and (inst.view_image.min() < 0 or inst.view_image.max() >= inst.image_pan_deg.shape[0]):
        p.append("view_image out of range")
    for name in ("score_single", "score_stereo", "best_score", "patch_label"):
        if getattr(inst, name).shape != (inst.n_patches,):
            p.append(f"{name} has shape {getattr(inst, name).shape}, expected ({inst.n_patches},)")
    for name in ("abs_min_deg", "abs_max_deg", "rel_min_deg", "rel_max_deg"):
        if getattr(inst, name).shape != (z,):
            p.append(f"{name} has shape {getattr(inst, name).shape}, expected ({z},)")
    p.extend(_view_geometry_problems(inst))
    p.extend(_data_budget_problems(inst))
    return p


def _data_budget_problems(inst: Instance) -> list[str]:
    """The data budget's invariants: absent (no image sizes, no windows), or consistent."""
    w = inst.downlink_start_s.shape
    if inst.image_size_B.size == 0:
        if inst.downlink_start_s.size or math.isfinite(inst.storage_B):
            return ["downlink windows or a finite storage_B without image sizes (image_size_B)"]
        return []
    p: list[str] = []
    if inst.image_size_B.shape != (inst.n_images,):
        p.append(f"image_size_B has shape {inst.image_size_B.shape}, expected ({inst.n_images},)")
    elif not np.all(np.isfinite(inst.image_size_B) & (inst.image_size_B > 0)):
        p.append("image_size_B must be finite and > 0 bytes")
    if not inst.storage_B > 0:
        p.append(f"storage_B must be > 0 bytes, got {inst.storage_B}")
    for name in ("downlink_end_s", "downlink_rate_B_per_s", "downlink_via"):
        if getattr(inst, name).shape != w:
            p.append(f"{name} has shape {getattr(inst, name).shape}, expected {w}")
    if not p:
        try:  # the window rules are the queue model's
            Link.of(inst.downlink_start_s, inst.downlink_end_s, inst.downlink_rate_B_per_s)
        except ValueError as exc:
            p.append(str(exc))
    return p


def _view_geometry_problems(inst: Instance) -> list[str]:
    """The view geometry's invariants: all of it absent (empty), or all of it consistent."""
    arrays = ("site_camera_m", "patch_centre_m", "patch_normal", "patch_area_m2",
              "node_sun_in_site", "image_foot_ptr", "image_foot_patch")
    if all(getattr(inst, a).size == 0 for a in arrays):
        return []
    p: list[str] = []
    want = {"site_camera_m": (inst.n_sites, 3), "patch_centre_m": (inst.n_patches, 3),
            "patch_normal": (inst.n_patches, 3), "patch_area_m2": (inst.n_patches,),
            "node_sun_in_site": (inst.n_nodes, 3)}
    for name, shape in want.items():
        if getattr(inst, name).shape != shape:
            p.append(f"{name} has shape {getattr(inst, name).shape}, expected {shape}")
    ptr, foot = inst.image_foot_ptr, inst.image_foot_patch
    if (ptr.shape != (inst.n_images + 1,) or (ptr.size and (ptr[0] != 0 or ptr[-1] != foot.size))
            or np.any(np.diff(ptr) < 0)):
        p.append(f"image_foot_ptr is not a CSR pointer of length {inst.n_images + 1} ending at "
                 f"{foot.size}")
    elif foot.size and (foot.min() < 0 or foot.max() >= inst.n_patches):
        p.append("image_foot_patch out of range 0..n_patches-1")
    return p


# ----- persistence ---------------------------------------------------------------------

_SCALARS = ("name", "mission_start_utc", "division_length_s", "n_divisions", "start_site",
            "speed_m_per_s", "max_total_distance_m", "max_distance_per_division_m", "n_patches",
            "end_site", "end_by_s", "input_hash", "storage_B")
#: Fields a file written before the data budget lacks (it then has none).
_DATA_FIELDS = ("image_size_B", "storage_B", "downlink_start_s", "downlink_end_s",
                "downlink_rate_B_per_s", "downlink_via")
_TUPLES = ("site_names", "patch_label_names", "rating_names")


def save_instance(inst: Instance, path: str | Path) -> Path:
    """Write the instance to one compressed ``.npz`` (arrays + a JSON header)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {name: getattr(inst, name) for name in _SCALARS}
    header.update({name: list(getattr(inst, name)) for name in _TUPLES})
    header["meta"] = inst.meta
    header["format_version"] = INSTANCE_FORMAT_VERSION
    arrays = {f.name: getattr(inst, f.name) for f in fields(inst)
              if isinstance(getattr(inst, f.name), np.ndarray)}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, __header__=np.frombuffer(json.dumps(header).encode(), np.uint8),
                        **arrays)
    tmp.replace(path)  # atomic: a crash never leaves half an instance in the cache
    return path


def load_instance(path: str | Path) -> Instance:
    """Read an instance written by :func:`save_instance`; errors name the file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(bytes(data["__header__"]).decode())
            arrays = {k: data[k] for k in data.files if k != "__header__"}
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{path}: not a skylight instance file ({exc})") from exc
    if header.get("format_version") != INSTANCE_FORMAT_VERSION:
        raise ValueError(f"{path}: instance format {header.get('format_version')}, "
                         f"expected {INSTANCE_FORMAT_VERSION}; prepare it again")
    header.pop("format_version")
    expected = {f.name for f in fields(Instance)}
    missing = sorted(expected - set(header) - set(arrays) - set(_DATA_FIELDS))
    if missing:
        raise ValueError(f"{path}: not a complete skylight instance file "
                         f"(missing {', '.join(missing)})")
    for name in _TUPLES:
        header[name] = tuple(header[name])
    return Instance(**header, **arrays)


def content_hash(*parts: object) -> str:
    """A stable hash of JSON-able inputs and file contents (``Path`` parts hash their bytes)."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, Path):
            h.update(part.read_bytes())
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()[:16]
