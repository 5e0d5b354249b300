"""Generated pits as scenario files: :mod:`planner.pit_generator` data, validated and written.

A generated scenario is checked by the same strict schema as a user's file before it is
returned or written, so a generator range that produced an unusable pit fails here, naming
the seed, never later in a loop.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from schemas.scenario import ScenarioError, parse_scenario, read_toml_text
from services.pipeline.errors import UserError

#: The prefix of a generated pit in a campaign's ``pit`` axis (``"generated:17"``).
GENERATED_PREFIX = "generated:"


def generator_params(path: Path | None) -> Any:
    """``planner.pit_generator.PitGeneratorParams`` from a TOML file of its fields (or the
    defaults); a bad field is a :class:`UserError` naming the file."""
    from planner.pit_generator import PitGeneratorParams

    if path is None:
        return PitGeneratorParams()
    try:
        raw = tomllib.loads(read_toml_text(Path(path), "generator parameters"))
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None
    fields = PitGeneratorParams.__dataclass_fields__
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise UserError(f"{path}: unknown key(s) {unknown}; expected any of {sorted(fields)}")
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
    try:
        return PitGeneratorParams(**values)
    except (TypeError, ValueError) as exc:
        raise UserError(f"{path}: {exc}") from None


def generated_scenario(seed: int, params: Any = None, anchor: Path | None = None) -> dict[str, Any]:
    """The scenario data of generated pit ``seed``, validated (``anchor`` names it in errors)."""
    from planner.pit_generator import generate_scenario

    try:
        data = generate_scenario(seed, params)
    except ValueError as exc:
        raise UserError(f"generated pit {seed}: {exc}") from None
    try:
        parse_scenario(data, anchor or Path(f"generated:{seed}"))
    except ScenarioError as exc:
        raise UserError(f"generated pit {seed} is not a valid scenario (a generator range "
                        f"is off):\n{exc}") from None
    return data


def write_scenario(data: dict[str, Any], out: Path, header: str = "") -> Path:
    """Write scenario ``data`` as TOML (with ``header`` as leading comment lines)."""
    import tomli_w

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = "".join(f"# {h}\n" for h in header.splitlines())
    out.write_text(lines + tomli_w.dumps(data))
    return out
