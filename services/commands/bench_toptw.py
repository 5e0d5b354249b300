"""`skylight bench optw DIR --vehicles 2,3,4`: team routing (and PyVRP) on the team OPTW.

The team OPTW (TOPTW) of an OPTW file with ``R`` routes is ``R`` identical vehicles from the
depot, back by ``Tmax``, each customer's score earned once: a team (``planner.team``) of ``R``
rovers on the instance, without a keep-out rule (the vehicles share the depot). Per instance
and route count: team routing's score (re-scored by ``planner.scoring`` over every route and
checked by the team checker), the best-known score (``bks_team.csv``), the gap, the time;
PyVRP with the same number of vehicles and the same time limit, its routes re-timed and
re-scored by our evaluator; then the mean gap per route count and solver.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

from services.commands.bench_optw import find_bks, fmt, gap_pct, gap_stats, peer_cells, peer_column
from services.pipeline.errors import UserError


def vehicle_counts(text: str) -> list[int]:
    """``--vehicles 2,3,4`` as a list of route counts (each 1..16)."""
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            v = int(part)
        except ValueError:
            raise UserError(f"--vehicles: expected comma-separated route counts such as 2,3,4, "
                            f"got {text!r}") from None
        if not 1 <= v <= 16:
            raise UserError(f"--vehicles: each route count must be 1..16, got {v}")
        out.append(v)
    if not out:
        raise UserError("--vehicles: give at least one route count, e.g. 2,3,4")
    return sorted(set(out))


def run_team(args: argparse.Namespace, files: list[Path], directory: Path, peer) -> int:
    """The team benchmark over ``files`` for each of ``args.vehicles`` (see the docstring)."""
    from planner.optw import read_bks_team, read_optw
    from planner.team import RoverLimits, check_team, score_team, team_of
    from planner.team.routing import TeamRoutingSolver

    counts = vehicle_counts(args.vehicles)
    bks_path = args.bks_team or find_bks(directory, "bks_team.csv")
    try:
        bks = read_bks_team(bks_path) if bks_path is not None else {}
    except (OSError, ValueError) as exc:
        raise UserError(f"--bks-team: {exc}") from None
    solver = TeamRoutingSolver()
    if solver.compiled:
        from planner.team.toptw import compile_kernels

        compile_kernels()  # numba's one-time compilation, before any clock starts
    rows = []
    if not args.json:
        head = f"{'instance':<9} {'routes':>6} {'bks':>6} {'routing':>8} {'gap%':>6} {'t_s':>5}"
        if peer:
            head += f" {'pyvrp':>7} {'gap%':>6} {'t_s':>5}"
        print(head, flush=True)
    for path in files:
        inst = read_optw(path)
        for r_count in counts:
            limits = [RoverLimits(f"v{i + 1}", inst.start_site, inst.speed_m_per_s,
                                  inst.max_total_distance_m, inst.max_distance_per_division_m)
                      for i in range(r_count)]
            team = team_of(inst, limits, None)  # vehicles share the depot: no keep-out
            best = bks.get((path.stem, r_count))
            t0 = time.monotonic()
            plans = solver.solve(team, time_limit_s=args.time_limit, seed=args.seed)
            elapsed = time.monotonic() - t0
            problems = check_team(team, plans)
            score = score_team(team, plans).total if not problems else 0.0
            row = {"set": path.parent.name, "instance": path.stem, "vehicles": r_count,
                   "best_known": best,
                   "routing": {"score": score, "gap_pct": gap_pct(score, best), "time_s": elapsed,
                               "checked": not problems,
                               "visits": sum(len(p.visits) for p in plans),
                               "ils_iterations": plans[0].info.get("ils_iterations"),
                               "packings_taken": plans[0].info.get("packings_taken")}}
            if peer:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # PyVRP's penalty-bound warnings
                    res = peer.solve_pyvrp(inst, args.time_limit, seed=args.seed,
                                           vehicles=r_count)
                row["pyvrp"] = peer_column(res, best, res.plans is not None)
            rows.append(row)
            if not args.json:
                print(_format_row(row, peer is not None), flush=True)
    solvers = ["routing"] + (["pyvrp"] if peer else [])
    summary = _by_vehicles(rows, solvers, counts)
    if args.json:
        json.dump({"time_limit_s": args.time_limit, "seed": args.seed, "vehicles": counts,
                   "instances": rows, "mean_gap_pct_by_vehicles": summary}, sys.stdout,
                  indent=2)
        print()
    else:
        print()
        for key, per in summary.items():
            cells = "  ".join(f"{s}: mean gap {v['mean_gap_pct']:.2f}% (median "
                              f"{v['median_gap_pct']:.2f}%, n={v['n']})" for s, v in per.items())
            print(f"{key:<12} {cells}")
    return 0


def _by_vehicles(rows: list[dict], solvers: list[str], counts: list[int]) -> dict:
    out: dict = {}
    for key, members in [(f"{c} routes", [r for r in rows if r["vehicles"] == c])
                         for c in counts] + [("all", rows)]:
        per = gap_stats(members, solvers)
        if per:
            out[key] = per
    return out


def _format_row(row: dict, with_peer: bool) -> str:
    r = row["routing"]
    s = (f"{row['instance']:<9} {row['vehicles']:>6} {fmt(row['best_known'], '6.0f'):>6} "
         f"{r['score']:>8.0f} {fmt(r['gap_pct'], '6.2f'):>6} {r['time_s']:>5.1f}")
    if not r["checked"]:
        s += " (routing plans REJECTED by the team checker)"
    return s + (peer_cells(row["pyvrp"], "routes") if with_peer else "")
