"""Procedural pits nobody tuned on: a seed becomes a complete scenario (prior, truth, time, rover).

The built-in scenarios are the pits the planners, the loop and their parameters were developed
on; a predictor or a solver judged only on them is judged on its training set. A generated pit
is drawn from ranges a planetary mapping team would expect of lunar and Martian collapse pits
and skylights (about 50-180 m across, 0.3-1.2 times as deep as wide; funnels, overhanging
lips of a few metres to about 12 m, ramps or none; latitudes where a rover would go), so that
the same code faces shapes, depths, latitudes and light it has not seen.

:func:`generate_scenario` returns plain scenario data (the layout of a scenario TOML file: the
tables ``prior``, ``mission``, ``sun``, ``rover``, ``sites``, ``traverse``, ``camera``,
``patches``, ``thresholds``, ``scores`` and a seeded ``[truth]`` of ``kind = "perturbed"``),
which ``schemas.scenario`` validates and ``services`` writes; nothing here knows the file
format. The same ``(seed, params)`` always gives the same scenario.

Time: the mission is one lunar daylight (sunrise to sunset) in ``moon_divisions`` divisions, or
``mars_sols`` Martian sols from a sunrise in divisions of about ``mars_division_h`` hours (so
night falls between divisions). With the analytic sun (the default) sunrise is a quarter day
before the noon; with ``sun_model = "spice"`` the first sunrise after ``epoch_utc`` is found on
the real ephemeris (:class:`planner.sun.SpiceSun`), sampled every ``1/720`` day.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np

from planner.sun import DAY_LENGTH_S

#: Bodies a pit may be generated on.
BODIES = ("moon", "mars")


@dataclass(frozen=True)
class PitGeneratorParams:
    """The ranges pits are drawn from (each a ``(low, high)`` pair, uniform unless said).

    Parameters
    ----------
    mars_share : float
        Share of pits on Mars (the rest on the Moon).
    semi_major_m : (float, float)
        Half the long axis of the shaft, metres.
    aspect : (float, float)
        Short over long axis.
    depth_over_width : (float, float)
        Depth over the long axis (2 * semi_major_m).
    max_depth_m : float
        Depth cap, metres (a deeper shaft is cut to this).
    funnel_share, overhang_share, ramp_share : float
        Shares of pits with a funnel, an overhanging lip, a ramp (no ramp under an overhang
        all round: a ramp needs a wall to run down).
    funnel_width_m, funnel_depth_m : (float, float)
    overhang_m, overhang_thickness_m : (float, float)
        How far the lip juts in and how thick it is, metres.
    overhang_all_round_share : float
        Of the overhung pits, the share overhung all round (else one to three sectors).
    ramp_width_m : (float, float)
    roughness_m : (float, float)
        RMS wall roughness of the truth, metres.
    moon_latitude_deg, mars_latitude_deg : (float, float)
        Absolute latitude, degrees (the hemisphere is drawn too).
    moon_divisions : (int, int)
        Divisions of the one lunar daylight.
    mars_sols : (int, int)
    mars_division_h : (float, float)
    sun_model : str
        "analytic" or "spice".
    epoch_utc : str
        The mission starts at the first sunrise after this (spice) or on this day (analytic),
        plus a seeded offset of up to ``epoch_spread_days``.
    epoch_spread_days : float
    """

    mars_share: float = 0.4
    semi_major_m: tuple[float, float] = (28.0, 75.0)
    aspect: tuple[float, float] = (0.7, 1.0)
    depth_over_width: tuple[float, float] = (0.3, 0.9)
    max_depth_m: float = 120.0
    funnel_share: float = 0.4
    funnel_width_m: tuple[float, float] = (6.0, 18.0)
    funnel_depth_m: tuple[float, float] = (5.0, 15.0)
    overhang_share: float = 0.5
    overhang_m: tuple[float, float] = (2.0, 10.0)
    overhang_thickness_m: tuple[float, float] = (2.0, 5.0)
    overhang_all_round_share: float = 0.3
    ramp_share: float = 0.3
    ramp_width_m: tuple[float, float] = (12.0, 22.0)
    roughness_m: tuple[float, float] = (0.2, 1.0)
    moon_latitude_deg: tuple[float, float] = (0.0, 60.0)
    mars_latitude_deg: tuple[float, float] = (0.0, 35.0)
    moon_divisions: tuple[int, int] = (14, 24)
    mars_sols: tuple[int, int] = (1, 3)
    mars_division_h: tuple[float, float] = (1.8, 2.6)
    sun_model: str = "analytic"
    epoch_utc: str = "2026-01-01T00:00:00Z"
    epoch_spread_days: float = 300.0

    def __post_init__(self) -> None:
        for name in ("mars_share", "funnel_share", "overhang_share", "ramp_share",
                     "overhang_all_round_share"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"PitGeneratorParams.{name} must be in [0, 1], got {v}")
        for name in ("semi_major_m", "aspect", "depth_over_width", "funnel_width_m",
                     "funnel_depth_m", "overhang_m", "overhang_thickness_m", "ramp_width_m",
                     "roughness_m", "moon_latitude_deg", "mars_latitude_deg", "moon_divisions",
                     "mars_sols", "mars_division_h"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ValueError(f"PitGeneratorParams.{name} must be 0 <= low <= high, got "
                                 f"{getattr(self, name)}")
        if self.semi_major_m[0] < 10.0:
            raise ValueError(f"PitGeneratorParams.semi_major_m must start at 10 m or more, got "
                             f"{self.semi_major_m}")
        if not 0.3 <= self.aspect[0]:
            raise ValueError(f"PitGeneratorParams.aspect must be within [0.3, 1], got {self.aspect}")
        if self.aspect[1] > 1.0:
            raise ValueError(f"PitGeneratorParams.aspect must be within [0.3, 1], got {self.aspect}")
        if self.depth_over_width[0] <= 0 or self.max_depth_m <= 5.0:
            raise ValueError("PitGeneratorParams: depth_over_width > 0 and max_depth_m > 5 m")
        if self.moon_latitude_deg[1] > 80.0 or self.mars_latitude_deg[1] > 80.0:
            raise ValueError("PitGeneratorParams: latitudes within 80 degrees of the equator "
                             "(nearer the poles the sun barely rises over a pit's rim)")
        if self.moon_divisions[0] < 2 or self.mars_sols[0] < 1 or self.mars_division_h[0] < 0.5:
            raise ValueError("PitGeneratorParams: moon_divisions >= 2, mars_sols >= 1, "
                             "mars_division_h >= 0.5")
        if self.sun_model not in ("analytic", "spice"):
            raise ValueError(f"PitGeneratorParams.sun_model must be 'analytic' or 'spice', got "
                             f"{self.sun_model!r}")
        _parse_utc(self.epoch_utc, "PitGeneratorParams.epoch_utc")
        if not self.epoch_spread_days >= 0:
            raise ValueError("PitGeneratorParams.epoch_spread_days must be >= 0")


def _parse_utc(text: str, where: str) -> datetime:
    try:
        t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"{where}: expected a UTC time like 2026-01-01T00:00:00Z, got "
                         f"{text!r}") from None
    if t.tzinfo is None:
        raise ValueError(f"{where}: expected a time with its zone (Z), got {text!r}")
    return t.astimezone(UTC)


def _iso(t: datetime) -> str:
    return t.astimezone(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _u(rng: np.random.Generator, r: tuple[float, float], nd: int = 1) -> float:
    return round(float(rng.uniform(r[0], r[1])), nd)


def first_sunrise_utc(body: str, latitude_deg: float, longitude_deg: float,
                      after_utc: datetime) -> datetime:
    """The first sunrise (sun centre above the horizon) after ``after_utc`` on the ephemeris."""
    from planner.sun import SpiceSun, sun_elevation_deg

    day = DAY_LENGTH_S[body]
    sun = SpiceSun(body, latitude_deg, longitude_deg, _iso(after_utc))
    t = np.arange(0.0, 1.5 * day, day / 720.0)
    up = sun_elevation_deg(sun.directions_in_site(t)) > 0.0
    rise = np.flatnonzero(~up[:-1] & up[1:])
    if rise.size == 0:
        raise ValueError(f"no sunrise within 1.5 days of {_iso(after_utc)} at latitude "
                         f"{latitude_deg} on {body}")
    return after_utc + timedelta(seconds=float(t[rise[0] + 1]))


def _mission(rng: np.random.Generator, body: str, lat: float, lon: float,
             params: PitGeneratorParams) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``[mission]`` and ``[sun]`` tables: one lunar daylight, or Martian sols."""
    day = DAY_LENGTH_S[body]
    epoch = _parse_utc(params.epoch_utc, "epoch_utc") + timedelta(
        days=float(rng.uniform(0.0, params.epoch_spread_days)))
    epoch = epoch.replace(minute=0, second=0, microsecond=0)
    if params.sun_model == "spice":
        sunrise = first_sunrise_utc(body, lat, lon, epoch)
        sun: dict[str, Any] = {"model": "spice"}
    else:
        sunrise = epoch
        sun = {"model": "analytic", "noon_utc": _iso(epoch + timedelta(seconds=day / 4.0))}
    if body == "moon":
        n_div = int(rng.integers(params.moon_divisions[0], params.moon_divisions[1] + 1))
        # from a little before sunrise to a little after sunset: one daylight
        start = sunrise - timedelta(hours=1)
        end = sunrise + timedelta(seconds=day / 2.0) + timedelta(hours=1)
        return {"start_utc": _iso(start), "end_utc": _iso(end), "n_divisions": n_div}, sun
    sols = int(rng.integers(params.mars_sols[0], params.mars_sols[1] + 1))
    div_s = round(_u(rng, params.mars_division_h, 2) * 3600.0)
    n_div = max(2, int(sols * day // div_s))
    start = sunrise - timedelta(minutes=10)
    return {"start_utc": _iso(start), "end_utc": _iso(start + timedelta(seconds=n_div * div_s)),
            "n_divisions": n_div}, sun


def generate_scenario(seed: int, params: PitGeneratorParams | None = None) -> dict[str, Any]:
    """A complete scenario (plain data, the scenario file's layout) for ``seed``.

    See the module docstring. The name is ``gen<seed>_<body>``; the description lists the
    shape drawn, so a table of runs says what each pit was.
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    params = params or PitGeneratorParams()
    rng = np.random.default_rng([20, seed])
    body = "mars" if rng.random() < params.mars_share else "moon"
    lat_range = params.mars_latitude_deg if body == "mars" else params.moon_latitude_deg
    lat = _u(rng, lat_range, 2) * (1 if rng.random() < 0.5 else -1)
    lon = _u(rng, (0.0, 360.0), 2)

    a = _u(rng, params.semi_major_m)
    b = round(max(0.3, min(1.0, _u(rng, params.aspect, 3))) * a, 1)
    depth = round(min(params.max_depth_m, 2 * a * _u(rng, params.depth_over_width, 3)), 1)
    depth = max(depth, 8.0)
    prior: dict[str, Any] = {"kind": "parametric", "semi_major_m": a, "semi_minor_m": b,
                             "depth_m": depth, "azimuth_deg": _u(rng, (0.0, 180.0)),
                             "floor": True}
    shape = [f"{2 * a:.0f} x {2 * b:.0f} m shaft, {depth:.0f} m deep"]
    if rng.random() < params.funnel_share:
        fw, fd = _u(rng, params.funnel_width_m), _u(rng, params.funnel_depth_m)
        fd = round(min(fd, 0.4 * depth), 1)
        prior.update(funnel_width_m=fw, funnel_depth_m=fd)
        shape.append(f"funnel {fw:.0f} m wide, {fd:.0f} m deep")
    all_round = False
    lip_m = 0.0
    if rng.random() < params.overhang_share:
        lip_m = min(_u(rng, params.overhang_m), 0.25 * b)
        thick = min(_u(rng, params.overhang_thickness_m), 0.3 * depth)
        all_round = bool(rng.random() < params.overhang_all_round_share)
        sectors: list[float] = [] if all_round else sorted(
            round(float(x), 1) for x in rng.choice(np.arange(0.0, 360.0, 45.0),
                                                   size=int(rng.integers(1, 4)), replace=False))
        prior.update(overhang_m=round(lip_m, 1), overhang_thickness_m=round(thick, 1),
                     overhang_azimuths_deg=sectors)
        shape.append(f"{lip_m:.0f} m overhang " + ("all round" if all_round else
                                                   "at " + "/".join(f"{s:.0f}" for s in sectors)))
    if not all_round and rng.random() < params.ramp_share:
        prior.update(ramp_azimuth_deg=_u(rng, (0.0, 360.0)),
                     ramp_width_m=_u(rng, params.ramp_width_m))
        shape.append("ramp")

    mission, sun = _mission(rng, body, lat, lon, params)
    width = 2 * a
    perimeter = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))
    mars = body == "mars"
    spacing = round(float(np.clip(perimeter / 14.0, 20.0, 35.0)), 1)
    max_range = round(min(400.0, 1.6 * width + depth + 40.0), 0)
    budget = round(float(rng.uniform(0.8, 1.6)) * (perimeter + 2 * math.pi * 12.0), -1)
    scenario: dict[str, Any] = {
        "schema_version": 1,
        "name": f"gen{seed}_{body}",
        "description": (f"Generated pit (seed {seed}), {body}: " + ", ".join(shape)
                        + f"; latitude {lat:.1f}, {mission['n_divisions']} divisions, "
                        + f"{sun['model']} sun."),
        "body": body,
        "latitude_deg": lat,
        "longitude_deg": lon,
        "prior": prior,
        "mission": mission,
        "sun": sun,
        "rover": {"speed_m_per_s": 0.04 if mars else 0.05, "start_site": "R1_01",
                  "max_total_distance_m": float(budget), "min_standoff_m": 3.0},
        "sites": {"kind": "rings", "standoffs_m": [3.5, 12.0], "spacing_m": spacing},
        "traverse": {"neighbour_radius_m": round(spacing + 6.0, 1)},
        "camera": {"fov_h_deg": 40.0, "fov_v_deg": 30.0, "mast_height_m": 2.0 if mars else 1.5,
                   "min_range_m": 10.0, "max_range_m": max_range, "tilt_min_deg": -80.0,
                   "tilt_max_deg": 10.0, "imaging_time_s": 90.0 if mars else 120.0},
        "patches": {"size_m": 5.0, "include_floor": True},
        "thresholds": {"view_h_deg": {"abs_deg": [-60.0, 60.0], "rel_deg": [5.0, 45.0]},
                       "incidence_deg": {"abs_deg": [0.0, 80.0], "rel_deg": [0.0, 25.0]}},
        "scores": {"single": 0.5, "pair_total": 1.0},
        "truth": {"kind": "perturbed", "seed": int(rng.integers(1, 100_000)),
                  "albedo": 0.22 if mars else 0.12,
                  "roughness_m": _u(rng, params.roughness_m, 2),
                  "roughness_scale_m": _u(rng, (3.0, 10.0)),
                  "layer_thickness_m": [3.0, 8.0], "ledge_m": _u(rng, (0.3, 1.5), 2),
                  "talus_height_m": round(min(0.15 * depth, 12.0), 1), "talus_slope_deg": 34.0,
                  "boulders": int(rng.integers(10, 60)), "boulder_radius_m": [0.4, 2.5],
                  "mesh_step_m": 0.8},
    }
    return scenario
