"""The loop that checks the model-value estimate: scenario -> truth, plan -> rendered images.

The scenario's ``[truth]`` becomes planner types here (the one place they meet
for this loop); the truth mesh is cached on disk under the hash of its spec and the prior, so
the second render of a scenario starts at once. Rendering writes one PNG per planned image and
``cameras.json`` with the true pose, intrinsics, time and sun of each, for evaluation only:
the reconstruction step never reads it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.plan import Plan as WirePlan
from schemas.scenario import MeshTruthSpec, PerturbedTruthSpec, Scenario, truth_files
from services.pipeline import convert
from services.pipeline.errors import UserError

#: Bumped when the cached truth layout or its generator changes meaning.
TRUTH_FORMAT_VERSION = 2
CAMERAS_FILE = "cameras.json"

#: Called with (done, total, message) as a long step advances.
OnProgress = Callable[[int, int, str], None]


def _noop(done: int, total: int, message: str) -> None:
    pass


def truth_params_of(s: Scenario, path: Path) -> Any:
    """The planner spec (``TruthParams`` or ``TruthMeshFile``) of ``[truth]``."""
    from planner.model.truth import TruthMeshFile, TruthParams

    t = s.truth
    if t is None:
        raise UserError(f"{path}: no [truth] table: the scenario has no true pit to render or "
                        "judge against; add one (kind = \"perturbed\" or \"mesh\")")
    common = {"seed": t.seed, "albedo": t.albedo, "albedo_contrast": t.albedo_contrast,
              "albedo_scale_m": t.albedo_scale_m}
    if isinstance(t, MeshTruthSpec):
        return convert._wrap(path, "truth", TruthMeshFile, path=t.file, scale=t.scale,
                             offset_m=tuple(t.offset_m), **common)
    assert isinstance(t, PerturbedTruthSpec)
    return convert._wrap(path, "truth", TruthParams, roughness_m=t.roughness_m,
                         roughness_scale_m=t.roughness_scale_m,
                         layer_thickness_m=tuple(t.layer_thickness_m), ledge_m=t.ledge_m,
                         talus_height_m=t.talus_height_m, talus_slope_deg=t.talus_slope_deg,
                         boulders=t.boulders, boulder_radius_m=tuple(t.boulder_radius_m),
                         mesh_step_m=t.mesh_step_m, **common)


def load_truth(s: Scenario, path: Path, cache_dir: Path | None = None) -> Any:
    """The scenario's true pit (``planner.model.truth.Truth``), from the cache when unchanged."""
    import trimesh

    import planner.model as model_pkg
    from planner.model.truth import Truth, build_truth
    from planner.problem import content_hash
    from planner.terrain import build_pit_model
    from services.pipeline.prepare import DEFAULT_CACHE_DIR

    spec = truth_params_of(s, path)
    key = content_hash(s.model_dump(mode="json", include={"prior", "truth"}),
                       *convert.referenced_files(s), *truth_files(s), TRUTH_FORMAT_VERSION,
                       *(Path(model_pkg.__file__).parent / f for f in ("truth.py", "noise.py")))
    cache = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    file = cache / f"{s.name}-truth-{key}.npz"
    if file.exists():
        try:
            with np.load(file, allow_pickle=False) as d:
                head = json.loads(bytes(d["header"]).decode())
                return Truth(mesh=trimesh.Trimesh(d["vertices"], d["faces"], process=False),
                             in_pit=d["in_pit"], **head)
        except (OSError, ValueError, KeyError):
            pass  # a damaged entry is rebuilt
    try:
        model = build_pit_model(convert.prior_of(s, path))
        truth = build_truth(model, spec)
    except ValueError as exc:
        raise UserError(f"{path}: truth: {exc}") from None
    cache.mkdir(parents=True, exist_ok=True)
    head = {"rim_z_m": truth.rim_z_m, "floor_z_m": truth.floor_z_m, "seed": truth.seed,
            "albedo": truth.albedo, "albedo_contrast": truth.albedo_contrast,
            "albedo_scale_m": truth.albedo_scale_m}
    tmp = file.with_name(file.name + ".tmp.npz")
    np.savez(tmp, vertices=np.asarray(truth.mesh.vertices), faces=np.asarray(truth.mesh.faces),
             in_pit=truth.in_pit, header=np.frombuffer(json.dumps(head).encode(), np.uint8))
    tmp.replace(file)
    return truth


