"""``skylight schemas``: the JSON Schema of every wire message (and the scenario file)."""

from __future__ import annotations

import argparse
import json

from services.commands import inputs


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "schemas", help="export the JSON Schema of every wire message",
        description="Write one <kind>.schema.json per wire message kind (state, image, cmd, "
                    "plan, coverage, event, status, ack, clock) to --out, or print them all "
                    "as one JSON object.")
    p.add_argument("--out", type=inputs.out_dir, metavar="DIR", help="directory to write the files to")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from schemas.messages import SCHEMA_VERSION, json_schemas

    schemas = json_schemas()
    if args.out is None:
        print(json.dumps({"schema_version": SCHEMA_VERSION, "messages": schemas}, indent=2))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for kind, schema in schemas.items():
        path = args.out / f"{kind}.schema.json"
        path.write_text(json.dumps(schema, indent=2) + "\n")
        print(path)
    return 0
