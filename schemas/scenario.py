"""The scenario file: everything ``skylight prepare`` needs to build an OPTWIND instance.

A scenario is a TOML file validated strictly (an unknown key is an error). Paths inside it are
resolved relative to the file. :func:`load_scenario` turns every TOML or validation problem into
one :class:`ScenarioError` whose message reads ``file: field.path: what was expected (got X)``.

Units are in the field names (``_m``, ``_s``, ``_deg``, ``_m_per_s``); times are UTC ISO-8601;
positions are site-frame metres (east, north, up; origin at the pit centre on the surface).
"""

from __future__ import annotations

import json
import math
import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

SCHEMA_VERSION = 1

# ----- sizes refused before any work (estimated from the file, so memory and time cannot run
# out before the error): a few times the largest built-in scenario, far beyond a real campaign
#: Most time divisions of a mission.
MAX_DIVISIONS = 5_000
#: Longest mission span, seconds (a century: every message time must fit
#: ``schemas.messages.MAX_T_S``, and the embedded ephemeris covers 1900-2053).
MAX_SPAN_S = 100 * 365.25 * 86_400
#: Most candidate sites (a ring's estimate included).
MAX_SITES = 2_000
#: Most surface patches (estimated from the prior's wall and floor areas and ``size_m``).
MAX_PATCHES = 100_000
#: Most OPTWIND nodes (divisions x sites).
MAX_NODES = 200_000
#: Deepest nesting of arrays and inline tables in a TOML file (checked before parsing:
#: ``tomllib`` recurses, and a file nested 100,000 deep would exhaust the stack).
MAX_TOML_DEPTH = 64


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""


def _resolve_path(value: Path, info: ValidationInfo) -> Path:
    """Resolve a path relative to the scenario file's folder and require that it exists."""
    base = (info.context or {}).get("base_dir")
    path = Path(value).expanduser()
    if not path.is_absolute() and base is not None:
        path = Path(base) / path
    path = path.resolve()
    if not path.is_file():
        raise ValueError(f"an existing file (got {str(value)!r}, which resolves to {path}, "
                         "and that does not exist)")
    return path