def intrinsics_of(s: Scenario) -> Any:
    from planner.model.camera import Intrinsics

    c = s.camera
    return Intrinsics.from_fov(c.fov_h_deg, c.fov_v_deg, c.width_px, c.height_px)


def image_name(index: int, img: Any, suffix: str = ".png") -> str:
    """The file name of the ``index``-th planned image: order, site, instance image id."""
    return f"img{index:04d}_{img.site}_i{img.image}{suffix}"


def image_suffix(s: Scenario) -> str:
    """How the rover encodes its images, as the ground receives them: ``.jpg`` where the
    scenario's data budget says ``encoding = "jpeg"``, else ``.png`` (lossless)."""
    return ".jpg" if s.data is not None and s.data.encoding == "jpeg" else ".png"


def save_image(image: np.ndarray, path: Path, s: Scenario) -> None:
    """Write one rendered image in the scenario's encoding (:func:`image_suffix`)."""
    from PIL import Image

    if path.suffix == ".jpg":
        assert s.data is not None
        Image.fromarray(image).save(path, quality=s.data.jpeg_quality)
    else:
        Image.fromarray(image).save(path)


@dataclass(frozen=True)
class RenderSummary:
    n_images: int
    out_dir: Path
    render_s: float
    truth_s: float
    rays: int
    lit_share: float


def predicted_scores(prep: Any, msg: WirePlan) -> np.ndarray:
    """(P,) the plan's predicted score per patch: 0, 0.5 (one view) or 1 (a stereo pair).

    From the one scoring function (``planner.scoring.score_route``) on the plan's nodes.
    """
    from planner.scoring import score_route
    from services.pipeline import plan_io
    plan = plan_io.plan_from_wire(prep.instance, msg)
    return np.asarray(score_route(prep.instance, plan.nodes).status, dtype=float) / 2.0


def render_plan(prep: Any, msg: WirePlan, out_dir: Path, *, cache_dir: Path | None = None,
                on_progress: OnProgress = _noop, seed: int = 0,
                select: slice | None = None) -> RenderSummary:
    """Render every planned image of ``msg`` from the truth of ``prep``'s scenario.

    Writes ``out_dir/<image_name>.png`` and ``out_dir/cameras.json``. The sun of each image is
    the scenario's sun model at the image's own time ``t_s``. ``select`` renders only a slice
    of the plan's images (in plan order; names keep their plan index). ``cameras.json`` also
    keeps the plan's predicted score per patch, for the evaluation.
    """
    from services.pipeline import plan_io

    images = plan_io.arrived_images(prep.instance, plan_io.plan_from_wire(prep.instance, msg),
                                    [img for v in msg.visits for img in v.images])
    order = list(range(len(images)))[select or slice(None)]
    if not order:
        raise UserError("the plan has no images to render" if not images else
                        f"the selection {select} leaves none of the plan's {len(images)} images")
    return render_images(prep, [(k, images[k]) for k in order], predicted_scores(prep, msg),
                         out_dir, cache_dir=cache_dir, on_progress=on_progress, seed=seed,
                         meta={"instance_hash": msg.instance_hash, "solver": msg.solver})


def _standing_cameras(truth: Any, geo: Any) -> np.ndarray:
    """(L, 3) camera centres standing on the true ground (planner.model.stand): the planned
    camera moved up or down by the true ground's difference from the prior's. On the rim the
    two agree and the planned centre is kept exactly."""
    from planner.model.stand import true_ground_z_m

    cam = np.array(geo.camera_xyz_m, dtype=float)
    ground = np.asarray(geo.site_xyz_m, dtype=float)
    z = true_ground_z_m(truth.mesh, ground[:, :2], ground[:, 2])
    shift = z - ground[:, 2]
    moved = np.abs(shift) > 1e-3
    cam[moved, 2] += shift[moved]
    return cam


