"""``skylight certs``: a development CA and certificates for authenticated Zenoh."""

from __future__ import annotations

import argparse
import json
import sys

from services.commands import inputs
from services.pipeline.errors import UserError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "certs", help="make a development CA and TLS certificates for every identity",
        description="Write ca.pem (and ca.key) and, per identity, <identity>.pem and "
                    "<identity>.key into --out: router, ground, mission (the mission runner) "
                    "and, per --rover, the rover and scheduler-<rover>. Also writes "
                    "zenohd.json5, the official Zenoh router's configuration with TLS and the "
                    "access rules, for compose.yaml (certificates mounted at /certs). For "
                    "development and tests; see docs/operations.md for a site's own CA.")
    p.add_argument("--out", type=inputs.out_dir, required=True, metavar="DIR",
                   help="new or empty folder to write into (never overwritten)")
    p.add_argument("--rover", action="append", default=[], metavar="ID",
                   help="rover id, repeatable (default r1)")
    p.add_argument("--days", type=inputs.int_in(1, 3650), default=365, help="validity in days (default 365)")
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
        files = make_certs(args.out, rovers, days=args.days)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    conf = args.out / "zenohd.json5"
    conf.write_text(json.dumps(zenohd_config(rovers), indent=2) + "\n")
    print(f"wrote {len(files) + 1} files to {args.out} (CA, {len(files) // 2 - 1} identities, "
          f"zenohd.json5); keep ca.key off the rovers", file=sys.stderr)
    return 0
