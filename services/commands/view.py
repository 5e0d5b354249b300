"""`skylight view FILE.rrd ...`: open recordings in the Rerun viewer that matches this install.

A recording opens only in a viewer of the Rerun release that wrote it (0.41 here: an older
viewer says "Data source finished without loading a recording"). The rerun-sdk package this
project pins ships that viewer, so this command starts it with the very interpreter that runs
``skylight`` (``python -m rerun_cli``): no ``rerun`` on PATH, no version to match by hand.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from services.pipeline.errors import UserError

#: The first bytes of every .rrd file (Rerun's stream header).
RRD_MAGIC = b"RRF2"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("view", help="open .rrd recordings in the matching Rerun viewer",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.rrd", help="recordings to open")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer instead of opening a native window")
    p.add_argument("--print-command", action="store_true",
                   help="print the viewer command instead of running it")
    p.set_defaults(func=run)


def viewer_command(files: list[Path], *, web: bool = False) -> list[str]:
    """The argv that opens ``files`` in the viewer of the installed rerun-sdk; each file is
    checked to exist and to be a Rerun recording."""
    for f in files:
        if not f.is_file():
            raise UserError(f"{f}: no such recording")
        with f.open("rb") as fh:
            head = fh.read(len(RRD_MAGIC))
        if head != RRD_MAGIC:
            raise UserError(f"{f}: not a Rerun recording (.rrd files start with "
                            f"{RRD_MAGIC.decode()!r}, this one with {head!r})")
    return [sys.executable, "-m", "rerun_cli", *(["--web-viewer"] if web else []),
            *map(str, files)]


def run(args: argparse.Namespace) -> int:
    import rerun

    argv = viewer_command(args.files, web=args.web)
    if args.print_command:
        print(" ".join(argv))
        return 0
    print(f"skylight view: Rerun {rerun.__version__} viewer: {' '.join(map(str, args.files))}",
          file=sys.stderr)
    os.execv(argv[0], argv)
    return 0  # not reached


def invocation() -> str:
    """How the user ran ``skylight``, to print commands that work as printed (``.venv/bin/
    skylight`` after ``make demo``, where ``skylight`` alone is not on PATH)."""
    import shlex

    argv0 = sys.argv[0] if sys.argv and sys.argv[0] else "skylight"
    if Path(argv0).name != "skylight":  # python -m services.commands.cli
        return f"{shlex.quote(sys.executable)} -m services.commands.cli"
    return shlex.quote(argv0)
