"""Checks of command-line inputs shared by several subcommands."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from services.pipeline.errors import UserError


def require_scenario_or_instance(args: argparse.Namespace, *files: str) -> None:
    """Exactly one of ``args.scenario`` and ``args.instance``, and every given file exists
    (those two plus the attributes named in ``files``, e.g. ``"faults"``)."""
    if (args.scenario is None) == (args.instance is None):
        raise UserError("give a SCENARIO file or --instance FILE.npz (exactly one)")
    for path in (args.scenario, args.instance, *(getattr(args, f) for f in files)):
        if path is not None and not path.is_file():
            raise UserError(f"{path}: no such file")


# ----- argparse types: one clear message naming the option (argparse adds it), exit 2 ------

def _number(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if math.isnan(x):
        raise argparse.ArgumentTypeError("expected a number, got nan")
    return x


def positive_float(text: str) -> float:
    """A finite number > 0."""
    x = _number(text)
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return x


def positive_float_or_inf(text: str) -> float:
    """A number > 0; ``inf`` allowed (turns a bound off)."""
    x = _number(text)
    if not x > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0 (or inf), got {text!r}")
    return x


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    x = _number(text)
    if not (x >= 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return x


#: Longest wall-time option accepted (a week): longer is a typo, or ``inf``.
MAX_WALL_S = 7 * 86_400.0


def duration_s(text: str) -> float:
    """Wall seconds: finite, > 0 and at most :data:`MAX_WALL_S`."""
    x = _number(text)
    if not (0 < x <= MAX_WALL_S):
        raise argparse.ArgumentTypeError(
            f"expected seconds > 0 and at most {MAX_WALL_S:.0f} (a week), got {text!r}")
    return x


def fraction(text: str) -> float:
    """A number in [0, 1]."""
    x = _number(text)
    if not 0 <= x <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return x


def int_in(lo: int, hi: int):
    """An argparse type: an integer in ``[lo, hi]``."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in [{lo}, {hi}], got {n}")
        return n
    parse.__name__ = f"int in [{lo}, {hi}]"
    return parse


#: A seed: any non-negative 63-bit integer.
seed = int_in(0, 2**63 - 1)
#: A TCP port.
port = int_in(1, 65_535)


def out_file(text: str) -> Path:
    """A file to write (or reopen): not an existing folder, and not inside a file."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} is a folder; give the path of a file")
    for parent in p.parents:
        if parent.exists() and not parent.is_dir():
            raise argparse.ArgumentTypeError(f"{parent} is a file, so {p} cannot be made")
    return p


def out_dir(text: str) -> Path:
    """A folder to write into: not an existing file, and not inside a file."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} is a file; give the path of a folder")
    for parent in p.parents:
        if parent.exists() and not parent.is_dir():
            raise argparse.ArgumentTypeError(f"{parent} is a file, so {p} cannot be made")
    return p
