"""Scenario (schemas) -> planner parameter dataclasses: the one place the two meet.

Each function takes a validated :class:`schemas.scenario.Scenario` and returns plain planner
types. A value that pydantic accepted but a planner dataclass refuses (its ``__post_init__``)
becomes a :class:`UserError` naming the scenario file and the section it came from.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.assemble import OptwindParams
from schemas.scenario import (
    CylinderPriorSpec,
    DemPriorSpec,
    MeshPriorSpec,
    OutlinePriorSpec,
    ParametricPriorSpec,
    Scenario,
)
from services.pipeline.errors import UserError

if TYPE_CHECKING:  # trimesh loads with these; a cached prepare never needs it
    from planner import terrain
    from planner.patches import PatchParams

#: Coverage of the embedded de421.bsp (skyfield-data), for a check before SPICE is loaded.
DE421_COVERAGE_UTC = ("1900-01-01T00:00:00Z", "2053-10-09T00:00:00Z")


def utc_iso(t: datetime) -> str:
    """ISO-8601 UTC with a trailing ``Z`` (the form every file and message uses)."""
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%f").rstrip("0").rstrip(".") + "Z"


def _wrap(source: Path, field: str, build: Any, /, *args: Any, **kw: Any) -> Any:
    try:
        return build(*args, **kw)
    except ValueError as exc:
        raise UserError(f"{source}: {field}: {exc}") from None


def check_simple_outline(path: Path, field: str, xy_m: np.ndarray) -> None:
    """Refuse an outline that is not a simple polygon, naming the file and the field."""
    from shapely.geometry import Polygon
    from shapely.validation import explain_validity

    poly = Polygon(xy_m)
    if not poly.is_valid or not poly.exterior.is_simple or poly.area <= 0:
        raise UserError(f"{path}: {field}: expected a simple polygon (no self-intersection, "
                        f"non-zero area); got {explain_validity(poly)}")


def prior_of(s: Scenario, path: Path) -> terrain.Prior:
    """The planner prior of the scenario's ``[prior]`` table."""
    from planner import terrain

    p = s.prior
    if isinstance(p, CylinderPriorSpec):
        return _wrap(path, "prior", terrain.CylinderPrior, radius_m=p.radius_m, depth_m=p.depth_m,
                     floor=p.floor, surround_radius_m=p.surround_radius_m)
    if isinstance(p, ParametricPriorSpec):
        return _wrap(path, "prior", terrain.ParametricPrior,
                     semi_major_m=p.semi_major_m, semi_minor_m=p.semi_minor_m, depth_m=p.depth_m,
                     azimuth_deg=p.azimuth_deg, funnel_width_m=p.funnel_width_m,
                     funnel_depth_m=p.funnel_depth_m, overhang_m=p.overhang_m,
                     overhang_thickness_m=p.overhang_thickness_m,
                     overhang_azimuths_deg=tuple(p.overhang_azimuths_deg),
                     ramp_azimuth_deg=p.ramp_azimuth_deg, ramp_width_m=p.ramp_width_m,
                     floor=p.floor, surround_radius_m=p.surround_radius_m)
    if isinstance(p, OutlinePriorSpec):
        if p.outline_xy_m is not None:
            xy = np.asarray(p.outline_xy_m, dtype=float)
            check_simple_outline(path, "prior.outline_xy_m", xy)
            source = f"{path}: prior.outline_xy_m"
        else:
            assert p.kml is not None
            xy = _wrap(path, "prior.kml", outline_from_kml, p.kml, s)
            check_simple_outline(path, f"prior.kml ({p.kml})", xy)
            source = str(p.kml)
        return _wrap(path, "prior", terrain.OutlinePrior, outline_xy_m=xy, depth_m=p.depth_m,
                     floor=p.floor, surround_radius_m=p.surround_radius_m, source=source)
    if isinstance(p, MeshPriorSpec):
        return _wrap(path, "prior.file", terrain.MeshPrior, path=p.file, scale=p.scale,
                     offset_m=tuple(p.offset_m))
    if isinstance(p, DemPriorSpec):
        return _wrap(path, "prior.file", terrain.DemPrior, path=p.file,
                     centre_xy_m=None if p.centre_xy_m is None else tuple(p.centre_xy_m))
    raise UserError(f"{path}: prior: unsupported kind {getattr(p, 'kind', '?')!r}")


def outline_from_kml(kml_path: Path, s: Scenario) -> np.ndarray:
    """The rim polygon of a KML file in site-frame metres about the scenario's lat/lon."""
    from planner import kml

    return np.asarray(kml.read_outline_m(kml_path, s.latitude_deg, s.longitude_deg, s.body),
                      dtype=float)


def patch_params_of(s: Scenario, path: Path) -> PatchParams:
    from planner.patches import PatchParams

    return _wrap(path, "patches", PatchParams, size_m=s.patches.size_m,
                 include_floor=s.patches.include_floor, max_depth_m=s.patches.max_depth_m)


