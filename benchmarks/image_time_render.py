"""The renderer as the judge of light at image time: render credited views and look.

Usage (from the repository root)::

    .venv/bin/python benchmarks/image_time_render.py [--rules centre,clipped] [--images 12]
        [--scale 0.5] [--solver greedy] [--out out/image_time_render.json] [scenario.toml ...]

For each scenario (default: every built-in one) and rule, one plan is made and up to
``--images`` of its images (evenly spaced through the plan) are rendered at their scheduled
times (``planner.model.render``: the sun at the image's own time), twice: on the prior mesh the
plan was made on, and on the scenario's true pit. For every credited view in those images it
reads the renderer's per-pixel shadow state at the patch's centre pixel and over the patch's
footprint (``services.onboard.rover_camera``), beside ``planner.image_time.judge_plan``'s verdict.

Columns: views sampled; the judge's valid share (lit and within thresholds) and lit share; the
share whose centre pixel is lit in the prior render (the judge's lighting question asked of the
renderer); how often the judge's lit verdict and the render's agree; the mean lit share of the
footprints (prior); the same two on the truth (what the rover will really see).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.image_time import VALID, credited_views, judge_views  # noqa: E402
from planner.model.camera import project  # noqa: E402
from planner.model.photometry import AlbedoTexture  # noqa: E402
from planner.model.render import RenderScene  # noqa: E402
from planner.solvers import get_solver, solve_checked  # noqa: E402
from schemas.scenario import load_scenario  # noqa: E402
from services.onboard.rover_camera import PixelQualityParams, RoverCamera, footprint_mask  # noqa: E402
from services.pipeline.prepare import light_scene, prepare  # noqa: E402


def look(cam: RoverCamera, inst, views: np.ndarray, image: int, t_s: float
         ) -> tuple[np.ndarray, np.ndarray]:
    """Centre pixel lit (V,) bool and footprint lit share (V,) of the views of one image."""
    node = int(np.searchsorted(inst.node_image_ptr, image, side="right") - 1)
    site = int(inst.node_site[node])
    out, _sun, pose = cam.take(site, float(inst.image_pan_deg[image]),
                               float(inst.image_tilt_deg[image]), t_s, image_seed=1)
    patches = inst.view_patch[views]
    centre = cam.patch_centre_m[patches]
    uv, depth = project(cam.intrinsics, pose, centre)
    h, w = out.image.shape
    col = np.clip(np.floor(uv[:, 0]).astype(int), 0, w - 1)
    row = np.clip(np.floor(uv[:, 1]).astype(int), 0, h - 1)
    near = np.linalg.norm(out.point_m[row, col] - centre, axis=1) < 2.0
    centre_lit = out.lit[row, col] & near & (depth > 0)
    corners_uv, _ = project(cam.intrinsics, pose, cam.patch_corners_m[patches].reshape(-1, 3))
    corners_uv = corners_uv.reshape(-1, 4, 2)
    share = np.zeros(len(patches))
    for i in range(len(patches)):
        m = footprint_mask(corners_uv[i], (h, w)) & (out.face >= 0)
        share[i] = float(out.lit[m].mean()) if m.any() else 0.0
    return centre_lit, share


def run(path: Path, rule: str, solver: str, n_images: int, scale: float, cache: Path) -> dict:
    s = load_scenario(path)
    s = s.model_copy(update={"sun": s.sun.model_copy(update={"lighting_rule": rule})})
    prep = prepare(path, cache_dir=cache, scenario=s)
    inst = prep.instance
    plan, _ = solve_checked(get_solver(solver), inst, time_limit_s=5, seed=0)
    cv = credited_views(inst, plan)
    judged = judge_views(inst, light_scene(prep), cv)
    truth_cam = RoverCamera.from_prepared(prep, params=PixelQualityParams(render_scale=scale),
                                          cache_dir=cache)
    g = prep.geometry
    tex = truth_cam.scene.texture
    prior_mesh = light_scene(prep).mesh
    prior_cam = dataclasses.replace(truth_cam, scene=RenderScene.from_mesh(
        prior_mesh, AlbedoTexture(albedo=tex.albedo, contrast=tex.contrast,
                                  scale_m=tex.scale_m, seed=tex.seed)))
    assert g.patch_centre_m.shape[0] == inst.n_patches
    images = np.unique(cv.image)
    pick = images[np.linspace(0, images.size - 1, min(n_images, images.size)).astype(int)]
    rows = {"judge": [], "judge_lit": [], "prior_centre": [], "prior_share": [], "truth_centre": [],
            "truth_share": []}
    for image in pick:
        sel = np.flatnonzero(cv.image == image)
        t_s = float(cv.t_s[sel[0]])
        pc, ps = look(prior_cam, inst, cv.view[sel], int(image), t_s)
        tc, ts = look(truth_cam, inst, cv.view[sel], int(image), t_s)
        rows["judge"] += (judged.reason[sel] == VALID).tolist()
        rows["judge_lit"] += np.isfinite(judged.incidence_deg[sel]).tolist()
        rows["prior_centre"] += pc.tolist()
        rows["prior_share"] += ps.tolist()
        rows["truth_centre"] += tc.tolist()
        rows["truth_share"] += ts.tolist()
    r = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    agree = float(np.mean(r["judge_lit"] == r["prior_centre"]))
    return {"scenario": inst.name, "rule": rule, "images": int(pick.size),
            "views": int(r["judge"].size), "judge_valid_pct": 100 * float(r["judge"].mean()),
            "judge_lit_pct": 100 * float(r["judge_lit"].mean()),
            "prior_centre_lit_pct": 100 * float(r["prior_centre"].mean()),
            "judge_agrees_with_prior_render_pct": 100 * agree,
            "prior_footprint_lit_pct": 100 * float(r["prior_share"].mean()),
            "truth_centre_lit_pct": 100 * float(r["truth_centre"].mean()),
            "truth_footprint_lit_pct": 100 * float(r["truth_share"].mean())}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", type=Path)
    ap.add_argument("--rules", default="centre,clipped")
    ap.add_argument("--solver", default="greedy")
    ap.add_argument("--images", type=int, default=12)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--cache-dir", type=Path, default=ROOT / ".skylight-cache")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    paths = a.scenarios or sorted((ROOT / "scenarios").glob("*.toml")) + sorted(
        (ROOT / "scenarios" / "variants").glob("*.toml"))
    print(f"{'scenario':<16} {'rule':<8} {'views':>6} {'judge %':>8} {'lit %':>6} {'prior c%':>9} "
          f"{'agree %':>8} {'prior fp%':>10} {'truth c%':>9} {'truth fp%':>10}")
    rows = []
    for path in paths:
        for rule in a.rules.split(","):
            r = run(path, rule, a.solver, a.images, a.scale, a.cache_dir)
            rows.append(r)
            print(f"{r['scenario']:<16} {rule:<8} {r['views']:>6} {r['judge_valid_pct']:>8.1f} "
                  f"{r['judge_lit_pct']:>6.1f} "
                  f"{r['prior_centre_lit_pct']:>9.1f} "
                  f"{r['judge_agrees_with_prior_render_pct']:>8.1f} "
                  f"{r['prior_footprint_lit_pct']:>10.1f} {r['truth_centre_lit_pct']:>9.1f} "
                  f"{r['truth_footprint_lit_pct']:>10.1f}", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
