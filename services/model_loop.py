"""The loop that checks the model-value estimate: scenario -> truth, plan -> rendered images.

Owner: model. The scenario's ``[truth]`` becomes planner types here (the one place they meet
for this loop); the truth mesh is cached on disk under the hash of its spec and the prior, so
the second render of a scenario starts at once. Rendering writes one PNG per planned image and
``cameras.json`` with the true pose, intrinsics, time and sun of each, for evaluation only:
the reconstruction step never reads it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.plan import Plan as WirePlan
from schemas.scenario import MeshTruthSpec, PerturbedTruthSpec, Scenario, truth_files
from services import convert
from services.errors import UserError

#: Bumped when the cached truth layout or its generator changes meaning.
TRUTH_FORMAT_VERSION = 1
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

    from planner.model.truth import Truth, build_truth
    from planner.problem import content_hash
    from planner.terrain import build_pit_model
    from services.prepare import DEFAULT_CACHE_DIR

    spec = truth_params_of(s, path)
    key = content_hash(s.model_dump(mode="json", include={"prior", "truth"}),
                       *convert.referenced_files(s), *truth_files(s), TRUTH_FORMAT_VERSION,
                       *(Path(__file__).resolve().parents[1] / "planner" / "model" / f
                         for f in ("truth.py", "noise.py")))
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


def image_name(index: int, img: Any) -> str:
    """The file name of the ``index``-th planned image: order, site, instance image id."""
    return f"img{index:04d}_{img.site}_i{img.image}.png"


@dataclass(frozen=True)
class RenderSummary:
    n_images: int
    out_dir: Path
    render_s: float
    truth_s: float
    rays: int
    lit_share: float


def render_plan(prep: Any, msg: WirePlan, out_dir: Path, *, cache_dir: Path | None = None,
                on_progress: OnProgress = _noop, seed: int = 0) -> RenderSummary:
    """Render every planned image of ``msg`` from the truth of ``prep``'s scenario.

    Writes ``out_dir/<image_name>.png`` and ``out_dir/cameras.json``. The sun of each image is
    the scenario's sun model at the image's own time ``t_s``.
    """
    from PIL import Image

    from planner.model.camera import Pose
    from planner.model.photometry import PhotometryParams, SensorParams
    from planner.model.render import RenderScene, render

    s, path = prep.scenario, prep.scenario_path
    images = [img for v in msg.visits for img in v.images]
    if not images:
        raise UserError("the plan has no images to render")
    t0 = time.perf_counter()
    on_progress(0, len(images), "building the true pit")
    truth = load_truth(s, path, cache_dir)
    scene = RenderScene.from_truth(truth)
    truth_s = time.perf_counter() - t0
    intr = intrinsics_of(s)
    photometry = PhotometryParams.for_body(s.body)
    sensor = SensorParams()
    sun_model = convert.sun_of(s, path)
    t_img = np.array([img.t_s for img in images], dtype=float)
    suns = np.asarray(sun_model.directions_in_site(t_img), dtype=float)
    geo = prep.geometry
    site_index = {n: i for i, n in enumerate(geo.site_names)}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records, rays, lit = [], 0, []
    t1 = time.perf_counter()
    for k, (img, sun) in enumerate(zip(images, suns, strict=True)):
        if img.site not in site_index:
            raise UserError(f"plan image {k}: site {img.site!r} is not a site of the scenario")
        centre = np.asarray(geo.camera_xyz_m[site_index[img.site]], dtype=float)
        pose = Pose.from_aim(centre, img.pan_deg, img.tilt_deg)
        out = render(scene, pose, intr, sun, photometry, sensor, seed=seed * 100003 + k)
        name = image_name(k, img)
        Image.fromarray(out.image).save(out_dir / name)
        rays += out.n_rays
        hit = out.face >= 0
        lit.append(float(out.lit[hit].mean()) if hit.any() else 0.0)
        records.append({
            "name": name, "index": k, "image": img.image, "site": img.site, "t_s": img.t_s,
            "time_utc": convert.utc_iso(img.time_utc), "pan_deg": img.pan_deg,
            "tilt_deg": img.tilt_deg, "patches": list(img.patches),
            "centre_m": centre.tolist(), "site_from_cam": pose.site_from_cam.tolist(),
            "cam_from_site": pose.cam_from_site.tolist(),
            "sun_in_site": (sun / np.linalg.norm(sun)).tolist(),
            "sun_elevation_deg": float(np.degrees(np.arcsin(np.clip(sun[2] / np.linalg.norm(sun), -1, 1)))),
            "exposure_e_per_unit": out.exposure, "lit_share": lit[-1],
            "sky_share": float((~hit).mean())})
        on_progress(k + 1, len(images), name)
    render_s = time.perf_counter() - t1
    cameras = {"scenario": s.name, "scenario_file": str(path), "instance_hash": msg.instance_hash,
               "solver": msg.solver, "body": s.body,
               "intrinsics": {"width_px": intr.width_px, "height_px": intr.height_px,
                              "focal_px": intr.focal_px, "cx_px": intr.cx_px, "cy_px": intr.cy_px,
                              "model": "PINHOLE"},
               "frame": "site (ENU metres); camera axes x right, y down, z forward",
               "images": records}
    (out_dir / CAMERAS_FILE).write_text(json.dumps(cameras, indent=1))
    return RenderSummary(n_images=len(images), out_dir=out_dir, render_s=render_s,
                         truth_s=truth_s, rays=rays, lit_share=float(np.mean(lit)))
