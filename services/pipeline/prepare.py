"""The prepare pipeline: scenario file -> OPTWIND instance + the geometry behind it.

Stages, in order, each timed: ``terrain -> patches -> sun -> lighting -> sites -> visibility ->
instance``. Progress goes to an optional ``on_stage`` callback (the CLI prints it; nothing here
prints). The result is cached on disk under the content hash of the inputs (the scenario's
normalised form, the bytes of every file it references, and ``INSTANCE_FORMAT_VERSION``), so an
unchanged scenario loads in milliseconds. The source of the stage modules is part of the hash
too, so editing the pipeline's code never serves a stale instance.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import planner
from planner.assemble import AssemblyInputs, build_instance
from planner.problem import (
    INSTANCE_FORMAT_VERSION,
    Instance,
    content_hash,
    load_instance,
    save_instance,
)
from schemas.scenario import Scenario, ScenarioError, load_scenario, scenario_dict
from services.pipeline import convert
from services.pipeline.errors import UserError

STAGES = ("terrain", "patches", "sun", "lighting", "lighting_samples", "sites", "visibility",
          "instance")
DEFAULT_CACHE_DIR = Path(".skylight-cache")

#: Bumped when the geometry npz layout changes.
GEOMETRY_FORMAT_VERSION = 1


@dataclass(frozen=True)
class StageEvent:
    """What ``on_stage`` receives: a stage starting, finishing, or a warning about it."""

    stage: str
    status: str  # "start" | "done" | "warning" | "cache"
    elapsed_s: float = 0.0
    message: str = ""


@dataclass(frozen=True, eq=False)
class Geometry:
    """The geometry the ground tools draw (site frame: ENU metres; angles in degrees).

    mesh_vertices_m (V, 3), mesh_faces (F, 3) int; rim_xy_m (M, 2);
    patch_centre_m (P, 3), patch_normal (P, 3), patch_corners_m (P, 4, 3), patch_label (P,) int
    into patch_label_names, patch_azimuth_deg (P,), patch_depth_m (P,);
    division_t_s (K,) division centres (mission seconds), sun_in_site (K, 3) unit vectors;
    site_names (L,), site_xyz_m (L, 3) ground points, camera_xyz_m (L, 3);
    traverse_edges (E, 2) int; incidence_deg (K, P) NaN where unlit;
    vis_site, vis_patch (W,) int; vis_range_m, vis_view_h_deg, vis_view_v_deg, vis_pan_deg,
    vis_tilt_deg (W,) float: every visible (site, patch) pair.
    """

    mesh_vertices_m: np.ndarray
    mesh_faces: np.ndarray
    rim_xy_m: np.ndarray
    patch_centre_m: np.ndarray
    patch_normal: np.ndarray
    patch_corners_m: np.ndarray
    patch_label: np.ndarray
    patch_azimuth_deg: np.ndarray
    patch_depth_m: np.ndarray
    division_t_s: np.ndarray
    sun_in_site: np.ndarray
    site_xyz_m: np.ndarray
    camera_xyz_m: np.ndarray
    traverse_edges: np.ndarray
    incidence_deg: np.ndarray
    vis_site: np.ndarray
    vis_patch: np.ndarray
    vis_range_m: np.ndarray
    vis_view_h_deg: np.ndarray
    vis_view_v_deg: np.ndarray
    vis_pan_deg: np.ndarray
    vis_tilt_deg: np.ndarray
    site_names: tuple[str, ...] = ()
    patch_label_names: tuple[str, ...] = ()
    #: (A, 2) int, the drivable directions a -> b (with interior sites the traverse is
    #: directed); None = both directions of every traverse edge
    traverse_arcs: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Prepared:
    """The outcome of :func:`prepare`."""

    scenario: Scenario
    scenario_path: Path
    instance: Instance
    geometry: Geometry
    summary: dict[str, Any]
    stage_s: dict[str, float]
    from_cache: bool
    warnings: tuple[str, ...] = field(default=())


OnStage = Callable[[StageEvent], None]


def _noop(_: StageEvent) -> None:
    pass


#: Modules whose code decides the instance: a change to any of them invalidates cached entries.
_STAGE_MODULES = ("terrain", "patches", "sites", "drive", "kml", "dem", "sun", "kernels", "lighting",
                  "visibility", "imaging", "image_time", "assemble", "problem", "recon/footprint",
                  "model/photometry")


def code_fingerprint() -> str:
    """A hash of the stage modules' source, so a cache never outlives the code that made it."""
    root = Path(planner.__file__).parent
    files = [root / f"{m}.py" for m in _STAGE_MODULES]
    missing = [f for f in files if not f.is_file()]
    if missing:  # a stage module renamed without this list: the cache would outlive its code
        raise RuntimeError(f"code_fingerprint: no stage module {', '.join(map(str, missing))}")
    return content_hash(*files, Path(convert.__file__))