def render_images(prep: Any, images: list[tuple[int, Any]], predicted: np.ndarray,
                  out_dir: Path, *, cache_dir: Path | None = None,
                  on_progress: OnProgress = _noop, seed: int = 0,
                  meta: dict[str, Any] | None = None) -> RenderSummary:
    """Render ``(index, schemas.plan.PlannedImage)`` pairs; see :func:`render_plan`."""
    from planner.model.camera import Pose
    from planner.model.photometry import PhotometryParams, SensorParams
    from planner.model.render import RenderScene, render

    s, path = prep.scenario, prep.scenario_path
    t0 = time.perf_counter()
    on_progress(0, len(images), "building the true pit")
    truth = load_truth(s, path, cache_dir)
    scene = RenderScene.from_truth(truth)
    truth_s = time.perf_counter() - t0
    intr = intrinsics_of(s)
    photometry = PhotometryParams.for_body(s.body)
    sensor = SensorParams()
    sun_model = convert.sun_of(s, path)
    t_img = np.array([img.t_s for _, img in images], dtype=float)
    suns = np.asarray(sun_model.directions_in_site(t_img), dtype=float)
    geo = prep.geometry
    site_index = {n: i for i, n in enumerate(geo.site_names)}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in [*out_dir.glob("img*.png"), *out_dir.glob("img*.jpg")]:
        old.unlink()  # a folder re-used for another image set must not mix the two
    records, rays, lit = [], 0, []
    t1 = time.perf_counter()
    stand = _standing_cameras(truth, geo)
    # image encoding (PNG's zlib: a fifth of the render stage) runs on a thread of its own
    # while the next image is traced (PIL releases the GIL while it encodes); the same files
    with ThreadPoolExecutor(max_workers=1) as writer:
        saved: list[Future[None]] = []
        for n_done, ((k, img), sun) in enumerate(zip(images, suns, strict=True)):
            if img.site not in site_index:
                raise UserError(f"plan image {k}: site {img.site!r} is not a site of the scenario")
            centre = stand[site_index[img.site]]
            pose = Pose.from_aim(centre, img.pan_deg, img.tilt_deg)
            out = render(scene, pose, intr, sun, photometry, sensor, seed=seed * 100003 + k)
            name = image_name(k, img, image_suffix(s))
            saved.append(writer.submit(save_image, out.image, out_dir / name, s))
            rays += out.n_rays
            hit = out.face >= 0
            lit.append(float(out.lit[hit].mean()) if hit.any() else 0.0)
            unit = sun / np.linalg.norm(sun)
            records.append({
                "name": name, "index": k, "image": img.image, "site": img.site, "t_s": img.t_s,
                "time_utc": convert.utc_iso(img.time_utc), "pan_deg": img.pan_deg,
                "tilt_deg": img.tilt_deg, "patches": list(img.patches),
                "centre_m": centre.tolist(), "site_from_cam": pose.site_from_cam.tolist(),
                "cam_from_site": pose.cam_from_site.tolist(), "sun_in_site": unit.tolist(),
                "sun_elevation_deg": float(np.degrees(np.arcsin(np.clip(unit[2], -1, 1)))),
                "exposure_e_per_unit": out.exposure, "lit_share": lit[-1],
                "sky_share": float((~hit).mean())})
            on_progress(n_done + 1, len(images), name)
        for f in saved:
            f.result()  # a failed write is raised here
    render_s = time.perf_counter() - t1
    cameras = {"scenario": s.name, "scenario_file": str(path), **(meta or {}), "body": s.body,
               "intrinsics": {"width_px": intr.width_px, "height_px": intr.height_px,
                              "focal_px": intr.focal_px, "cx_px": intr.cx_px, "cy_px": intr.cy_px,
                              "model": "PINHOLE"},
               "frame": "site (ENU metres); camera axes x right, y down, z forward",
               "images": records,
               "plan_patch_predicted": np.asarray(predicted, float).tolist()}
    (out_dir / CAMERAS_FILE).write_text(json.dumps(cameras, indent=1))
    return RenderSummary(n_images=len(images), out_dir=out_dir, render_s=render_s,
                         truth_s=truth_s, rays=rays, lit_share=float(np.mean(lit)) if lit else 0.0)


# ----- reconstruction ------------------------------------------------------------------------

