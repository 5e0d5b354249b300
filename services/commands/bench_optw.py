"""`skylight bench optw DIR`: the routing solver (and PyVRP as a peer) on OPTW benchmark files.

Per instance: our score (re-scored by ``planner.scoring`` and checked by
``planner.feasibility``), the best-known score, the gap in percent, the time; then the mean gap
per set (the folder a file is in). PyVRP runs in the same process, one instance after the
other, with the same time limit, and its route is re-scored by our evaluator.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

from services.commands import inputs
from services.errors import UserError

_PEER = Path(__file__).resolve().parents[2] / "benchmarks" / "optw_pyvrp.py"


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("optw", help="OPTW benchmark: routing solver vs best-known (and PyVRP)")
    p.add_argument("dir", metavar="DIR", type=Path,
                   help="a folder of OPTW files (searched recursively), e.g. "
                        "/work/shared/benchmarks/optw or one set inside it")
    p.add_argument("--time-limit", type=float, default=10.0, metavar="S",
                   help="seconds per instance and solver (default 10)")
    p.add_argument("--instances", default="",
                   help="comma-separated instance names (file stems), e.g. c101,r101")
    p.add_argument("--bks", type=Path, default=None,
                   help="best-known scores CSV (default: bks.csv in DIR or a parent of it)")
    p.add_argument("--seed", type=inputs.seed, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON document instead")
    p.add_argument("--no-pyvrp", action="store_true", help="skip the PyVRP peer column")
    p.set_defaults(func=run)


def _find_bks(directory: Path) -> Path | None:
    for d in [directory, *directory.parents][:3]:
        if (d / "bks.csv").is_file():
            return d / "bks.csv"
    return None


def _load_peer():
    if not _PEER.is_file():
        raise UserError(f"PyVRP peer {_PEER} is missing; use --no-pyvrp")
    try:
        import pyvrp  # noqa: F401
    except ImportError:
        raise UserError("PyVRP is not installed (pip install 'pyvrp==0.14.*'); "
                        "use --no-pyvrp") from None
    spec = importlib.util.spec_from_file_location("optw_pyvrp", _PEER)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it executes
    spec.loader.exec_module(module)
    return module


def _gap(score: float, best: float | None) -> float | None:
    if best is None or best <= 0:
        return None
    return 100.0 * (best - score) / best


def run(args: argparse.Namespace) -> int:
    from planner.feasibility import check_plan
    from planner.optw import read_bks, read_optw
    from planner.scoring import score_route
    from planner.solvers.routing import RoutingSolver

    if not 0 < args.time_limit <= inputs.MAX_WALL_S:  # NaN and inf fail this too
        raise UserError(f"--time-limit must be > 0 seconds and at most a week, got "
                        f"{args.time_limit}")
    directory: Path = args.dir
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
    bks_path = args.bks or _find_bks(directory)
    bks = read_bks(bks_path) if bks_path is not None else {}
    peer = None if args.no_pyvrp else _load_peer()
    solver = RoutingSolver()

    rows = []
    if not args.json:
        head = f"{'set':<20} {'instance':<9} {'bks':>6} {'routing':>8} {'gap%':>6} {'t_s':>5}"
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
               "routing": {"score": score, "gap_pct": _gap(score, best), "time_s": t_routing,
                           "checked": not problems, "visits": len(plan.visits)}}
        if peer:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # PyVRP's penalty-bound warnings
                res = peer.solve_pyvrp(inst, args.time_limit, seed=args.seed)
            row["pyvrp"] = {"score": res.score, "gap_pct": _gap(res.score, best),
                            "time_s": res.solve_time_s, "checked": res.plan is not None,
                            "pyvrp_feasible": res.pyvrp_feasible, "visits": len(res.nodes)}
        rows.append(row)
        if not args.json:
            print(_format_row(row, peer is not None), flush=True)
    summary = _summary(rows, ["routing"] + (["pyvrp"] if peer else []))
    if args.json:
        json.dump({"time_limit_s": args.time_limit, "seed": args.seed, "instances": rows,
                   "mean_gap_pct_by_set": summary}, sys.stdout, indent=2)
        print()
    else:
        print()
        for set_name, per in summary.items():
            cells = "  ".join(f"{s}: mean gap {v['mean_gap_pct']:.2f}% "
                              f"(median {v['median_gap_pct']:.2f}%, n={v['n']})"
                              for s, v in per.items())
            print(f"{set_name:<20} {cells}")
    return 0


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _format_row(row: dict, with_peer: bool) -> str:
    r = row["routing"]
    s = (f"{row['set']:<20} {row['instance']:<9} {_fmt(row['best_known'], '6.0f'):>6} "
         f"{r['score']:>8.0f} {_fmt(r['gap_pct'], '6.2f'):>6} {r['time_s']:>5.1f}")
    if not r["checked"]:
        s += " (routing plan REJECTED by check_plan)"
    if with_peer:
        p = row["pyvrp"]
        s += f" {p['score']:>7.0f} {_fmt(p['gap_pct'], '6.2f'):>6} {p['time_s']:>5.1f}"
        if not p["checked"]:
            s += " (pyvrp route REJECTED by our schedule)"
    return s


def _summary(rows: list[dict], solvers: list[str]) -> dict:
    out: dict = {}
    for set_name in sorted({r["set"] for r in rows}):
        per = {}
        for s in solvers:
            gaps = [r[s]["gap_pct"] for r in rows
                    if r["set"] == set_name and r[s]["gap_pct"] is not None]
            if gaps:
                per[s] = {"mean_gap_pct": statistics.fmean(gaps),
                          "median_gap_pct": statistics.median(gaps), "n": len(gaps)}
        if per:
            out[set_name] = per
    return out
