"""``skylight router``: a Zenoh router on this machine, until Ctrl-C.

Several local processes (scheduler, rover simulator, ground station) meet through it; across
hosts, routers connect to each other with ``--connect``.
"""

from __future__ import annotations

import argparse
import sys
import threading

from services.onboard.bus import DEFAULT_ROUTER, add_bus_arguments, bus_settings_from_args
from services.onboard.signals import install_stop_handlers
from services.pipeline.errors import UserError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "router", help="run a Zenoh router (where local services meet) until Ctrl-C",
        description="Open a Zenoh session in router mode listening on --listen (default "
                    "tls/127.0.0.1:7447 with mutual TLS and the access rules; "
                    f"{DEFAULT_ROUTER} with --insecure) with multicast scouting off, until "
                    "SIGINT/SIGTERM.")
    p.add_argument("--rover", action="append", default=[], metavar="ID",
                   help="a rover whose keys the access rules cover, repeatable (default r1; "
                        "not with --insecure, which has no access rules)")
    add_bus_arguments(p, with_mode=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    if args.rover and args.insecure:
        raise UserError("--rover names the rovers of the access rules, which --insecure has "
                        "none of")
    rovers = () if args.insecure else tuple(args.rover or ["r1"])
    settings = bus_settings_from_args(args, mode="router", identity="router", acl_rovers=rovers)
    print(f"skylight router: {settings.security_note()}", file=sys.stderr, flush=True)
    stop = threading.Event()
    restore = install_stop_handlers(stop)
    try:
        try:
            session = zenoh.open(settings.to_config())
        except zenoh.ZError as exc:
            raise UserError(f"cannot start a router on {list(settings.effective_listen)}: "
                            f"{exc}") from None
        with session:
            print(f"skylight router: {session.info.zid()} listening on "
                  f"{', '.join(settings.effective_listen)}"
                  + (f", connected to {', '.join(settings.connect)}" if settings.connect else "")
                  + "; Ctrl-C to stop", file=sys.stderr, flush=True)
            while not stop.wait(0.2):
                pass
    finally:
        restore()
    print("skylight router: stopped", file=sys.stderr)
    return 0
