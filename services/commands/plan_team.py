"""`skylight plan` on a team scenario (``[[rovers]]``): one plan per rover, planned together.

The team solver's plans are checked by the team checker (every route under its rover's rules,
the keep-out rule) and re-scored by ``planner.scoring`` over every route together
(``planner.team.solve_team_checked``); ``--out`` writes one team plan file
(``schemas.plan.TeamPlan``: one plan per rover), ``--csv`` and ``--geojson`` one file per
rover (the rover id before the suffix).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from services.pipeline.errors import UserError


def rover_path(path: Path, rover_id: str) -> Path:
    """``out/plan.csv`` for rover ``r2`` -> ``out/plan.r2.csv``."""
    return path.with_name(f"{path.stem}.{rover_id}{path.suffix}")


def team_summary(team, plans, score, solver: str, solve_time_s: float) -> dict:
    """The JSON-able figures of a team plan: the team's and each rover's."""
    from planner.feasibility import route_distance_m
    from planner.team import rover_alone_scores

    alone = rover_alone_scores(team, plans)
    rovers = []
    for r, (plan, own) in enumerate(zip(plans, alone, strict=True)):
        inst = team.rovers[r]
        rovers.append({"rover": team.rover_ids[r], "start_site": inst.site_names[inst.start_site],
                       "visits": len(plan.visits),
                       "images": int(sum(inst.images_of(v.node).stop - inst.images_of(v.node).start
                                         for v in plan.visits)),
                       "distance_m": route_distance_m(inst, plan.nodes),
                       "value_alone": own.total})
    return {"scenario": team.instance.name, "team_hash": team.instance.input_hash,
            "solver": solver, "rovers": rovers, "keep_out_m": team.keep_out_m,
            "value": score.total, "max_value": score.max_value,
            "model_value_pct": score.model_value_pct, "patches_0": score.n_zero,
            "patches_half": score.n_single, "patches_1": score.n_pair,
            "solve_time_s": solve_time_s}


def format_team_summary(s: dict) -> str:
    lines = [f"team plan {s['scenario']} with {s['solver']}  (team {s['team_hash']}, "
             f"{len(s['rovers'])} rovers, keep-out {s['keep_out_m']:g} m)",
             f"  model value     {s['model_value_pct']:.1f} %  ({s['value']:g} of "
             f"{s['max_value']:g})",
             f"  patches         {s['patches_1']} with a pair (1), {s['patches_half']} single "
             f"(0.5), {s['patches_0']} none (0)",
             f"  solver time     {s['solve_time_s']:.2f} s"]
    for r in s["rovers"]:
        lines.append(f"  rover {r['rover']:<9} from {r['start_site']}: {r['visits']} visits, "
                     f"{r['images']} images, {r['distance_m']:.1f} m, alone "
                     f"{r['value_alone']:g}")
    return "\n".join(lines)


def run_team(args: argparse.Namespace, params, limit_bytes: int) -> int:
    """``skylight plan`` for a team scenario (``args`` as ``services.commands.plan`` parses)."""
    from planner.team import get_team_solver, solve_team_checked
    from services.commands.plan import check_memory
    from services.commands.prepare import progress_printer
    from services.pipeline import plan_io, team_io
    from services.pipeline.team import prepare_team

    for flag in ("kml", "rerun"):
        if getattr(args, flag, None):
            raise UserError(f"--{flag}: not available for a team scenario yet (one plan per "
                            "rover); plan one rover's scenario for it")
    pt = prepare_team(args.scenario, cache_dir=args.cache_dir,
                      on_stage=progress_printer(quiet=True))
    team = pt.team
    try:
        solver = get_team_solver(args.solver, params)
    except ValueError as exc:
        raise UserError(f"--solver: {exc}") from None
    check_memory(team.instance, "routing" if args.solver != "exact" else "exact", limit_bytes)
    if not args.json:
        print(f"solving the team of {team.n_rovers} with {args.solver} (time limit "
              f"{args.time_limit:g} s) ...", file=sys.stderr)
    plans, score = solve_team_checked(solver, team, time_limit_s=args.time_limit,
                                      seed=args.seed)
    solve_s = max((p.solve_time_s for p in plans), default=0.0)
    msg = team_io.team_plan_to_wire(team, plans, score=score, solver=solver.name,
                                    solve_time_s=solve_s)
    s = pt.scenario
    if args.out:
        plan_io.write_plan_file(args.out, msg)
    for r, rover_msg in enumerate(msg.plans):
        rid = team.rover_ids[r]
        if args.csv:
            plan_io.write_image_csv(rover_path(args.csv, rid), rover_msg)
        if args.geojson:
            plan_io.write_geojson(rover_path(args.geojson, rid), rover_msg, team.rovers[r],
                                  body=s.body, latitude_deg=s.latitude_deg,
                                  longitude_deg=s.longitude_deg)
    summary = team_summary(team, plans, score, solver.name, solve_s)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_team_summary(summary))
        if args.out:
            print(f"  {'team plan':<15} {args.out}")
        for what, path in (("image commands", args.csv), ("rover positions", args.geojson)):
            if path:
                print(f"  {what:<15} " + ", ".join(str(rover_path(path, rid))
                                                   for rid in team.rover_ids))
    return 0
