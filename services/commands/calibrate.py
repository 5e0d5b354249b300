"""`skylight calibrate`: fit the predictor of reconstruction to model-loop runs, judge it on
pits held out of the fit, and write its parameter file."""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import sys
from pathlib import Path

from services.commands import inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate", help="fit the predictor of reconstruction to model-loop runs",
        description="Reads the outcomes of whole model loops (a 'model' campaign folder, or a "
                    "skylight model --out folder), fits the predictor's parameters "
                    "(planner.recon.calibrate: the dense step, the match rule from the "
                    "verified pairs in each loop's COLMAP database, optionally the joins) on "
                    "the pits not held out, and reports the fit on the held-out pits only: "
                    "predicted against reconstructed achievable coverage per plan, rank "
                    "correlation across each pit's plans, registration agreement. Writes the "
                    "parameter file with the report in its [fit] table.")
    p.add_argument("runs", type=Path, nargs="+", metavar="CAMPAIGN_OUT",
                   help="campaign output folders (runs/<id>/loop.json) or skylight model "
                        "folders (table1.json)")
    p.add_argument("--out", type=inputs.out_file, required=True, metavar="FILE.toml",
                   help="the parameter file to write (e.g. params/reconstructability.toml)")
    p.add_argument("--hold-out", default="gen1??_*,gen2??_*", metavar="PITS",
                   help="comma-separated pit names or patterns held out of the fit and judged "
                        "(default gen1??_*,gen2??_*: generated pits 100-299)")
    p.add_argument("--start", type=Path, default=None, metavar="FILE.toml",
                   help="starting parameters (default the repository's file)")
    p.add_argument("--cross-validate", action="store_true",
                   help="also judge each fitted pit by a fit on the other fitted pits (leave "
                        "one pit out; the held-out pits stay out of it)")
    p.add_argument("--fit-joins", action="store_true",
                   help="also fit the join limit and the match rule's intercept by a grid "
                        "search (default: keep the starting file's)")
    p.add_argument("--match-loss", choices=("log", "counts"), default="counts",
                   help="how the match rule is fitted to the verified pairs: the Poisson "
                        "deviance of the inliers themselves (the expected inliers models join "
                        "by; default, how the repository's file is fitted), or least squares "
                        "on ln(1 + inliers)")
    p.add_argument("--adapt", action="store_true",
                   help="instead of a fit: move the starting file's match rule to the one pit "
                        "of these loops (its intercept shifted by their verified pairs), e.g. "
                        "from a mission's first images, to plan the rest of that pit with "
                        "--recon-params; nothing is held out or judged here")
    p.add_argument("--adapt-view-angle", action="store_true",
                   help="with --adapt: move the view-angle scale too (how fast matching fails "
                        "as the view angle grows), both by the Poisson deviance of the pit's "
                        "pairs")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=run)


def _held(pit: str, patterns: list[str]) -> bool:
    return any(fnmatch.fnmatchcase(pit, p) for p in patterns)


def format_report(report: dict) -> str:
    lines = [f"{'pit':<24} {'plan':<26} {'images':>6} {'reg':>7} {'pred reg':>8} "
             f"{'predicted %':>11} {'reconstructed %':>15} {'error':>6}"]
    for r in report["rows"]:
        lines.append(f"{r['pit']:<24} {r['plan']:<26} {r['images']:>6} {r['registered']:>7} "
                     f"{r['predicted_registered']:>8} {r['predicted_pct']:>11.1f} "
                     f"{r['reconstructed_pct']:>15.1f} {r['error_pct']:>+6.1f}")
    lines.append("")
    def f2(x: float) -> str:
        return "-" if not math.isfinite(x) else f"{x:.2f}"

    for pit, p in report["pits"].items():
        lines.append(f"{pit:<24} {p['plans']} plans, Spearman {f2(p['spearman'])} "
                     f"(OPTWIND's value: {f2(p['spearman_optwind'])}), largest error "
                     f"{p['max_abs_error_pct']:.1f} points")
    lines.append(f"all held-out plans: Spearman {report['spearman_all']:.2f}, mean absolute "
                 f"error {report['mean_abs_error_pct']:.1f} points, "
                 f"{report['within_10_points']} of {len(report['rows'])} within 10 points")
    return "\n".join(lines)


