"""`skylight bench optw [DIR]`: the routing solver (and PyVRP as a peer) on OPTW benchmark files.

Per instance: our score (re-scored by ``planner.scoring`` and checked by
``planner.feasibility``), the best-known score, the gap in percent, the time and which search
ran (``compiled``: the numba ILS of a plain OPTW, ``python``: the Python ILS); then the mean gap
per set (the folder a file is in), and the same figures apart for the instances that tuned
routing's defaults (``planner.optw.TUNING_INSTANCES``: in-sample) and for the rest (held out).
PyVRP runs in the same process, one instance after the other, with the same time limit, and
its route is re-scored by our evaluator. DIR defaults to the repository's ``scenarios/optw``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

from services.commands import inputs
from services.pipeline.errors import UserError


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("optw", help="OPTW benchmark: routing solver vs best-known (and PyVRP)")
    p.add_argument("dir", metavar="DIR", type=Path, nargs="?", default=None,
                   help="a folder of OPTW files (searched recursively), e.g. one set inside "
                        "scenarios/optw (default: the repository's scenarios/optw, all sets)")
    p.add_argument("--time-limit", type=float, default=10.0, metavar="S",
                   help="seconds per instance and solver (default 10)")
    p.add_argument("--instances", default="",
                   help="comma-separated instance names (file stems), e.g. c101,r101")
    p.add_argument("--bks", type=Path, default=None,
                   help="best-known scores CSV (default: bks.csv in DIR or a parent of it)")
    p.add_argument("--seed", type=inputs.seed, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON document instead")
    p.add_argument("--no-pyvrp", action="store_true", help="skip the PyVRP peer column")
    p.add_argument("--vehicles", metavar="R,R,...", default=None,
                   help="the team OPTW with these route counts, e.g. 2,3,4: team routing (and "
                        "PyVRP with as many vehicles) against bks_team.csv (default DIR: the "
                        "repository's scenarios/optw/cordeau_pr01_10)")
    p.add_argument("--bks-team", type=Path, default=None,
                   help="team best-known scores CSV (default: bks_team.csv in DIR or a parent)")
    p.set_defaults(func=run)


def find_bks(directory: Path, name: str = "bks.csv") -> Path | None:
    """The best-known scores file ``name`` (``bks.csv``; the team OPTW's ``bks_team.csv``) in
    ``directory`` or one of its two parents (a set's folder or the benchmark root)."""
    for d in [directory, *directory.parents][:3]:
        if (d / name).is_file():
            return d / name
    return None


def _load_peer():
    from services.pipeline import optw_peer
    optw_peer.require_pyvrp()
    return optw_peer


def gap_pct(score: float, best: float | None) -> float | None:
    """How far ``score`` is below the best-known ``best``, in percent of it (None without one)."""
    if best is None or best <= 0:
        return None
    return 100.0 * (best - score) / best


def peer_column(res, best: float | None, checked: bool) -> dict:
    """The PyVRP column of a row (one route or a team's): its score by our evaluator, the gap
    to ``best``, its time, whether our schedule accepted its route(s) (``checked``)."""
    return {"score": res.score, "gap_pct": gap_pct(res.score, best), "time_s": res.solve_time_s,
            "checked": checked, "pyvrp_feasible": res.pyvrp_feasible, "visits": len(res.nodes)}


def peer_cells(p: dict, routes: str) -> str:
    """The PyVRP column's cells of a printed row (``routes``: "route" or "routes")."""
    s = f" {p['score']:>7.0f} {fmt(p['gap_pct'], '6.2f'):>6} {p['time_s']:>5.1f}"
    return s + (f" (pyvrp {routes} REJECTED by our schedule)" if not p["checked"] else "")


def run(args: argparse.Namespace) -> int:
    from planner.feasibility import check_plan
    from planner.optw import read_bks, read_optw, used_for_tuning
    from planner.scoring import score_route
    from planner.solvers.routing import RoutingSolver
    from scenarios import builtin

    if not 0 < args.time_limit <= inputs.MAX_WALL_S:  # NaN and inf fail this too
        raise UserError(f"--time-limit must be > 0 seconds and at most a week, got "
                        f"{args.time_limit}")
    if getattr(args, "vehicles", None) is not None:
        from services.commands.bench_toptw import vehicle_counts

        vehicle_counts(args.vehicles)  # a bad list fails before any work
    if args.dir is None:
        try:
            directory = builtin("optw")
        except FileNotFoundError as exc:
            raise UserError(f"{exc}; pass DIR") from None
        if getattr(args, "vehicles", None) is not None:
            directory = directory / "cordeau_pr01_10"
    else:
        directory = args.dir
    if not directory.is_dir():
        raise UserError(f"{directory}: not a folder of OPTW benchmark files")
    files = sorted(p for p in directory.rglob("*.txt") if p.name.lower() != "readme.txt")
    wanted = [s.strip() for s in args.instances.split(",") if s.strip()]
    if wanted:
        by_stem = {p.stem: p for p in files}
        missing = [w for w in wanted if w not in by_stem]
        if missing:
            raise UserError(f"--instances: no file for {', '.join(missing)} under {directory}")
        files = [by_stem[w] for w in wanted]
    if not files:
        raise UserError(f"{directory}: no OPTW files (*.txt) found")
    peer = None if args.no_pyvrp else _load_peer()
    if getattr(args, "vehicles", None) is not None:
        from services.commands.bench_toptw import run_team

        return run_team(args, files, directory, peer)
    bks_path = args.bks or find_bks(directory)
    bks = read_bks(bks_path) if bks_path is not None else {}
    solver = RoutingSolver()
    if solver.compiled:
        from planner.team.toptw import compile_kernels

        compile_kernels()  # numba's one-time compilation, before any clock starts

    rows = []
    if not args.json:
        head = (f"{'set':<20} {'instance':<9} {'bks':>6} {'routing':>8} {'gap%':>6} {'t_s':>5} "
                f"{'search':<8}")
        if peer:
            head += f" {'pyvrp':>7} {'gap%':>6} {'t_s':>5}"
        print(head, flush=True)
    for path in files:
        inst = read_optw(path)
        best = bks[path.stem].best_known_score if path.stem in bks else None
        t0 = time.monotonic()
        plan = solver.solve(inst, time_limit_s=args.time_limit, seed=args.seed)
        t_routing = time.monotonic() - t0
        problems = check_plan(inst, plan)
        score = score_route(inst, plan.nodes).total if not problems else 0.0
        row = {"set": path.parent.name, "instance": path.stem, "best_known": best,
               "used_for_tuning": used_for_tuning(path.stem),
               "routing": {"score": score, "gap_pct": gap_pct(score, best), "time_s": t_routing,
                           "checked": not problems, "visits": len(plan.visits),
                           "search": plan.info.get("search"),
                           "ils_iterations": plan.info.get("ils_iterations")}}
        if peer:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # PyVRP's penalty-bound warnings
                res = peer.solve_pyvrp(inst, args.time_limit, seed=args.seed)
            row["pyvrp"] = peer_column(res, best, res.plan is not None)
        rows.append(row)
        if not args.json:
            print(_format_row(row, peer is not None), flush=True)
    solvers = ["routing"] + (["pyvrp"] if peer else [])
    summary = _summary(rows, solvers)
    split = _tuning_split(rows, solvers)
    if args.json:
        json.dump({"time_limit_s": args.time_limit, "seed": args.seed, "instances": rows,
                   "mean_gap_pct_by_set": summary, "by_tuning": split}, sys.stdout, indent=2)
        print()
    else:
        print()
        print(_searches(rows))
        for set_name, per in summary.items():
            print(f"{set_name:<20} {_cells(per)}")
        print()
        labels = {"tuned_on": "tuned on (in-sample)", "held_out": "held out"}
        for group, g in split.items():
            cells = _cells(g["by_solver"]) or "no best-known scores"
            print(f"{labels[group]:<20} {cells}  [{g['n_instances']} instances, "
                  f"{g['n_without_best_known']} without a best-known score]")
            if "routing_over_pyvrp" in g:
                print(f"{'':<20} routing / pyvrp score: mean {g['routing_over_pyvrp']:.4f} "
                      f"over all {g['n_instances']}")
    return 0


def _searches(rows: list[dict]) -> str:
    """Which routing search ran: the compiled ILS of a plain OPTW or the Python ILS."""
    counts: dict[str, int] = {}
    for r in rows:
        key = r["routing"]["search"] or "unknown"
        counts[key] = counts.get(key, 0) + 1
    names = {"compiled": "the compiled ILS (numba)", "python": "the Python ILS"}
    return "routing search: " + ", ".join(f"{names.get(k, k)} on {n} of {len(rows)}"
                                          for k, n in sorted(counts.items()))


def _cells(per: dict) -> str:
    return "  ".join(f"{s}: mean gap {v['mean_gap_pct']:.2f}% "
                     f"(median {v['median_gap_pct']:.2f}%, n={v['n']})" for s, v in per.items())


def fmt(x: float | None, spec: str) -> str:
    """``x`` formatted by ``spec``; ``-`` for a figure that is missing (None, NaN)."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _format_row(row: dict, with_peer: bool) -> str:
    r = row["routing"]
    s = (f"{row['set']:<20} {row['instance']:<9} {fmt(row['best_known'], '6.0f'):>6} "
         f"{r['score']:>8.0f} {fmt(r['gap_pct'], '6.2f'):>6} {r['time_s']:>5.1f} "
         f"{r['search'] or '-':<8}")
    if not r["checked"]:
        s += " (routing plan REJECTED by check_plan)"
    return s + (peer_cells(row["pyvrp"], "route") if with_peer else "")


def gap_stats(rows: list[dict], solvers: list[str]) -> dict:
    """Per solver of ``solvers``, the mean and median gap over the ``rows`` with a best-known
    score, and how many those are; a solver without any is left out."""
    per = {}
    for s in solvers:
        gaps = [r[s]["gap_pct"] for r in rows if r[s]["gap_pct"] is not None]
        if gaps:
            per[s] = {"mean_gap_pct": statistics.fmean(gaps),
                      "median_gap_pct": statistics.median(gaps), "n": len(gaps)}
    return per


def _tuning_split(rows: list[dict], solvers: list[str]) -> dict:
    """Gaps apart for the instances that tuned routing's defaults and for the held-out rest.

    Held-out instances without a best-known score (``solomon_100_first50``) still get a figure
    when PyVRP ran: the mean ratio of routing's score to PyVRP's, both re-scored by us.
    """
    out: dict = {}
    for group, tuned in (("tuned_on", True), ("held_out", False)):
        members = [r for r in rows if r["used_for_tuning"] == tuned]
        if not members:
            continue
        g: dict = {"instances": [r["instance"] for r in members], "n_instances": len(members),
                   "n_without_best_known": sum(r["best_known"] is None for r in members),
                   "by_solver": gap_stats(members, solvers)}
        ratios = [r["routing"]["score"] / r["pyvrp"]["score"] for r in members
                  if "pyvrp" in r and r["pyvrp"]["score"] > 0]
        if "pyvrp" in solvers and len(ratios) == len(members):
            g["routing_over_pyvrp"] = statistics.fmean(ratios)
        out[group] = g
    return out


def _summary(rows: list[dict], solvers: list[str]) -> dict:
    out: dict = {}
    for set_name in sorted({r["set"] for r in rows}):
        per = gap_stats([r for r in rows if r["set"] == set_name], solvers)
        if per:
            out[set_name] = per
    return out
