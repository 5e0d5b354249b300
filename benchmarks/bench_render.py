"""Renderer speed against raw Embree on the same rays, on the reference scenario's images.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_render.py [--scenario scenarios/lacus_mortis.toml]
        [--first 20] [--images 6] [--reps 3] [--threads 2] [--baseline REV]

Takes ``--images`` images from the ``--first``-th on of a routing plan of the scenario (the
scenario's camera resolution, 1024x768 by default) and times, interleaved rep by rep in one
process so machine noise hits all alike:

- the whole render (primary rays, shading, shadow rays, albedo texture, sensor) with
  ``--threads`` worker threads, and with one;
- raw Embree alone on the same primary rays and the same shadow rays (the two queries the
  renderer makes), as one call each, and split over ``--threads`` threads in blocks of rows
  as the renderer splits them (the fair reference for the threaded render);
- with ``--baseline REV``, the renderer of git revision REV (its ``planner/model`` render,
  photometry, noise and camera modules, loaded from git into a temporary package), which must
  give the same images: the largest pixel difference is printed.

Prints median seconds per image, rays per second of each, the ratios, and the renderer's
median time per step (``trace`` is the wall time of the threaded part; the others are summed
over the threads).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BASELINE_MODULES = ("render", "photometry", "noise", "camera")


def load_baseline(rev: str, into: Path):
    """The render module of git revision ``rev``, as package ``baseline_model`` under ``into``."""
    pkg = into / "baseline_model"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in BASELINE_MODULES:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:planner/model/{name}.py"],
                             check=True, capture_output=True, text=True).stdout
        for other in BASELINE_MODULES:
            src = src.replace(f"planner.model.{other}", f"baseline_model.{other}")
        (pkg / f"{name}.py").write_text(src)
    sys.path.insert(0, str(into))
    import importlib

    return importlib.import_module("baseline_model.render")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "lacus_mortis.toml")
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--first", type=int, default=20,
                    help="skip the plan's first images (the first are often at sunrise, sun down)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also time the renderer of this git revision (e.g. main)")
    args = ap.parse_args()

    import importlib

    from planner.model.camera import Pose, pixel_rays
    from planner.model.photometry import PhotometryParams, SensorParams
    from planner.model.render import SHADOW_LIFT_PER_M, RenderScene, render
    from planner.solvers import solve_checked
    from services.pipeline import convert, plan_io
    from services.pipeline.model_loop import intrinsics_of, load_truth
    from services.pipeline.prepare import prepare

    render_mod = importlib.import_module("planner.model.render")
    tmp = tempfile.TemporaryDirectory()
    baseline = load_baseline(args.baseline, Path(tmp.name)) if args.baseline else None

    prep = prepare(args.scenario)
    plan, score = solve_checked("routing", prep.instance, time_limit_s=5.0)
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    images = [img for v in msg.visits for img in v.images][args.first: args.first + args.images]
    truth = load_truth(prep.scenario, prep.scenario_path)
    scene = RenderScene.from_truth(truth)
    base_scene = None
    if baseline is not None:
        tex = importlib.import_module("baseline_model.photometry").AlbedoTexture(
            albedo=truth.albedo, contrast=truth.albedo_contrast, scale_m=truth.albedo_scale_m,
            seed=truth.seed)
        base_scene = baseline.RenderScene.from_mesh(truth.mesh, tex)
    intr = intrinsics_of(prep.scenario)
    law = PhotometryParams.for_body(prep.scenario.body)
    sun_model = convert.sun_of(prep.scenario, prep.scenario_path)
    site = {n: i for i, n in enumerate(prep.geometry.site_names)}
    wrap = scene.embree
    pool = ThreadPoolExecutor(args.threads)
    n_blocks = render_mod.BLOCKS_PER_THREAD * args.threads
    poses = [(Pose.from_aim(prep.geometry.camera_xyz_m[site[img.site]], img.pan_deg,
                            img.tilt_deg), sun_model.directions_in_site(np.array([img.t_s]))[0])
             for img in images]
    render(scene, poses[0][0], intr, poses[0][1], law, SensorParams())  # compile the kernels
    times: dict[str, list[float]] = {}
    n_rays, steps, max_diff = [], {}, [0.0]

    def bench_one(k, pose, sun):
        def timed(name, fn):
            t0 = time.perf_counter()
            res = fn()
            times.setdefault(name, []).append(time.perf_counter() - t0)
            return res

        out = timed("threads", lambda: render(scene, pose, intr, sun, law, SensorParams(),
                                              seed=k, threads=args.threads))
        timed("one thread", lambda: render(scene, pose, intr, sun, law, SensorParams(),
                                           seed=k, threads=1))
        if baseline is not None:
            old = timed("baseline", lambda: baseline.render(
                base_scene, pose, intr, sun, law, SensorParams(), seed=k))
            max_diff[0] = max(max_diff[0], float(np.nanmax(np.abs(
                old.radiance.astype(float) - out.radiance))))
        n_rays.append(out.n_rays)
        for name, v in out.timing_s.items():
            steps.setdefault(name, []).append(v)
        # raw Embree on the same rays, in its own frame as the renderer sends them: the
        # primary query, then the shadow query from the hits the renderer shadow-tested
        dirs = pixel_rays(intr, pose).astype(np.float32)
        origins = np.empty_like(dirs)
        origins[:] = ((pose.centre_m - wrap.origin) * wrap.scale).astype(np.float32)
        sun_u = (sun / np.linalg.norm(sun)).astype(np.float32)
        hit = np.isfinite(out.point_m[..., 0]).ravel()
        # shadow rays from the hits facing the sun (the renderer's candidates, less its
        # facet test, so a few more rays than it casts)
        cand = hit & (np.nan_to_num(out.incidence_deg.ravel(), nan=180.0) < 90.0)
        pts = out.point_m.reshape(-1, 3)[cand].astype(np.float64)
        dist = np.linalg.norm(pts - pose.centre_m, axis=1)
        lift = np.maximum(0.01, SHADOW_LIFT_PER_M * dist)[:, None]
        shadow_o = ((pts + lift * scene.face_normals[out.face.ravel()[cand]] - wrap.origin)
                    * wrap.scale).astype(np.float32)
        sun_dirs = np.broadcast_to(sun_u, shadow_o.shape)

        def raw_one():
            wrap.scene.run(origins, dirs, output=1)
            wrap.scene.run(shadow_o, sun_dirs, query="OCCLUDED")

        def raw_threads():
            edges = [intr.width_px * (intr.height_px * b // n_blocks)
                     for b in range(n_blocks + 1)]
            sh = np.linspace(0, len(shadow_o), n_blocks + 1).astype(int)

            def block(b):
                wrap.scene.run(origins[edges[b]:edges[b + 1]], dirs[edges[b]:edges[b + 1]],
                               output=1)
                wrap.scene.run(shadow_o[sh[b]:sh[b + 1]], sun_dirs[sh[b]:sh[b + 1]],
                               query="OCCLUDED")
            list(pool.map(block, range(n_blocks)))

        timed("raw Embree, one call", raw_one)
        timed("raw Embree, threads", raw_threads)

    for _ in range(args.reps):
        for k, (pose, sun) in enumerate(poses):
            bench_one(k, pose, sun)
    med = {k: statistics.median(v) for k, v in times.items()}
    rays = statistics.median(n_rays)
    print(f"{len(images)} images x {args.reps} reps at {intr.width_px}x{intr.height_px}, "
          f"{len(scene.mesh.faces)} truth faces, {args.threads} threads, "
          f"{rays / 1e6:.2f} M rays per image (median)")
    labels = {"threads": f"renderer, {args.threads} threads", "one thread": "renderer, 1 thread",
              "baseline": f"renderer of {args.baseline}",
              "raw Embree, one call": "raw Embree, one call",
              "raw Embree, threads": f"raw Embree, {args.threads} threads"}
    for k, v in med.items():
        print(f"  {labels[k]:28s} {v:.3f} s per image, {rays / v / 1e6:.2f} Mrays/s")
    print(f"  renderer / raw Embree rays per second: {med['raw Embree, threads'] / med['threads']:.2f}"
          f" ({args.threads} threads each), "
          f"{med['raw Embree, one call'] / med['one thread']:.2f} (one thread each)")
    if baseline is not None:
        print(f"  renderer of {args.baseline} / this renderer time: "
              f"{med['baseline'] / med['threads']:.2f} ({args.threads} threads), "
              f"{med['baseline'] / med['one thread']:.2f} (1 thread); largest radiance "
              f"difference {max_diff[0]:.2g}")
    print("  renderer steps (median s, threaded run): " + ", ".join(
        f"{k} {statistics.median(v):.3f}" for k, v in steps.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
