"""`skylight demo`: the main job on the embedded defaults, no router or server to start.

1. prepares the reference scenario (Lacus Mortis, one lunar daylight, SPICE sun) and prints
   what the OPTWIND instance holds;
2. plans it with the routing solver and prints the plan's summary (re-scored and checked);
3. flies a short simulated mission (the onboard scheduler and a simulated rover as two
   processes over loopback Zenoh, under the standard fault script, against the fault-free run)
   and prints its report.

Everything is written under ``--out`` (default ``out/demo``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.commands import inputs

REFERENCE = Path(__file__).resolve().parents[2] / "scenarios" / "lacus_mortis.toml"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="prepare, plan and fly the reference scenario")
    p.add_argument("--out", type=inputs.out_dir, default=Path("out/demo"), help="output folder")
    p.add_argument("--time-limit", type=inputs.duration_s, default=10.0,
                   help="planning time limit for the reference scenario, s (default 10)")
    p.add_argument("--skip-mission", action="store_true", help="stop after planning")
    p.set_defaults(func=run)


def _step(text: str) -> None:
    print(f"\n== {text}", flush=True)


def run(args: argparse.Namespace) -> int:
    from planner.solvers import solve_checked
    from services import plan_io
    from services.commands.plan import format_plan_summary, plan_summary
    from services.commands.prepare import format_summary, progress_printer
    from services.prepare import prepare

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    _step(f"prepare {REFERENCE.name}")
    prep = prepare(REFERENCE, on_stage=progress_printer())
    print(format_summary(prep))

    _step(f"plan with routing ({args.time_limit:g} s)")
    plan, score = solve_checked("routing", prep.instance, time_limit_s=args.time_limit, seed=0)
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    plan_io.write_plan_file(out / "plan.json", msg)
    plan_io.write_image_csv(out / "images.csv", msg)
    print(format_plan_summary(plan_summary(msg, plan.solver, plan.solve_time_s)))
    print(f"  written         {out / 'plan.json'}, {out / 'images.csv'}")

    if args.skip_mission:
        return 0
    from services.commands.mission import format_report
    from services.mission import demo_settings, main

    _step("simulated mission: scheduler + rover over loopback Zenoh, standard faults")
    result = main(demo_settings(out / "mission"),
                  on_event=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    rep = result.to_dict()
    print(format_report(rep))
    print(f"  report          {out / 'mission' / 'mission.json'}")
    run_ = rep["run"]
    ok = run_["finished"] and run_["accepted_images_lost"] == 0 and run_["plans_failing_check"] == 0
    return 0 if ok else 1