RECONSTRUCTION_FILE = "reconstruction.json"
MODEL_FILE = "model.ply"
SPARSE_FILE = "sparse.ply"


def write_ply(path: Path, points: np.ndarray, grey: np.ndarray | None = None,
              rgb: np.ndarray | None = None) -> Path:
    import trimesh

    colors = None
    if rgb is not None:
        colors = np.c_[rgb, np.full(len(rgb), 255)].astype(np.uint8)
    elif grey is not None and len(grey) == len(points):
        g = np.asarray(grey, dtype=np.uint8)
        colors = np.c_[g, g, g, np.full(g.size, 255, np.uint8)]
    trimesh.PointCloud(np.asarray(points, float).reshape(-1, 3), colors=colors).export(path)
    return path


def footprint_pairs(prep: Any, images: list[tuple[int, Any]],
                    pair_params: Any = None) -> list[tuple[str, str]]:
    """The image pairs worth matching: footprints overlapping on the prior, from the plan.

    ``images`` are ``(plan index, schemas.plan.PlannedImage)``; the names are
    :func:`image_name`'s. See :mod:`planner.model.pairs` (nothing true is read).
    """
    from planner.model.pairs import image_footprints, overlapping_pairs

    geo = prep.geometry
    site_index = {n: i for i, n in enumerate(geo.site_names)}
    sites = np.array([site_index.get(img.site, -1) for _, img in images], dtype=np.int64)
    centres = np.array([geo.camera_xyz_m[s] if s >= 0 else np.zeros(3) for s in sites])
    feet = image_footprints(centres, np.array([img.pan_deg for _, img in images]),
                            np.array([img.tilt_deg for _, img in images]), sites,
                            intrinsics_of(prep.scenario), geo.patch_centre_m, geo.patch_normal,
                            geo.vis_site, geo.vis_patch, prep.scenario.camera.max_range_m,
                            **({} if pair_params is None else
                               {"margin_px": pair_params.margin_px}))
    names = [image_name(k, img, image_suffix(prep.scenario)) for k, img in images]
    return [(names[i], names[j]) for i, j in overlapping_pairs(feet, sites, pair_params)]


