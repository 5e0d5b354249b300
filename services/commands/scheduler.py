"""``skylight scheduler``: the onboard scheduler service (see ``services.onboard.scheduler``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.commands import inputs
from services.onboard.bus import add_bus_arguments, bus_settings_from_args
from services.pipeline.errors import UserError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scheduler", help="run the onboard scheduler (plans, re-plans, journals) over Zenoh",
        description="Hold the rover's plan, take its state and image reports over Zenoh, "
                    "re-plan between time divisions and on events, journal everything to "
                    "SQLite. Stop with Ctrl-C; restart with the same --journal to recover.")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario file (prepared and cached)")
    p.add_argument("--instance", type=Path, help="a saved instance .npz instead of a scenario")
    p.add_argument("--synthetic", type=inputs.seed, metavar="SEED",
                   help="a synthetic random instance instead of a scenario (tests)")
    p.add_argument("--journal", "--db", dest="journal", type=inputs.out_file, required=True,
                   help="SQLite journal file (the rover's crash-safe state)")
    p.add_argument("--new", action="store_true",
                   help="start a fresh journal even if --journal exists (the old file is moved "
                        "aside, never deleted); without it an existing journal must be healthy")
    p.add_argument("--rover", default="r1", help="rover id (default: r1)")
    p.add_argument("--ground", default="ground",
                   help="the only sender whose commands are obeyed (default: ground)")
    p.add_argument("--clock", choices=("sim", "lockstep", "wall"), default="sim",
                   help="sim: follow a free-running skylight/clock (default); lockstep: take "
                        "part in a mission runner's stepped clock (the same mission on any "
                        "machine); wall: UTC since mission start")
    p.add_argument("--solver", default="routing", help="re-optimisation solver (default: routing)")
    from services.pipeline.objectives import add_arguments

    add_arguments(p)
    p.add_argument("--reoptimise-time", type=inputs.duration_s, default=2.0, metavar="S",
                   help="wall seconds per background re-optimisation (default: 2; not in "
                        "lockstep)")
    p.add_argument("--reoptimise-iterations", type=inputs.int_in(1, 1_000_000), default=20,
                   metavar="N", help="lockstep: search iterations per re-optimisation "
                                     "(default 20)")
    p.add_argument("--reoptimise-charge", type=inputs.duration_s, default=600.0, metavar="S",
                   help="lockstep: mission seconds a re-optimisation takes (default 600)")
    p.add_argument("--queue-size", type=inputs.int_in(1, 10_000_000), default=50_000, help="bounded input queue length")
    p.add_argument("--max-payload", type=inputs.int_in(1_000, 100_000_000), default=1_000_000, metavar="BYTES",
                   help="largest accepted message (default: 1000000)")
    p.add_argument("--max-clock-skew", type=inputs.positive_float_or_inf, default=None, metavar="S",
                   help="a rover time further than S mission seconds ahead of the clock is a "
                        "clock fault, clipped to the clock (default: with --clock sim, "
                        "max(60 s, 5 ms of wall time at the clock's rate); with --clock wall, off; "
                        "'inf' turns it off)")
    p.add_argument("--team", type=_rover_list, default=(), metavar="R1,R2,...",
                   help="a team mission: every rover of the team in priority order, --rover "
                        "included (shares views and commitments with the others over Zenoh)")
    p.add_argument("--keep-out", type=inputs.nonneg_float, default=0.0, metavar="M",
                   help="team keep-out distance between rovers, metres (default 0: not at "
                        "one site at one time)")
    p.add_argument("--faults", type=Path,
                   help="the mission's fault script (its partition faults cut team news)")
    p.add_argument("--join-on-stdin", action="store_true",
                   help="load, recover the journal and start the solver process, then wait "
                        "for a line on standard input before joining the bus (a mission "
                        "runner restarting a killed scheduler at a mission time)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def _rover_list(text: str) -> tuple[str, ...]:
    ids = tuple(x.strip() for x in text.split(",") if x.strip())
    if not ids:
        raise argparse.ArgumentTypeError(f"expected rover ids separated by commas, got {text!r}")
    return ids


def run(args: argparse.Namespace) -> int:
    from services.onboard.scheduler import SchedulerSettings, main

    if args.max_clock_skew is not None and not args.max_clock_skew > 0:
        raise UserError(f"--max-clock-skew must be > 0 seconds, got {args.max_clock_skew}")
    settings = SchedulerSettings(
        journal=args.journal, scenario=args.scenario, instance_path=args.instance,
        synthetic_seed=args.synthetic, rover=args.rover, ground=args.ground,
        bus=bus_settings_from_args(args, identity=f"scheduler-{args.rover}"), clock=args.clock, solver=args.solver,
        objective=args.objective, recon_params=args.recon_params,
        reoptimise_time_s=args.reoptimise_time, queue_size=args.queue_size,
        reoptimise_iterations=args.reoptimise_iterations,
        reoptimise_charge_s=args.reoptimise_charge,
        max_payload_bytes=args.max_payload, max_clock_skew_s=args.max_clock_skew,
        new_journal=args.new, team=args.team, keep_out_m=args.keep_out, faults=args.faults,
        join_on_stdin=args.join_on_stdin)

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"scheduler: {msg}", file=sys.stderr, flush=True)

    return main(settings, on_log=say)
