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
        description=f"Open a Zenoh session in router mode listening on --listen (default "
                    f"{DEFAULT_ROUTER}) with multicast scouting off, until SIGINT/SIGTERM.")
    p.add_argument("--rover", action="append", default=[], metavar="ID",
                   help="with --tls-dir: a rover whose keys the access rules cover, repeatable "
                        "(default r1)")
    add_bus_arguments(p, with_mode=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    tls = args.tls_dir is not None or args.tls_ca is not None
    if args.rover and not tls:
        raise UserError("--rover names the rovers of the access rules, which need --tls-dir")
    rovers = tuple(args.rover or ["r1"]) if tls else ()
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