def division_times(s: Scenario) -> tuple[int, float, np.ndarray]:
    """(K, division length T in s, (K,) centre times in mission seconds)."""
    k, t_len = s.mission.divisions
    return k, t_len, (np.arange(k) + 0.5) * t_len


def check_ephemeris_span(s: Scenario, path: Path) -> None:
    """With the embedded kernels, the mission must lie inside de421's coverage."""
    if s.sun.model != "spice" or s.sun.meta_kernel is not None:
        return
    lo, hi = (datetime.fromisoformat(t.replace("Z", "+00:00")) for t in DE421_COVERAGE_UTC)
    if s.mission.start_utc < lo or s.mission.end_utc > hi:
        raise UserError(
            f"{path}: mission: the span {utc_iso(s.mission.start_utc)} .. "
            f"{utc_iso(s.mission.end_utc)} is outside the embedded ephemeris coverage "
            f"(de421: {DE421_COVERAGE_UTC[0]} .. {DE421_COVERAGE_UTC[1]}); "
            "give sun.meta_kernel with kernels that cover it")


def sun_of(s: Scenario, path: Path) -> Any:
    """The sun model of ``[sun]`` (a ``planner.sun.SunModel``)."""
    from planner import sun

    if s.sun.model == "analytic":
        noon = s.sun.noon_utc or (s.mission.start_utc + (s.mission.end_utc - s.mission.start_utc) / 2)
        noon_t_s = (noon - s.mission.start_utc).total_seconds()
        return _wrap(path, "sun", sun.AnalyticSun.for_body, s.body, s.latitude_deg, noon_t_s)
    check_ephemeris_span(s, path)
    return _wrap(path, "sun", sun.SpiceSun, s.body, s.latitude_deg, s.longitude_deg,
                 utc_iso(s.mission.start_utc), meta_kernel=s.sun.meta_kernel)


def image_time_params_of(s: Scenario, path: Path) -> Any:
    """The ``planner.image_time.ImageTimeParams`` of ``[sun]``'s lighting rule."""
    from planner.image_time import ImageTimeParams

    return _wrap(path, "sun", ImageTimeParams, rule=s.sun.lighting_rule,
                 sun_step_deg=s.sun.lighting_step_deg, keep_share=s.sun.lighting_keep_share)


def optwind_params_of(s: Scenario, path: Path) -> OptwindParams:
    th = s.thresholds
    limits = {"view_h_deg": th.view_h_deg, "incidence_deg": th.incidence_deg}
    if th.view_v_deg is not None:
        limits["view_v_deg"] = th.view_v_deg
    return _wrap(path, "thresholds", OptwindParams,
                 abs_deg={n: tuple(v.abs_deg) for n, v in limits.items()},
                 rel_deg={n: tuple(v.rel_deg) for n, v in limits.items()},
                 score_single=s.scores.single, score_pair_total=s.scores.pair_total,
                 label_weights=dict(s.scores.label_weights))


def camera_of(s: Scenario, path: Path) -> Any:
    """The ``planner.visibility.CameraParams`` of ``[camera]``."""
    from planner.visibility import CameraParams

    c = s.camera
    return _wrap(path, "camera", CameraParams, fov_h_deg=c.fov_h_deg, fov_v_deg=c.fov_v_deg,
                 mast_height_m=c.mast_height_m, min_range_m=c.min_range_m,
                 max_range_m=c.max_range_m, pan_min_deg=c.pan_min_deg, pan_max_deg=c.pan_max_deg,
                 tilt_min_deg=c.tilt_min_deg, tilt_max_deg=c.tilt_max_deg,
                 imaging_time_s=c.imaging_time_s)


def with_data_budget(inst: Any, s: Scenario, path: Path) -> Any:
    """``inst`` with the scenario's ``[data]`` budget laid on it (``inst`` itself without one).

    Window times become seconds since the mission start, clipped to the mission span (an
    image must arrive by the mission's end to count); the instance's ``input_hash`` gains the
    budget's hash, so a plan made under one budget is not read against another.
    """
    from dataclasses import replace

    from planner.downlink import VIA_NAMES
    from planner.problem import content_hash

    d = s.data
    if d is None:
        return inst
    size_B = (d.image_size_B if d.image_size_B is not None else
              s.camera.width_px * s.camera.height_px * d.bits_per_pixel / 8.0 / d.compression_ratio)
    t0 = s.mission.start_utc
    end_s = inst.n_divisions * inst.division_length_s
    start = [min(max((w.start_utc - t0).total_seconds(), 0.0), end_s) for w in d.downlink]
    stop = [min(max((w.end_utc - t0).total_seconds(), 0.0), end_s) for w in d.downlink]
    keep = [i for i in range(len(start)) if stop[i] > start[i]]  # a sliver past the end drops
    budget = {"image_size_B": size_B, "storage_B": d.storage_B,
              "windows": [[start[i], stop[i], d.downlink[i].rate_bps, d.downlink[i].via]
                          for i in keep]}
    return _wrap(path, "data", replace, inst,
                 image_size_B=np.full(inst.n_images, float(size_B)), storage_B=float(d.storage_B),
                 downlink_start_s=np.array([start[i] for i in keep], dtype=float),
                 downlink_end_s=np.array([stop[i] for i in keep], dtype=float),
                 downlink_rate_B_per_s=np.array([d.downlink[i].rate_bps / 8.0 for i in keep]),
                 downlink_via=np.array([VIA_NAMES.index(d.downlink[i].via) for i in keep],
                                       dtype=np.int64),
                 input_hash=f"{inst.input_hash}-data-{content_hash(budget)[:8]}")


