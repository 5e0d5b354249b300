"""`skylight reconstruct`: pycolmap structure from motion + a CPU dense step, from images alone."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "reconstruct", help="build a 3D model (PLY) from a folder of images with pycolmap",
        description="Structure from motion with pycolmap (SIFT, exhaustive or sequential "
                    "matching, incremental mapping), then a CPU dense step (OpenCV rectified "
                    "pairs + semi-global matching, fused). Reads the images only; cameras.json "
                    "is never used. Writes model.ply, sparse.ply and reconstruction.json, "
                    "which says which images registered and why the others did not.")
    p.add_argument("images", type=Path, help="folder of images (skylight render --out)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--max-features", type=int, default=4096, help="SIFT features per image")
    p.add_argument("--exhaustive-max", type=int, default=200,
                   help="exhaustive matching up to this many images, sequential beyond")
    p.add_argument("--no-dense", action="store_true", help="stop at the sparse model")
    p.add_argument("--dense-scale", type=float, default=0.5,
                   help="image scale of the dense matching (default 0.5)")
    p.add_argument("--focal-px", type=float, default=None,
                   help="calibrated focal length (pixels) to start from; the mapper refines it")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def progress(quiet: bool):
    """An ``on_progress(stage, done, total)`` printing each stage's start and end (stderr)."""
    def on_progress(stage: str, done: int, total: int) -> None:
        if not quiet and (done in (0, total) or total <= 20 or done % max(1, total // 10) == 0):
            print(f"  {stage} {done}/{total}", file=sys.stderr, flush=True)
    return on_progress


def format_summary(s: dict) -> str:
    lines = [f"registered {s['registered']} of {s['images']} images "
             f"({s['registered_share']:.0%}); models {s['models']}; matcher {s['matcher']}",
             f"  points {s['points']} ({s['dense_pairs']} dense pairs; sparse "
             f"{s['sparse_points']}); focal {s['focal_px']:.1f} px",
             "  time " + ", ".join(f"{k} {v:.1f} s" for k, v in s["timing_s"].items())]
    for p in s["problems"]:
        lines.append(f"  problem: {p}")
    missing = [st for st in s["image_status"] if st["reason"]]
    for st in missing[:20]:
        lines.append(f"  not in the model: {st['name']}: {st['reason']}")
    if len(missing) > 20:
        lines.append(f"  ... and {len(missing) - 20} more (see reconstruction.json)")
    if s["model_file"]:
        lines.append(f"  model {s['model_file']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from planner.model.reconstruct import ReconstructParams
    from services.pipeline.model_loop import reconstruct_images

    params = ReconstructParams(max_features=args.max_features,
                               exhaustive_max_images=args.exhaustive_max,
                               dense=not args.no_dense, dense_scale=args.dense_scale,
                               focal_px=args.focal_px)
    s = reconstruct_images(args.images, args.out, params, on_progress=progress(args.json))
    if args.json:
        print(json.dumps({k: v for k, v in s.items() if k != "cameras_sfm"}))
    else:
        print(format_summary(s))
    return 0 if s["registered"] >= 3 else 1
