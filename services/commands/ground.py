"""`skylight ground`: the ground station (watch rovers over Zenoh, record or show in Rerun)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.commands import inputs
from services.pipeline.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    from services.onboard.bus import add_bus_arguments

    p = subparsers.add_parser(
        "ground", help="ground station: watch rovers over Zenoh and show or record them in Rerun",
        description="Subscribe to the plan, coverage, state, image and event keys of one or "
                    "more rovers and log them to Rerun: the pit, patches by coverage and by "
                    "lighting, the sun, sites, planned and executed routes, image frusta, "
                    "model value and events. A late joiner fetches the current plan from "
                    "skylight/<rover>/plan/latest. Stop with Ctrl-C (the .rrd is finalised).")
    p.add_argument("scenario", type=Path, help="scenario TOML file the rovers fly")
    p.add_argument("--rover", action="append", default=[], metavar="ID",
                   help="rover id to watch, repeatable (default r1)")
    out = p.add_mutually_exclusive_group(required=True)
    out.add_argument("--spawn", action="store_true", help="start a Rerun viewer and stream to it")
    out.add_argument("--save", type=inputs.out_file, metavar="FILE.rrd", help="record to an .rrd file")
    out.add_argument("--serve", action="store_true",
                     help="serve over gRPC and host a web viewer (open the printed URL)")
    out.add_argument("--connect-viewer", metavar="URL",
                     help="stream to a running viewer (rerun+http://host:9876/proxy)")
    p.add_argument("--grpc-port", type=inputs.port, default=None, help="gRPC port with --serve (9876)")
    p.add_argument("--web-port", type=inputs.port, default=None, help="web viewer port with --serve")
    p.add_argument("--message-log", type=inputs.out_file, metavar="FILE.jsonl",
                   help="also append every valid message to this JSON-lines file "
                        "(input of `skylight report`)")
    p.add_argument("--faults", type=Path, default=None, metavar="FILE.toml",
                   help="the mission's fault script: its windows become timeline tracks")
    p.add_argument("--duration", type=inputs.duration_s, default=None, metavar="SECONDS",
                   help="stop after this many wall seconds (default: until Ctrl-C)")
    p.add_argument("--queue-size", type=inputs.int_in(1, 10_000_000), default=10_000,
                   help="samples buffered for the logger before dropping (default 10000)")
    p.add_argument("--quiet", action="store_true", help="do not print status lines")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from services.onboard.bus import bus_settings_from_args
    from services.onboard.ground_station import GroundSettings, main

    if not args.scenario.is_file():
        raise UserError(f"{args.scenario}: no such scenario file")
    if args.faults is not None and not args.faults.is_file():
        raise UserError(f"--faults {args.faults}: no such fault script")
    if args.save is not None:
        if args.save.suffix != ".rrd":
            raise UserError(f"--save {args.save}: the recording file must end in .rrd")
        target = str(args.save)
    elif args.serve:
        target = "serve"
    elif args.connect_viewer:
        if not args.connect_viewer.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise UserError(f"--connect-viewer {args.connect_viewer}: expected a URL like "
                            "rerun+http://127.0.0.1:9876/proxy")
        target = args.connect_viewer
    else:
        target = "spawn"
    try:
        settings = GroundSettings(scenario=args.scenario, rovers=tuple(args.rover or ["r1"]),
                                  target=target, bus=bus_settings_from_args(args),
                                  message_log=args.message_log, queue_size=args.queue_size,
                                  duration_s=args.duration, grpc_port=args.grpc_port,
                                  web_port=args.web_port, faults=args.faults)
    except ValueError as exc:
        raise UserError(f"skylight ground: {exc}") from None
    if target == "serve":
        port = args.grpc_port or 9876
        print(f"serving on rerun+http://127.0.0.1:{port}/proxy; web viewer on "
              f"http://127.0.0.1:{args.web_port or 9090}", file=sys.stderr, flush=True)

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"ground: {msg}", file=sys.stderr, flush=True)

    return main(settings, on_event=say)