def reconstruct_images(image_dir: Path, out_dir: Path, params: Any = None,
                       on_progress: Callable[[str, int, int], None] | None = None,
                       pairs: list[tuple[str, str]] | None = None,
                       prior_centres_m: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """Run :func:`planner.model.reconstruct.reconstruct` and write its outputs.

    Writes ``out_dir/model.ply`` (the fused dense cloud, SfM frame), ``sparse.ply``,
    ``reconstruction.json`` (per-image status and reasons, SfM camera centres, timing) and the
    COLMAP workspace under ``out_dir/colmap``. Returns the JSON-able summary. A reconstruction
    that finds no model still writes the report (and no PLY); it is not an error. ``pairs``
    restricts matching to those image pairs (:func:`footprint_pairs`); ``prior_centres_m``
    (the rover's pose estimates, :func:`estimated_centres`) judges the mapping
    (:func:`planner.model.reconstruct.reconstruct`).
    """
    from planner.model.reconstruct import ReconstructParams, reconstruct

    params = params or ReconstructParams()
    image_dir, out_dir = Path(image_dir), Path(out_dir)
    if not image_dir.is_dir():
        raise UserError(f"{image_dir}: no such folder of images")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        r = reconstruct(image_dir, out_dir / "colmap", params,
                        on_progress=on_progress or (lambda s, d, n: None), pairs=pairs,
                        prior_centres_m=prior_centres_m)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    total_s = time.perf_counter() - t0
    for f in (MODEL_FILE, SPARSE_FILE):
        (out_dir / f).unlink(missing_ok=True)
    if r.points.shape[0]:
        write_ply(out_dir / MODEL_FILE, r.points, r.colors)
        write_ply(out_dir / SPARSE_FILE, r.sparse_points)
    n = len(r.images)
    summary = {
        "image_dir": str(image_dir.resolve()), "colmap_dir": str(out_dir / "colmap"),
        "images": n, "registered": r.n_registered,
        "registered_share": r.n_registered / n if n else 0.0, "models": r.models,
        "matcher": r.matcher, "matched_pairs": None if pairs is None else len(pairs),
        "focal_px": r.focal_px, "dense_pairs": r.dense_pairs,
        "prior_rms_m": finite_or_none(r.prior_rms_m), "remapped": r.remapped,
        "first_prior_rms_m": finite_or_none(r.first_prior_rms_m),
        "points": int(r.points.shape[0]), "sparse_points": int(r.sparse_points.shape[0]),
        "timing_s": {k: round(v, 3) for k, v in r.timing_s.items()},
        "total_s": round(total_s, 3),
        "model_file": str(out_dir / MODEL_FILE) if r.points.shape[0] else None,
        "cameras_sfm": {name: {"centre": c.tolist(), "cam_from_world": m.tolist()}
                        for name, (c, m) in r.cameras.items()},
        "image_status": [{"name": s.name, "keypoints": s.keypoints,
                          "verified_pairs": s.verified_pairs, "best_inliers": s.best_inliers,
                          "model": s.model, "reason": s.reason} for s in r.images],
        "problems": reconstruction_problems(r, params.max_prior_rms_m),
    }
    (out_dir / RECONSTRUCTION_FILE).write_text(json.dumps(summary, indent=1))
    return summary


def finite_or_none(x: Any) -> float | None:
    """``x``, or None where it is missing or not a number (JSON has no NaN)."""
    return None if x is None or not np.isfinite(x) else float(x)


def rover_estimates(cams: dict[str, Any], pose_error: Any = None
                    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The rover's estimates of its camera poses from a ``cameras.json``: image name ->
    (centre (3,), cam_from_site (3, 3)), site frame. The true poses with the seeded per-site
    error of ``pose_error`` (``planner.model.pose_estimate.PoseErrorParams``), over every image
    of the plan, so an image's error does not depend on which others registered."""
    from planner.model.pose_estimate import estimated_poses

    records = cams["images"]
    est_c, est_r = estimated_poses(
        np.array([c["centre_m"] for c in records], dtype=float),
        np.array([np.asarray(c["cam_from_site"], float)[:, :3] for c in records]),
        np.array([c["site"] for c in records]), pose_error)
    return {c["name"]: (est_c[i], est_r[i]) for i, c in enumerate(records)}


def estimated_centres(cams: dict[str, Any], pose_error: Any = None) -> dict[str, np.ndarray]:
    """The centres of :func:`rover_estimates`: what the mapping is judged by, and the same
    estimates the evaluation aligns from."""
    return {name: c for name, (c, _) in rover_estimates(cams, pose_error).items()}


def reconstruction_problems(r: Any, max_prior_rms_m: float) -> list[str]:
    """Plain sentences for a bad image set (too few registered, several models)."""
    out = []
    n = len(r.images)
    if not r.models:
        out.append(f"no model: none of the {n} images could be put together (too few "
                   "matches between them)")
        return out
    if r.n_registered < 0.9 * n:
        out.append(f"only {r.n_registered} of {n} images registered in the main model")
    if len(r.models) > 1:
        out.append(f"{len(r.models)} disconnected models ({', '.join(map(str, r.models))} "
                   "images): the image set falls apart into groups that share too few features")
    if r.n_registered < 3:
        out.append("fewer than 3 registered images: the model cannot be aligned to the truth")
    if r.remapped:
        out.append(f"the fast mapping's model had its cameras {r.first_prior_rms_m:.1f} m RMS "
                   f"from the rover's pose estimates; mapped again with the default options "
                   f"(kept: {r.prior_rms_m:.1f} m)")
    if r.prior_rms_m > max_prior_rms_m:
        out.append(f"the model's cameras are {r.prior_rms_m:.1f} m RMS from the rover's pose "
                   f"estimates (more than {max_prior_rms_m:g} m): its geometry is likely wrong")
    return out


# ----- evaluation ----------------------------------------------------------------------------

def read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: no such {what}") from None
    except ValueError as exc:
        raise UserError(f"{path}: not a valid {what} ({exc})") from None


def load_points(path: Path) -> np.ndarray:
    import trimesh

    try:
        cloud = trimesh.load(path)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise UserError(f"{path}: not a readable point cloud ({exc})") from None
    return np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))), dtype=float).reshape(-1, 3)


