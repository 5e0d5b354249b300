"""The model loop's stages on one saved plan: wall and CPU seconds each, optionally profiled.

Usage (from the repository root)::

    .venv/bin/skylight plan scenarios/lacus_mortis.toml --solver routing --time-limit 10 \
        --out out/loopfast/routing.json
    nice -n 10 .venv/bin/python benchmarks/profile_loop.py out/loopfast/routing.json \
        --out out/loopfast/prof [--profile] [--stages render,reconstruct,evaluate]

Runs what ``skylight model`` runs for one plan (:func:`services.pipeline.model_table.run_loop`:
render, footprint pairs, features, matching, mapping, dense, evaluation) on the plan file's
images, so two revisions can be compared on the very same plan (routing under a time limit is
not bit-for-bit repeatable). Prints the Table 1 figures and, per stage, wall seconds and CPU
seconds of the whole process (every thread: ``time.process_time``); with ``--profile`` writes a
cProfile dump per stage under ``--out`` and prints each one's top functions. ``--stages``
reruns only some stages on what an earlier run left in ``--out`` (the images for
``reconstruct``, the model for ``evaluate``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STAGES = ("render", "reconstruct", "evaluate")


class Clock:
    """Wall and CPU seconds of named steps, optionally each under cProfile."""

    def __init__(self, out: Path, profile: bool) -> None:
        self.out, self.profile = out, profile
        self.rows: list[tuple[str, float, float]] = []

    def run(self, name: str, fn, *args, **kw):
        prof = cProfile.Profile() if self.profile else None
        w0, c0 = time.perf_counter(), time.process_time()
        if prof is not None:
            prof.enable()
        try:
            return fn(*args, **kw)
        finally:
            if prof is not None:
                prof.disable()
            self.rows.append((name, time.perf_counter() - w0, time.process_time() - c0))
            if prof is not None:
                prof.dump_stats(self.out / f"{name}.prof")
                s = io.StringIO()
                pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(25)
                print(f"--- {name} (cumulative) ---\n{s.getvalue()}", file=sys.stderr)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("plan", type=Path, help="plan JSON (skylight plan --out)")
    ap.add_argument("--scenario", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--stages", default=",".join(STAGES))
    ap.add_argument("--cache-dir", type=Path, default=None)
    args = ap.parse_args()

    import numpy as np

    from planner.model.evaluate import EvalParams
    from planner.model.pose_estimate import PoseErrorParams
    from planner.model.reconstruct import ReconstructParams
    from services.commands.render import load_plan_and_scenario
    from services.pipeline.model_loop import (
        evaluate_model_dir,
        footprint_pairs,
        intrinsics_of,
        predicted_scores,
        reconstruct_images,
        render_images,
    )

    stages = [s for s in args.stages.split(",") if s]
    args.out.mkdir(parents=True, exist_ok=True)
    prep, msg = load_plan_and_scenario(args.plan, args.scenario, args.cache_dir)
    images = list(enumerate(img for v in msg.visits for img in v.images))
    clock = Clock(args.out, args.profile)
    img_dir, model_dir = args.out / "images", args.out / "model"
    if "render" in stages:
        r = clock.run("render", render_images, prep, images, predicted_scores(prep, msg),
                      img_dir, cache_dir=args.cache_dir, meta={"solver": msg.solver})
        print(f"render: truth {r.truth_s:.1f} s, images {r.render_s:.1f} s", file=sys.stderr)
    rec = None
    if "reconstruct" in stages:
        pairs = clock.run("pairs", footprint_pairs, prep, images)
        rparams = ReconstructParams(focal_px=intrinsics_of(prep.scenario).focal_px)
        c_steps: dict[str, float] = {}
        last = {"stage": None, "cpu": time.process_time()}

        def on_progress(stage: str, done: int, total: int) -> None:
            key = stage.split(" ")[0]
            if key != last["stage"]:
                now = time.process_time()
                if last["stage"] is not None:
                    c_steps[last["stage"]] = c_steps.get(last["stage"], 0.0) + now - last["cpu"]
                last.update(stage=key, cpu=now)

        rec = clock.run("reconstruct", reconstruct_images, img_dir, model_dir, rparams,
                        on_progress=on_progress, pairs=pairs)
        now = time.process_time()
        c_steps[last["stage"]] = c_steps.get(last["stage"], 0.0) + now - last["cpu"]
        print("reconstruct wall s: " + ", ".join(f"{k} {v:.1f}" for k, v in
                                                 rec["timing_s"].items()), file=sys.stderr)
        print("reconstruct cpu s (by progress stage): " + ", ".join(
            f"{k} {v:.1f}" for k, v in c_steps.items()), file=sys.stderr)
    if "evaluate" in stages:
        ev_summary, _ = clock.run(
            "evaluate", evaluate_model_dir, model_dir, prep.scenario_path,
            params=EvalParams(voxel_m=0.2, extra_voxels_m=(0.4,)), cache_dir=args.cache_dir,
            prep=prep, pose_error=PoseErrorParams(position_error_m=1.0, heading_error_deg=1.5,
                                                  seed=0))
        rec = rec or json.loads((model_dir / "reconstruction.json").read_text())
        keys = ("registered", "wall_coverage_pct", "coverage_achievable_pct",
                "upper_bound_wall_coverage_pct", "not_in_truth_pct", "spearman")
        fig = {k: ev_summary.get(k) for k in keys}
        fig["models"] = rec["models"]
        fig["by_voxel_0.4"] = ev_summary["by_voxel"].get("0.4")
        fig["icp_rounds"] = len(ev_summary["icp_rms_m"])
        print(json.dumps(fig, default=float))
        (args.out / "figures.json").write_text(json.dumps(fig, indent=1, default=float))
    print(f"{'stage':<12} {'wall s':>8} {'cpu s':>8}")
    for name, w, c in clock.rows:
        print(f"{name:<12} {w:8.1f} {c:8.1f}")
    total = np.sum([w for _, w, _ in clock.rows]), np.sum([c for _, _, c in clock.rows])
    print(f"{'total':<12} {total[0]:8.1f} {total[1]:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
