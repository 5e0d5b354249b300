"""What a skylight recording shows: the scene, plans and coverage, in 3-D, on a map, unrolled.

Everything is logged through a :class:`ground.sink.TelemetrySink` at the entity paths of
:mod:`ground.paths`, on the mission-time and UTC timelines (and the plan version in a
mission). Three pictures of one pit:

- **3-D** (``world``, site frame, metres, z up): the terrain, the patches coloured by
  coverage and by lighting, the sun, sites, routes, image frusta;
- **the map** (``map``, a 2-D top view: x east, y south so that north is up on screen): the
  rim, the traverse graph, sites, planned and driven routes, the sun's azimuth per division;
- **the unrolled wall** (``wall``, azimuth against depth): coverage over time and lighting
  per division, as pictures.

Entry points: :func:`log_prepared` (the scene and, per division, sun and lighting),
:func:`log_plan` (one plan version), :func:`log_coverage`, :func:`log_wire_plan` (a whole
plan recording). A mission's messages go through :class:`ground.mission_logger.MissionLogger`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from datetime import timedelta
from functools import lru_cache

import numpy as np

from ground import paths
from ground.geometry import MAST_HEIGHT_M, FaultWindow, SceneGeometry, crop_mesh
from ground.sink import TelemetrySink
from ground.wall import WallRaster, cells_from_corners, wall_raster
from schemas.plan import Plan

__all__ = [
    "COVERAGE_COLORS", "MAST_HEIGHT_M", "FaultWindow", "SceneGeometry", "camera_axes",
    "coverage_colors", "coverage_states", "lighting_colors", "log_coverage", "log_coverage_mesh",
    "log_pairs", "log_plan", "log_prepared", "log_wire_plan", "pair_makers", "patch_mesh",
    "set_mission_time",
]

#: Coverage states of a patch and their colours (RGB).
NO_VIEW, SINGLE_VIEW, STEREO_PAIR = 0, 1, 2
COVERAGE_COLORS = np.array([[110, 110, 118], [240, 176, 32], [38, 170, 90]], dtype=np.uint8)
COVERAGE_NAMES = ("no view", "single view", "stereo pair")
SHADOW_COLOR = np.array([28, 36, 70], dtype=np.uint8)
ROUTE_COLOR = np.array([80, 160, 255], dtype=np.uint8)
TRAIL_COLOR = np.array([255, 80, 60], dtype=np.uint8)
SUN_COLOR = np.array([255, 215, 0], dtype=np.uint8)
SITE_COLOR = np.array([200, 200, 255], dtype=np.uint8)
ACCEPTED_COLOR = np.array([60, 220, 110], dtype=np.uint8)
REJECTED_COLOR = np.array([235, 50, 50], dtype=np.uint8)
RIM_COLOR = np.array([200, 190, 170], dtype=np.uint8)
TRAVERSE_COLOR = np.array([70, 70, 90], dtype=np.uint8)
PIT_COLOR = np.array([150, 140, 130], dtype=np.uint8)
#: Rays from a camera to its patches: a colour of their own, never a coverage state's.
RAY_COLOR = np.array([170, 235, 255], dtype=np.uint8)

#: How far beyond the rim the terrain is drawn, as a multiple of the rim radius.
TERRAIN_RADIUS_FACTOR = 1.6


# ----- sizes and shapes ----------------------------------------------------------------------

def map_xy(xy_m: np.ndarray) -> np.ndarray:
    """Site-frame east/north (N, 2+) -> map coordinates (N, 2): x east, y south (north up)."""
    xy = np.atleast_2d(np.asarray(xy_m, dtype=float))[:, :2]
    return np.column_stack([xy[:, 0], -xy[:, 1]])


def line_radius_m(geom: SceneGeometry) -> float:
    return max(0.1, geom.rim_radius_m / 250)


def point_radius_m(geom: SceneGeometry) -> float:
    return max(0.3, geom.rim_radius_m / 90)


#: How much thicker lines and points are drawn on the map than in 3-D (a map is seen whole).
MAP_SCALE = 2.5


def frustum_m(geom: SceneGeometry) -> float:
    """How far a drawn frustum reaches: a sixteenth of the rim radius, a few metres."""
    return max(1.0, geom.rim_radius_m / 16)


def patch_offset_m(geom: SceneGeometry) -> float:
    """How far the patch meshes stand out of the terrain, so they do not z-fight it."""
    c = geom.patch_corners_m
    edge = np.linalg.norm(c[:, 1] - c[:, 0], axis=1) if len(c) else np.array([1.0])
    return float(np.clip(0.06 * np.median(edge), 0.05, 1.0))


def patch_mesh(corners_m: np.ndarray,
               normals: np.ndarray | None = None, offset_m: float = 0.0,
               ) -> tuple[np.ndarray, np.ndarray]:
    """Patches as a mesh of quads: vertices (4P, 3) and faces (2P, 3), two per patch.

    Patch ``k`` owns vertices ``4k..4k+3``, so per-patch colours are ``np.repeat(c, 4, 0)``.
    With ``normals`` (P, 3), each patch is moved ``offset_m`` along its normal.
    """
    p = corners_m.shape[0]
    c = np.asarray(corners_m, dtype=float)
    if normals is not None and offset_m:
        c = c + offset_m * np.asarray(normals, dtype=float)[:, None, :]
    vertices = c.reshape(4 * p, 3)
    base = 4 * np.arange(p)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(2 * p, 3)
    return vertices, faces


def coverage_rgb(state: np.ndarray) -> np.ndarray:
    """(P,) coverage states -> (P, 3) colours."""
    return COVERAGE_COLORS[np.asarray(state, dtype=np.int64)]


def coverage_colors(state: np.ndarray) -> np.ndarray:
    """(P,) coverage states -> (4P, 3) vertex colours of :func:`patch_mesh`."""
    return np.repeat(coverage_rgb(state), 4, axis=0)


def lighting_rgb(incidence_deg: np.ndarray) -> np.ndarray:
    """(P,) incidence (NaN = shadow) -> (P, 3) colours: bright at 0 deg, dim at 90 deg."""
    inc = np.asarray(incidence_deg, dtype=float)
    lit = np.isfinite(inc)
    w = np.clip(np.cos(np.radians(np.where(lit, inc, 90.0))), 0.0, 1.0)[:, None]
    dim, bright = np.array([90, 60, 20.0]), np.array([255, 236, 150.0])
    rgb = (dim + w * (bright - dim)).astype(np.uint8)
    rgb[~lit] = SHADOW_COLOR
    return rgb


def lighting_colors(incidence_deg: np.ndarray) -> np.ndarray:
    """(P,) incidence (NaN = shadow) -> (4P, 3) vertex colours of :func:`patch_mesh`."""
    return np.repeat(lighting_rgb(incidence_deg), 4, axis=0)


def coverage_states(n_patches: int, patch: Sequence[int], views: Sequence[int],
                    score: Sequence[float], score_single: np.ndarray | None = None) -> np.ndarray:
    """Per-patch coverage state (P,) from a coverage report's patch entries.

    A patch with a positive score has a qualifying view; a score above its single-view score
    means a stereo pair as well. Patches not listed have no view.
    """
    single = np.full(n_patches, 0.5) if score_single is None else np.asarray(score_single)
    state = np.zeros(n_patches, dtype=np.int64)
    patch_a = np.asarray(patch, dtype=np.int64)
    score_a = np.asarray(score, dtype=float)
    if patch_a.size and (patch_a.min() < 0 or patch_a.max() >= n_patches):
        raise ValueError(f"coverage names patch {int(patch_a.max())}, but the scene has "
                         f"{n_patches} patches")
    has = (score_a > 0) & (np.asarray(views) > 0)
    state[patch_a[has]] = SINGLE_VIEW
    stereo = has & (score_a > single[patch_a] + 1e-9)
    state[patch_a[stereo]] = STEREO_PAIR
    return state


def camera_axes(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """(3, 3) site_from_camera with columns right, down, forward (RDF) for a pan/tilt.

    Pan is the azimuth clockwise from north, tilt the elevation (negative = down).
    """
    pan, tilt = np.radians(pan_deg), np.radians(tilt_deg)
    forward = np.array([np.sin(pan) * np.cos(tilt), np.cos(pan) * np.cos(tilt), np.sin(tilt)])
    right = np.array([np.cos(pan), -np.sin(pan), 0.0])
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


@lru_cache(maxsize=8)
def scene_wall(geom: SceneGeometry) -> WallRaster | None:
    """The unrolled-wall raster of a scene (None without patch azimuths and depths)."""
    if geom.patch_azimuth_deg is None or geom.patch_depth_m is None:
        return None
    width_deg, height_m = cells_from_corners(geom.patch_corners_m)
    return wall_raster(geom.patch_azimuth_deg, geom.patch_depth_m, width_deg, height_m,
                       geom.on_wall())


def route_xyz(geom: SceneGeometry, sites: Sequence[int], lift_m: float) -> np.ndarray:
    """(M, 3) polyline through ``sites`` along the traverse graph, ``lift_m`` above ground."""
    order = geom.route_path([int(s) for s in sites])
    if not order:
        return np.zeros((0, 3))
    return geom.site_xyz_m[np.asarray(order, dtype=np.int64)] + [0.0, 0.0, lift_m]


def sun_azimuth_elevation_deg(sun_in_site: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (clockwise from north) and elevation, degrees, of unit sun vectors (K, 3)."""
    s = np.asarray(sun_in_site, dtype=float)
    az = np.degrees(np.arctan2(s[:, 0], s[:, 1])) % 360.0
    el = np.degrees(np.arcsin(np.clip(s[:, 2], -1.0, 1.0)))
    return az, el


