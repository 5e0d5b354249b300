"""Assemble the OPTWIND instance from the geometry stages' arrays.

Inputs are plain arrays (what ``planner.lighting`` and ``planner.visibility`` compute), so this
step is testable without any geometry. Definitions follow docs/formulation.md:

- a node ``(t, l)`` exists for every division ``t`` with the sun up and every site ``l``
  reachable from the start that has at least one qualifying view at ``t``;
- a view of patch ``k`` from node ``(t, l)`` qualifies (eq. 10) iff ``l`` sees ``k``, ``k`` is lit
  at ``t``, and every integer rating (``view_h_deg``, ``incidence_deg``, optionally
  ``view_v_deg``) lies inside the absolute thresholds;
- windows are ``[t T, (t + 1) T - service]`` (eq. 13 with imaging inside the division);
- a node's images group its qualifying patches (``planner.imaging``), service =
  ``n_images * imaging_time_s``;
- ``best_score[k]`` is ``single`` if some node qualifies for ``k`` plus ``stereo`` if some two
  nodes form a pair for ``k`` (eq. 11).

View ratings separate: ``view_*`` depend on (site, patch) only, the incidence on
(division, patch) only, and qualification is the conjunction of the two parts. So the
qualifying node set of a patch is a product ``sites_k x divisions_k``, and a pair exists iff
there are two distinct (site, division) choices whose site-part and division-part differences
both lie in the relative thresholds. :func:`best_scores` uses that to stay O(P (L^2 + K^2))
instead of O(views^2) per patch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.image_time import ImageTimeParams, sample_times_s
from planner.imaging import ImageGroups, group_images
from planner.problem import Instance

RATING_ORDER = ("view_h_deg", "incidence_deg", "view_v_deg")


@dataclass(frozen=True)
class OptwindParams:
    """Thresholds (degrees) and scores of the OPTWIND objective.

    ``abs_deg[name] = (min, max)`` for one view (eq. 10); ``rel_deg[name] = (min, max)`` for the
    absolute difference of a pair's ratings (eq. 11). ``view_v_deg`` is used iff it is in both.
    ``score_single`` is earned for the first qualifying view, ``score_pair_total`` in all for a
    pair; ``label_weights`` multiplies both by patch label (missing labels weigh 1).
    """

    abs_deg: dict[str, tuple[float, float]]
    rel_deg: dict[str, tuple[float, float]]
    score_single: float = 0.5
    score_pair_total: float = 1.0
    label_weights: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for need in ("view_h_deg", "incidence_deg"):
            if need not in self.abs_deg or need not in self.rel_deg:
                raise ValueError(f"OptwindParams needs absolute and relative limits for {need!r}")
        if set(self.abs_deg) != set(self.rel_deg) or not set(self.abs_deg) <= set(RATING_ORDER):
            raise ValueError(f"OptwindParams ratings must be the same subset of {RATING_ORDER} in "
                             f"abs_deg and rel_deg, got {sorted(self.abs_deg)} and {sorted(self.rel_deg)}")
        for kind, limits in (("abs_deg", self.abs_deg), ("rel_deg", self.rel_deg)):
            for name, (lo, hi) in limits.items():
                if hi < lo:
                    raise ValueError(f"OptwindParams.{kind}[{name!r}] needs min <= max, got [{lo}, {hi}]")
        if self.score_single < 0 or self.score_pair_total < self.score_single:
            raise ValueError("OptwindParams needs 0 <= score_single <= score_pair_total, got "
                             f"{self.score_single} and {self.score_pair_total}")
        if any(w < 0 for w in self.label_weights.values()):
            raise ValueError(f"OptwindParams.label_weights must be >= 0, got {self.label_weights}")

    @property
    def rating_names(self) -> tuple[str, ...]:
        return tuple(n for n in RATING_ORDER if n in self.abs_deg)


@dataclass(frozen=True, eq=False)
class AssemblyInputs:
    """Everything the instance is built from (site frame, metres, degrees, seconds).

    Attributes
    ----------
    division_sun_up : (K,) bool
    incidence_deg : (K, P) float, NaN where the patch is unlit (shadow or sun behind it)
    vis_site, vis_patch : (W,) int
        The visible (site, patch) pairs.
    vis_view_h_deg, vis_view_v_deg : (W,) float
        Signed horizontal and vertical view angles of each pair.
    camera_xyz_m : (L, 3) float
        Camera positions (ground point + mast) of the sites.
    patch_centre_m : (P, 3), patch_corners_m : (P, 4, 3) float
    patch_label : (P,) int code into ``patch_label_names``
    distance_m : (L, L) float, shortest traverse path lengths, inf where unreachable
    sample_incidence_deg : (K, S + 1, P) float or None
        Incidence at the sample times ``planner.image_time.sample_times_s`` of each division,
        NaN where unlit (sun down included); needed by every rule but ``centre``.
    """

    name: str
    mission_start_utc: str
    division_length_s: float
    division_sun_up: np.ndarray
    incidence_deg: np.ndarray
    vis_site: np.ndarray
    vis_patch: np.ndarray
    vis_view_h_deg: np.ndarray
    vis_view_v_deg: np.ndarray
    site_names: tuple[str, ...]
    site_xyz_m: np.ndarray
    camera_xyz_m: np.ndarray
    distance_m: np.ndarray
    start_site: int
    speed_m_per_s: float
    max_total_distance_m: float
    max_distance_per_division_m: float
    patch_centre_m: np.ndarray
    patch_corners_m: np.ndarray
    patch_label: np.ndarray
    patch_label_names: tuple[str, ...]
    fov_h_deg: float
    fov_v_deg: float
    imaging_time_s: float
    sample_incidence_deg: np.ndarray | None = None


def _pair_ok(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """All ratings' absolute differences inside [lo, hi]: a (..., Z), b (..., Z) -> (...)."""
    d = np.abs(a - b)
    return np.all((d >= lo) & (d <= hi), axis=-1)


