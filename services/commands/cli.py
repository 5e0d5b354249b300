"""The `skylight` command. Argument parsing lives here and in `services.commands.*` only.

Each subcommand is a module in ``services/commands`` with ``register(subparsers)``; it adds its
parser and sets ``func`` to a callable taking the parsed namespace and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from services.onboard.signals import die_with_parent_from_env
from services.pipeline.errors import UserError

# In help order. Every module listed here must exist.
COMMANDS = (
    "demo", "prepare", "plan", "compare", "bench", "report", "render", "reconstruct",
    "evaluate", "model", "generate", "calibrate", "campaign",
    "mission", "scheduler", "rover_sim", "router", "ground", "cmd", "certs", "schemas", "view",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skylight",
        description="Plan, fly and review a rover's imaging of pit walls under moving sunlight.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"services.commands.{name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # a child of `skylight mission` (or of any parent that marked it) dies with its parent
    die_with_parent_from_env()
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
    except (UserError, ValueError, FileNotFoundError) as exc:
        if os.environ.get("SKYLIGHT_DEBUG"):
            raise
        print(f"skylight {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader went away (`skylight plan ... | head`): stop quietly, as Unix tools do;
        # stdout is pointed at /dev/null so the interpreter's own flush at exit cannot fail
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