# ----- time --------------------------------------------------------------------------------

def set_mission_time(sink: TelemetrySink, geom: SceneGeometry, t_s: float,
                     plan_version: int | None = None) -> None:
    """Stamp later calls with mission time ``t_s`` and the matching UTC."""
    sink.set_time(mission_s=t_s, utc=geom.mission_start_utc + timedelta(seconds=float(t_s)),
                  plan_version=plan_version)


# ----- the static scene and the sun ----------------------------------------------------------

def log_prepared(sink: TelemetrySink, geom: SceneGeometry, *, rovers: Iterable[str] = (),
                 faults: Sequence[FaultWindow] = ()) -> None:
    """The scene (static), then per division the sun and the lighting, in 3-D, map and wall.

    Patch meshes are logged static *without* colours, and their colours over time: static
    data of a component hides every temporal value of it, so static colours would never
    change. The terrain is cropped to :data:`TERRAIN_RADIUS_FACTOR` rim radii.
    """
    rim_r = geom.rim_radius_m
    tv, tf = crop_mesh(geom.vertices_m, geom.faces, TERRAIN_RADIUS_FACTOR * rim_r)
    sink.log_mesh(paths.PIT, tv, tf, color=PIT_COLOR, static=True)
    labels = list(geom.site_names)
    sink.log_points(paths.SITES, geom.site_xyz_m, colors=SITE_COLOR,
                    radii_m=point_radius_m(geom) / 2, labels=labels, show_labels=False,
                    static=True)
    pv, pf = patch_mesh(geom.patch_corners_m, geom.normals(), patch_offset_m(geom))
    sink.log_mesh(paths.LIGHTING, pv, pf, static=True)
    _log_map(sink, geom)
    for rover in rovers:
        log_coverage_mesh(sink, geom, rover)
    for rover in rovers:
        log_fault_windows(sink, geom, rover, faults)
    arrow_m = 1.5 * rim_r
    az, el = sun_azimuth_elevation_deg(geom.sun_in_site)
    wall = scene_wall(geom)
    for k in range(geom.n_divisions):
        set_mission_time(sink, geom, k * geom.division_length_s)
        sun = np.asarray(geom.sun_in_site[k], dtype=float)
        label = f"sun, division {k}: azimuth {az[k]:.0f}°, elevation {el[k]:.1f}°"
        sink.log_arrows(paths.SUN, np.zeros((1, 3)), sun[None, :] * arrow_m,
                        colors=SUN_COLOR, labels=[label])
        sink.log_lines(paths.MAP_SUN, [_sun_spoke(geom, sun, 1.0)], colors=SUN_COLOR,
                       radii_m=MAP_SCALE * 2 * line_radius_m(geom), labels=[label],
                       show_labels=False)
        if geom.incidence_deg is not None:
            inc = geom.incidence_deg[:, k]
            sink.log_mesh_colors(paths.LIGHTING, lighting_colors(inc))
            if wall is not None:
                sink.log_image(paths.WALL_LIGHTING, wall.paint(lighting_rgb(inc)))


