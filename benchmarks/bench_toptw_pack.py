"""Team routing on the TOPTW with and without packing the route pool, one JSON line per run.

Usage (from the repository root; run the two variants in two processes at once, one core
each, so the machine's load falls on both alike)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_toptw_pack.py --routes 4 --seeds 0,1,2,3
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_toptw_pack.py --routes 4 --seeds 0,1,2,3 \\
        --no-pack

Each line: instance, routes, seed, score (re-scored by the one scoring function after the
team checker passed), gap to ``bks_team.csv`` in %, wall time, ILS iterations and packings
taken; the last line the mean gap per route count. ``skylight bench optw --vehicles`` is the
benchmark of record (with PyVRP beside it); this is for comparing the solver with itself.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

OPTW = Path(__file__).resolve().parents[1] / "scenarios" / "optw"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instances", default=",".join(f"pr{i:02d}" for i in range(1, 11)))
    ap.add_argument("--routes", default="2,3,4")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--no-pack", action="store_true", help="the ILS alone, without packing")
    args = ap.parse_args(argv)

    from planner.optw import read_bks_team, read_optw
    from planner.team import RoverLimits, check_team, score_team, team_of
    from planner.team.routing import TeamRoutingSolver
    from planner.team.toptw import compile_kernels

    compile_kernels()
    bks = read_bks_team(OPTW / "bks_team.csv")
    solver = TeamRoutingSolver(pack=not args.no_pack)
    gaps: dict[int, list[float]] = {}
    for name in args.instances.split(","):
        inst = read_optw(OPTW / "cordeau_pr01_10" / f"{name}.txt")
        for routes in (int(x) for x in args.routes.split(",")):
            for seed in (int(x) for x in args.seeds.split(",")):
                limits = [RoverLimits(f"v{i + 1}", inst.start_site, inst.speed_m_per_s)
                          for i in range(routes)]
                team = team_of(inst, limits, None)
                t0 = time.monotonic()
                plans = solver.solve(team, time_limit_s=args.time_limit, seed=seed)
                wall = time.monotonic() - t0
                problems = check_team(team, plans)
                if problems:
                    raise SystemExit(f"{name}/{routes} seed {seed}: {problems}")
                score = score_team(team, plans).total
                best = bks[(name, routes)]
                gap = 100.0 * (best - score) / best
                gaps.setdefault(routes, []).append(gap)
                info = plans[0].info
                print(json.dumps({"instance": name, "routes": routes, "seed": seed,
                                  "score": score, "gap_pct": round(gap, 3),
                                  "time_s": round(wall, 3),
                                  "ils_iterations": info.get("ils_iterations"),
                                  "packings_taken": info.get("packings_taken")}), flush=True)
    print(json.dumps({"pack": not args.no_pack, "mean_gap_pct_by_routes":
                      {r: round(statistics.fmean(g), 3) for r, g in gaps.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
