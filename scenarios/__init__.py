"""skylight's built-in inputs, shipped as package data.

The pit scenarios (``*.toml``, with the KML outlines they name), fault scripts (``faults/``),
campaigns (``campaigns/``), parameter files (``params/``), the scale ladder (``scale/``), the
small variants (``variants/``) and the OPTW benchmark data (``optw/``: instances, best-known
scores, published optimal routes and where they come from). Code finds them with
:func:`builtin`, through ``importlib.resources``, so an installed package works as a checkout
does.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def builtin(*parts: str) -> Path:
    """The path of a built-in file or folder, e.g. ``builtin("faults", "standard.toml")``.

    Raises
    ------
    FileNotFoundError
        When there is no such built-in input (the message names what was asked for).
    """
    path = Path(str(files(__name__).joinpath(*parts)))
    if not path.exists():
        raise FileNotFoundError(f"{path}: no built-in input {'/'.join(parts)!r} "
                                f"(the built-in scenarios are in {path_of_builtins()})")
    return path


def path_of_builtins() -> Path:
    """The folder of the built-in inputs (the installed package's, or the checkout's)."""
    return Path(str(files(__name__)))