def _sun_spoke(geom: SceneGeometry, sun: np.ndarray, scale: float) -> np.ndarray:
    """(2, 2) map segment toward the sun from the box around the rim; longer = higher."""
    horiz = float(np.hypot(sun[0], sun[1]))
    u = sun[:2] / horiz if horiz > 1e-9 else np.array([0.0, 1.0])
    elevation = float(np.degrees(np.arcsin(np.clip(sun[2], -1, 1))))
    centre, half = geom.rim_box_m()
    box = 1.1 * half
    reach = min(box[0] / max(abs(u[0]), 1e-9), box[1] / max(abs(u[1]), 1e-9))
    length = 0.25 * float(half.max()) * (0.3 + 0.7 * max(elevation, 0.0) / 90.0) * scale
    start = centre + u * reach
    return map_xy(np.array([start, start + u * length]))


def _log_map(sink: TelemetrySink, geom: SceneGeometry) -> None:
    """The static top map: rim, traverse graph, sites and every division's sun spoke."""
    if geom.rim_xy_m is not None and len(geom.rim_xy_m):
        rim = np.asarray(geom.rim_xy_m, dtype=float)[:, :2]
        sink.log_lines(paths.MAP_RIM, [map_xy(np.vstack([rim, rim[:1]]))], colors=RIM_COLOR,
                       radii_m=MAP_SCALE * line_radius_m(geom), labels=["rim"], show_labels=False,
                       static=True)
    if geom.traverse_edges is not None and len(geom.traverse_edges):
        e = np.asarray(geom.traverse_edges, dtype=np.int64)
        strips = [map_xy(geom.site_xyz_m[[a, b]]) for a, b in e]
        sink.log_lines(paths.MAP_TRAVERSE, strips, colors=TRAVERSE_COLOR,
                       radii_m=MAP_SCALE * line_radius_m(geom) / 2, static=True)
    sink.log_points(paths.MAP_SITES, map_xy(geom.site_xyz_m), colors=SITE_COLOR,
                    radii_m=MAP_SCALE * point_radius_m(geom) / 2, labels=list(geom.site_names),
                    show_labels=False, static=True)
    az, el = sun_azimuth_elevation_deg(geom.sun_in_site)
    strips = [_sun_spoke(geom, s, 1.0) for s in geom.sun_in_site]
    colors = np.where((el > 0)[:, None], np.array([150, 130, 40]), np.array([70, 70, 80]))
    sink.log_lines(paths.MAP_SUN_DIVISIONS, strips, colors=colors.astype(np.uint8),
                   radii_m=MAP_SCALE * line_radius_m(geom) / 2,
                   labels=[f"division {k}: sun azimuth {a:.0f}°, elevation {e:.1f}°"
                           for k, (a, e) in enumerate(zip(az, el, strict=True))],
                   show_labels=False, static=True)


