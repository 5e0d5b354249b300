"""Who plans a team's routes: one planner for all (the ground, or one scheduler), or each rover
for itself given the commitments of the rovers before it (what the team schedulers do).

For each scenario and time budget, side by side in one process:

- ``joint``: a team solver over every route at once (``planner.team`` greedy, and routing when
  it is there), the whole budget;
- ``sequential``: rover after rover, each with a single-rover solver on its own instance given
  the earlier rovers' routes (``planner.team.SequentialSolver``: the onboard scheme), an equal
  share of the budget each;
- ``one rover``: a single rover's re-plan given the others' routes (what one scheduler does
  on news: ``planner.team.plan_rover``), timed: the onboard re-plan's latency.

Every plan set is checked by the team checker and scored by the one scoring function
(``planner.team.solve_team_checked``). Usage::

    PYTHONPATH=. python benchmarks/team_planning.py scenarios/tiny_team.toml \
        scenarios/lacus_mortis_team.toml --time-limit 5
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from dataclasses import replace

from planner.team import limits_of, plan_rover, solve_team_checked, team_of
from planner.team.mates import mates_of
from services.pipeline.team import prepare_team


def _solvers(single: str) -> list[tuple[str, str]]:
    out = [("joint greedy", "greedy")]
    if importlib.util.find_spec("planner.team.routing") is not None:
        out.append(("joint routing", "routing"))
    out.append((f"sequential {single}", f"sequential-{single}"))
    out.append(("sequential greedy", "sequential-greedy"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="+")
    ap.add_argument("--time-limit", type=float, default=5.0)
    ap.add_argument("--single", default="routing", help="single-rover solver of each rover")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cap-scale", type=float, default=1.0,
                    help="scale every rover's distance caps (a pit with more room than the "
                         "team can cover tells the planners apart)")
    args = ap.parse_args()
    for path in args.scenarios:
        team = prepare_team(path).team
        if args.cap_scale != 1.0:
            limits = [replace(limits_of(inst, r), max_total_distance_m=inst.max_total_distance_m
                              * args.cap_scale, max_distance_per_division_m=inst
                              .max_distance_per_division_m * args.cap_scale)
                      for r, inst in zip(team.rover_ids, team.rovers, strict=True)]
            team = team_of(team.instance, limits, team.keep_out_m)
        print(f"\n{path}: {team.n_rovers} rovers, {team.instance.n_nodes} team nodes, "
              f"keep-out {team.keep_out_m} m, caps x{args.cap_scale}, budget "
              f"{args.time_limit} s")
        print(f"{'planner':<24}{'value':>9}{'model %':>9}{'wall s':>8}  per rover")
        plans_by = {}
        for name, solver in _solvers(args.single):
            t0 = time.perf_counter()
            try:
                plans, score = solve_team_checked(solver, team, time_limit_s=args.time_limit,
                                                  seed=args.seed)
            except Exception as exc:  # noqa: BLE001 - a solver that fails is a result too
                print(f"{name:<24}  failed: {type(exc).__name__}: {exc}")
                continue
            wall = time.perf_counter() - t0
            plans_by[name] = plans
            per = ", ".join(f"{r} {len(p.visits)} visits" for r, p in
                            zip(team.rover_ids, plans, strict=True))
            print(f"{name:<24}{score.total:>9.2f}{score.model_value_pct:>9.1f}{wall:>8.2f}  {per}")
        # one rover re-planned given the others (the onboard step on a team-mate's news)
        base = plans_by.get(f"sequential {args.single}")
        if base is not None:
            for r in range(team.n_rovers):
                mates = mates_of(team, r, list(base))
                t0 = time.perf_counter()
                plan, _ = plan_rover(team, r, "greedy", mates=mates, time_limit_s=1.0)
                g = time.perf_counter() - t0
                t0 = time.perf_counter()
                plan_rover(team, r, args.single, mates=mates,
                           time_limit_s=args.time_limit / team.n_rovers)
                s = time.perf_counter() - t0
                print(f"  re-plan of {team.rover_ids[r]} given the others: greedy {g:.3f} s, "
                      f"{args.single} {s:.2f} s")


if __name__ == "__main__":
    main()