def scenario_hash(s: Scenario) -> str:
    """The content hash of the instance a scenario gives (see the module docstring).

    A file the scenario points to counts by its bytes and its name, not by where it lies: the
    absolute path the scenario's relative one resolves to differs from checkout to checkout, and
    with it in the hash a plan made in one (its ``instance_hash``) was refused in another."""
    files = convert.referenced_files(s)
    return content_hash(_without_dirs(scenario_dict(s), {str(f): f.name for f in files}), *files,
                        INSTANCE_FORMAT_VERSION, GEOMETRY_FORMAT_VERSION, code_fingerprint())


def _without_dirs(value: Any, names: dict[str, str]) -> Any:
    """``value`` (JSON-able) with every string that is one of ``names``' paths cut to its name."""
    if isinstance(value, dict):
        return {k: _without_dirs(v, names) for k, v in value.items()}
    if isinstance(value, list):
        return [_without_dirs(v, names) for v in value]
    if isinstance(value, str):
        return names.get(value, value)
    return value


# ----- geometry persistence ------------------------------------------------------------------

def save_geometry(geo: Geometry, path: Path) -> None:
    header = {"site_names": list(geo.site_names), "patch_label_names": list(geo.patch_label_names),
              "format_version": GEOMETRY_FORMAT_VERSION}
    arrays = {k: v for k, v in vars(geo).items() if isinstance(v, np.ndarray)}
    tmp = path.with_name(path.name + ".tmp.npz")
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    np.savez_compressed(tmp, **arrays)  # type: ignore[arg-type]  # numpy stubs: **kwds
    tmp.replace(path)


def load_geometry(path: Path) -> Geometry:
    with np.load(path, allow_pickle=False) as data:
        header = json.loads(bytes(data["__header__"]).decode())
        arrays = {k: data[k] for k in data.files if k != "__header__"}
    if header.get("format_version") != GEOMETRY_FORMAT_VERSION:
        raise ValueError(f"{path}: geometry format {header.get('format_version')}, expected "
                         f"{GEOMETRY_FORMAT_VERSION}")
    return Geometry(**arrays, site_names=tuple(header["site_names"]),
                    patch_label_names=tuple(header["patch_label_names"]))


# ----- the stages ----------------------------------------------------------------------------

class _Timer:
    def __init__(self, on_stage: OnStage) -> None:
        self.on_stage = on_stage
        self.stage_s: dict[str, float] = {}

    def run(self, stage: str, fn: Callable[[], Any]) -> Any:
        self.on_stage(StageEvent(stage, "start"))
        t0 = time.perf_counter()
        out = fn()
        self.stage_s[stage] = time.perf_counter() - t0
        self.on_stage(StageEvent(stage, "done", self.stage_s[stage]))
        return out


def _stage_error(path: Path, section: str, exc: ValueError) -> UserError:
    msg = str(exc)
    if msg.startswith(str(path)):
        return UserError(msg)
    return UserError(f"{path}: {section}: {msg}")


def _guard(path: Path, section: str, fn: Callable[[], Any]) -> Callable[[], Any]:
    def run() -> Any:
        try:
            return fn()
        except UserError:
            raise
        except ValueError as exc:
            raise _stage_error(path, section, exc) from None
    return run


