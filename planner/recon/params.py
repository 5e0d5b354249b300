"""The predictor's parameters: three small tables, each a dataclass that checks itself.

They live in a TOML file (the repository's fitted ones in
``scenarios/params/reconstructability.toml``, written by ``skylight calibrate``), never in
code: the dataclasses have no defaults. A file holds the tables ``[match]``, ``[dense]`` and
``[objective]``, each with every key of its dataclass, plus an optional ``[fit]`` table of
facts about the fit (free text and numbers, kept for people and ignored here).

Angles are degrees, ranges metres; "inliers" are verified feature matches of two images.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any


def _finite(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not (isinstance(v, int | float) and math.isfinite(v)):
            raise ValueError(f"{owner}.{name} must be a finite number, got {v!r}")


def _positive(owner: str, **values: float) -> None:
    _finite(owner, **values)
    for name, v in values.items():
        if not v > 0:
            raise ValueError(f"{owner}.{name} must be > 0, got {v!r}")


#: The floor of the sun's incidence cosine in :class:`MatchParams`' light term: wall in the
#: prior's shade (cosine 0) is dark but not without texture in a real image (scattered light).
MIN_INCIDENCE_COSINE = 0.02

#: Cosines of the view below this are taken as this in the transition tilt and the grazing
#: term of :class:`MatchParams` (a view within 0.06 degrees of grazing: the tilt is then about
#: 1000, and its log finite).
MIN_VIEW_COSINE = 1e-3


@dataclass(frozen=True)
class MatchParams:
    """How strongly two images match, and how much matching joins images into one model.

    Two images that share at least ``min_overlap`` of the smaller footprint are expected to
    give ``mu`` verified feature matches (two-view inliers), where ``ln(1 + mu) = intercept +
    overlap_weight * ln(overlap) - (view_angle / view_angle_scale_deg) ** 2
    - (ln_range_ratio / range_ratio_scale) ** 2
    - (sun_azimuth_difference / sun_azimuth_scale_deg) ** 2
    - (sun_elevation_difference / sun_elevation_scale_deg) ** 2
    - (ln_tilt / tilt_scale) ** 2 + incidence_weight * ln(incidence)
    - grazing_weight * grazing`` (``mu`` taken as 0
    where the right side is not positive). ``overlap`` is the area of wall both footprints
    hold over the smaller footprint's area, ``view_angle`` the angle whose cosine is the
    area-weighted mean, over that shared wall, of the cosine between the two viewing rays, and
    ``ln_range_ratio`` the area-weighted mean of ``|ln(range_a / range_b)|``.

    ``ln_tilt`` is the log *transition tilt* between the two images' mean views of the wall
    they share (the area-weighted means of the views' cosines to the wall's normal and of the
    cross term; :func:`planner.recon.pairs.log_transition_tilt`; Morel and Yu's ASIFT: the
    largest stretch of the affine map from one image of a plane to the other; 1 for views
    alike however far apart in angle, large where one view is grazing). It is what makes a wall seen obliquely fail to match at a view-angle
    difference that matches a wall seen square on: feature descriptors tolerate a transition
    tilt of about 2 to 2.5. ``incidence`` is the area-weighted mean over the shared wall of the
    smaller of the two images' cosines of the sun's incidence (floored at
    :data:`MIN_INCIDENCE_COSINE`): a grazing sun leaves little texture to match.
    ``grazing`` is the area-weighted mean over the shared wall of ``-ln`` of the smaller of the
    two views' cosines to the wall's normal (floored at
    :data:`MIN_VIEW_COSINE`): how obliquely the more grazing of the two
    images sees it. The transition tilt prices how differently two images see a wall, not how
    obliquely both do, and a wall foreshortened in either image keeps fewer features to match.
    Where joins are decided (pairs expected to give 30-300 inliers) the pairs that verified
    nothing on Indian Tunnel had a median smaller view cosine of 0.57 against 0.78
    (docs/results/objective.md). Files written before the term read with weight 0, the rule
    they were fitted as.

    A pair expected to give fewer than ``min_pair_inliers`` is no edge at all: the structure
    from motion drops a pair verified with fewer inliers than that (COLMAP's
    ``TwoViewGeometryOptions.min_num_inliers`` and the mapper's ``min_num_matches``, both 15 in
    the loop), so many weak pairs never add up to a join. It is the loop's setting, not fitted.

    Models: two groups of images join one model when the expected matches between them sum
    to at least ``join_inliers``; the models are the finest partition of the images in which
    no two groups are joined that way (:func:`planner.recon.graph.join_groups`). Structure
    from motion registers an image by enough matches to the model grown so far, from any of
    its images: one weak pair is not enough, many moderate ones are (fitted to COLMAP's own
    two-view inliers, docs/results/objective.md).
    """

    intercept: float
    overlap_weight: float
    min_overlap: float
    view_angle_scale_deg: float
    range_ratio_scale: float
    sun_azimuth_scale_deg: float
    sun_elevation_scale_deg: float
    tilt_scale: float
    incidence_weight: float
    min_pair_inliers: float
    join_inliers: float
    grazing_weight: float = 0.0

    def __post_init__(self) -> None:
        _finite("MatchParams", intercept=self.intercept, overlap_weight=self.overlap_weight,
                incidence_weight=self.incidence_weight, grazing_weight=self.grazing_weight)
        _positive("MatchParams", view_angle_scale_deg=self.view_angle_scale_deg,
                  range_ratio_scale=self.range_ratio_scale,
                  sun_azimuth_scale_deg=self.sun_azimuth_scale_deg,
                  sun_elevation_scale_deg=self.sun_elevation_scale_deg,
                  tilt_scale=self.tilt_scale, join_inliers=self.join_inliers)
        if self.overlap_weight < 0:
            raise ValueError("MatchParams.overlap_weight must be >= 0 (more shared wall never "
                             f"matches worse), got {self.overlap_weight}")
        _finite("MatchParams", min_pair_inliers=self.min_pair_inliers)
        if self.min_pair_inliers < 0:
            raise ValueError("MatchParams.min_pair_inliers must be >= 0, got "
                             f"{self.min_pair_inliers}")
        if self.incidence_weight < 0:
            raise ValueError("MatchParams.incidence_weight must be >= 0 (a higher sun never "
                             f"matches worse), got {self.incidence_weight}")
        if self.grazing_weight < 0:
            raise ValueError("MatchParams.grazing_weight must be >= 0 (a wall seen more "
                             f"obliquely never matches better), got {self.grazing_weight}")
        if not 0 < self.min_overlap < 1:
            raise ValueError(f"MatchParams.min_overlap must be in (0, 1), got {self.min_overlap}")


@dataclass(frozen=True)
class DenseParams:
    """How likely a patch is reconstructed, from the images of the model that show it.

    Each two images ``i``, ``j`` of the model whose footprints hold patch ``k`` and whose
    rays to it are ``min_angle_deg`` to ``max_angle_deg`` apart add
    ``pair_rate * quality_ik * quality_jk * light_ij`` to the patch's rate ``lambda_k``, where
    ``quality = cos(view) ** view_exponent * cos(incidence) ** incidence_exponent
    / (1 + (range / half_quality_range_m) ** 2)`` and ``light_ij = exp(-(sun azimuth
    difference / sun_azimuth_scale_deg) ** 2 - (sun elevation difference /
    sun_elevation_scale_deg) ** 2)``. The patch is reconstructed with probability
    ``max_coverage * P(at least support_pairs events of a Poisson(lambda_k))``: the dense
    step keeps a point only where ``support_pairs`` pairs agree.

    At the foot of a wall, a wall patch whose centre is less than ``foot_band_m`` above the
    pit's floor (the lowest floor patch centre of the prior; no floor patch, no foot) is
    reconstructed at most
    ``foot_coverage`` of that: the rubble a prior does not hold (talus, fallen blocks) hides
    part of the true wall there from the rim. (On the six held-out pits of 2026-12-24 the
    patches predicted reconstructed covered 0.28 and 0.49 in their lowest 3 m on the two Mars
    pits whose walls were seen to the floor, 0.96-1.00 higher up: docs/results/objective.md,
    "The foot of the wall".) ``foot_band_m = 0`` leaves every patch to the rule above.
    """

    pair_rate: float
    min_angle_deg: float
    max_angle_deg: float
    view_exponent: float
    incidence_exponent: float
    half_quality_range_m: float
    sun_azimuth_scale_deg: float
    sun_elevation_scale_deg: float
    max_coverage: float
    support_pairs: int
    foot_band_m: float = 0.0
    foot_coverage: float = 1.0

    def __post_init__(self) -> None:
        _finite("DenseParams", foot_band_m=self.foot_band_m, foot_coverage=self.foot_coverage)
        if self.foot_band_m < 0:
            raise ValueError(f"DenseParams.foot_band_m must be >= 0, got {self.foot_band_m}")
        if not 0 < self.foot_coverage <= 1:
            raise ValueError(f"DenseParams.foot_coverage must be in (0, 1], got "
                             f"{self.foot_coverage}")
        _positive("DenseParams", pair_rate=self.pair_rate,
                  half_quality_range_m=self.half_quality_range_m,
                  sun_azimuth_scale_deg=self.sun_azimuth_scale_deg,
                  sun_elevation_scale_deg=self.sun_elevation_scale_deg)
        _finite("DenseParams", view_exponent=self.view_exponent,
                incidence_exponent=self.incidence_exponent)
        if not 0 <= self.min_angle_deg < self.max_angle_deg <= 180:
            raise ValueError("DenseParams needs 0 <= min_angle_deg < max_angle_deg <= 180, got "
                             f"{self.min_angle_deg} and {self.max_angle_deg}")
        if self.view_exponent < 0 or self.incidence_exponent < 0:
            raise ValueError("DenseParams.view_exponent and incidence_exponent must be >= 0")
        if not 0 < self.max_coverage <= 1:
            raise ValueError(f"DenseParams.max_coverage must be in (0, 1], got {self.max_coverage}")
        if not (isinstance(self.support_pairs, int) and 1 <= self.support_pairs <= 4):
            raise ValueError(f"DenseParams.support_pairs must be an integer 1..4, got "
                             f"{self.support_pairs!r}")


@dataclass(frozen=True)
class ObjectiveParams:
    """What a search maximises besides the prediction.

    ``first_view_weight``: each achievable patch that an image of the main model shows adds
    this share of its area, so that a search has a first step worth taking (one image alone
    reconstructs nothing); it is not part of any predicted coverage. Must be small against 1.

    ``image_cost_share``: each image a plan adds costs this share of the achievable wall's
    area (images are downlinked and processed: one that adds less predicted wall than that is
    not worth taking); the images a mission state already holds cost nothing more. 0 makes
    the objective monotone in the images; not part of any predicted coverage either.
    """

    first_view_weight: float
    image_cost_share: float

    def __post_init__(self) -> None:
        _finite("ObjectiveParams", first_view_weight=self.first_view_weight,
                image_cost_share=self.image_cost_share)
        if not 0 <= self.first_view_weight < 0.5:
            raise ValueError("ObjectiveParams.first_view_weight must be in [0, 0.5), got "
                             f"{self.first_view_weight}")
        if not 0 <= self.image_cost_share < 0.05:
            raise ValueError("ObjectiveParams.image_cost_share must be in [0, 0.05), got "
                             f"{self.image_cost_share}")


@dataclass(frozen=True)
class ReconParams:
    """Every parameter of the predictor (see the module docstring)."""

    match: MatchParams
    dense: DenseParams
    objective: ObjectiveParams

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> ReconParams:
        """From the tables of a parsed file; every mistake is a ``ValueError`` naming
        ``source``, the table and the key."""
        tables = {"match": MatchParams, "dense": DenseParams, "objective": ObjectiveParams}
        unknown = sorted(set(data) - set(tables) - {"fit"})
        if unknown:
            raise ValueError(f"{source}: unknown table [{unknown[0]}]; expected [match], "
                             "[dense], [objective] (and optionally [fit])")
        built: dict[str, Any] = {}
        for name, kind in tables.items():
            table = data.get(name)
            if not isinstance(table, Mapping):
                raise ValueError(f"{source}: missing table [{name}]")
            keys = {f.name: f.type for f in fields(kind)}
            # keys added later with a default that changes nothing (DenseParams.foot_band_m):
            # a file written before them still reads as it was fitted
            optional = {f.name for f in fields(kind) if f.default is not MISSING}
            extra = sorted(set(table) - set(keys))
            if extra:
                raise ValueError(f"{source} [{name}]: unknown key {extra[0]!r}; expected "
                                 f"{', '.join(keys)}")
            missing = [k for k in keys if k not in table and k not in optional]
            if missing:
                raise ValueError(f"{source} [{name}]: missing key {missing[0]!r}; a file "
                                 f"holds every one of {', '.join(keys)} (one written before a "
                                 "key was added is refitted by skylight calibrate)")
            kw: dict[str, Any] = {}
            for key, hint in keys.items():
                if key not in table:
                    continue
                v = table[key]
                if hint == "int":
                    if not isinstance(v, int) or isinstance(v, bool):
                        raise ValueError(f"{source} [{name}] {key}: expected an integer, got {v!r}")
                elif not isinstance(v, int | float) or isinstance(v, bool):
                    raise ValueError(f"{source} [{name}] {key}: expected a number, got {v!r}")
                kw[key] = v if hint == "int" else float(v)
            try:
                built[name] = kind(**kw)
            except ValueError as exc:
                raise ValueError(f"{source} [{name}]: {exc}") from None
        return cls(**built)

    @classmethod
    def from_file(cls, path: str | Path) -> ReconParams:
        """Read a file of the module docstring's shape."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ValueError(f"{path}: cannot read the predictor's parameters: "
                             f"{exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_dict(data, str(path))

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The three tables, as a file holds them."""
        return {"match": asdict(self.match), "dense": asdict(self.dense),
                "objective": asdict(self.objective)}


def to_toml(tables: Mapping[str, Mapping[str, Any]], header: str = "") -> str:
    """Tables of numbers and strings as TOML text (what ``skylight calibrate`` writes)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"]
        for key, v in table.items():
            if isinstance(v, bool):
                text = "true" if v else "false"
            elif isinstance(v, int):
                text = str(v)
            elif isinstance(v, float):
                text = repr(v) if math.isfinite(v) else ('"nan"' if math.isnan(v) else '"inf"')
            elif isinstance(v, str):
                text = '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
            elif isinstance(v, list | tuple):
                text = "[" + ", ".join(repr(float(x)) if isinstance(x, float) else repr(x)
                                       for x in v) + "]"
            else:
                raise ValueError(f"to_toml: {name}.{key} has an unsupported value {v!r}")
            lines.append(f"{key} = {text}")
    return "\n".join(lines).lstrip("\n") + "\n"
