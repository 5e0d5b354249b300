"""`skylight demo`: the main job on the embedded defaults, no router or server to start.

1. prepares the reference scenario (Lacus Mortis, one lunar daylight, SPICE sun) and prints
   what the OPTWIND instance holds;
2. plans it with the routing solver for the default objective (``DEFAULT_OBJECTIVE``: the
   predicted model) and prints the plan's summary (re-scored and checked);
3. flies a short simulated mission (the onboard scheduler and a simulated rover as two
   processes over loopback Zenoh, mutual TLS with certificates made for the run, under the standard fault script, against the fault-free run)
   recorded by the ground station to ``mission.rrd``, and prints its report;
4. writes the report pictures (``report/plan`` for the reference plan, ``report/mission`` for
   the mission) and a Rerun recording of the plan (``plan.rrd``), and ends by saying how to
   open them.

Everything is written under ``--out`` (default ``out/demo``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scenarios import builtin
from services.commands import inputs

REFERENCE = builtin("lacus_mortis.toml")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="prepare, plan and fly the reference scenario")
    p.add_argument("--out", type=inputs.out_dir, default=Path("out/demo"), help="output folder")
    p.add_argument("--time-limit", type=inputs.duration_s, default=10.0,
                   help="planning time limit for the reference scenario, s (default 10)")
    p.add_argument("--skip-mission", action="store_true", help="stop after planning")
    p.add_argument("--insecure", action="store_true",
                   help="fly the mission on an open bus (no TLS, no access rules) instead of "
                        "mutual TLS with certificates made for the run")
    p.set_defaults(func=run)


def _step(text: str) -> None:
    print(f"\n== {text}", flush=True)


def run(args: argparse.Namespace) -> int:
    from ground.report import write_report
    from planner.solvers import solve_checked
    from services.commands.plan import format_plan_summary, plan_summary, record_plan
    from services.commands.prepare import (
        format_summary,
        format_sun_table,
        progress_printer,
        sun_table,
    )
    from services.commands.report import mission_report, plan_report
    from services.commands.view import invocation
    from services.pipeline import plan_io
    from services.pipeline.prepare import prepare

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    _step(f"prepare {REFERENCE.name}")
    prep = prepare(REFERENCE, on_stage=progress_printer())
    print(format_summary(prep))
    print(format_sun_table(sun_table(prep)))

    from services.pipeline.objectives import DEFAULT_OBJECTIVE, objective

    goal = objective(DEFAULT_OBJECTIVE)
    _step(f"plan with routing for the {goal.name} objective ({args.time_limit:g} s)")
    plan, score = solve_checked("routing", prep.instance, time_limit_s=args.time_limit, seed=0,
                                objective=goal)
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    plan_io.write_plan_file(out / "plan.json", msg)
    plan_io.write_image_csv(out / "images.csv", msg)
    print(format_plan_summary(plan_summary(msg, plan.solver, plan.solve_time_s)))
    s = prep.scenario
    plan_io.write_kml(out / "plan.kml", msg, prep.instance, body=s.body,
                      latitude_deg=s.latitude_deg, longitude_deg=s.longitude_deg,
                      patch_corners_m=prep.geometry.patch_corners_m,
                      route_xy_m=plan_io.route_xy_along_traverse(prep, msg))
    record_plan(str(out / "plan.rrd"), prep, plan, msg, goal)
    pictures = write_report(plan_report(_report_args(REFERENCE), out / "plan.json"),
                            out / "report" / "plan")
    print(f"  written         {out / 'plan.json'}, {out / 'images.csv'}, {out / 'plan.kml'}, "
          f"{out / 'plan.rrd'}")
    me = invocation()
    opened = [("the plan in Rerun", f"{me} view {out / 'plan.rrd'}"),
              ("the plan's pictures", str(pictures[0].parent))]

    ok = True
    if not args.skip_mission:
        from dataclasses import replace

        from services.commands.mission import format_report
        from services.missions.mission import demo_settings, main

        _step("simulated mission: scheduler + rover over loopback Zenoh, standard faults, "
              "recorded by the ground station")
        settings = replace(demo_settings(out / "mission"), rerun=str(out / "mission.rrd"),
                           insecure=args.insecure)
        result = main(settings, on_event=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
        rep = result.to_dict()
        print(format_report(rep))
        print(f"  report          {out / 'mission' / 'mission.json'}")
        run_ = rep["run"]
        ok = (run_["finished"] and run_["accepted_images_lost"] == 0
              and run_["plans_failing_check"] == 0)
        mission_pictures = write_report(
            mission_report(_report_args(Path(str(settings.scenario))),
                           out / "mission" / "mission.json"), out / "report" / "mission")
        opened = [("the mission in Rerun", f"{me} view {out / 'mission.rrd'}"), *opened,
                  ("the mission's pictures", str(mission_pictures[0].parent))]

    _step("to look at")
    for what, how in opened:
        print(f"  {what:<26} {how}")
    print(f"  {'the route in Google Earth':<26} {out / 'plan.kml'} (Moon mode)")
    return 0 if ok else 1


def _report_args(scenario: Path) -> argparse.Namespace:
    """The arguments ``skylight report`` would get, for its report builders."""
    return argparse.Namespace(scenario=scenario, input=None, rover=None)