def _compute(s: Scenario, path: Path, timer: _Timer, input_hash: str,
             warn: Callable[[str, str], None]) -> tuple[Instance, Geometry, dict[str, Any]]:
    from planner.lighting import compute_lighting
    from planner.patches import LABELS, make_patches
    from planner.terrain import build_pit_model
    from planner.visibility import compute_visibility

    prior = convert.prior_of(s, path)
    model = timer.run("terrain", _guard(path, "prior", lambda: build_pit_model(prior)))
    pparams = convert.patch_params_of(s, path)
    patches = timer.run("patches", _guard(path, "patches", lambda: make_patches(model, pparams)))
    if len(patches) == 0:
        raise UserError(f"{path}: patches: the pit model gave no patches (size_m = "
                        f"{s.patches.size_m}); check the prior and the patch size")
    k, t_len, t_mid = convert.division_times(s)

    def sun_stage() -> np.ndarray:
        return np.asarray(convert.sun_of(s, path).directions_in_site(t_mid), dtype=float)

    sun_in_site = timer.run("sun", _guard(path, "mission", sun_stage))
    sun_up = sun_in_site[:, 2] > 0
    lighting = timer.run("lighting", _guard(path, "sun", lambda: compute_lighting(
        model.mesh, patches, sun_in_site)))
    light_rule = convert.image_time_params_of(s, path)

    def sample_stage() -> np.ndarray | None:
        # the sun through each division, not only at its centre (planner.image_time)
        if light_rule.rule == "centre":
            return None
        from planner import image_time

        sun = convert.sun_of(s, path)
        n_int = image_time.samples_per_division(
            image_time.sun_sweep_deg(sun, k, t_len), light_rule)
        times = image_time.sample_times_s(k, t_len, n_int)
        dirs = np.asarray(sun.directions_in_site(times.ravel()), dtype=float)
        light = compute_lighting(model.mesh, patches, dirs)
        return np.asarray(light.incidence_deg, dtype=float).reshape(k, n_int + 1, -1)

    samples = timer.run("lighting_samples", _guard(path, "sun", sample_stage))
    sites, traverse, site_info = timer.run("sites", _guard(path, "sites", lambda: convert.sites_and_traverse(
        s, path, model)))
    for name in traverse.unreachable:
        warn("sites", f"site {name!r} cannot be reached from the start site "
                      f"{s.rover.start_site!r}: it gets no nodes")
    camera = convert.camera_of(s, path)
    cam_xyz = np.asarray(sites.xyz_m, dtype=float) + [0.0, 0.0, s.camera.mast_height_m]
    vis = timer.run("visibility", _guard(path, "camera", lambda: compute_visibility(
        model.mesh, patches, np.asarray(sites.xyz_m, dtype=float), camera)))
    params = convert.optwind_params_of(s, path)
    start = sites.names.index(s.rover.start_site)
    inputs = AssemblyInputs(
        name=s.name, mission_start_utc=convert.utc_iso(s.mission.start_utc),
        division_length_s=t_len, division_sun_up=sun_up,
        incidence_deg=np.asarray(lighting.incidence_deg, dtype=float),
        vis_site=np.asarray(vis.site), vis_patch=np.asarray(vis.patch),
        vis_view_h_deg=np.asarray(vis.view_h_deg), vis_view_v_deg=np.asarray(vis.view_v_deg),
        site_names=tuple(sites.names), site_xyz_m=np.asarray(sites.xyz_m, dtype=float),
        camera_xyz_m=cam_xyz, distance_m=np.asarray(traverse.distance_m, dtype=float),
        start_site=start, speed_m_per_s=s.rover.speed_m_per_s,
        max_total_distance_m=s.rover.max_total_distance_m,
        max_distance_per_division_m=s.rover.max_distance_per_division_m,
        patch_centre_m=patches.centre_m, patch_corners_m=patches.corners_m,
        patch_label=np.asarray(patches.label), patch_label_names=tuple(LABELS),
        fov_h_deg=s.camera.fov_h_deg, fov_v_deg=s.camera.fov_v_deg,
        imaging_time_s=s.camera.imaging_time_s, sample_incidence_deg=samples)
    meta = {"scenario": s.name, "scenario_file": str(path), "body": s.body,
            "latitude_deg": s.latitude_deg, "longitude_deg": s.longitude_deg,
            "lighting_rays": int(getattr(lighting, "n_rays", 0)),
            "visibility_rays": int(getattr(vis, "n_rays", 0)),
            "unreachable_sites": list(traverse.unreachable), **site_info}
    def instance_stage() -> Instance:
        built = build_instance(inputs, params, input_hash=input_hash, meta=meta,
                               image_time=light_rule)
        return _with_view_geometry(built, s, path, inputs, patches, sun_up)

    inst = timer.run("instance", _guard(path, "sun", instance_stage))
    if "interior_sites" in site_info:
        site_info["achievable_rim_only"] = timer.run("rim_only", _guard(
            path, "sites", lambda: _rim_only_achievable(inputs, params, light_rule,
                                                        sites.interior_mask)))
        inst.meta["achievable_rim_only"] = site_info["achievable_rim_only"]
    geo = Geometry(
        mesh_vertices_m=np.asarray(model.mesh.vertices, dtype=float),
        mesh_faces=np.asarray(model.mesh.faces, dtype=np.int64),
        rim_xy_m=np.asarray(model.rim_xy_m, dtype=float),
        patch_centre_m=patches.centre_m, patch_normal=patches.normal,
        patch_corners_m=patches.corners_m, patch_label=np.asarray(patches.label, dtype=np.int64),
        patch_azimuth_deg=patches.azimuth_deg, patch_depth_m=patches.depth_m,
        division_t_s=t_mid, sun_in_site=sun_in_site,
        site_xyz_m=np.asarray(sites.xyz_m, dtype=float), camera_xyz_m=cam_xyz,
        traverse_edges=np.asarray(traverse.edges, dtype=np.int64).reshape(-1, 2),
        incidence_deg=inputs.incidence_deg,
        vis_site=inputs.vis_site, vis_patch=inputs.vis_patch,
        vis_range_m=np.asarray(vis.range_m, dtype=float),
        vis_view_h_deg=inputs.vis_view_h_deg, vis_view_v_deg=inputs.vis_view_v_deg,
        vis_pan_deg=np.asarray(vis.pan_deg, dtype=float),
        vis_tilt_deg=np.asarray(vis.tilt_deg, dtype=float),
        site_names=tuple(sites.names), patch_label_names=tuple(LABELS),
        traverse_arcs=(np.asarray(traverse.arcs, dtype=np.int64).reshape(-1, 2)
                       if "interior_sites" in site_info else None))
    return inst, geo, site_info


