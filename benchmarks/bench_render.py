"""Renderer speed against raw Embree on the same rays, on the reference scenario's images.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_render.py [--scenario scenarios/lacus_mortis.toml]
        [--first 20] [--images 6] [--reps 3]

Takes ``--images`` images from the ``--first``-th on of a routing plan of the scenario (the scenario's camera
resolution, 1024x768 by default) and, interleaved rep by rep in one process so machine noise
hits both alike: the whole render (primary rays, shading, shadow rays, albedo texture, sensor)
and raw Embree alone on the same primary rays and the same shadow rays (the two queries the
renderer makes). Prints median seconds per image, rays per second of each, and their ratio,
plus the renderer's median time per step.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "lacus_mortis.toml")
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--first", type=int, default=20,
                    help="skip the plan's first images (the first are often at sunrise, sun down)")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()

    from planner.lighting import embree_intersector
    from planner.model.camera import Pose, pixel_rays
    from planner.model.photometry import PhotometryParams, SensorParams
    from planner.model.render import SHADOW_LIFT_PER_M, RenderScene, cast_primary, render
    from planner.solvers import solve_checked
    from services import convert, plan_io
    from services.model_loop import intrinsics_of, load_truth
    from services.prepare import prepare

    prep = prepare(args.scenario)
    plan, score = solve_checked("routing", prep.instance, time_limit_s=5.0)
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    images = [img for v in msg.visits for img in v.images][args.first: args.first + args.images]
    truth = load_truth(prep.scenario, prep.scenario_path)
    scene = RenderScene.from_truth(truth)
    intr = intrinsics_of(prep.scenario)
    law = PhotometryParams.for_body(prep.scenario.body)
    sun_model = convert.sun_of(prep.scenario, prep.scenario_path)
    site = {n: i for i, n in enumerate(prep.geometry.site_names)}
    wrap = embree_intersector(scene.mesh)._scene
    t_full, t_raw, n_rays, steps = [], [], [], {}
    for _ in range(args.reps):
        for k, img in enumerate(images):
            pose = Pose.from_aim(prep.geometry.camera_xyz_m[site[img.site]], img.pan_deg,
                                 img.tilt_deg)
            sun = sun_model.directions_in_site(np.array([img.t_s]))[0]
            t0 = time.perf_counter()
            out = render(scene, pose, intr, sun, law, SensorParams(), seed=k)
            t_full.append(time.perf_counter() - t0)
            n_rays.append(out.n_rays)
            for name, v in out.timing_s.items():
                steps.setdefault(name, []).append(v)
            # raw Embree on the same rays: the primary query, then the shadow query
            dirs = pixel_rays(intr, pose).astype(np.float32)
            origins = np.broadcast_to(pose.centre_m, dirs.shape)
            face, dist, _ = cast_primary(scene, origins, dirs)
            # shadow rays from the hits facing the sun (the renderer's candidates, less its
            # facet test, so a few more rays than it casts)
            cand = (face >= 0) & (np.nan_to_num(out.incidence_deg.ravel(), nan=180.0) < 90.0)
            pts = (pose.centre_m + dirs[cand] * dist[cand, None]).astype(np.float64)
            lift = np.maximum(0.01, SHADOW_LIFT_PER_M * dist[cand])[:, None]
            shadow_o = pts + lift * scene.face_normals[face[cand]]
            sun_dirs = np.broadcast_to((sun / np.linalg.norm(sun)).astype(np.float32),
                                       shadow_o.shape)
            t1 = time.perf_counter()
            wrap.run(origins, dirs, output=1)
            wrap.run(shadow_o, sun_dirs, query="OCCLUDED")
            t_raw.append(time.perf_counter() - t1)
    med_full, med_raw = statistics.median(t_full), statistics.median(t_raw)
    rays = statistics.median(n_rays)
    print(f"{len(images)} images x {args.reps} reps at {intr.width_px}x{intr.height_px}, "
          f"{len(scene.mesh.faces)} truth faces")
    print(f"  renderer   {med_full:.3f} s per image, {rays / med_full / 1e6:.2f} Mrays/s")
    print(f"  raw Embree {med_raw:.3f} s per image, {rays / med_raw / 1e6:.2f} Mrays/s "
          "(the same primary rays + shadow rays from the same sunward hits)")
    print(f"  renderer / raw Embree rays per second: {med_raw / med_full:.2f}")
    print("  renderer steps (median s): " + ", ".join(
        f"{k} {statistics.median(v):.3f}" for k, v in steps.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