def best_scores(site_q: np.ndarray, site_r: np.ndarray, site_lo: np.ndarray, site_hi: np.ndarray,
                div_q: np.ndarray, div_r: np.ndarray, div_lo: np.ndarray, div_hi: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Whether each patch has any qualifying node, and whether it has a stereo pair.

    Parameters
    ----------
    site_q : (P, L) bool
        Site part of qualification (visible, view angles inside the absolute thresholds).
    site_r : (P, L, Zs) int
        Site-part ratings (view angles).
    div_q : (P, K) bool
        Division part (sun up, lit, incidence inside the absolute thresholds).
    div_r : (P, K, Zd) int
        Division-part ratings (incidence).
    site_lo, site_hi, div_lo, div_hi : (Zs,), (Zd,)
        Relative thresholds of each part.

    Returns
    -------
    has_view, has_pair : (P,) bool
    """
    has_view = site_q.any(axis=1) & div_q.any(axis=1)
    l_ = site_q.shape[1]
    k_ = div_q.shape[1]
    off_l = ~np.eye(l_, dtype=bool)
    off_k = ~np.eye(k_, dtype=bool)
    s_both = site_q[:, :, None] & site_q[:, None, :]
    s_ok = s_both & _pair_ok(site_r[:, :, None, :], site_r[:, None, :, :], site_lo, site_hi)
    d_both = div_q[:, :, None] & div_q[:, None, :]
    d_ok = d_both & _pair_ok(div_r[:, :, None, :], div_r[:, None, :, :], div_lo, div_hi)
    s_distinct = (s_ok & off_l).any(axis=(1, 2))
    s_same = (s_ok & ~off_l).any(axis=(1, 2))
    d_distinct = (d_ok & off_k).any(axis=(1, 2))
    d_same = (d_ok & ~off_k).any(axis=(1, 2))
    # two nodes (l1, t1) != (l2, t2): differ in site, in division, or in both
    has_pair = (s_distinct & (d_distinct | d_same)) | (s_same & d_distinct)
    return np.asarray(has_view), np.asarray(has_pair & has_view)


def best_from_views(n_patches: int, view_patch: np.ndarray, ratings: np.ndarray,
                    rel_lo: np.ndarray, rel_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each patch has any view, and whether two of its views form a pair (eq. 11).

    The direct form of :func:`best_scores`, for views that do not separate into a site part
    and a division part (the ``clipped`` rule rates each node's incidence over its own window).

    Parameters
    ----------
    view_patch : (V,) int
    ratings : (V, Z) int, degrees
    rel_lo, rel_hi : (Z,) float, relative thresholds

    Returns
    -------
    has_view, has_pair : (P,) bool
    """
    has_view = np.zeros(n_patches, dtype=bool)
    has_pair = np.zeros(n_patches, dtype=bool)
    has_view[view_patch] = True
    order = np.argsort(view_patch, kind="stable")
    sorted_patch = view_patch[order]
    bounds = np.flatnonzero(np.diff(sorted_patch)) + 1
    zero_ok = bool(np.all(np.asarray(rel_lo) <= 0))  # two views with equal ratings pair
    block = 64
    for group in np.split(order, bounds):
        if group.size < 2:
            continue
        # many views share their ratings (one site, several divisions): compare distinct
        # rating rows, blockwise, and stop at the first pair
        rows, count = np.unique(ratings[group], axis=0, return_counts=True)
        found = zero_ok and bool((count > 1).any())
        for b in range(0, rows.shape[0], block):
            if found:
                break
            ok = _pair_ok(rows[b:b + block, None, :], rows[None, :, :], rel_lo, rel_hi)
            idx = np.arange(b, min(b + block, rows.shape[0]))
            ok[idx - b, idx] = False  # a row with itself is one view (or handled by count)
            found = bool(ok.any())
        has_pair[view_patch[group[0]]] = found
    return has_view, has_pair


@dataclass(frozen=True, eq=False)
class _Intervals:
    """The sub-intervals ``[i, j]`` (sample indices, ``i < j``) of one division's samples."""

    lo: np.ndarray  # (M,) int
    hi: np.ndarray  # (M,) int

    @classmethod
    def of(cls, n_intervals: int) -> _Intervals:
        lo, hi = np.triu_indices(n_intervals + 1, k=1)
        return cls(lo.astype(np.int64), hi.astype(np.int64))

    def valid_throughout(self, ok: np.ndarray) -> np.ndarray:
        """(M, P) bool: the patch qualifies at every sample of the interval, from ``ok`` (S+1, P)."""
        out = np.empty((self.lo.size, ok.shape[1]), dtype=bool)
        n = ok.shape[0]
        row = 0
        for i in range(n - 1):
            acc = np.logical_and.accumulate(ok[i:], axis=0)[1:]  # j = i+1 .. S
            out[row:row + acc.shape[0]] = acc
            row += acc.shape[0]
        return out


def _pick_interval(gain: np.ndarray, length_s: np.ndarray, allowed: np.ndarray,
                   keep_share: float) -> int:
    """The longest allowed interval whose gain is at least ``keep_share`` of the best allowed
    gain (ties: the earliest); -1 if none gains anything."""
    g = np.where(allowed, gain, 0.0)
    best = float(g.max(initial=0.0))
    if best <= 0:
        return -1
    good = allowed & (g >= keep_share * best - 1e-9)
    score = np.where(good, length_s, -1.0)
    return int(np.argmax(score))


def build_instance(inp: AssemblyInputs, params: OptwindParams, *, input_hash: str = "",
                   meta: dict | None = None, image_time: ImageTimeParams | None = None
                   ) -> Instance:
    """The OPTWIND instance of the inputs (see the module docstring for every rule).

    Nodes are ordered by (division, site); views of a node by patch index. Nodes at sites not
    reachable from the start and nodes whose imaging does not fit in the division are left
    out; ``meta`` counts them (``dropped_unreachable_nodes``, ``dropped_overlong_nodes``).

    ``image_time`` chooses the lighting rule (``planner.image_time``); ``None`` is the
    ``centre`` rule. The other rules read ``inp.sample_incidence_deg``:

    - ``whole``: the division part of a view qualifies iff it does at every sample of the
      division; the incidence rating is the mean over the samples, rounded.
    - ``clipped``: for each node, among the sub-intervals ``[tau_i, tau_j]`` of its division's
      samples, the one that keeps the most weight of views qualifying at every sample in it
      (the longest within ``keep_share`` of the most; ties the earliest) and is long enough
      for the node's imaging. The window is ``[tau_i, tau_j - service]``, the views those
      qualifying throughout, their incidence rating the mean over the interval's samples.
      Nodes may then lie in a division whose centre is at night (dawn, dusk).
    """
    k_, p_ = inp.incidence_deg.shape
    l_ = len(inp.site_names)
    if inp.division_sun_up.shape != (k_,):
        raise ValueError(f"division_sun_up has shape {inp.division_sun_up.shape}, expected ({k_},)")
    if inp.patch_corners_m.shape != (p_, 4, 3) or inp.patch_centre_m.shape != (p_, 3):
        raise ValueError(f"patch corners/centres must be ({p_}, 4, 3) and ({p_}, 3)")
    names = params.rating_names
    use_v = "view_v_deg" in names
    site_names_z = ["view_h_deg"] + (["view_v_deg"] if use_v else [])
    lo_abs = {n: params.abs_deg[n][0] for n in names}
    hi_abs = {n: params.abs_deg[n][1] for n in names}

    # ---- site part: (P, L) ---------------------------------------------------------------
    vh = np.rint(np.asarray(inp.vis_view_h_deg, dtype=float)).astype(np.int32)
    vv = np.rint(np.asarray(inp.vis_view_v_deg, dtype=float)).astype(np.int32)
    reach = np.isfinite(inp.distance_m[inp.start_site])
    vs, vp = np.asarray(inp.vis_site, dtype=np.int64), np.asarray(inp.vis_patch, dtype=np.int64)
    # A floor's normal has no horizontal direction, so its view_h_deg is measured from north
    # (planner.visibility) and says nothing about how obliquely it is seen: the absolute view_h
    # limits apply to walls and ramps only. The relative limits still apply to floors (two
    # views from different azimuths are a stereo pair), and view_v_deg, when rated, bounds
    # how grazing a floor view may be.
    names_l = tuple(inp.patch_label_names)
    floor_code = names_l.index("floor") if "floor" in names_l else -1
    on_floor = np.asarray(inp.patch_label)[vp] == floor_code
    ok_site = on_floor | ((vh >= lo_abs["view_h_deg"]) & (vh <= hi_abs["view_h_deg"]))
    if use_v:
        ok_site &= (vv >= lo_abs["view_v_deg"]) & (vv <= hi_abs["view_v_deg"])
    site_q = np.zeros((p_, l_), dtype=bool)
    site_r = np.zeros((p_, l_, len(site_names_z)), dtype=np.int32)
    site_q[vp, vs] = ok_site
    site_r[vp, vs, 0] = vh
    if use_v:
        site_r[vp, vs, 1] = vv
    unreachable_q = site_q & ~reach[None, :]
    site_q &= reach[None, :]

    # ---- division part: (P, K) -----------------------------------------------------------
    rule = image_time.rule if image_time is not None else "centre"
    t_len = inp.division_length_s
    lit = np.isfinite(inp.incidence_deg) & inp.division_sun_up[:, None]
    inc = np.rint(np.where(lit, inp.incidence_deg, 0.0)).astype(np.int32)
    div_q = (lit & (inc >= lo_abs["incidence_deg"]) & (inc <= hi_abs["incidence_deg"])).T
    n_int = 0
    if rule != "centre":
        samples = inp.sample_incidence_deg
        if samples is None or samples.ndim != 3 or samples.shape[0] != k_ \
                or samples.shape[2] != p_ or samples.shape[1] < 3:
            raise ValueError(f"the {rule!r} lighting rule needs sample_incidence_deg of shape "
                             f"({k_}, S + 1 >= 3, {p_}), got "
                             f"{None if samples is None else samples.shape}")
        n_int = samples.shape[1] - 1
        s_lit = np.isfinite(samples)
        s_val = np.where(s_lit, samples, 0.0)
        s_inc = np.rint(s_val)
        s_ok = s_lit & (s_inc >= lo_abs["incidence_deg"]) & (s_inc <= hi_abs["incidence_deg"])
        s_cum = np.concatenate([np.zeros((k_, 1, p_)), np.cumsum(s_val, axis=1)], axis=1)
        tau = sample_times_s(k_, t_len, n_int)
        intervals = _Intervals.of(n_int)
        if rule == "whole":
            div_q = (s_ok.all(axis=1) & inp.division_sun_up[:, None]).T
            inc = np.rint(s_val.mean(axis=1)).astype(np.int32)
    div_r = inc.T[:, :, None]

    rel = {n: params.rel_deg[n] for n in names}
    rel_lo = np.array([params.rel_deg[n][0] for n in names])
    rel_hi = np.array([params.rel_deg[n][1] for n in names])
    if rule != "clipped":
        has_view, has_pair = best_scores(
            site_q, site_r, np.array([rel[n][0] for n in site_names_z]),
            np.array([rel[n][1] for n in site_names_z]),
            div_q, div_r, np.array([rel["incidence_deg"][0]]), np.array([rel["incidence_deg"][1]]))
    weight = np.array([params.label_weights.get(inp.patch_label_names[c], 1.0)
                       for c in np.asarray(inp.patch_label, dtype=np.int64)], dtype=float)

    # ---- nodes, views and images ---------------------------------------------------------
    node_div: list[int] = []
    node_site: list[int] = []
    open_s: list[float] = []
    close_s: list[float] = []
    service: list[float] = []
    view_ptr, img_ptr = [0], [0]
    v_patch: list[np.ndarray] = []
    v_rat: list[np.ndarray] = []
    v_img: list[np.ndarray] = []
    pan: list[float] = []
    tilt: list[float] = []
    dropped_long = 0
    image_cache: dict[tuple[int, bytes], ImageGroups] = {}
    col = {n: i for i, n in enumerate(names)}
    keep_share = image_time.keep_share if image_time is not None else 1.0

    def images_of(site: int, patches: np.ndarray) -> ImageGroups:
        key = (site, patches.tobytes())
        groups = image_cache.get(key)
        if groups is None:
            groups = group_images(inp.camera_xyz_m[site], inp.patch_corners_m[patches],
                                  inp.patch_centre_m[patches], inp.fov_h_deg, inp.fov_v_deg)
            image_cache[key] = groups
        return groups

    for t in range(k_):
        if rule != "clipped" and not inp.division_sun_up[t]:
            continue
        if rule == "clipped":
            throughout = intervals.valid_throughout(s_ok[t])  # (M, P)
            if not throughout.any():
                continue
            length_s = tau[t, intervals.hi] - tau[t, intervals.lo]
            gain = (throughout * weight) @ site_q.astype(float)  # (M, L)
        for site in range(l_):
            lo_s, hi_s = t * t_len, (t + 1) * t_len
            if rule == "clipped":
                allowed = length_s >= inp.imaging_time_s - 1e-9
                while True:
                    m = _pick_interval(gain[:, site], length_s, allowed, keep_share)
                    if m < 0:
                        break
                    patches = np.flatnonzero(site_q[:, site] & throughout[m])
                    groups = images_of(site, patches)
                    if len(groups) * inp.imaging_time_s <= length_s[m] + 1e-9:
                        break
                    allowed &= length_s >= len(groups) * inp.imaging_time_s - 1e-9
                if m < 0:
                    continue
                i0, i1 = int(intervals.lo[m]), int(intervals.hi[m])
                lo_s, hi_s = float(tau[t, i0]), float(tau[t, i1])
                node_inc = np.rint((s_cum[t, i1 + 1, patches] - s_cum[t, i0, patches])
                                   / (i1 - i0 + 1)).astype(np.int32)
            else:
                patches = np.flatnonzero(site_q[:, site] & div_q[:, t])
                if patches.size == 0:
                    continue
                groups = images_of(site, patches)
                node_inc = inc[t, patches]
            svc = len(groups) * inp.imaging_time_s
            if svc > hi_s - lo_s:
                dropped_long += 1
                continue
            base = len(pan)
            pan.extend(groups.pan_deg.tolist())
            tilt.extend(groups.tilt_deg.tolist())
            img_ptr.append(len(pan))
            r = np.zeros((patches.size, len(names)), dtype=np.int32)
            r[:, col["view_h_deg"]] = site_r[patches, site, 0]
            r[:, col["incidence_deg"]] = node_inc
            if use_v:
                r[:, col["view_v_deg"]] = site_r[patches, site, 1]
            v_patch.append(patches)
            v_rat.append(r)
            v_img.append(base + groups.image_of)
            view_ptr.append(view_ptr[-1] + patches.size)
            node_div.append(t)
            node_site.append(site)
            open_s.append(lo_s)
            close_s.append(hi_s - svc)
            service.append(svc)

    all_patch = np.concatenate(v_patch).astype(np.int64) if v_patch else np.zeros(0, np.int64)
    all_rat = np.concatenate(v_rat) if v_rat else np.zeros((0, len(names)), np.int32)
    if rule == "clipped":
        has_view, has_pair = best_from_views(p_, all_patch, all_rat, rel_lo, rel_hi)
    score_single = params.score_single * weight
    score_stereo = (params.score_pair_total - params.score_single) * weight
    best = score_single * has_view + score_stereo * has_pair
    info = dict(meta or {})
    info.update(dropped_overlong_nodes=dropped_long,
                dropped_unreachable_views=int((unreachable_q[:, :, None] & (
                    s_ok.any(axis=1).T if rule == "clipped" else div_q)[:, None, :]).sum()),
                image_time_rule=rule, samples_per_division=n_int)

    def arr(x: list, dtype: type) -> np.ndarray:
        return np.array(x, dtype=dtype)

    return Instance(
        name=inp.name, mission_start_utc=inp.mission_start_utc,
        division_length_s=float(t_len), n_divisions=int(k_),
        division_sun_up=np.asarray(inp.division_sun_up, dtype=bool),
        site_names=tuple(inp.site_names), site_xyz_m=np.asarray(inp.site_xyz_m, dtype=float),
        distance_m=np.asarray(inp.distance_m, dtype=float), start_site=int(inp.start_site),
        speed_m_per_s=float(inp.speed_m_per_s),
        max_total_distance_m=float(inp.max_total_distance_m),
        max_distance_per_division_m=float(inp.max_distance_per_division_m),
        node_division=arr(node_div, np.int64), node_site=arr(node_site, np.int64),
        node_open_s=arr(open_s, float), node_close_s=arr(close_s, float),
        node_service_s=arr(service, float),
        node_image_ptr=arr(img_ptr, np.int64),
        image_pan_deg=arr(pan, float), image_tilt_deg=arr(tilt, float),
        node_view_ptr=arr(view_ptr, np.int64),
        view_patch=all_patch, view_ratings_deg=all_rat,
        view_image=np.concatenate(v_img).astype(np.int64) if v_img else np.zeros(0, np.int64),
        n_patches=int(p_), patch_label=np.asarray(inp.patch_label, dtype=np.int64),
        patch_label_names=tuple(inp.patch_label_names),
        score_single=score_single, score_stereo=score_stereo, best_score=best,
        rating_names=names,
        abs_min_deg=np.array([params.abs_deg[n][0] for n in names], dtype=float),
        abs_max_deg=np.array([params.abs_deg[n][1] for n in names], dtype=float),
        rel_min_deg=np.array([params.rel_deg[n][0] for n in names], dtype=float),
        rel_max_deg=np.array([params.rel_deg[n][1] for n in names], dtype=float),
        input_hash=input_hash, meta=info,
    )
