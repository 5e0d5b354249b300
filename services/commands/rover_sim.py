"""`skylight rover_sim`: the simulated rover as a process (executes plans, reports, faults)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.commands import inputs
from services.commands.inputs import require_scenario_or_instance


def register(subparsers: argparse._SubParsersAction) -> None:
    from services.onboard.bus import add_bus_arguments

    p = subparsers.add_parser(
        "rover-sim", aliases=["rover_sim"],
        help="run the simulated rover (executes plans received over Zenoh)",
        description="A simulated rover: follows the mission clock (skylight/clock) or the wall "
                    "clock, executes the latest plan on skylight/<rover>/plan, reports its "
                    "state and image quality, keeps every report in its SQLite log until the "
                    "scheduler acknowledges it. Stop with Ctrl-C.")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML file")
    p.add_argument("--instance", type=Path, help="an instance .npz instead of a scenario")
    p.add_argument("--rover", default="r1", help="rover id (default r1)")
    p.add_argument("--outbox", type=inputs.out_file, help="rover log SQLite file (default rover-<id>.sqlite)")
    p.add_argument("--faults", type=Path, help="TOML fault script (default: none)")
    p.add_argument("--seed", type=inputs.seed, default=0, help="seed of the drive and image models")
    p.add_argument("--clock", choices=("sim", "lockstep", "wall"), default="sim",
                   help="sim: follow a free-running skylight/clock (default); lockstep: take "
                        "part in a mission runner's stepped clock; wall: rate x wall time")
    p.add_argument("--stale-plan", type=inputs.duration_s, default=None, metavar="S",
                   help="mission seconds without word from the scheduler after which the "
                        "rover starts no new leg (default: two division lengths)")
    p.add_argument("--rate", type=inputs.positive_float, default=1.0,
                   help="mission seconds per wall second with --clock wall (default 1)")
    p.add_argument("--rating-noise-deg", type=inputs.nonneg_float, default=2.0,
                   help="std. dev. of achieved minus planned ratings, degrees (default 2)")
    p.add_argument("--reject-rate", type=inputs.fraction, default=0.05,
                   help="chance a good patch image is still rejected (default 0.05)")
    p.add_argument("--window", type=inputs.int_in(1, 10_000), default=16,
                   help="reports unacknowledged on the wire at once (default 16; 1 = stop "
                        "and wait)")
    p.add_argument("--render", action="store_true",
                   help="render each image from the scenario's true pit and judge its patches "
                        "by the pixels (lit share, contrast, features, saturation) instead of "
                        "the random quality model")
    p.add_argument("--render-scale", type=float, default=1.0,
                   help="rendered size relative to the scenario's camera resolution (0..1]")
    p.add_argument("--render-scenario", type=Path, metavar="SCENARIO",
                   help="with --instance and --render: the scenario the instance was "
                        "prepared from (its true pit and camera)")
    p.add_argument("--quiet", action="store_true", help="do not print events")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from services.onboard.bus import bus_settings_from_args
    from services.onboard.rover_sim import QualityModel, RoverSimSettings, main

    require_scenario_or_instance(args, "faults")
    settings = RoverSimSettings(
        scenario=args.scenario, instance_path=args.instance, rover=args.rover,
        outbox=args.outbox or Path(f"rover-{args.rover}.sqlite"),
        bus=bus_settings_from_args(args, identity=args.rover), faults=args.faults, seed=args.seed,
        quality=QualityModel(rating_noise_deg=args.rating_noise_deg,
                             random_reject_rate=args.reject_rate),
        clock=args.clock, rate=args.rate, window=args.window, render=args.render,
        stale_plan_s=args.stale_plan,
        render_scale=args.render_scale, render_scenario=args.render_scenario)

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"rover {args.rover}: {msg}", file=sys.stderr, flush=True)

    return main(settings, on_event=say)