#: A file referenced by the scenario: relative to the scenario file, must exist.
FilePath = Annotated[Path, AfterValidator(_resolve_path)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ----- prior pit models ---------------------------------------------------------------------

class CylinderPriorSpec(_Strict):
    """A vertical-walled circular pit."""

    kind: Literal["cylinder"]
    radius_m: float = Field(gt=0, description="rim radius, metres")
    depth_m: float = Field(gt=0, description="rim to floor, metres")
    floor: bool = True
    surround_radius_m: float = Field(0.0, ge=0, description="surface modelled around the pit, metres; 0 = automatic")


class ParametricPriorSpec(_Strict):
    """An elliptic shaft with an optional funnel, overhang sectors and ramp."""

    kind: Literal["parametric"]
    semi_major_m: float = Field(gt=0)
    semi_minor_m: float = Field(gt=0)
    depth_m: float = Field(gt=0)
    azimuth_deg: float = Field(0.0, description="major axis direction, clockwise from north, degrees")
    funnel_width_m: float = Field(0.0, ge=0, description="extra radius of the funnel at the surface, metres")
    funnel_depth_m: float = Field(0.0, ge=0)
    overhang_m: float = Field(0.0, ge=0, description="how far the lip juts in over the wall, metres")
    overhang_thickness_m: float = Field(0.0, ge=0)
    overhang_azimuths_deg: tuple[float, ...] = Field((), description="centres of overhung wall sectors, degrees; empty = all around")
    ramp_azimuth_deg: float | None = Field(None, description="direction of the ramp's top, clockwise from north, degrees")
    ramp_width_m: float = Field(0.0, ge=0)
    floor: bool = True
    surround_radius_m: float = Field(0.0, ge=0)

    @model_validator(mode="after")
    def _axes(self) -> ParametricPriorSpec:
        if self.semi_minor_m > self.semi_major_m:
            raise ValueError(f"semi_minor_m <= semi_major_m (got {self.semi_minor_m} > {self.semi_major_m})")
        if self.ramp_azimuth_deg is not None and self.ramp_width_m <= 0:
            raise ValueError("ramp_width_m > 0 when ramp_azimuth_deg is given (got 0)")
        return self


class OutlinePriorSpec(_Strict):
    """A rim outline extruded straight down: local metres, or the polygon of a KML file."""

    kind: Literal["outline"]
    outline_xy_m: tuple[tuple[float, float], ...] | None = Field(None, description="rim polygon, site-frame metres")
    kml: FilePath | None = Field(None, description="KML file with the rim polygon (lat/lon degrees)")
    depth_m: float = Field(gt=0)
    floor: bool = True
    surround_radius_m: float = Field(0.0, ge=0)

    @model_validator(mode="after")
    def _one_source(self) -> OutlinePriorSpec:
        if (self.outline_xy_m is None) == (self.kml is None):
            raise ValueError("exactly one of outline_xy_m or kml")
        if self.outline_xy_m is not None and len(self.outline_xy_m) < 3:
            raise ValueError(f"outline_xy_m with at least 3 points (got {len(self.outline_xy_m)})")
        return self


class MeshPriorSpec(_Strict):
    """A mesh file (PLY, OBJ, STL, GLB) already in the site frame after scale and offset."""

    kind: Literal["mesh"]
    file: FilePath
    scale: float = Field(1.0, gt=0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


class DemPriorSpec(_Strict):
    """A GeoTIFF heightfield."""

    kind: Literal["dem"]
    file: FilePath
    centre_xy_m: tuple[float, float] | None = Field(None, description="pit centre in DEM metres from its upper-left corner; default the lowest point")


PriorSpec = Annotated[
    CylinderPriorSpec | ParametricPriorSpec | OutlinePriorSpec | MeshPriorSpec | DemPriorSpec,
    Field(discriminator="kind"),
]


# ----- time, sun, rover ---------------------------------------------------------------------

def _utc(value: datetime) -> datetime:
    if value.tzinfo is None:
        raise ValueError(f"a UTC time with its zone, e.g. 2025-01-01T00:00:00Z (got {value.isoformat()} without one)")
    return value.astimezone(UTC)


UtcTime = Annotated[datetime, AfterValidator(_utc)]


class MissionSpec(_Strict):
    """The time span and its divisions: give exactly one of ``n_divisions`` or ``division_length_s``."""

    start_utc: UtcTime
    end_utc: UtcTime
    n_divisions: int | None = Field(None, gt=0, le=MAX_DIVISIONS,
                                    description="number of equal time divisions")
    division_length_s: float | None = Field(None, gt=0, description="length of one division, seconds")

    @model_validator(mode="after")
    def _span(self) -> MissionSpec:
        if self.end_utc <= self.start_utc:
            raise ValueError(f"end_utc after start_utc (got {self.end_utc.isoformat()} <= {self.start_utc.isoformat()})")
        if (self.n_divisions is None) == (self.division_length_s is None):
            raise ValueError("exactly one of n_divisions or division_length_s")
        if self.span_s > MAX_SPAN_S:
            raise ValueError(f"a mission of at most 100 years (got {self.span_s / 3.15576e7:.4g} "
                             "years from start_utc to end_utc)")
        if self.division_length_s is not None and \
                self.span_s / self.division_length_s > MAX_DIVISIONS:
            raise ValueError(
                f"at most {MAX_DIVISIONS} divisions (got {self.span_s:.0f} s in divisions of "
                f"{self.division_length_s:g} s, {self.span_s / self.division_length_s:.3g} of "
                "them; use longer divisions or a shorter span)")
        return self

    @property
    def span_s(self) -> float:
        return (self.end_utc - self.start_utc).total_seconds()

    @property
    def divisions(self) -> tuple[int, float]:
        """(number of divisions, division length in seconds); a partial last division is dropped."""
        if self.n_divisions is not None:
            return self.n_divisions, self.span_s / self.n_divisions
        assert self.division_length_s is not None
        return max(1, int(math.floor(self.span_s / self.division_length_s + 1e-9))), self.division_length_s


class SunSpec(_Strict):
    model: Literal["analytic", "spice"] = "analytic"
    meta_kernel: FilePath | None = Field(None, description="a user SPICE meta-kernel replacing the embedded kernels")
    noon_utc: UtcTime | None = Field(None, description="analytic model: a local noon; default the middle of the mission")
    lighting_rule: Literal["centre", "whole", "clipped"] = Field(
        "clipped", description="when a view counts as lit: 'centre' = the sun at the division's "
        "centre only; 'whole' = at every sample of the division; 'clipped' = each node's window "
        "is clipped to where its views are lit at every sample (planner.image_time)")
    lighting_step_deg: float = Field(1.0, gt=0, description="largest sun motion between two "
                                     "lighting samples, degrees")
    lighting_keep_share: float = Field(1.0, gt=0, le=1, description="'clipped': the longest "
                                       "window keeping this share of the most views")

    @model_validator(mode="after")
    def _kernel_only_for_spice(self) -> SunSpec:
        if self.meta_kernel is not None and self.model != "spice":
            raise ValueError("meta_kernel only with model = 'spice'")
        return self


class RoverSpec(_Strict):
    speed_m_per_s: float = Field(0.05, gt=0, description="driving speed, metres per second")
    start_site: str = Field(description="name of the site where the rover is at the mission start")
    max_distance_per_division_m: float = Field(math.inf, gt=0, description="metres driven within one division at most; inf = no cap")
    max_total_distance_m: float = Field(math.inf, gt=0, description="metres driven in the whole mission at most; inf = no cap")
    min_standoff_m: float = Field(2.0, ge=0, description="closest approach to the rim, metres")
    # what the rover can drive on the pit's own surface: read only with [sites] interior = true
    # (rim sites and their straight legs never use them); unset = planner.drive's defaults
    max_slope_up_deg: float | None = Field(None, gt=0, lt=90, description="steepest climb on a leg to or from an interior site, degrees (default 20)")
    max_slope_down_deg: float | None = Field(None, gt=0, lt=90, description="steepest descent on such a leg, degrees (default 25)")
    max_step_m: float | None = Field(None, ge=0, description="ledge height the rover tolerates beside its path, metres (default 0.3)")
    edge_clearance_m: float | None = Field(None, ge=0, description="no drop the rover could not descend within this of an interior site or its legs, metres (default 3)")


# ----- sites and traverse -------------------------------------------------------------------

class _InteriorSitesFields(_Strict):
    """Sites inside the rim where the rover can drive (planner.drive), added to any kind."""

    interior: bool = Field(False, description="also sites on a grid inside the rim outline where the rover can stand and drive (a ramp, a terrace, the floor); false = rim sites only")
    interior_spacing_m: float = Field(10.0, gt=0, description="grid spacing of the interior sites, metres")


class RingSitesSpec(_InteriorSitesFields):
    """Rings of sites around the rim at given standoffs (metres outside the rim outline)."""

    kind: Literal["rings"]
    standoffs_m: tuple[float, ...] = Field(description="distance of each ring outside the rim, metres")
    spacing_m: float = Field(gt=0, description="distance between neighbouring sites on a ring, metres")

    @field_validator("standoffs_m")
    @classmethod
    def _positive(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v or min(v) <= 0:
            raise ValueError(f"at least one standoff, each > 0 metres (got {list(v)})")
        return v


class NamedSite(_Strict):
    name: str = Field(min_length=1)
    x_m: float = Field(description="east, site-frame metres")
    y_m: float = Field(description="north, site-frame metres")


class ListSitesSpec(_InteriorSitesFields):
    kind: Literal["list"]
    sites: tuple[NamedSite, ...] = Field(min_length=1)

    @field_validator("sites")
    @classmethod
    def _unique(cls, v: tuple[NamedSite, ...]) -> tuple[NamedSite, ...]:
        names = [s.name for s in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"unique site names (got duplicates {dup})")
        return v


class KmlSitesSpec(_InteriorSitesFields):
    """Sites from the point placemarks of a KML file (names from the placemarks)."""

    kind: Literal["kml"]
    file: FilePath
    extra: tuple[NamedSite, ...] = Field((), description="more named sites in site-frame metres, e.g. to link the sides round the pit's ends")


SitesSpec = Annotated[RingSitesSpec | ListSitesSpec | KmlSitesSpec, Field(discriminator="kind")]


class TraverseSpec(_Strict):
    """Traverse graph: all pairs within ``neighbour_radius_m`` and/or explicit ``edges`` (site names)."""

    neighbour_radius_m: float | None = Field(None, gt=0, description="connect sites closer than this, metres")
    edges: tuple[tuple[str, str], ...] | None = Field(None, description="explicit edges as pairs of site names")
    edge_lengths_m: tuple[float, ...] | None = Field(None, description="drivable length of each explicit edge, metres; default the straight line")
    pit_clearance_m: float = Field(0.0, ge=0, description="no edge comes closer to the rim than this, metres")

    @model_validator(mode="after")
    def _some(self) -> TraverseSpec:
        if self.neighbour_radius_m is None and not self.edges:
            raise ValueError("neighbour_radius_m or edges (or both)")
        if self.edge_lengths_m is not None and len(self.edge_lengths_m) != len(self.edges or ()):
            raise ValueError(f"one edge_lengths_m per edge (got {len(self.edge_lengths_m)} for {len(self.edges or ())} edges)")
        return self


# ----- camera, patches, constraints ---------------------------------------------------------

class CameraSpec(_Strict):
    fov_h_deg: float = Field(40.0, gt=0, lt=180, description="horizontal field of view, degrees")
    fov_v_deg: float = Field(30.0, gt=0, lt=180, description="vertical field of view, degrees")
    mast_height_m: float = Field(1.5, ge=0, description="camera height above the ground point, metres")
    min_range_m: float = Field(5.0, gt=0, description="closest usable range, metres")
    max_range_m: float = Field(300.0, gt=0, description="farthest usable range, metres")
    pan_min_deg: float | None = Field(None, ge=-360, le=360, description="allowed aim azimuth runs clockwise from here, degrees; unset = unlimited")
    pan_max_deg: float | None = Field(None, ge=-360, le=360, description="... to here (may wrap through north)")
    tilt_min_deg: float = Field(-90.0, ge=-90, le=90, description="lowest camera elevation, degrees (negative = down)")
    tilt_max_deg: float = Field(30.0, ge=-90, le=90)
    imaging_time_s: float = Field(60.0, gt=0, description="time to take one image, seconds")
    width_px: int = Field(1024, ge=64, le=8192, description="rendered image width, pixels")
    height_px: int = Field(768, ge=64, le=8192, description="rendered image height, pixels")

    @model_validator(mode="after")
    def _ordered(self) -> CameraSpec:
        if self.max_range_m <= self.min_range_m:
            raise ValueError(f"max_range_m > min_range_m (got {self.max_range_m} <= {self.min_range_m})")
        if (self.pan_min_deg is None) != (self.pan_max_deg is None):
            raise ValueError("both pan_min_deg and pan_max_deg, or neither")
        if self.tilt_max_deg <= self.tilt_min_deg:
            raise ValueError(f"tilt_max_deg > tilt_min_deg (got {self.tilt_max_deg} <= {self.tilt_min_deg})")
        return self

    @property
    def min_footprint_m(self) -> float:
        """The camera footprint at the shortest range, along the narrower FOV axis, metres."""
        fov = math.radians(min(self.fov_h_deg, self.fov_v_deg))
        return 2.0 * self.min_range_m * math.tan(fov / 2.0)


#: A rover id names Zenoh keys (``skylight/<rover>/...``) and files: letters, digits, ``_``, ``-``.
ROVER_ID_PATTERN = r"^[A-Za-z0-9_\-]+$"
#: Most rovers of a team.
MAX_ROVERS = 16


class TeamRoverSpec(_Strict):
    """One rover of a team (a ``[[rovers]]`` entry). Fields left out take the ``[rover]`` table's
    value (speed, distance caps) or the scenario's ``[camera]``."""

    id: str = Field(min_length=1, max_length=32, pattern=ROVER_ID_PATTERN,
                    description="rover id: letters, digits, '_', '-' (it names Zenoh keys)")
    start_site: str = Field(min_length=1, description="name of the site where this rover is at the mission start")
    speed_m_per_s: float | None = Field(None, gt=0, description="driving speed, metres per second; unset = rover.speed_m_per_s")
    max_distance_per_division_m: float | None = Field(None, gt=0, description="metres driven within one division at most; inf = no cap; unset = the [rover] value")
    max_total_distance_m: float | None = Field(None, gt=0, description="metres driven in the whole mission at most; inf = no cap; unset = the [rover] value")
    camera: CameraSpec | None = Field(None, description="this rover's camera where it differs from [camera] (the whole table)")


class TeamSpec(_Strict):
    """Rules of a team of rovers (``[team]``)."""

    keep_out_m: float = Field(10.0, ge=0, description="no two rovers at sites closer than this (horizontal metres) in one time division; one site is always too close")


class PatchSpec(_Strict):
    size_m: float = Field(5.0, ge=0.05, description="patch edge length, metres (>= 0.05)")
    include_floor: bool = True
    max_depth_m: float | None = Field(None, gt=0, description="tile the wall only down to this depth, metres")


class RatingLimits(_Strict):
    """Absolute ``[min, max]`` for one view (eq. 10) and relative ``[min, max]`` for a pair (eq. 11), degrees."""

    abs_deg: tuple[float, float]
    rel_deg: tuple[float, float]

    @field_validator("abs_deg", "rel_deg")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[1] < v[0]:
            raise ValueError(f"[min, max] with min <= max (got {list(v)})")
        return v

    @field_validator("rel_deg")
    @classmethod
    def _nonneg(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] < 0:
            raise ValueError(f"relative limits >= 0 degrees (got {list(v)})")
        return v


class ThresholdSpec(_Strict):
    view_h_deg: RatingLimits = RatingLimits(abs_deg=(-60.0, 60.0), rel_deg=(5.0, 45.0))
    incidence_deg: RatingLimits = RatingLimits(abs_deg=(0.0, 75.0), rel_deg=(0.0, 20.0))
    view_v_deg: RatingLimits | None = None


class FullViewSetSpec(_Strict):
    """The full view set, the source's baseline (``skylight model --references fullview``):
    stations along the rim, at each every pan from the left-most to the right-most view of
    wall, every tilt at each pan."""

    station_spacing_m: float = Field(gt=0, le=10_000, description="distance between two stations along the rim ring, metres")
    stations: tuple[str, ...] = Field((), max_length=MAX_SITES, description="site names to use as the stations, in order (a published layout); none = evenly spaced along the rim ring")
    pan_step_deg: float | None = Field(None, gt=0, le=180, description="largest step between two pans, degrees; unset = half the horizontal field of view")
    tilts_deg: tuple[float, ...] = Field((0.0, -22.5, -45.0), min_length=1, max_length=16, description="tilts taken at every pan, degrees (negative = down)")

    @field_validator("tilts_deg")
    @classmethod
    def _tilts(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        bad = [t for t in v if not -90 <= t <= 90]
        if bad:
            raise ValueError(f"tilts in [-90, 90] degrees (got {bad})")
        return v


class ScoreSpec(_Strict):
    single: float = Field(0.5, ge=0, description="score of a patch's first qualifying view")
    pair_total: float = Field(1.0, ge=0, description="total score of a patch with a stereo pair (>= single)")
    label_weights: dict[Literal["wall", "floor", "ramp"], float] = Field(
        default_factory=dict, description="multiplies both scores of patches with that label")

    @model_validator(mode="after")
    def _order(self) -> ScoreSpec:
        if self.pair_total < self.single:
            raise ValueError(f"pair_total >= single (got {self.pair_total} < {self.single})")
        bad = {k: w for k, w in self.label_weights.items() if w < 0}
        if bad:
            raise ValueError(f"label weights >= 0 (got {bad})")
        return self


# ----- the data budget ----------------------------------------------------------------------

#: Most downlink windows of a scenario.
MAX_DOWNLINK_WINDOWS = 10_000


class DownlinkWindowSpec(_Strict):
    """One downlink window (a ``[[data.downlink]]`` entry): the link is up from ``start_utc``
    to ``end_utc`` at ``rate_bps``, direct to Earth or through a relay orbiter."""

    start_utc: UtcTime
    end_utc: UtcTime
    rate_bps: float = Field(gt=0, le=1e12, description="link rate, bits per second")
    via: Literal["earth", "relay"] = Field("earth", description="direct to Earth, or a relay orbiter")

    @model_validator(mode="after")
    def _span(self) -> DownlinkWindowSpec:
        if self.end_utc <= self.start_utc:
            raise ValueError(f"end_utc after start_utc (got {self.end_utc.isoformat()} <= "
                             f"{self.start_utc.isoformat()})")
        return self


class DataSpec(_Strict):
    """The data budget: each image's size, the rover's storage, the downlink windows.

    An image's size is ``image_size_B`` when given, else the camera's
    ``width_px * height_px * bits_per_pixel / 8 / compression_ratio``. No ``[data]`` table: no
    data budget at all.
    """

    image_size_B: float | None = Field(None, gt=0, le=1e12, description="bytes stored per image; unset = from the camera's pixels, bits_per_pixel and compression_ratio")
    bits_per_pixel: float = Field(12.0, gt=0, le=64, description="bits per pixel before compression")
    compression_ratio: float = Field(1.0, ge=1, le=1000, description="raw size / stored size (1 = uncompressed)")
    storage_B: float = Field(gt=0, le=1e15, description="onboard storage for images, bytes")
    encoding: Literal["png", "jpeg"] = Field("png", description="how the rover encodes the images it stores and sends (the model loop writes them so): png = lossless, jpeg = lossy at jpeg_quality")
    jpeg_quality: int = Field(90, ge=1, le=95, description="encoding = 'jpeg': the JPEG quality, 1-95")
    far_side: bool = Field(False, description="no line of sight to Earth: relay windows only")
    downlink: tuple[DownlinkWindowSpec, ...] = Field((), max_length=MAX_DOWNLINK_WINDOWS, description="the windows, in time order, not overlapping")

    @model_validator(mode="after")
    def _windows(self) -> DataSpec:
        for i in range(1, len(self.downlink)):
            a, b = self.downlink[i - 1], self.downlink[i]
            if b.start_utc < a.end_utc:
                raise ValueError(f"downlink windows in time order, not overlapping (downlink[{i}] "
                                 f"starts at {b.start_utc.isoformat()}, before downlink[{i - 1}] "
                                 f"ends at {a.end_utc.isoformat()}); one radio sends one stream")
        if self.far_side:
            direct = [i for i, w in enumerate(self.downlink) if w.via == "earth"]
            if direct:
                raise ValueError(f"far_side = true has relay windows only (downlink{direct} "
                                 "have via = 'earth')")
        return self


# ----- the true pit (rendering and evaluation only; plans never see it) ---------------------

class _TruthAlbedo(_Strict):
    seed: int = Field(0, ge=0, description="seeds the shape perturbation and the albedo texture")
    albedo: float = Field(0.12, gt=0, lt=1, description="mean normal albedo of the surface")
    albedo_contrast: float = Field(0.35, ge=0, lt=1, description="relative spread of the albedo texture")
    albedo_scale_m: float = Field(4.0, gt=0, description="coarsest wavelength of the albedo texture, metres")


class PerturbedTruthSpec(_TruthAlbedo):
    """The prior perturbed at the scales a satellite prior misses (see planner.model.truth)."""

    kind: Literal["perturbed"]
    roughness_m: float = Field(0.5, ge=0.0, le=5.0, description="RMS wall roughness, metres (0.2-2 is typical)")
    roughness_scale_m: float = Field(6.0, gt=0.0, le=50.0, description="coarsest roughness wavelength, metres (1-10 is typical)")
    layer_thickness_m: tuple[float, float] = Field((3.0, 8.0), description="[min, max] bed thickness, metres")
    ledge_m: float = Field(1.0, ge=0.0, le=10.0, description="how far the most resistant bed juts out, metres")
    talus_height_m: float = Field(8.0, ge=0.0, description="height of the scree apron at the wall foot, metres")
    talus_slope_deg: float = Field(34.0, ge=5.0, le=60.0, description="slope of the apron (angle of repose), degrees")
    boulders: int = Field(40, ge=0, le=10000, description="number of boulders on the floor")
    boulder_radius_m: tuple[float, float] = Field((0.4, 2.5), description="[min, max] boulder radius, metres")
    mesh_step_m: float = Field(0.8, ge=0.1, le=10.0, description="longest edge of the truth mesh in the pit, metres")

    @field_validator("layer_thickness_m", "boulder_radius_m")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0 < v[0] <= v[1]:
            raise ValueError(f"[min, max] with 0 < min <= max (got {list(v)})")
        return v


class MeshTruthSpec(_TruthAlbedo):
    """A user's truth mesh (e.g. a LiDAR model), in the site frame after scale and offset."""

    kind: Literal["mesh"]
    file: FilePath
    scale: float = Field(1.0, gt=0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


TruthSpec = Annotated[PerturbedTruthSpec | MeshTruthSpec, Field(discriminator="kind")]


class Scenario(_Strict):
    schema_version: Literal[1] = 1  # SCHEMA_VERSION
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$",
                      description="letters, digits, '_', '.', '-' (it names cache files)")
    description: str = ""
    body: Literal["moon", "mars", "earth"]
    latitude_deg: float = Field(ge=-90, le=90, description="site latitude, planetocentric degrees")
    longitude_deg: float = Field(ge=-360, le=360, description="site longitude, degrees east")
    prior: PriorSpec
    mission: MissionSpec
    sun: SunSpec = Field(default_factory=lambda: SunSpec.model_validate({}))
    rover: RoverSpec
    sites: SitesSpec
    traverse: TraverseSpec
    camera: CameraSpec = Field(default_factory=lambda: CameraSpec.model_validate({}))
    patches: PatchSpec = Field(default_factory=lambda: PatchSpec.model_validate({}))
    thresholds: ThresholdSpec = Field(default_factory=lambda: ThresholdSpec.model_validate({}))
    scores: ScoreSpec = Field(default_factory=lambda: ScoreSpec.model_validate({}))
    truth: TruthSpec | None = Field(None, description="the true pit images are rendered from; none = no rendering")
    rovers: tuple[TeamRoverSpec, ...] = Field((), max_length=MAX_ROVERS, description="a team of rovers ([[rovers]] entries); none = the one rover of [rover]")
    team: TeamSpec | None = Field(None, description="team rules; only with [[rovers]] (default keep_out_m when left out)")
    full_view_set: FullViewSetSpec | None = Field(None, description="the full view set reference; none = no fullview reference")
    data: DataSpec | None = Field(None, description="the data budget (image sizes, storage, downlink windows); none = no data budget")

    @field_validator("rovers")
    @classmethod
    def _distinct_rovers(cls, v: tuple[TeamRoverSpec, ...]) -> tuple[TeamRoverSpec, ...]:
        ids = [r.id for r in v]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"unique rover ids (got duplicates {dup})")
        starts = [r.start_site for r in v]
        dup = sorted({i for i in starts if starts.count(i) > 1})
        if dup:
            raise ValueError(f"one rover per start site (start_site repeats {dup}: two rovers "
                             "at one site at the same time is forbidden)")
        return v

    @model_validator(mode="after")
    def _team(self) -> Scenario:
        if self.team is not None and not self.rovers:
            raise ValueError("[team] only together with [[rovers]] entries")
        return self

    @model_validator(mode="after")
    def _sizes(self) -> Scenario:
        """Refuse what would exhaust memory or time, estimated before any work."""
        rim = _rim_estimate(self.prior)
        n_div = self.mission.divisions[0]
        if rim is not None:
            perimeter_m, area_m2, depth_m = rim
            patches = (perimeter_m * depth_m + area_m2) / self.patches.size_m ** 2
            if patches > MAX_PATCHES:
                raise ValueError(
                    f"at most {MAX_PATCHES} patches (patches.size_m = {self.patches.size_m} m "
                    f"tiles this pit's ~{perimeter_m * depth_m + area_m2:.3g} m2 of wall and "
                    f"floor into ~{patches:.3g}; use a larger size_m)")
        sites: float | None = None
        if isinstance(self.sites, RingSitesSpec) and rim is not None:
            radius_m = rim[0] / (2 * math.pi)
            sites = sum(2 * math.pi * (radius_m + d) / self.sites.spacing_m
                        for d in self.sites.standoffs_m)
            if sites > MAX_SITES:
                raise ValueError(
                    f"at most {MAX_SITES} sites (sites.spacing_m = {self.sites.spacing_m} m "
                    f"gives ~{sites:.3g} on the rings; use a larger spacing_m)")
        elif isinstance(self.sites, ListSitesSpec):
            sites = len(self.sites.sites)
        if self.sites.interior and rim is not None:
            inner = rim[1] / self.sites.interior_spacing_m ** 2
            if inner > MAX_SITES:
                raise ValueError(
                    f"at most {MAX_SITES} sites (sites.interior_spacing_m = "
                    f"{self.sites.interior_spacing_m} m puts ~{inner:.3g} grid points in the "
                    f"pit's ~{rim[1]:.3g} m2; use a larger interior_spacing_m)")
            sites = None if sites is None else sites + inner
        if sites is not None and sites * n_div > MAX_NODES:
            raise ValueError(f"at most {MAX_NODES} nodes (divisions x sites: {n_div} x "
                             f"~{sites:.0f}); use fewer divisions or sites")
        return self

    @model_validator(mode="after")
    def _downlink_in_mission(self) -> Scenario:
        if self.data is None:
            return self
        if self.rovers:
            raise ValueError("[data] with one rover only (a team's storage and downlinks are "
                             "not modelled yet: leave out [data] or the [[rovers]] entries)")
        for i, w in enumerate(self.data.downlink):
            if w.end_utc <= self.mission.start_utc or w.start_utc >= self.mission.end_utc:
                raise ValueError(f"data.downlink[{i}] ({w.start_utc.isoformat()} to "
                                 f"{w.end_utc.isoformat()}) inside the mission "
                                 f"({self.mission.start_utc.isoformat()} to "
                                 f"{self.mission.end_utc.isoformat()})")
        return self

    @model_validator(mode="after")
    def _patch_fits_camera(self) -> Scenario:
        footprint = self.camera.min_footprint_m
        if self.patches.size_m >= footprint:
            raise ValueError(
                f"patches.size_m below the camera footprint at the shortest range "
                f"(2 * camera.min_range_m * tan(min FOV / 2) = {footprint:.3f} m; "
                f"got patches.size_m = {self.patches.size_m} m)")
        return self


def _rim_estimate(prior: Any) -> tuple[float, float, float] | None:
    """(rim perimeter m, floor area m2, depth m) of a prior, or None when only its file knows."""
    if isinstance(prior, CylinderPriorSpec):
        r = prior.radius_m
        return 2 * math.pi * r, math.pi * r * r, prior.depth_m
    if isinstance(prior, ParametricPriorSpec):
        a = prior.semi_major_m + prior.funnel_width_m
        b = prior.semi_minor_m + prior.funnel_width_m
        return 2 * math.pi * math.sqrt((a * a + b * b) / 2), math.pi * a * b, prior.depth_m
    if isinstance(prior, OutlinePriorSpec) and prior.outline_xy_m is not None:
        pts = list(prior.outline_xy_m)
        per = sum(math.dist(p, q) for p, q in zip(pts, pts[1:] + pts[:1], strict=True))
        area = abs(sum(p[0] * q[1] - q[0] * p[1]
                       for p, q in zip(pts, pts[1:] + pts[:1], strict=True))) / 2
        return per, area, prior.depth_m
    return None


#: The fields where ``inf`` means something ("no cap"); anywhere else it is refused.
_INF_ALLOWED = frozenset({"max_distance_per_division_m", "max_total_distance_m"})


def _first_nonfinite(data: Any, loc: str = "") -> tuple[str, float] | None:
    """The dotted path and value of the first NaN (anywhere) or infinity (outside
    :data:`_INF_ALLOWED`) in parsed TOML, or None. NaN is never valid: it passes every
    comparison-free check and surfaces as GEOS errors or "achievable maximum nan"."""
    if isinstance(data, float) and not math.isfinite(data):
        if math.isnan(data) or loc.rsplit(".", 1)[-1] not in _INF_ALLOWED:
            return loc or "(top level)", data
        return None
    items = data.items() if isinstance(data, dict) else \
        enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        found = _first_nonfinite(v, f"{loc}.{k}" if loc else str(k))
        if found:
            return found
    return None


def read_toml_text(path: Path, what: str) -> str:
    """The text of a TOML file, refused with the file named when it is missing, unreadable,
    binary, not UTF-8 or nested deeper than :data:`MAX_TOML_DEPTH` (before parsing).

    Raises
    ------
    ScenarioError
    """
    from schemas.messages import json_depth_exceeds

    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: cannot read: no such {what}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if b"\0" in raw[:65536]:
        raise ScenarioError(f"{path}: a binary file, not a {what} (TOML text)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}), not a {what}") from None
    if json_depth_exceeds(raw, MAX_TOML_DEPTH):
        raise ScenarioError(f"{path}: arrays or inline tables nested deeper than "
                            f"{MAX_TOML_DEPTH} levels; not a {what}")
    return text


#: Tables that are discriminated unions: pydantic puts the ``kind`` in the error path.
_TAGGED = ("prior", "sites", "truth")


def _format_errors(path: Path, exc: ValidationError, data: dict[str, Any]) -> str:
    lines = []
    for err in exc.errors(include_url=False):
        parts = list(err["loc"])
        if len(parts) > 1 and parts[0] in _TAGGED and isinstance(data.get(parts[0]), dict) \
                and parts[1] == data[parts[0]].get("kind"):
            del parts[1]  # "prior.cylinder.radius_m" reads better as "prior.radius_m"
        loc = ".".join(str(p) for p in parts) or "(top level)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = f"unknown key {err['loc'][-1]!r} (not a field of this table)"
        elif msg.startswith("Value error, "):
            msg = "expected " + msg[len("Value error, "):]
        got = err.get("input")
        if err["type"] not in ("missing", "extra_forbidden") and not isinstance(got, dict):
            msg += f" (got {got!r})" if "(got" not in msg else ""
        lines.append(f"{path}: {loc}: {msg}")
    return "\n".join(lines)


def parse_scenario(data: dict[str, Any], path: Path) -> Scenario:
    """Validate an already-parsed TOML table; ``path`` names the file in errors and anchors paths.

    Strict: no coercion (``radius_m = "25"`` and ``floor = "no"`` are refused, not read as 25
    and True); NaN is refused wherever it is. Validated as JSON, whose strict mode still reads
    arrays as tuples, text as paths and TOML datetimes as times.
    """
    bad = _first_nonfinite(data)
    if bad:
        raise ScenarioError(f"{path}: {bad[0]}: expected a finite number, got {bad[1]}")
    try:
        doc = json.dumps(data, default=_toml_value)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{path}: cannot read its values ({exc})") from None
    try:
        return Scenario.model_validate_json(doc, strict=True, context={"base_dir": path.parent})
    except ValidationError as exc:
        raise ScenarioError(_format_errors(path, exc, data)) from None


def _toml_value(v: Any) -> str:
    """TOML dates and times as ISO-8601 text for the JSON validation."""
    if hasattr(v, "isoformat"):
        return v.isoformat()
    raise TypeError(f"unsupported value {v!r}")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ScenarioError` with one clear message."""
    path = Path(path)
    text = read_toml_text(path, "scenario file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: nested too deep to be a scenario file") from None
    return parse_scenario(data, path)


#: Fields that only rendering, evaluation and the model loop's references read: a plan never
#: depends on them, so they are left out of :func:`scenario_dict` and a plan stays valid when
#: the truth, the image size or the full view set changes.
RENDER_ONLY: dict[str, Any] = {"truth": True, "camera": {"width_px", "height_px"},
                               "full_view_set": True}


_INTERIOR_FIELDS = ("interior", "interior_spacing_m")
_DRIVE_FIELDS = ("max_slope_up_deg", "max_slope_down_deg", "max_step_m", "edge_clearance_m")


def scenario_dict(scenario: Scenario) -> dict[str, Any]:
    """The normalised, JSON-able form of what decides the instance (defaults filled in), for
    hashing: every field but the rendering-only ones (:data:`RENDER_ONLY`)."""
    data = scenario.model_dump(mode="json", exclude=RENDER_ONLY)
    # the one-rover instance does not depend on the team tables; leaving them out when unset
    # keeps the hash (and the cache) of every one-rover scenario what it was. The data budget
    # is laid on the cached instance afterwards (services.pipeline.prepare), never cached in it
    for key in ("rovers", "team"):
        if not data.get(key):
            data.pop(key, None)
    data.pop("data", None)
    # likewise the interior-site fields while they are off or unset: rim-only scenarios keep
    # the hash they had before interior sites existed
    if not data["sites"].get("interior"):
        for key in _INTERIOR_FIELDS:
            data["sites"].pop(key, None)
    for key in _DRIVE_FIELDS:
        if data["rover"].get(key) is None:
            data["rover"].pop(key, None)
    for rover in data.get("rovers", ()):
        if rover.get("camera"):
            for name in RENDER_ONLY["camera"]:
                rover["camera"].pop(name, None)
    return data


def truth_files(scenario: Scenario) -> list[Path]:
    """Files the ``[truth]`` table points to (a user's truth mesh)."""
    t = scenario.truth
    return [t.file] if isinstance(t, MeshTruthSpec) else []