#: What the "Model value (%)" plot's figures are under each objective: the two are not the
#: same number (on tiny, a plan's 79 % of OPTWIND's value is a 32 % predicted model).
VALUE_MEANING = {"optwind": "OPTWIND value", "model": "predicted model"}


def log_value_names(sink: TelemetrySink, rover: str, objective: str = "optwind") -> None:
    """The legend names of ``rover``'s value series, saying which ``objective`` they are by
    (static: a later call renames them, as the ground learns the scheduler's objective)."""
    meaning = VALUE_MEANING.get(objective, objective)
    sink.log_series_style(paths.value(rover, "achieved"), f"{rover} {meaning}, achieved",
                          np.array([38, 170, 90]))
    sink.log_series_style(paths.value(rover, "projected"),
                          f"{rover} {meaning}, if the plan completes", np.array([120, 160, 255]))


def log_coverage_mesh(sink: TelemetrySink, geom: SceneGeometry, rover: str,
                      objective: str = "optwind") -> None:
    """One rover's patch mesh (static, no colours), its 'no view' colours and wall at time 0,
    and the legend names of its series (the value's by ``objective``)."""
    pv, pf = patch_mesh(geom.patch_corners_m, geom.normals(), 1.5 * patch_offset_m(geom))
    sink.log_mesh(paths.coverage(rover), pv, pf, static=True)
    log_value_names(sink, rover, objective)
    sink.log_series_style(paths.distance(rover), f"{rover} driven", TRAIL_COLOR)
    sink.log_series_style(paths.image_count(rover, "accepted"), f"{rover} accepted",
                          ACCEPTED_COLOR)
    sink.log_series_style(paths.image_count(rover, "rejected"), f"{rover} rejected",
                          REJECTED_COLOR)
    sink.log_series_style(paths.latency(rover), f"{rover} replan latency",
                          np.array([200, 120, 255]))
    set_mission_time(sink, geom, 0.0)
    log_coverage(sink, geom, rover, np.zeros(geom.n_patches, np.int64))