def _adapt(args: argparse.Namespace, outcomes: list, skipped: list[str]) -> int:
    """``--adapt``: the starting parameters tuned to one pit's verified pairs."""
    from planner.recon.calibrate import adapt_intercept
    from planner.recon.params import to_toml
    from services.pipeline.errors import UserError
    from services.pipeline.objectives import recon_params

    for s in skipped:
        print(f"skipped: {s}", file=sys.stderr)
    pits = sorted({o.pit for o in outcomes})
    if len(pits) != 1:
        raise UserError(f"--adapt tunes the rule to one pit; {', '.join(map(str, args.runs))} "
                        f"hold loops of {len(pits)} pits" + (f" ({', '.join(pits)})" if pits
                                                              else ""))
    start = recon_params(args.start)
    try:
        params, figures = adapt_intercept(outcomes, start, view_angle=args.adapt_view_angle)
    except ValueError as exc:
        raise UserError(f"calibrate --adapt: {exc}") from None
    fit_table = {"adapted_to_pit": pits[0], "adapted_outcomes": figures["adapted_outcomes"],
                 "adapted_pairs": figures["adapted_pairs"],
                 "intercept_shift": figures["intercept_shift"],
                 "failed_share": figures["failed_share"],
                 "view_angle_scale_deg": figures["view_angle_scale_deg"],
                 "start": str(args.start or "scenarios/params/reconstructability.toml"),
                 "sources": ", ".join(str(r) for r in args.runs)}
    moved = "intercept and view-angle scale" if args.adapt_view_angle else "intercept"
    header = (f"The predictor of reconstruction (planner.recon) tuned to {pits[0]} by skylight "
              f"calibrate --adapt:\nthe starting file's match rule with its {moved} moved to "
              "the pit's own verified pairs.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(to_toml({**params.to_dict(), "fit": fit_table}, header))
    if args.json:
        print(json.dumps({"params": params.to_dict(), "fit": fit_table}, default=float))
    else:
        print(f"{pits[0]}: {figures['adapted_pairs']} verified pairs of "
              f"{figures['adapted_outcomes']} loops ({100 * figures['failed_share']:.0f} % "
              f"verified nothing) hold {figures['sums_ratio']:.2f} times the "
              f"inliers the rule expects: intercept {start.match.intercept:.3f} -> "
              f"{params.match.intercept:.3f} ({figures['intercept_shift']:+.2f})"
              + (f", view-angle scale {start.match.view_angle_scale_deg:.1f} -> "
                 f"{params.match.view_angle_scale_deg:.1f} deg" if args.adapt_view_angle
                 else ""))
        print(f"  parameters     {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    from planner.recon.calibrate import evaluate, fit, per_pit
    from planner.recon.params import to_toml
    from services.pipeline.errors import UserError
    from services.pipeline.loop_outcomes import read_outcomes
    from services.pipeline.objectives import recon_params

    if args.adapt_view_angle and not args.adapt:
        raise UserError("--adapt-view-angle moves the rule to one pit: it needs --adapt")
    skipped: list[str] = []
    outcomes = read_outcomes(args.runs, on_skip=skipped.append)
    if args.adapt:
        return _adapt(args, outcomes, skipped)
    patterns = [p.strip() for p in args.hold_out.split(",") if p.strip()]
    fit_on = [o for o in outcomes if not _held(o.pit, patterns)]
    held = [o for o in outcomes if _held(o.pit, patterns)]
    if not fit_on:
        raise UserError(f"no outcome left to fit on: every pit of {len(outcomes)} runs is held "
                        f"out by --hold-out {args.hold_out!r}")
    if not held:
        raise UserError(f"no outcome held out by --hold-out {args.hold_out!r} (pits: "
                        f"{', '.join(sorted({o.pit for o in outcomes}))}): the fit can only be "
                        "judged on pits it was not fitted to")
    for s in skipped:
        print(f"skipped: {s}", file=sys.stderr)
    start = recon_params(args.start)
    try:
        params, figures = fit(fit_on, start, fit_joins=args.fit_joins,
                              match_loss=args.match_loss)
    except ValueError as exc:
        raise UserError(f"calibrate: {exc}") from None
    report = evaluate(held, params)
    if args.cross_validate:
        from planner.recon.calibrate import cross_validate

        cv = cross_validate(fit_on, start, fit_joins=args.fit_joins,
                            match_loss=args.match_loss)
        figures.update(cv_mean_abs_error_pct=cv["mean_abs_error_pct"],
                       cv_within_10_points=cv["within_10_points"],
                       cv_registration_agreement=cv["registration_agreement"])
        print(f"leave one fitted pit out: mean absolute error {cv['mean_abs_error_pct']:.1f} "
              f"points, {cv['within_10_points']} of {len(cv['rows'])} within 10, registration "
              f"agreement {cv['registration_agreement']:.2f}", file=sys.stderr)
        for pit, p in per_pit(cv["rows"]).items():
            print(f"  left out: {pit:<22} {p['plans']} plans, Spearman {p['spearman']:.2f} "
                  f"(OPTWIND's value {p['spearman_optwind']:.2f}), largest error "
                  f"{p['max_abs_error_pct']:.1f} points, {p['within_10_points']} within 10",
                  file=sys.stderr)
    fit_table = {"fitted_on_pits": ", ".join(figures.pop("pits")),
                 "match_loss": args.match_loss,
                 "held_out_pits": ", ".join(sorted({o.pit for o in held})),
                 "fitted_outcomes": len(fit_on), "held_out_outcomes": len(held),
                 "held_out_spearman": report["spearman_all"],
                 "held_out_mean_abs_error_pct": report["mean_abs_error_pct"],
                 "held_out_within_10_points": report["within_10_points"],
                 **{k: v for k, v in figures.items() if isinstance(v, int | float)},
                 "sources": ", ".join(str(r) for r in args.runs)}
    header = ("The predictor of reconstruction (planner.recon): parameters fitted by "
              "skylight calibrate\nto whole model loops; [fit] says on what, and how it did "
              "on pits held out of the fit.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(to_toml({**params.to_dict(), "fit": fit_table}, header))
    if args.json:
        print(json.dumps({"params": params.to_dict(), "fit": fit_table, "held_out": report},
                         default=float))
    else:
        print(format_report(report))
        print(f"  parameters     {args.out}")
    return 0