def achievable_counts(inst: Instance) -> dict[str, int]:
    """Patches some node can earn the pair on, only a single on, or nothing: all patches
    and the wall's (label ``wall``)."""
    best = inst.best_score
    pair = inst.score_single + inst.score_stereo
    full = (best >= pair - 1e-12) & (pair > 0)
    some = best > 0
    names = tuple(inst.patch_label_names)
    wall = (np.asarray(inst.patch_label) == names.index("wall")) if "wall" in names \
        else np.zeros(inst.n_patches, dtype=bool)
    return {"patches_pair": int(full.sum()), "patches_single_only": int((some & ~full).sum()),
            "patches_none": int((~some).sum()), "wall_patches": int(wall.sum()),
            "wall_pair": int((full & wall).sum()), "wall_any": int((some & wall).sum())}


def _rim_only_achievable(inputs: AssemblyInputs, params: Any, light_rule: Any,
                         interior: np.ndarray) -> dict[str, int]:
    """:func:`achievable_counts` of the same scenario with its interior sites unreachable
    (the rim-only instance of the same sites, views and lighting)."""
    import dataclasses

    dist = np.array(inputs.distance_m, dtype=float)
    dist[:, interior] = np.inf
    dist[interior, :] = np.inf
    np.fill_diagonal(dist, 0.0)
    rim = dataclasses.replace(inputs, distance_m=dist)
    return achievable_counts(build_instance(rim, params, input_hash="", meta={},
                                            image_time=light_rule))