def log_coverage(sink: TelemetrySink, geom: SceneGeometry, rover: str, state: np.ndarray, *,
                 model_value_pct: float | None = None,
                 projected_value_pct: float | None = None, pictures: bool = True) -> None:
    """Patch colours by coverage state (P,) in 3-D and on the wall, and the model value.

    ``pictures=False`` logs only the values (the state has not changed since the last call).
    """
    if pictures:
        sink.log_mesh_colors(paths.coverage(rover), coverage_colors(state))
        wall = scene_wall(geom)
        if wall is not None:
            sink.log_image(paths.wall_coverage(rover), wall.paint(coverage_rgb(state)))
    if model_value_pct is not None:
        sink.log_scalar(paths.value(rover, "achieved"), model_value_pct)
    if projected_value_pct is not None:
        sink.log_scalar(paths.value(rover, "projected"), projected_value_pct)


#: Who made a patch's stereo pair: one colour per rover (in team order), one for a pair whose
#: two images come from two rovers; none of them a coverage state's colour.
PAIR_ROVER_COLORS = np.array([[70, 130, 230], [230, 120, 40], [150, 90, 210], [40, 190, 200],
                              [200, 200, 60], [230, 90, 150]], dtype=np.uint8)
PAIR_ACROSS_COLOR = np.array([235, 40, 200], dtype=np.uint8)


def pair_makers(pairs: Mapping[int, Sequence[str]]) -> dict[int, tuple[str, ...]]:
    """Patch -> the rovers whose images made its pair (one, or two sorted), from
    ``<rover>/<image_id>`` names."""
    return {k: tuple(sorted({x.split("/", 1)[0] for x in v})) for k, v in pairs.items()}


