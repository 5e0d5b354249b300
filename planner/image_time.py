"""Light at the image's own time: the sampling grid of the lighting rules, and the judge.

A node's views were once rated with the sun at its division's centre, while its images are
taken anywhere in its window: on a Martian skylight with 2 h divisions the sun at image time
differs from the centre's by up to 14 degrees in elevation, and a view the plan counted as lit
is often in shadow when its image is taken. Two things live here.

- **The sampling grid** the assembly rules read (:mod:`planner.assemble`): each division
  ``[t T, (t + 1) T]`` is sampled at ``S + 1`` evenly spaced times, ``S`` chosen so that the
  sun moves at most ``sun_step_deg`` between two samples. A rule other than ``centre`` credits
  a view only where it qualifies (lit, every rating inside the absolute thresholds) at every
  sample of the time its images may be taken. :class:`ImageTimeParams` names the rule.
- **The judge** (:func:`judge_plan`): for a plan, each credited view (every view of every
  visited node: what the scorer counts) is re-lit with the sun at its image's scheduled time
  (image ``j`` of a visit starts at ``start_s + j * service_s / n_images``, as
  ``services.pipeline.plan_io`` and the rover stamp it), with the same shadow rule as
  :mod:`planner.lighting` (:func:`planner.lighting.incidence_of_pairs`) and the same integer
  rounding and thresholds as the assembly. It reports the share valid, why the rest are not,
  and the value the plan really earns when every view's illumination rating is the one at its
  image's time (re-scored by :mod:`planner.scoring`, invalid views dropped).

The image time is the exposure's start (what the rover reports as ``t_s``); an exposure lasts
``imaging_time_s``, under a degree of sun motion on every body at the built-in settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from planner.lighting import LightingParams, incidence_of_pairs
from planner.plan import Plan
from planner.problem import Instance
from planner.scoring import score_route
from planner.state import MissionState
from planner.sun import SunModel

#: The rules of :class:`ImageTimeParams`: the division's centre only (the old rule, kept to
#: measure against); every sample of the whole division; every sample of a window clipped
#: per node to where its views qualify.
RULES = ("centre", "whole", "clipped")

#: Why a credited view is not valid at its image time (codes of :attr:`Judgement.reason`).
VALID, NIGHT, SUN_BEHIND, SHADOW, OUT_OF_THRESHOLDS = 0, 1, 2, 3, 4
REASON_NAMES = ("valid", "night", "sun_behind", "shadow", "out_of_thresholds")

#: Sub-steps per division when measuring how far the sun moves in it.
_SWEEP_SUBSTEPS = 16


@dataclass(frozen=True)
class ImageTimeParams:
    """Which lighting rule the assembly applies, and how finely it samples the sun.

    Parameters
    ----------
    rule : str
        One of :data:`RULES`. ``centre``: the sun at the division's centre (a view may be in
        shadow when its image is taken). ``whole``: a view counts only if it qualifies at every
        sample of its division. ``clipped``: each node's window is clipped to the sub-interval
        of its division where the most of its views qualify at every sample (ties: the
        longest), and only those views count.
    sun_step_deg : float
        Largest sun motion between two samples, degrees (> 0).
    max_samples : int
        Cap on the intervals ``S`` per division (>= 2), bounding the shadow rays.
    keep_share : float
        ``clipped`` only, in (0, 1]: the window is the longest sub-interval that keeps at
        least this share of the most view weight any sub-interval keeps (1: the most views,
        then the longest window).
    """

    rule: str = "clipped"
    sun_step_deg: float = 1.0
    max_samples: int = 64
    keep_share: float = 1.0

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"ImageTimeParams.rule must be one of {RULES}, got {self.rule!r}")
        if not (np.isfinite(self.sun_step_deg) and self.sun_step_deg > 0):
            raise ValueError(f"ImageTimeParams.sun_step_deg must be > 0 degrees, "
                             f"got {self.sun_step_deg}")
        if not 0 < self.keep_share <= 1:
            raise ValueError(f"ImageTimeParams.keep_share must be in (0, 1], got {self.keep_share}")
        if self.max_samples < 2:
            raise ValueError(f"ImageTimeParams.max_samples must be >= 2, got {self.max_samples}")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors (..., 3), degrees (atan2 form: exact for small angles)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


def sun_sweep_deg(sun: SunModel, n_divisions: int, division_length_s: float) -> np.ndarray:
    """How far the sun moves across the sky in each division, degrees, (K,).

    Measured as the sum of the angles between ``_SWEEP_SUBSTEPS + 1`` directions through the
    division, so a path that curves is not cut short by its chord.
    """
    t = np.linspace(0.0, n_divisions * division_length_s, n_divisions * _SWEEP_SUBSTEPS + 1)
    d = np.asarray(sun.directions_in_site(t), dtype=float)
    step = _angle_deg(d[:-1], d[1:]).reshape(n_divisions, _SWEEP_SUBSTEPS)
    return step.sum(axis=1)


def samples_per_division(sweep_deg: np.ndarray, params: ImageTimeParams) -> int:
    """The number of sample intervals ``S`` (even, 2..max_samples) for the largest sweep.

    Even, so that the division's centre is sample ``S / 2``.
    """
    need = int(np.ceil(float(np.max(sweep_deg, initial=0.0)) / params.sun_step_deg))
    s = max(2, need + (need % 2))
    return min(s, params.max_samples - (params.max_samples % 2))


def sample_times_s(n_divisions: int, division_length_s: float, n_intervals: int) -> np.ndarray:
    """Sample times (K, S + 1), mission seconds: ``t T + i T / S`` for ``i = 0..S``.

    The boundaries are the float products ``t * T`` (and ``(t + 1) * T``), exactly as node
    windows are computed.
    """
    t = np.arange(n_divisions, dtype=float)[:, None]
    i = np.arange(n_intervals + 1, dtype=float)[None, :]
    start = t * division_length_s
    out = start + i * (division_length_s / n_intervals)
    out[:, -1] = (t[:, 0] + 1.0) * division_length_s
    return out


# ----- the judge ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class LightScene:
    """What lighting a patch at any time needs: the mesh, the patches, the sun model.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres: the mesh the instance's lighting was computed on (or a truth mesh,
        to judge against the truth).
    patch_centre_m, patch_normal : (P, 3) float
        Centres (site frame, metres) and unit normals of the instance's patches.
    sun : SunModel
        The same sun model the instance was built with.
    offset_m : float
        Shadow ray lift, metres (``LightingParams.offset_m``).
    """

    mesh: trimesh.Trimesh
    patch_centre_m: np.ndarray
    patch_normal: np.ndarray
    sun: SunModel
    offset_m: float = LightingParams().offset_m


@dataclass(frozen=True, eq=False)
class CreditedViews:
    """The views a plan is credited with, and when their images are taken.

    Attributes
    ----------
    view, visit, node, image : (V,) int
        Instance view index, index of the visit in the plan, node, global image index.
    t_s : (V,) float
        Start of the exposure of the view's image, mission seconds.
    """

    view: np.ndarray
    visit: np.ndarray
    node: np.ndarray
    image: np.ndarray
    t_s: np.ndarray


def credited_views(instance: Instance, plan: Plan) -> CreditedViews:
    """Every view of every visited node, with its image's exposure start time.

    Image ``j`` of a visit (in the instance's order) starts at
    ``start_s + j * node_service_s / n_images``.
    """
    view, visit, node, image, t_s = [], [], [], [], []
    for i, v in enumerate(plan.visits):
        n = int(v.node)
        vs, ims = instance.views_of(n), instance.images_of(n)
        n_img = max(1, ims.stop - ims.start)
        each_s = float(instance.node_service_s[n]) / n_img
        idx = np.arange(vs.start, vs.stop)
        img = instance.view_image[idx]
        view.append(idx)
        visit.append(np.full(idx.size, i))
        node.append(np.full(idx.size, n))
        image.append(img)
        t_s.append(float(v.start_s) + (img - ims.start) * each_s)

    def cat(parts: list, dtype: type) -> np.ndarray:
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

    return CreditedViews(cat(view, np.int64), cat(visit, np.int64), cat(node, np.int64),
                         cat(image, np.int64), cat(t_s, float))


@dataclass(frozen=True, eq=False)
class Judgement:
    """A plan's credited views re-lit at their images' own times.

    Attributes
    ----------
    views : CreditedViews
    incidence_deg : (V,) float
        Incidence at image time, degrees; NaN where the patch is not lit then.
    planned_incidence_deg : (V,) int
        The incidence rating the instance credited.
    reason : (V,) int
        :data:`VALID` or why not (codes of :data:`REASON_NAMES`), at image time.
    division : (V,) int
        The visited node's division.
    value_planned : float
        The plan's objective as the scorer counts it (instance ratings).
    value_at_image_time : float
        The objective when only valid views count, each with its image-time incidence rating.
    max_value : float
        The instance's model value denominator.
    """

    views: CreditedViews
    incidence_deg: np.ndarray
    planned_incidence_deg: np.ndarray
    reason: np.ndarray
    division: np.ndarray
    value_planned: float
    value_at_image_time: float
    max_value: float

    @property
    def n_views(self) -> int:
        return int(self.reason.shape[0])

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.reason == VALID))

    @property
    def share_valid(self) -> float:
        """Valid share of the credited views, 0..1 (1 when nothing is credited)."""
        return self.n_valid / self.n_views if self.n_views else 1.0

    def summary(self) -> dict:
        """JSON-able figures: counts, share valid, reasons, worst divisions, values."""
        counts = np.bincount(self.reason, minlength=len(REASON_NAMES))
        by_div = {}
        for d in np.unique(self.division):
            mine = self.division == d
            by_div[int(d)] = {"views": int(mine.sum()),
                              "valid_pct": round(100.0 * float(np.mean(self.reason[mine] == VALID)), 2)}
        lit = np.isfinite(self.incidence_deg)
        err = np.abs(self.incidence_deg[lit] - self.planned_incidence_deg[lit])
        pct = 100.0 / self.max_value if self.max_value > 0 else 0.0
        return {
            "credited_views": self.n_views, "valid_views": self.n_valid,
            "valid_pct": round(100.0 * self.share_valid, 3),
            "reasons": {name: int(c) for name, c in zip(REASON_NAMES, counts, strict=True) if c},
            "incidence_error_deg": {"median": float(np.median(err)) if err.size else 0.0,
                                    "max": float(err.max()) if err.size else 0.0},
            "by_division": by_div,
            "value_planned": self.value_planned,
            "value_at_image_time": self.value_at_image_time,
            "model_value_planned_pct": round(self.value_planned * pct, 3),
            "model_value_at_image_time_pct": round(self.value_at_image_time * pct, 3),
        }


def judge_views(instance: Instance, scene: LightScene, views: CreditedViews) -> Judgement:
    """Re-light ``views`` at their times and check them against the instance's thresholds.

    Lighting is :func:`planner.lighting.incidence_of_pairs` (sun above the horizon, in front
    of the patch, an unblocked shadow ray from the lifted centre); the incidence is rounded to
    whole degrees and held to ``abs_min_deg``/``abs_max_deg`` as the assembly does. The other
    ratings (view angles) do not depend on time and are the instance's.
    """
    names = instance.rating_names
    z_inc = names.index("incidence_deg")
    patch = instance.view_patch[views.view]
    sun = (np.asarray(scene.sun.directions_in_site(views.t_s), dtype=float)
           if views.t_s.size else np.zeros((0, 3)))
    centre = np.asarray(scene.patch_centre_m, dtype=float)[patch]
    normal = np.asarray(scene.patch_normal, dtype=float)[patch]
    inc = incidence_of_pairs(scene.mesh, centre, normal, sun, scene.offset_m)
    reason = np.full(patch.shape, VALID, dtype=np.int64)
    lit = np.isfinite(inc)
    rounded = np.rint(np.where(lit, inc, 0.0))
    in_front = np.einsum("ij,ij->i", sun, normal) > 0
    reason[~lit] = SHADOW
    reason[~lit & ~in_front] = SUN_BEHIND
    reason[~lit & (sun[:, 2] <= 0)] = NIGHT
    out = lit & ((rounded < instance.abs_min_deg[z_inc]) | (rounded > instance.abs_max_deg[z_inc]))
    reason[out] = OUT_OF_THRESHOLDS

    ratings = instance.view_ratings_deg[views.view].copy()
    ratings[:, z_inc] = rounded.astype(ratings.dtype)
    ok = reason == VALID
    nodes = np.unique(views.node)
    planned = score_route(instance, nodes.tolist()).total
    state = MissionState(views_patch=patch[ok], views_ratings_deg=ratings[ok])
    at_time = score_route(instance, [], state).total
    return Judgement(views=views, incidence_deg=inc,
                     planned_incidence_deg=instance.view_ratings_deg[views.view, z_inc].copy(),
                     reason=reason, division=instance.node_division[views.node].copy(),
                     value_planned=float(planned), value_at_image_time=float(at_time),
                     max_value=instance.max_value)


def judge_plan(instance: Instance, plan: Plan, scene: LightScene) -> Judgement:
    """Judge every credited view of ``plan`` at its image's scheduled time (module docstring)."""
    return judge_views(instance, scene, credited_views(instance, plan))