def _with_view_geometry(inst: Instance, s: Scenario, path: Path, inputs: AssemblyInputs,
                        patches: Any, sun_up: np.ndarray) -> Instance:
    """The instance with the view geometry :mod:`planner.recon` reads: the sun at the middle
    of each node's window and each image's footprint (:mod:`planner.recon.footprint`)."""
    from planner import image_time
    from planner.model.photometry import PhotometryParams
    from planner.recon.footprint import (
        image_footprints,
        lit_rows_of,
        shade_shown,
        with_view_geometry,
    )

    middle_s = (inst.node_open_s + inst.node_close_s + inst.node_service_s) / 2.0
    sun = (np.asarray(convert.sun_of(s, path).directions_in_site(middle_s), dtype=float)
           if inst.n_nodes else np.zeros((0, 3)))
    samples = inputs.sample_incidence_deg
    times = (None if samples is None else image_time.sample_times_s(
        inst.n_divisions, inst.division_length_s, samples.shape[1] - 1))
    shade = shade_shown(PhotometryParams.for_body(s.body), np.asarray(patches.normal)[:, 2])
    rows, node_row = lit_rows_of(inputs.incidence_deg, sun_up, samples, times,
                                 inst.node_division, inst.node_open_s, inst.node_close_s,
                                 inst.node_service_s, shade=shade)
    ptr, foot = image_footprints(
        node_site=inst.node_site, node_image_ptr=inst.node_image_ptr,
        image_pan_deg=inst.image_pan_deg, image_tilt_deg=inst.image_tilt_deg,
        camera_m=inputs.camera_xyz_m, vis_site=inputs.vis_site, vis_patch=inputs.vis_patch,
        patch_centre_m=inputs.patch_centre_m, lit_rows=rows, node_lit_row=node_row,
        fov_h_deg=inputs.fov_h_deg, fov_v_deg=inputs.fov_v_deg)
    return with_view_geometry(inst, camera_m=inputs.camera_xyz_m,
                              patch_centre_m=patches.centre_m, patch_normal=patches.normal,
                              patch_area_m2=patches.area_m2, node_sun_in_site=sun,
                              foot_ptr=ptr, foot_patch=foot)


def summarize(inst: Instance, geo: Geometry, stage_s: dict[str, float], *, from_cache: bool,
              warnings: list[str]) -> dict[str, Any]:
    """The numbers ``skylight prepare`` prints (JSON-able)."""
    labels = {name: int((geo.patch_label == i).sum()) for i, name in enumerate(geo.patch_label_names)}
    best = inst.best_score
    pair = inst.score_single + inst.score_stereo
    interior = {}
    if "interior_sites" in inst.meta:
        interior = {"interior": {
            "sites": int(inst.meta["interior_sites"]),
            "rejected": dict(inst.meta.get("interior_rejected", {})),
            "reachable": sum(1 for n in inst.meta.get("interior_names", [])
                             if n not in set(inst.meta.get("unreachable_sites", []))),
            "achievable_with": achievable_counts(inst),
            "achievable_rim_only": dict(inst.meta.get("achievable_rim_only", {}))}}
    return {
        "scenario": inst.name,
        "instance_hash": inst.input_hash,
        "patches": {"total": inst.n_patches, "by_label": labels},
        "sites": {"total": inst.n_sites,
                  "unreachable": list(inst.meta.get("unreachable_sites", [])),
                  "dropped_by_standoff": int(inst.meta.get("dropped_by_standoff", 0))},
        "divisions": {"total": inst.n_divisions, "lit": int(inst.division_sun_up.sum()),
                      "length_s": inst.division_length_s},
        "nodes": inst.n_nodes,
        "images": inst.n_images,
        "visible_site_patch_pairs": int(geo.vis_site.shape[0]),
        "qualifying_node_patch_pairs": inst.n_views,
        "achievable": {"max_value": inst.max_value,
                       "patches_pair": int(np.sum((best >= pair - 1e-12) & (pair > 0))),
                       "patches_single_only": int(np.sum((best > 0) & (best < pair - 1e-12))),
                       "patches_none": int(np.sum(best == 0))},
        **interior,
        "stage_s": {k: round(v, 4) for k, v in stage_s.items()},
        "total_s": round(sum(stage_s.values()), 4),
        "from_cache": from_cache,
        "warnings": list(warnings),
    }