def log_pairs(sink: TelemetrySink, geom: SceneGeometry, pairs: Mapping[int, Sequence[str]],
              rovers: Sequence[str]) -> None:
    """A team's stereo pairs: the unrolled wall coloured by who made each pair
    (``wall/pairs``) and the table of every pair's images (``pairs``)."""
    makers = pair_makers(pairs)
    order = {r: i for i, r in enumerate(rovers)}
    rgb = np.repeat(COVERAGE_COLORS[NO_VIEW][None, :], geom.n_patches, axis=0)
    for k, who in makers.items():
        if 0 <= k < geom.n_patches:
            rgb[k] = PAIR_ACROSS_COLOR if len(who) > 1 else \
                PAIR_ROVER_COLORS[order.get(who[0], len(order)) % len(PAIR_ROVER_COLORS)]
    wall = scene_wall(geom)
    if wall is not None:
        sink.log_image(paths.WALL_PAIRS, wall.paint(rgb))
    counts: dict[str, int] = {}
    for who in makers.values():
        key = " + ".join(who)
        counts[key] = counts.get(key, 0) + 1
    legend = ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))

    def rgb_text(c: np.ndarray) -> str:
        return "rgb(" + ", ".join(str(int(x)) for x in c) + ")"

    swatches = [f"{r} {rgb_text(PAIR_ROVER_COLORS[i % len(PAIR_ROVER_COLORS)])}"
                for i, r in enumerate(rovers)]
    lines = ["# Stereo pairs: whose images made them", "",
             f"{len(pairs)} pairs ({legend}); wall colours: {', '.join(swatches)}, across "
             f"rovers {rgb_text(PAIR_ACROSS_COLOR)}", "",
             "| patch | first image | second image |", "|---|---|---|"]
    lines += [f"| {k} | {v[0]} | {v[1] if len(v) > 1 else ''} |" for k, v in sorted(pairs.items())]
    sink.log_document(paths.PAIRS, "\n".join(lines))


#: Colours of the fault tracks' states.
FAULT_COLOR = np.array([235, 90, 60], dtype=np.uint8)


def log_fault_windows(sink: TelemetrySink, geom: SceneGeometry, rover: str,
                      faults: Sequence[FaultWindow]) -> None:
    """The fault script's windows as one track ``tracks/<r>/faults`` on the timeline.

    Where windows overlap the state names every fault active (``blackout+rover_slow``); an
    instantaneous fault is drawn a two-hundredth of the mission wide, so it can be seen.
    """
    if not faults:
        return
    shortest = geom.mission_length_s / 200
    spans = [(f.start_s, max(f.end_s, f.start_s + shortest), f.kind) for f in faults]
    path = paths.track(rover, "faults")
    kinds = sorted({k for _, _, k in spans})
    sink.log_state_style(path, kinds, np.repeat(FAULT_COLOR[None, :], len(kinds), axis=0))
    edges = sorted({t for a, b, _ in spans for t in (a, b)})
    last = None
    for t in edges:
        active = "+".join(sorted({k for a, b, k in spans if a <= t < b}))
        if active != last:
            set_mission_time(sink, geom, t)
            sink.log_state(path, active)
            last = active


# ----- plans ---------------------------------------------------------------------------------

def log_plan(sink: TelemetrySink, geom: SceneGeometry, rover: str, version: int,
             visit_sites: Sequence[int], visit_start_s: Sequence[float], *,
             from_site: int | None = None, made_at_s: float = 0.0,
             stamp_version: bool = True) -> None:
    """One plan version: the route through its visits' sites along the traverse graph.

    Parameters
    ----------
    visit_sites : (V,) int
        Site index of each visit, in route order.
    visit_start_s : (V,) float
        When imaging starts at each visit.
    from_site : int, optional
        Where the rover is when the plan starts (prepended to the route).
    made_at_s : float
        Mission time the plan was made (its row on the mission timeline).
    stamp_version : bool
        Put the plan on the ``plan_version`` timeline (a mission's plans; a single plan's
        recording has no use for a timeline holding one value).
    """
    set_mission_time(sink, geom, made_at_s, plan_version=version if stamp_version else None)
    order = ([from_site] if from_site is not None else []) + [int(s) for s in visit_sites]
    xyz = route_xyz(geom, order, 0.3)
    sink.log_lines(paths.plan(rover), [xyz], colors=ROUTE_COLOR, radii_m=line_radius_m(geom),
                   labels=[f"plan v{version}"])
    sink.log_lines(paths.map_plan(rover), [map_xy(xyz)], colors=ROUTE_COLOR,
                   radii_m=MAP_SCALE * line_radius_m(geom), labels=[f"plan v{version}"])
    sink.log_text(paths.events(rover),
                  f"plan v{version}: {len(visit_sites)} visits"
                  + (f", first at t={visit_start_s[0]:.0f} s" if len(visit_start_s) else ""),
                  level="INFO")


