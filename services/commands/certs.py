"""``skylight certs``: a development CA and certificates for authenticated Zenoh."""

from __future__ import annotations

import argparse
import json
import sys

from services.commands import inputs
from services.onboard.certs import DEFAULT_DAYS
from services.pipeline.errors import UserError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "certs", help="make a development CA and TLS certificates for every identity",
        description="Write into --out a folder ca/ (ca.pem and ca.key: keep it on this "
                    "machine) and one folder per identity to deploy to its host (ca.pem, "
                    "<identity>.pem, <identity>.key): router, ground, mission (the mission "
                    "runner) and, per --rover, the rover and scheduler-<rover>. Only the "
                    "router's certificate may act as a server. router/ also gets zenohd.json5, "
                    "the official Zenoh router's configuration with TLS and the access rules, "
                    "for compose.yaml (certificates mounted at /certs). For development and "
                    "tests; see docs/operations.md for a site's own CA.")
    p.add_argument("--out", type=inputs.out_dir, required=True, metavar="DIR",
                   help="new or empty folder to write into (never overwritten)")
    p.add_argument("--rover", action="append", default=[], metavar="ID",
                   help="rover id, repeatable (default r1)")
    p.add_argument("--days", type=inputs.positive_float, default=DEFAULT_DAYS,
                   help=f"validity in days (default {DEFAULT_DAYS:g}; fractions allowed)")
    p.add_argument("--router-name", action="append", default=[], metavar="HOST",
                   help="another DNS name or IP the router is reached by, repeatable")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from services.onboard.bus import RoverKeys, zenohd_config
    from services.onboard.certs import make_certs

    rovers = tuple(args.rover or ["r1"])
    for r in rovers:
        try:
            RoverKeys(r)
        except ValueError as exc:
            raise UserError(f"--rover: {exc}") from None
    try:
        certs = make_certs(args.out, rovers, days=args.days,
                           router_names=tuple(args.router_name))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    conf = certs.identity_dirs["router"] / "zenohd.json5"
    conf.write_text(json.dumps(zenohd_config(rovers), indent=2) + "\n")
    print(f"wrote {args.out}: ca/ (the CA's key: keep it here) and a folder per identity to "
          f"deploy ({', '.join(certs.identity_dirs)}); valid until "
          f"{certs.not_after:%Y-%m-%d %H:%M} UTC", file=sys.stderr)
    return 0
