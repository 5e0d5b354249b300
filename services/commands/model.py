"""`skylight model`: the whole loop per solver and the references: Table 1 and wall pictures."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "model", help="plan, render, reconstruct and evaluate per solver: Table 1",
        description="For each solver and the references (every image of the instance; a "
                    "random plan with the same image count; with --references fullview, the "
                    "full view set of the scenario's [full_view_set]), renders the plan's images from "
                    "the true pit, reconstructs them with pycolmap and evaluates the model "
                    "against the truth. Prints Table 1 (images, predicted model value, "
                    "registered images, whole-wall and achievable-wall coverage aligned from "
                    "the rover's pose estimates and from the true poses, at 0.2 and 0.4 m "
                    "voxels, not in truth, the lit share under the credited views, time of "
                    "each stage) and writes "
                    "DIR/table1.{json,md} and DIR/wall_<plan>.png (predicted score beside "
                    "reconstructed coverage). With --objective optwind,model every solver plans "
                    "under both objectives, each plan's predicted coverage (the predictor of "
                    "reconstruction) is set beside its reconstructed one, and "
                    "DIR/ranking.png ranks the plans both ways.")
    p.add_argument("scenario", type=Path, help="scenario TOML with a [truth] table")
    p.add_argument("--solvers", default="greedy,timewindow,routing",
                   help="comma-separated solvers (default greedy,timewindow,routing)")
    from services.pipeline.objectives import add_arguments

    add_arguments(p, several=True)
    p.add_argument("--references", default="all,random",
                   help="comma-separated references: all, random, fullview (the scenario's "
                        "[full_view_set]: stations along the rim, every pan and tilt), or "
                        "none (default all,random)")
    p.add_argument("--all-max-images", type=int, default=0,
                   help="the 'all' reference renders at most this many images, a seeded "
                        "sample of whole nodes (0 = every image; say so when you sample)")
    p.add_argument("--time-limit", type=float, default=10.0, help="solver time limit, s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--voxel", type=float, default=0.2, help="evaluation voxel, metres")
    p.add_argument("--no-dense", action="store_true", help="evaluate the sparse model only")
    p.add_argument("--dense-scale", type=float, default=0.5,
                   help="image scale of the dense matching (default 0.5; 1.0 matches four times "
                        "the pixels and covered no more of the reference routing model)")
    p.add_argument("--matching", choices=("footprint", "exhaustive"), default="footprint",
                   help="image pairs to match: those whose planned footprints overlap on the "
                        "prior (default), or every pair")
    p.add_argument("--mapping", choices=("fast", "default"), default="fast",
                   help="incremental mapper: fewer, shorter global bundle adjustments (default) "
                        "or pycolmap's defaults")
    p.add_argument("--pose-error-m", type=float, default=1.0,
                   help="the rover's horizontal position error per site (RMS per axis, m) the "
                        "headline alignment starts from (default 1.0; the true-pose alignment "
                        "is printed beside it)")
    p.add_argument("--pose-error-deg", type=float, default=1.5,
                   help="the rover's heading error per site (RMS, degrees; default 1.5)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--cache-dir", type=Path, default=None)
    p.add_argument("--json", action="store_true", help="print the table as one JSON object")
    p.set_defaults(func=run)


def _printer(quiet: bool):
    t0 = time.perf_counter()
    last: dict[str, tuple[str, str] | None] = {"key": None}

    def on_step(label: str, stage: str, message: str) -> None:
        if quiet:
            return
        key = (label, stage)
        # one line per stage start, then every tenth step of the long ones
        done, _, total = message.partition("/")
        if key != last["key"] or not total or (done.isdigit() and total.isdigit()
                                               and int(done) % max(1, int(total) // 10) == 0):
            print(f"  [{time.perf_counter() - t0:6.0f} s] {label}: {stage} {message}",
                  file=sys.stderr, flush=True)
        last["key"] = key
    return on_step


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def run(args: argparse.Namespace) -> int:
    from ground.model_report import plot_predicted_vs_coverage
    from planner.model.evaluate import EvalParams
    from planner.model.reconstruct import ReconstructParams
    from services.commands.prepare import progress_printer
    from services.commands.report import _base_data
    from services.pipeline import objectives
    from services.pipeline.errors import UserError
    from services.pipeline.model_table import (
        REFERENCES,
        format_table,
        full_view_plan,
        predict_plan,
        reference_plan,
        run_loop,
        solver_plan,
    )
    from services.pipeline.prepare import prepare

    solvers = [s for s in args.solvers.split(",") if s]
    refs = [r for r in args.references.split(",") if r and r != "none"]
    bad = [r for r in refs if r not in REFERENCES]
    if bad:
        raise UserError(f"--references: unknown {bad}; expected all, random, fullview or none")
    prep = prepare(args.scenario, cache_dir=args.cache_dir, on_stage=progress_printer(quiet=True))
    if prep.scenario.truth is None:
        raise UserError(f"{args.scenario}: no [truth] table to render and judge against")
    on_step = _printer(args.json)
    objs = objectives.objectives(args.objective, args.recon_params)
    recon = objectives.recon_params(args.recon_params)
    both = len(objs) > 1 or objs[0].name != "optwind"
    plans = []
    for name in solvers:
        for obj in objs:
            label = name if not both else f"{name}-{obj.name}"
            on_step(label, "plan", f"time limit {args.time_limit:g} s")
            try:
                plans.append(solver_plan(prep, name, args.time_limit, args.seed,
                                         objective=obj if both else None))
            except ValueError as exc:
                raise UserError(f"{args.scenario}: {name}: {exc}") from None
    n_images = max((len(p.images) for p in plans), default=0)
    for ref in refs:
        on_step(ref, "plan", "")
        plans.append(full_view_plan(prep) if ref == "fullview" else
                     reference_plan(prep, ref, n_images, args.seed, args.all_max_images))
    args.out.mkdir(parents=True, exist_ok=True)
    from services.pipeline.model_loop import intrinsics_of

    # the mast camera is calibrated: its focal length starts the mapper (poses never do)
    rparams = ReconstructParams(dense=not args.no_dense, dense_scale=args.dense_scale,
                                mapping=args.mapping,
                                focal_px=intrinsics_of(prep.scenario).focal_px)
    from planner.model.pose_estimate import PoseErrorParams

    try:
        eparams = EvalParams(voxel_m=args.voxel,
                             extra_voxels_m=(0.4,) if args.voxel != 0.4 else (0.2,))
        pose_error = PoseErrorParams(position_error_m=args.pose_error_m,
                                     heading_error_deg=args.pose_error_deg, seed=args.seed)
    except ValueError as exc:
        raise UserError(f"--voxel / --pose-error-*: {exc}") from None
    rows: list[dict] = []
    table: dict = {"scenario": prep.scenario.name, "voxel_m": args.voxel, "rows": []}
    text = ""
    for plan in plans:
        label = plan.label
        row = run_loop(prep, plan, args.out, cache_dir=args.cache_dir, reconstruct_params=rparams,
                       eval_params=eparams, on_step=on_step, matching=args.matching,
                       pose_error=pose_error)
        if both and (plan.label != "fullview" or plan.instance is not None):
            mp = predict_plan(prep, plan, recon)
            row.update(objective=plan.objective, model_predicted_pct=mp.coverage_pct,
                       model_predicted_value_m2=mp.value,
                       model_predicted_registered=mp.registered,
                       model_predicted_models=mp.models)
        row.pop("_eval", None)
        row.pop("_reconstruction", None)
        patch = row.pop("_patch", None)
        if patch is not None:
            predicted, coverage = patch
            state = np.round(np.asarray(predicted) * 2).astype(np.int64)
            data = _base_data(prep, f"{prep.scenario.name} / {label}", state, [], {}, "route")
            row["wall_png"] = str(plot_predicted_vs_coverage(
                data, coverage, args.out / f"wall_{label}.png",
                summary=f"{row['wall_coverage_pct']:.0f} % of the whole wall, "
                        f"{row['coverage_achievable_pct']:.0f} % of the achievable wall",
                predicted=np.isfinite(plan.model_value_pct)))
        if plan.nodes:
            from services.pipeline.route_check import route_check

            rc = route_check(prep, plan.nodes)
            if rc is not None:
                row["route_check"] = rc
        rows.append(row)
        # written after every row: a long run stopped part way keeps the rows it finished
        table = {"scenario": prep.scenario.name, "voxel_m": args.voxel, "rows": _clean(rows)}
        (args.out / "table1.json").write_text(json.dumps(table, indent=1))
        text = format_table(rows)
        (args.out / "table1.md").write_text(text + "\n")
    from services.pipeline.route_check import format_route_check

    checks = [format_route_check(r["plan"], r["route_check"]) for r in rows
              if r.get("route_check")]
    if checks:
        text += "\n\n" + "\n".join(checks)
        (args.out / "table1.md").write_text(text + "\n")
    problems = format_problems(rows)
    if problems:
        text += "\n\n" + problems
        (args.out / "table1.md").write_text(text + "\n")
    # every plan the predictor scored (the full view set too, through its own instance)
    ranked = [r for r in rows if "model_predicted_pct" in r]
    if both and ranked:
        text += "\n\n" + _ranking(ranked, args.out, prep.scenario.name, table)
        (args.out / "table1.json").write_text(json.dumps(table, indent=1))
        (args.out / "table1.md").write_text(text + "\n")
    print(json.dumps(table) if args.json else text)
    return 0


def format_problems(rows: list[dict]) -> str:
    """What went wrong in each plan's reconstruction (its ``problems``: models that fell apart,
    a mapping done again, images left out), one line each; empty when nothing did. Without it
    a split or re-mapped model shows only as a number in the models column."""
    lines = [f"  {r['plan']}: {p}" for r in rows for p in r.get("problems") or []]
    return "reconstruction problems:\n" + "\n".join(lines) if lines else ""


def _ranking(rows: list[dict], out: Path, scenario: str, table: dict) -> str:
    """DIR/ranking.png and the rank correlations of each estimate with the reconstruction."""
    from ground.ranking import plot_ranking
    from planner.recon.calibrate import rank_correlation

    labels = [r["plan"] for r in rows]
    got = [float(r.get("coverage_achievable_pct", 0.0)) for r in rows]
    pred = [float(r["model_predicted_pct"]) for r in rows]
    optw = [float(r["model_value_pct"]) for r in rows]  # NaN for the full view set
    rho_model, rho_optw = rank_correlation(pred, got), rank_correlation(optw, got)
    path = plot_ranking(labels, pred, got, out / "ranking.png",
                        title=f"{scenario}: predicted against reconstructed achievable coverage, "
                              f"Spearman {rho_model:.2f} over {len(rows)} plans")
    err = [abs(p - g) for p, g in zip(pred, got, strict=True)]
    table["ranking"] = {"png": str(path), "spearman_model": _clean(rho_model),
                        "spearman_optwind": _clean(rho_optw), "max_abs_error_pct": max(err),
                        "mean_abs_error_pct": float(np.mean(err))}
    return (f"across {len(rows)} plans, rank correlation with the reconstructed achievable "
            f"coverage: predicted (model) {rho_model:.2f}, OPTWIND value {rho_optw:.2f}; "
            f"predicted minus reconstructed within {max(err):.1f} points (mean "
            f"{np.mean(err):.1f}); {path}")