def log_wire_plan(sink: TelemetrySink, geom: SceneGeometry, plan: Plan, *, rover: str = "r1",
                  start_site: str | None = None,
                  coverage_after_visit: Sequence[tuple[np.ndarray, float]] | None = None,
                  objective: str = "optwind") -> None:
    """A whole plan recording from a ``schemas.plan.Plan`` (``skylight plan --rerun``).

    Logs the route, every planned image as the moving ``planned_camera`` frustum with rays
    to its patches (beside it, not under it), the rover at each visit, and, when
    ``coverage_after_visit`` is given (one ``(state (P,), model_value_pct)`` per visit, e.g.
    from ``planner.scoring.score_route`` on each prefix of the route), the coverage colours
    and model value at each visit's departure (by ``objective``, named in the legend).
    """
    index = geom.site_index()
    unknown = sorted({v.site for v in plan.visits if v.site not in index})
    if unknown:
        raise ValueError(f"plan v{plan.version} names sites the scene does not have: "
                         f"{', '.join(unknown)}")
    log_coverage_mesh(sink, geom, rover, objective)
    start = index.get(start_site) if start_site else None
    log_plan(sink, geom, rover, plan.version, [index[v.site] for v in plan.visits],
             [v.start_s for v in plan.visits], from_site=start, made_at_s=plan.made_at_s,
             stamp_version=False)
    cam, rays = paths.planned_camera(rover), paths.planned_rays(rover)
    previous = start
    driven: list[np.ndarray] = []
    for i, v in enumerate(plan.visits):
        site = index[v.site]
        set_mission_time(sink, geom, v.arrive_s)
        xyz = geom.site_xyz_m[site][None, :]
        sink.log_points(paths.position(rover), xyz, colors=TRAIL_COLOR,
                        radii_m=point_radius_m(geom), labels=[f"{rover} at {v.site}"])
        sink.log_points(paths.map_position(rover), map_xy(xyz), colors=TRAIL_COLOR,
                        radii_m=MAP_SCALE * point_radius_m(geom), labels=[f"{rover} at {v.site}"])
        if previous is not None and previous != site:
            driven.append(route_xyz(geom, [previous, site], 0.3)[int(bool(driven)):])
            trail = np.vstack(driven)
            sink.log_lines(paths.trail(rover), [trail], colors=TRAIL_COLOR,
                           radii_m=line_radius_m(geom))
            sink.log_lines(paths.map_trail(rover), [map_xy(trail)], colors=TRAIL_COLOR,
                           radii_m=MAP_SCALE * line_radius_m(geom))
        previous = site
        eye = geom.eye_m(site)
        for img in v.images:
            set_mission_time(sink, geom, img.t_s)
            sink.log_camera(cam, eye, camera_axes(img.pan_deg, img.tilt_deg),
                            fov_h_deg=geom.camera_fov_deg[0], fov_v_deg=geom.camera_fov_deg[1],
                            frustum_m=frustum_m(geom))
            served = [k for k in img.patches if 0 <= k < geom.n_patches]
            sink.log_lines(rays, [np.array([eye, geom.patch_centre_m[k]]) for k in served],
                           colors=RAY_COLOR, radii_m=line_radius_m(geom) / 3)
        if coverage_after_visit is not None and i < len(coverage_after_visit):
            state, value = coverage_after_visit[i]
            set_mission_time(sink, geom, v.depart_s)
            log_coverage(sink, geom, rover, np.asarray(state), model_value_pct=float(value))