def prepare(scenario_path: str | Path, *, cache_dir: str | Path | None = None,
            on_stage: OnStage | None = None, use_cache: bool = True,
            scenario: Scenario | None = None) -> Prepared:
    """Run (or load from the cache) the whole pipeline of one scenario file.

    Parameters
    ----------
    scenario_path : path of the scenario TOML.
    cache_dir : where instances are cached; default ``.skylight-cache`` in the working directory.
    on_stage : called with a :class:`StageEvent` as each stage starts and ends, and for warnings.
    use_cache : False recomputes (and refreshes the cache).
    scenario : the scenario already loaded (and perhaps edited, e.g. another lighting rule);
        ``scenario_path`` still names it in messages and anchors its relative file paths.

    Raises
    ------
    UserError
        Anything wrong with the scenario or a file it references, naming the file and field.
    """
    path = Path(scenario_path)
    emit = on_stage or _noop
    if scenario is not None:
        s = scenario
    else:
        try:
            s = load_scenario(path)
        except ScenarioError as exc:
            raise UserError(str(exc)) from None
    t0 = time.perf_counter()
    input_hash = scenario_hash(s)
    cache = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    stem = cache / f"{s.name}-{input_hash}"
    inst_path, geo_path, sum_path = (stem.with_suffix(x) for x in
                                     (".instance.npz", ".geometry.npz", ".summary.json"))
    if use_cache and inst_path.exists() and geo_path.exists() and sum_path.exists():
        try:
            inst = load_instance(inst_path)
            geo = load_geometry(geo_path)
            summary = json.loads(sum_path.read_text())
        except (ValueError, OSError, KeyError, TypeError):
            pass  # a stale or damaged cache entry is rebuilt below
        else:
            load_s = time.perf_counter() - t0
            emit(StageEvent("cache", "cache", load_s, str(inst_path)))
            summary.update(from_cache=True, cache_load_s=round(load_s, 4))
            for w in summary.get("warnings", []):
                emit(StageEvent("sites", "warning", 0.0, w))
            inst = convert.with_data_budget(inst, s, path)
            summary["instance_hash"] = inst.input_hash
            return Prepared(s, path, inst, geo, summary, dict(summary.get("stage_s", {})),
                            True, tuple(summary.get("warnings", [])))
    warnings: list[str] = []

    def warn(stage: str, message: str) -> None:
        warnings.append(message)
        emit(StageEvent(stage, "warning", 0.0, message))

    timer = _Timer(emit)
    inst, geo, _ = _compute(s, path, timer, input_hash, warn)
    summary = summarize(inst, geo, timer.stage_s, from_cache=False, warnings=warnings)
    cache.mkdir(parents=True, exist_ok=True)
    # unique temporary names, then atomic renames: processes preparing the same scenario at
    # once (scheduler and rover of one mission) never see each other's half-written files;
    # the summary goes last and marks the entry complete
    tag = f".{os.getpid()}.tmp"
    save_instance(inst, inst_path.with_name(inst_path.name + tag))
    save_geometry(geo, geo_path.with_name(geo_path.name + tag))
    sum_path.with_name(sum_path.name + tag).write_text(json.dumps(summary, indent=1))
    for final in (inst_path, geo_path, sum_path):
        os.replace(final.with_name(final.name + tag), final)
    # the data budget is laid on after the cache: the cached instance is the budget-free one
    # (the scenario hash leaves [data] out), so a budget never rebuilds the geometry
    inst = convert.with_data_budget(inst, s, path)
    summary = {**summary, "instance_hash": inst.input_hash}
    return Prepared(s, path, inst, geo, summary, timer.stage_s, False, tuple(warnings))


def light_scene(prep: Prepared) -> Any:
    """The ``planner.image_time.LightScene`` of a prepared scenario: its mesh (the one its
    lighting was computed on), its patches and its sun model, for judging views at any time."""
    import trimesh

    from planner.image_time import LightScene

    g = prep.geometry
    mesh = trimesh.Trimesh(g.mesh_vertices_m, g.mesh_faces, process=False)
    return LightScene(mesh=mesh, patch_centre_m=g.patch_centre_m, patch_normal=g.patch_normal,
                      sun=convert.sun_of(prep.scenario, prep.scenario_path))