def evaluate_model_dir(model_dir: Path, scenario_path: Path, *, cameras_path: Path | None = None,
                       params: Any = None, cache_dir: Path | None = None,
                       prep: Any = None, pose_error: Any = None) -> tuple[dict[str, Any], Any]:
    """Evaluate ``model_dir`` (``skylight reconstruct --out``) against the scenario's truth.

    The headline alignment starts from the rover's own pose estimates (the true poses of
    ``cameras.json`` with the seeded error of ``pose_error``, a
    ``planner.model.pose_estimate.PoseErrorParams``; default its defaults); the alignment from
    the true poses is reported beside it as ``upper_bound``. Returns (JSON-able summary,
    ``planner.model.evaluate.Evaluation``).
    """
    from planner.model.evaluate import EvalParams, evaluate_model, lit_share_under_views
    from planner.model.pose_estimate import PoseErrorParams
    from services.pipeline.prepare import prepare

    model_dir = Path(model_dir)
    rec = read_json(model_dir / RECONSTRUCTION_FILE, "reconstruction report")
    cams_file = Path(cameras_path) if cameras_path else Path(rec["image_dir"]) / CAMERAS_FILE
    cams = read_json(cams_file, "cameras file")
    prep = prep or prepare(scenario_path, cache_dir=cache_dir)
    if cams.get("scenario") != prep.scenario.name:
        raise UserError(f"{cams_file}: images of scenario {cams.get('scenario')!r}, but "
                        f"{scenario_path} is {prep.scenario.name!r}")
    params = params or EvalParams()
    pose_error = pose_error or PoseErrorParams()
    records = {c["name"]: c for c in cams["images"]}
    names = [n for n in rec["cameras_sfm"] if n in records]
    if len(names) < 3:
        raise UserError(f"{model_dir}: {len(names)} registered image(s) with a true pose in "
                        f"{cams_file}; aligning needs at least 3 (see {RECONSTRUCTION_FILE})")
    if rec.get("model_file") is None or not (model_dir / MODEL_FILE).exists():
        raise UserError(f"{model_dir}: no {MODEL_FILE} (the reconstruction found no model)")
    points = load_points(model_dir / MODEL_FILE)
    sfm_c = np.array([rec["cameras_sfm"][n]["centre"] for n in names])
    true_c = np.array([records[n]["centre_m"] for n in names], dtype=float)
    sfm_r = np.array([np.asarray(rec["cameras_sfm"][n]["cam_from_world"])[:, :3] for n in names])
    true_r = np.array([np.asarray(records[n]["cam_from_site"], float)[:, :3] for n in names])
    est = rover_estimates(cams, pose_error)
    est_c = np.array([est[n][0] for n in names])
    est_r = np.array([est[n][1] for n in names])
    truth = load_truth(prep.scenario, prep.scenario_path, cache_dir)
    inst, geo = prep.instance, prep.geometry
    predicted = np.asarray(cams.get("plan_patch_predicted", np.zeros(inst.n_patches)), float)
    if predicted.shape[0] != inst.n_patches:
        raise UserError(f"{cams_file}: plan_patch_predicted has {predicted.shape[0]} patches, "
                        f"the instance {inst.n_patches}")
    t0 = time.perf_counter()
    try:
        ev = evaluate_model(points, sfm_c, true_c, truth.mesh, truth.in_pit,
                            geo.patch_centre_m, predicted, inst.best_score > 0, params,
                            patch_size_m=prep.scenario.patches.size_m, sfm_rotations=sfm_r,
                            true_rotations=true_r, estimated_centres_m=est_c,
                            estimated_rotations=est_r)
    except ValueError as exc:
        raise UserError(f"{model_dir}: {exc}") from None
    assert ev.samples is not None
    lit, lit_per_image = lit_share_under_views(
        truth.mesh, ev.samples, [np.asarray(c["patches"], np.int64) for c in cams["images"]],
        np.array([c["sun_in_site"] for c in cams["images"]], dtype=float))

    def pct(x: float) -> float:
        return 100.0 * x

    by_voxel = {f"{v:g}": {"coverage_pct": pct(f.coverage), "wall_coverage_pct": pct(f.wall_coverage),
                           "coverage_achievable_pct": pct(f.coverage_achievable),
                           "not_in_truth_pct": pct(f.not_in_truth)}
                for v, f in ev.by_voxel.items()}
    upper = None
    if ev.upper_bound is not None:
        upper = {"camera_rms_m": ev.upper_bound.camera_rms_m,
                 **{f"{v:g}": {"coverage_pct": pct(f.coverage),
                               "wall_coverage_pct": pct(f.wall_coverage),
                               "coverage_achievable_pct": pct(f.coverage_achievable),
                               "not_in_truth_pct": pct(f.not_in_truth)}
                    for v, f in ev.upper_bound.figures.items()}}
    head = ev.upper_bound.figures[params.voxel_m] if ev.upper_bound is not None else None
    summary = {
        "scenario": prep.scenario.name, "model_dir": str(model_dir), "voxel_m": params.voxel_m,
        "images": rec["images"], "registered": rec["registered"],
        "wall_coverage_pct": pct(ev.wall_coverage), "coverage_pct": pct(ev.coverage),
        "coverage_achievable_pct": pct(ev.coverage_achievable),
        "not_in_truth_pct": pct(ev.not_in_truth), "by_voxel": by_voxel,
        "aligned_from": ev.aligned_from,
        "pose_error": {"position_error_m": pose_error.position_error_m,
                       "vertical_error_m": pose_error.vertical_error_m,
                       "heading_error_deg": pose_error.heading_error_deg,
                       "tilt_error_deg": pose_error.tilt_error_deg,
                       "pointing_error_deg": pose_error.pointing_error_deg,
                       "seed": pose_error.seed},
        "upper_bound": upper,
        "upper_bound_wall_coverage_pct": None if head is None else pct(head.wall_coverage),
        "upper_bound_coverage_achievable_pct": (None if head is None
                                                else pct(head.coverage_achievable)),
        "lit_share_under_views_pct": pct(lit),
        "lit_share_per_image": [None if not np.isfinite(x) else float(x) for x in lit_per_image],
        "points": ev.n_points,
        "camera_rms_m": ev.camera_rms_m, "cameras_used": ev.cameras_used,
        "scale_m_per_unit": ev.scale,
        "icp_rms_m": ev.icp_rms_m, "spearman": ev.spearman,
        "class_mean_coverage": {f"{k:g}": {"patches": n, "mean_coverage": m}
                                for k, (n, m) in ev.class_mean.items()},
        "patch_predicted": ev.patch_predicted.tolist(),
        "patch_coverage": [None if not np.isfinite(x) else float(x) for x in ev.patch_coverage],
        "transform_site_from_sfm": ev.transform.tolist(),
        "evaluate_s": round(time.perf_counter() - t0, 3),
    }
    return summary, ev


