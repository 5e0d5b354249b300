"""`skylight evaluate`: align a reconstructed model to the true pit and measure it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate", help="measure a reconstructed model against the scenario's true pit",
        description="Aligns the model (similarity from the registered camera centres to the "
                    "true ones in cameras.json, then trimmed ICP), voxelises at --voxel and "
                    "reports coverage of the truth (all, and the achievable patches), the share "
                    "of points not in the truth, and per patch the reconstructed coverage beside "
                    "the plan's predicted score (Spearman and the mean of each score class).")
    p.add_argument("model", type=Path, help="folder written by skylight reconstruct --out")
    p.add_argument("--truth", type=Path, required=True, metavar="SCENARIO",
                   help="scenario TOML whose [truth] the model is judged against")
    p.add_argument("--cameras", type=Path, default=None,
                   help="cameras.json (default: the one beside the images)")
    p.add_argument("--voxel", type=float, default=0.2, help="voxel size, metres (default 0.2)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE", help="write eval JSON here")
    p.add_argument("--rerun", metavar="FILE.rrd|spawn|serve",
                   help="log each image under its camera and the aligned cloud beside the truth, "
                        "coloured by distance, to Rerun")
    p.add_argument("--cache-dir", type=Path, default=None)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def headline(s: dict) -> dict:
    return {k: v for k, v in s.items() if k not in ("patch_predicted", "patch_coverage",
                                                     "transform_site_from_sfm")}


def format_summary(s: dict) -> str:
    classes = ", ".join(f"{k}: {v['mean_coverage']:.0%} of {v['patches']}"
                        for k, v in s["class_mean_coverage"].items())
    return "\n".join([
        f"evaluate {s['model_dir']} against {s['scenario']} at {s['voxel_m']:g} m voxels",
        f"  registered       {s['registered']} of {s['images']} images; camera RMS "
        f"{s['camera_rms_m']:.2f} m over the {s['cameras_used']} fitted; ICP RMS "
        + (f"{s['icp_rms_m'][-1]:.3f} m" if s["icp_rms_m"] else "-"),
        f"  coverage         {s['coverage_pct']:.1f} % of the pit, "
        f"{s['coverage_achievable_pct']:.1f} % of the achievable patches",
        f"  not in truth     {s['not_in_truth_pct']:.1f} % of {s['points']} points",
        f"  predicted vs reconstructed: Spearman {s['spearman']:.2f}; mean coverage by "
        f"predicted score {classes}",
    ])


def run(args: argparse.Namespace) -> int:
    from planner.model.evaluate import EvalParams
    from services.pipeline.model_loop import evaluate_model_dir

    s, ev = evaluate_model_dir(args.model, args.truth, cameras_path=args.cameras,
                               params=EvalParams(voxel_m=args.voxel), cache_dir=args.cache_dir)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(s, indent=1))
        np.savez_compressed(args.out.with_suffix(".points.npz"), aligned_m=ev.aligned_m.astype(np.float32),
                            distance_m=ev.distance_m.astype(np.float32))
    if args.rerun:
        from services.pipeline.model_loop import load_truth, read_json, record_model
        from services.pipeline.prepare import prepare

        prep = prepare(args.truth, cache_dir=args.cache_dir)
        rec = read_json(args.model / "reconstruction.json", "reconstruction report")
        record_model(args.rerun, Path(rec["image_dir"]),
                     truth=load_truth(prep.scenario, prep.scenario_path, args.cache_dir),
                     aligned_m=ev.aligned_m, distance_m=ev.distance_m, voxel_m=args.voxel)
    print(json.dumps(headline(s)) if args.json else format_summary(s))
    return 0
