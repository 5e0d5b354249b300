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
                    "pairs + semi-global matching, fused). Reads the images only (and, with "
                    "--pose-estimates, the rover's own estimates of where they were taken, "
                    "to judge the mapping); cameras.json is never used. Writes model.ply, "
                    "sparse.ply and reconstruction.json, which says which images registered "
                    "and why the others did not.")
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
    p.add_argument("--pose-estimates", type=Path, default=None, metavar="FILE.json",
                   help="the rover's own estimate of each camera centre, a JSON object of "
                        "image name -> [x, y, z] metres in any one metric frame; it only "
                        "judges the mapping (a model whose cameras are more than 5 m RMS from "
                        "it is mapped again with pycolmap's default options), never places "
                        "a camera")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def read_pose_estimates(path: Path) -> dict:
    """``--pose-estimates``: image name -> (3,) float array; a UserError names the file and
    the entry that is wrong."""
    import math

    import numpy as np

    from services.pipeline.errors import UserError

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UserError(f"--pose-estimates {path}: cannot read it: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"--pose-estimates {path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict) or not data:
        raise UserError(f"--pose-estimates {path}: expected a JSON object of image name -> "
                        "[x, y, z] metres, with at least one entry")
    out = {}
    for name, xyz in data.items():
        if not (isinstance(xyz, list) and len(xyz) == 3
                and all(isinstance(v, int | float) and not isinstance(v, bool)
                        and math.isfinite(v) for v in xyz)):
            raise UserError(f"--pose-estimates {path}: {name!r}: expected [x, y, z], three "
                            f"finite numbers (metres), got {xyz!r}")
        out[str(name)] = np.asarray(xyz, dtype=float)
    return out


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
    if s.get("prior_rms_m") is not None:
        lines.append(f"  cameras {s['prior_rms_m']:.2f} m RMS from the pose estimates"
                     + (" (mapped again)" if s.get("remapped") else ""))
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
    priors = read_pose_estimates(args.pose_estimates) if args.pose_estimates else None
    s = reconstruct_images(args.images, args.out, params, on_progress=progress(args.json),
                           prior_centres_m=priors)
    if args.json:
        print(json.dumps({k: v for k, v in s.items() if k != "cameras_sfm"}))
    else:
        print(format_summary(s))
    return 0 if s["registered"] >= 3 else 1