# ----- rerun ---------------------------------------------------------------------------------

def record_model(target: str, image_dir: Path, *, truth: Any = None,
                 aligned_m: np.ndarray | None = None, distance_m: np.ndarray | None = None,
                 voxel_m: float = 0.2) -> int:
    """Log the rendered images under their cameras and, when given, the truth and the aligned
    cloud coloured by distance, to a Rerun target (``.rrd`` file, ``spawn``, ``serve``, ...).

    Returns the number of images logged.
    """
    from PIL import Image

    from ground.model_log import log_camera_images, log_model_vs_truth
    from ground.rerun_sink import open_sink

    image_dir = Path(image_dir)
    cams = read_json(image_dir / CAMERAS_FILE, "cameras file")
    if str(target).endswith(".rrd"):
        Path(target).parent.mkdir(parents=True, exist_ok=True)
    sink = open_sink(target)
    try:
        records = [c for c in cams["images"] if (image_dir / c["name"]).exists()]
        images = (np.asarray(Image.open(image_dir / c["name"])) for c in records)
        n = log_camera_images(sink, records, images, float(cams["intrinsics"]["focal_px"]))
        if truth is not None and aligned_m is not None and distance_m is not None:
            log_model_vs_truth(sink, np.asarray(truth.mesh.vertices), np.asarray(truth.mesh.faces),
                               aligned_m, distance_m, voxel_m=voxel_m)
    finally:
        sink.close()
    return n