def referenced_files(s: Scenario) -> list[Path]:
    """Every file the scenario points to (their bytes are part of the content hash)."""
    out: list[Path] = []
    for part in (s.prior, s.sites, s.sun):
        for name in ("file", "kml", "meta_kernel"):
            value = getattr(part, name, None)
            if isinstance(value, Path):
                out.append(value)
    return out


def sites_and_traverse(s: Scenario, path: Path, model: terrain.PitModel) -> tuple[Any, Any, dict]:
    """The candidate sites and traverse graph of ``[sites]``, ``[traverse]`` and ``[rover]``.

    Returns (Sites, Traverse, info) where info counts sites dropped for the minimum standoff.
    A start site that does not exist is a :class:`UserError` naming ``rover.start_site``.
    """
    from planner import sites as ps

    sp = s.sites
    if sp.kind == "rings":
        source = _wrap(path, "sites", ps.RingSites, standoffs_m=tuple(sp.standoffs_m),
                       spacing_m=sp.spacing_m)
    elif sp.kind == "list":
        source = _wrap(path, "sites.sites", ps.ExplicitSites, names=tuple(x.name for x in sp.sites),
                       xy_m=np.array([[x.x_m, x.y_m] for x in sp.sites], dtype=float))
    else:
        source = _wrap(path, "sites.file", ps.KmlSites, path=sp.file, site_lat_deg=s.latitude_deg,
                       site_lon_deg=s.longitude_deg, body=s.body)
    sources = [source]
    extra = getattr(sp, "extra", ())
    if extra:
        sources.append(_wrap(path, "sites.extra", ps.ExplicitSites,
                             names=tuple(x.name for x in extra),
                             xy_m=np.array([[x.x_m, x.y_m] for x in extra], dtype=float)))
    limits = drive_limits_of(s, path) if sp.interior else None
    if limits is not None:
        sources.append(_wrap(path, "sites.interior_spacing_m", ps.InteriorSites,
                             spacing_m=sp.interior_spacing_m, limits=limits))
    params = _wrap(path, "sites", ps.SiteParams, sources=tuple(sources),
                   min_standoff_m=s.rover.min_standoff_m)
    sites = _wrap(path, "sites", ps.make_sites, model, params)
    if s.rover.start_site not in sites.names:
        shown = ", ".join(sites.names[:12]) + (", ..." if len(sites) > 12 else "")
        raise UserError(f"{path}: rover.start_site: expected one of the {len(sites)} site "
                        f"names ({shown}); got {s.rover.start_site!r}")
    tr = s.traverse
    tparams = _wrap(path, "traverse", ps.TraverseParams,
                    neighbour_radius_m=tr.neighbour_radius_m or 0.0,
                    edges=tuple(tuple(e) for e in tr.edges or ()),
                    edge_lengths_m=None if tr.edge_lengths_m is None else tuple(tr.edge_lengths_m),
                    pit_clearance_m=tr.pit_clearance_m)
    traverse = _wrap(path, "traverse", ps.build_traverse, sites, model, tparams,
                     s.rover.start_site, limits)
    info: dict[str, Any] = {"dropped_by_standoff": int(sites.n_dropped),
                            "dropped_sites": list(sites.dropped)}
    if limits is not None:
        inner = sites.interior_mask
        info["interior_sites"] = int(inner.sum())
        info["interior_rejected"] = dict(sites.interior_rejected)
        info["interior_names"] = [n for n, i in zip(sites.names, inner, strict=True) if i]
    return sites, traverse, info


def drive_limits_of(s: Scenario, path: Path) -> Any:
    """The ``planner.drive.DriveLimits`` of ``[rover]`` (its unset fields take the defaults)."""
    from planner.drive import DriveLimits

    r = s.rover
    given = {k: getattr(r, k) for k in ("max_slope_up_deg", "max_slope_down_deg", "max_step_m",
                                         "edge_clearance_m")
             if getattr(r, k) is not None}
    return _wrap(path, "rover", DriveLimits, **given)
