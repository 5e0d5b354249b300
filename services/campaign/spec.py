"""The campaign file: a base scenario, the axes to vary, how to sample them, what to run and
record (TOML, strict like the scenario file).

Shape::

    schema_version = 1
    name = "depth_sensitivity"
    scenario = "../lacus_mortis.toml"   # the base scenario, relative to this file
    run = "plan"                       # prepare | plan | mission | model
    record = ["model_value_pct", "distance_m"]   # optional: default every figure of `run`

    [settings]        # run settings of every point (each may also be an axis: run.<name>)
    solver = "routing"
    time_limit_s = 10.0

    [sampling]        # grid (default) | list (axes zipped) | random (n points, seeded)
    method = "grid"

    [[axis]]
    path = "prior.depth_m"             # any scenario field by its dotted path
    values = [60.0, 90.0, 120.0]       # or range = { start = 60.0, stop = 120.0, step = 15.0 }

An axis path is a scenario field (``prior.depth_m``, ``mission.start_utc``, ``patches.size_m``,
``thresholds.view_h_deg.rel_deg`` or one end of it, ``thresholds.view_h_deg.rel_deg[1]``), a
run setting (``run.solver``, ``run.time_limit_s``, ``run.seed``, ``run.faults``,
``run.wall_s``, ``run.params``) or the fault script's seed (``faults.seed``). Moving
``mission.start_utc`` moves the whole mission span (``end_utc`` keeps its distance) unless
``mission.end_utc`` is an axis too. A time axis's ``range.step`` is in seconds.

:func:`load_campaign` refuses, with one message naming the file and the field, an unknown
key, an unknown axis path, an empty axis, a value of the wrong type for its field (each value
is checked against the base scenario alone) and an unknown figure in ``record``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas.scenario import (
    ScenarioError,
    load_scenario,
    parse_scenario,
    read_toml_text,
)
from services.campaign.figures import FIGURES, RUN_KINDS, SETTINGS_READ

CAMPAIGN_SCHEMA_VERSION = 1

#: Most runs one campaign file may ask for (a grid's product is checked before any work).
MAX_RUNS = 100_000

#: The axis that swaps the whole pit: each value is a generated pit (``"generated:<seed>"``,
#: :mod:`planner.pit_generator`) or a scenario file (relative to the campaign file); the
#: other scenario axes then apply to that pit.
PIT_AXIS = "pit"


class CampaignError(ValueError):
    """A campaign file that cannot be used; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class RunSettingsSpec(_Strict):
    """Run settings every point starts from; ``run.<name>`` axes override them per point."""

    solver: Literal["greedy", "timewindow", "routing", "exact"] = "routing"
    time_limit_s: float = Field(10.0, gt=0, description="solver time limit, s")
    seed: int = Field(0, ge=0, description="solver seed; for a mission also the rover's models "
                                           "and the link faults")
    params: str | None = Field(None, description="solver parameters TOML (planner/solvers/params.py)")
    faults: str | None = Field(None, description="mission: fault script TOML (none: no faults)")
    wall_s: float = Field(10.0, gt=0, description="mission, clock wall: wall seconds a mission "
                                                  "should take")
    clock: Literal["lockstep", "wall"] = Field(
        "lockstep", description="mission: lockstep (the same mission on any machine) or wall")
    compare_fault_free: bool = Field(False, description="mission: also fly it without faults")
    voxel_m: float = Field(0.2, gt=0, description="model: evaluation voxel, metres")
    dense: bool = Field(True, description="model: dense matching after the sparse model")
    plan: Literal["solver", "random", "thinned"] = Field(
        "solver", description="model: the solver's plan; a random plan of whole nodes with as "
        "many images as the greedy plan (seeded by run.seed); or the solver's plan with a "
        "random share thin_share of its visits left out (seeded)")
    thin_share: float = Field(0.3, ge=0, lt=1, description="model: share of visits a thinned "
                                                           "plan leaves out")
    matching: Literal["footprint", "exhaustive"] = Field(
        "footprint", description="model: match image pairs whose footprints overlap on the "
        "prior, or every pair")
    pose_error_m: float = Field(1.0, ge=0, description="model: the rover's position error per "
                                                       "site the alignment starts from, m")
    pose_error_deg: float = Field(1.5, ge=0, description="model: its heading error, degrees")
    objective: Literal["optwind", "model"] = Field(
        "optwind", description="plan, model, mission: what the solver (and a mission's "
        "scheduler) maximises (planner.objective); "
        "the model objective reads the repository's scenarios/params/reconstructability.toml")


class RangeSpec(_Strict):
    start: float | int | datetime
    stop: float | int | datetime
    step: float | int = Field(gt=0, description="seconds for a time axis")


class AxisSpec(_Strict):
    path: str = Field(min_length=1)
    values: list[Any] | None = None
    range: RangeSpec | None = None
    low: float | int | None = Field(None, description="random sampling: uniform from low")
    high: float | int | None = Field(None, description="random sampling: ... to high")


class SamplingSpec(_Strict):
    method: Literal["grid", "list", "random"] = "grid"
    n: int | None = Field(None, gt=0, le=MAX_RUNS, description="random: number of points")
    seed: int = Field(0, ge=0, description="random: seed of the draw")


class CampaignFile(_Strict):
    schema_version: Literal[1] = 1
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")
    description: str = ""
    scenario: str = Field(min_length=1, description="the base scenario TOML, relative to this file")
    run: Literal["prepare", "plan", "mission", "model"] = "plan"
    record: list[str] | None = None
    settings: RunSettingsSpec = Field(default_factory=lambda: RunSettingsSpec.model_validate({}))
    sampling: SamplingSpec = Field(default_factory=lambda: SamplingSpec.model_validate({}))
    axis: list[AxisSpec] = Field(default_factory=list)


#: Run settings that name files (resolved relative to the campaign file).
_FILE_SETTINGS = ("params", "faults")


@dataclass(frozen=True)
class Axis:
    """One varied quantity: its path, its kind and its candidate values (grid and list) or its
    uniform range (random)."""

    path: str
    kind: Literal["scenario", "run", "faults", "pit"]
    values: tuple[Any, ...] = ()
    low: float | None = None
    high: float | None = None
    integer: bool = False

    @property
    def is_time(self) -> bool:
        return any(isinstance(v, datetime) for v in self.values)


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file."""

    path: Path
    name: str
    description: str
    scenario_path: Path
    scenario_data: dict[str, Any]
    run: str
    record: tuple[str, ...]
    settings: dict[str, Any]
    method: str
    n: int | None
    sampling_seed: int
    axes: tuple[Axis, ...]
    text: str = field(repr=False, default="")

    @property
    def axis_paths(self) -> tuple[str, ...]:
        return tuple(a.path for a in self.axes)


# ----- dotted paths in scenario data --------------------------------------------------------


def split_path(path: str) -> tuple[list[str], int | None]:
    """``"a.b.c[1]"`` as (["a", "b", "c"], 1); ``"a.b"`` as (["a", "b"], None)."""
    index = None
    if path.endswith("]") and "[" in path:
        head, _, tail = path[:-1].rpartition("[")
        if not tail.isdigit():
            raise ValueError(f"an index in [brackets] must be a whole number (got [{tail}])")
        path, index = head, int(tail)
    parts = path.split(".")
    if any(not p for p in parts):
        raise ValueError("dotted names with no empty part (e.g. prior.depth_m)")
    return parts, index


def lookup(tree: Any, parts: list[str], index: int | None) -> Any:
    """The value at ``parts`` (and ``index``) of nested dicts; KeyError naming the first
    missing part (with the fields that do exist there)."""
    node = tree
    for i, p in enumerate(parts):
        if not isinstance(node, dict) or p not in node:
            where = ".".join(parts[:i]) or "the scenario"
            have = sorted(node) if isinstance(node, dict) else []
            raise KeyError(f"{where} has no field {p!r}"
                           + (f" (it has {', '.join(have)})" if have else " (it is not a table)"))
        node = node[p]
    if index is not None:
        if not isinstance(node, list | tuple) or not 0 <= index < len(node):
            raise KeyError(f"{'.'.join(parts)} is not a list with an item [{index}] (it is "
                           f"{node!r})")
        node = node[index]
    return node


def assign(data: dict[str, Any], full: dict[str, Any], path: str, value: Any) -> None:
    """Set ``path`` in raw scenario ``data`` (tables made as needed), taking a list that is
    only partly overridden from ``full`` (the scenario with its defaults filled in)."""
    parts, index = split_path(path)
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    last = parts[-1]
    if index is None:
        node[last] = value
        return
    current = list(node[last]) if last in node else list(lookup(full, parts, None))
    current[index] = value
    node[last] = current


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def scenario_for_point(campaign: Campaign, overrides: dict[str, Any],
                       full: dict[str, Any] | None = None) -> dict[str, Any]:
    """The raw scenario data of one point: the base with the scenario axes' values set."""
    full = full if full is not None else _full_dump(campaign.scenario_path)
    return apply_overrides(campaign.scenario_data, full, overrides)


def apply_overrides(base_data: dict[str, Any], full: dict[str, Any],
                    overrides: dict[str, Any]) -> dict[str, Any]:
    """A copy of raw scenario ``base_data`` with ``{path: value}`` set; ``mission.start_utc``
    moves ``end_utc`` by the same offset unless that is overridden too."""
    data = _deep_copy(base_data)
    for path, value in overrides.items():
        assign(data, full, path, value)
    if "mission.start_utc" in overrides and "mission.end_utc" not in overrides:
        start0 = _as_utc(full["mission"]["start_utc"])
        end0 = _as_utc(full["mission"]["end_utc"])
        new_start = _as_utc(overrides["mission.start_utc"])
        if new_start is not None and start0 is not None and end0 is not None:
            data["mission"]["end_utc"] = new_start + (end0 - start0)
    return data


def _as_utc(v: Any) -> datetime | None:
    if isinstance(v, str):
        try:
            v = datetime.fromisoformat(v.replace("Z", "+00:00"))
        except ValueError:
            return None
    if isinstance(v, datetime):
        return v if v.tzinfo is not None else v.replace(tzinfo=UTC)
    return None


_FULL_CACHE: dict[Path, dict[str, Any]] = {}


def _full_dump(scenario_path: Path) -> dict[str, Any]:
    """The base scenario with every default filled in (what an axis path may name)."""
    if scenario_path not in _FULL_CACHE:
        _FULL_CACHE[scenario_path] = load_scenario(scenario_path).model_dump(mode="python")
    return _FULL_CACHE[scenario_path]


# ----- loading ------------------------------------------------------------------------------


def _loc(loc: tuple) -> str:
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _format(path: Path, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors(include_url=False):
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = f"unknown key {err['loc'][-1]!r} (not a field of this table)"
        elif err["type"] != "missing" and not isinstance(err.get("input"), dict):
            msg += f" (got {err.get('input')!r})"
        lines.append(f"{path}: {_loc(err['loc'])}: {msg}")
    return "\n".join(lines)


def _resolve_file(base: Path, value: str, where: str, path: Path) -> str:
    p = Path(value).expanduser()
    if not p.is_absolute():
        p = base / p
    p = p.resolve()
    if not p.is_file():
        raise CampaignError(f"{path}: {where}: expected an existing file (got {value!r}, which "
                            f"resolves to {p}, and that does not exist)")
    return str(p)


def _range_values(r: RangeSpec, where: str, path: Path) -> tuple[Any, ...]:
    if isinstance(r.start, datetime) != isinstance(r.stop, datetime):
        raise CampaignError(f"{path}: {where}: start and stop both times or both numbers")
    if isinstance(r.start, datetime) and isinstance(r.stop, datetime):
        start, stop = _as_utc(r.start), _as_utc(r.stop)
        assert start is not None and stop is not None
        span_s = (stop - start).total_seconds()
        n = int(math.floor(span_s / r.step + 1e-9)) + 1 if span_s >= 0 else 0
        if n > MAX_RUNS:
            raise CampaignError(f"{path}: {where}: at most {MAX_RUNS} values (got {n})")
        return tuple(start + timedelta(seconds=i * float(r.step)) for i in range(n))
    a, b, s = float(r.start), float(r.stop), float(r.step)  # type: ignore[arg-type]
    n = int(math.floor((b - a) / s + 1e-9)) + 1 if b >= a else 0
    if n > MAX_RUNS:
        raise CampaignError(f"{path}: {where}: at most {MAX_RUNS} values (got {n})")
    integer = all(isinstance(x, int) for x in (r.start, r.stop, r.step))
    return tuple(int(a) + i * int(s) if integer else round(a + i * s, 12) for i in range(n))


def _axis_kind(ax_path: str) -> Literal["scenario", "run", "faults", "pit"]:
    if ax_path == PIT_AXIS:
        return "pit"
    if ax_path.startswith("run."):
        return "run"
    if ax_path.startswith("faults."):
        return "faults"
    return "scenario"


def _check_axis(c_path: Path, i: int, ax: AxisSpec, method: str, base_path: Path,
                base_data: dict[str, Any], full: dict[str, Any],
                base_dir: Path) -> Axis:
    where = f"axis[{i}]"
    kind = _axis_kind(ax.path)
    try:
        parts, index = split_path(ax.path)
    except ValueError as exc:
        raise CampaignError(f"{c_path}: {where}.path: {ax.path!r}: expected {exc}") from None
    # the path first: an unknown field is the clearest thing to say
    if kind == "run":
        name = ax.path[len("run."):]
        if name not in RunSettingsSpec.model_fields or index is not None:
            raise CampaignError(f"{c_path}: {where}.path: unknown run setting {ax.path!r}; "
                                f"expected run.<one of {', '.join(RunSettingsSpec.model_fields)}>")
    elif kind == "pit":
        if ax.values is None or not ax.values:
            raise CampaignError(f"{c_path}: {where}: the pit axis takes values (\"generated:<seed>\" "
                                "or scenario files), not a range or low/high")
        return Axis(ax.path, kind, tuple(_check_pit(c_path, f"{where}.values[{j}]", v, base_dir)
                                         for j, v in enumerate(ax.values)))
    elif kind == "faults":
        if ax.path != "faults.seed":
            raise CampaignError(f"{c_path}: {where}.path: unknown fault-script field "
                                f"{ax.path!r}; expected faults.seed (or run.faults for the "
                                "script itself)")
    else:
        try:
            lookup(full, parts, index)
        except KeyError as exc:
            raise CampaignError(f"{c_path}: {where}.path: {ax.path!r} is not a field of the "
                                f"scenario {base_path.name}: {exc.args[0]}") from None
    given = [k for k in ("values", "range") if getattr(ax, k) is not None]
    uniform = ax.low is not None or ax.high is not None
    if uniform and method != "random":
        raise CampaignError(f"{c_path}: {where}: low/high are for random sampling; give values "
                            "or range for a grid or a list")
    if uniform:
        if given or ax.low is None or ax.high is None:
            raise CampaignError(f"{c_path}: {where}: give both low and high (and neither values "
                                "nor range) for a uniform draw")
        if not ax.high >= ax.low:
            raise CampaignError(f"{c_path}: {where}.high: expected >= low ({ax.low}) (got "
                                f"{ax.high})")
        integer = isinstance(ax.low, int) and isinstance(ax.high, int)
        for end in ("low", "high"):
            _check_value(c_path, f"{where}.{end}", ax.path, kind, getattr(ax, end), base_path,
                         base_data, full, base_dir)
        return Axis(ax.path, kind, (), float(ax.low), float(ax.high), integer)
    if len(given) != 1:
        raise CampaignError(f"{c_path}: {where}: give exactly one of values or range"
                            + (" (or low and high for random sampling)" if method == "random"
                               else ""))
    if ax.range is not None:
        values = _range_values(ax.range, f"{where}.range", c_path)
        label = f"{where}.range"
    else:
        assert ax.values is not None
        values = tuple(ax.values)
        label = f"{where}.values"
    if not values:
        raise CampaignError(f"{c_path}: {label}: empty; an axis needs at least one value")
    if len(values) > MAX_RUNS:
        raise CampaignError(f"{c_path}: {label}: at most {MAX_RUNS} values (got {len(values)})")
    checked = tuple(_check_value(c_path, f"{label}[{j}]" if ax.values is not None else label,
                                 ax.path, kind, v, base_path, base_data, full, base_dir)
                    for j, v in enumerate(values))
    return Axis(ax.path, kind, checked)


def _check_pit(c_path: Path, where: str, value: Any, base_dir: Path) -> str:
    """A pit axis value, checked: ``generated:<seed>`` (its scenario validated) or an
    existing scenario file (made absolute)."""
    from services.pipeline.errors import UserError
    from services.pipeline.generated_pits import GENERATED_PREFIX, generated_scenario

    if not isinstance(value, str):
        raise CampaignError(f"{c_path}: {where}: expected \"generated:<seed>\" or a scenario "
                            f"file (got {value!r})")
    if value.startswith(GENERATED_PREFIX):
        seed = value[len(GENERATED_PREFIX):]
        if not seed.isdigit():
            raise CampaignError(f"{c_path}: {where}: expected generated:<whole number> (got "
                                f"{value!r})")
        try:
            generated_scenario(int(seed))
        except UserError as exc:
            raise CampaignError(f"{c_path}: {where}: {exc}") from None
        return f"{GENERATED_PREFIX}{int(seed)}"
    path = _resolve_file(base_dir, value, where, c_path)
    try:
        load_scenario(path)
    except ScenarioError as exc:
        raise CampaignError(f"{c_path}: {where}: not a usable scenario:\n{exc}") from None
    return path


def pit_scenario(value: str) -> tuple[dict[str, Any], Path | None]:
    """The raw scenario data of a checked pit axis value, and its file (None if generated)."""
    from services.pipeline.generated_pits import GENERATED_PREFIX, generated_scenario

    if value.startswith(GENERATED_PREFIX):
        return generated_scenario(int(value[len(GENERATED_PREFIX):])), None
    path = Path(value)
    return tomllib.loads(read_toml_text(path, "scenario file")), path


def _check_value(c_path: Path, where: str, ax_path: str, kind: str, value: Any,
                 base_path: Path, base_data: dict[str, Any], full: dict[str, Any],
                 base_dir: Path) -> Any:
    """``value`` checked against its field alone (with the base for everything else); returns
    it (a file setting resolved to an absolute path)."""
    if kind == "run":
        name = ax_path[len("run."):]
        if name in _FILE_SETTINGS and isinstance(value, str):
            return _resolve_file(base_dir, value, f"{where}: {ax_path}", c_path)
        try:
            RunSettingsSpec.model_validate({name: value})
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            raise CampaignError(f"{c_path}: {where}: {ax_path}: {err['msg']} (got "
                                f"{value!r})") from None
        return value
    if kind == "faults":
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise CampaignError(f"{c_path}: {where}: {ax_path}: expected a whole number >= 0 "
                                f"(got {value!r})")
        return value
    data = apply_overrides(base_data, full, {ax_path: value})
    try:
        parse_scenario(data, base_path)
    except ScenarioError as exc:
        msg = str(exc).splitlines()[0]
        msg = msg[len(str(base_path)) + 2:] if msg.startswith(f"{base_path}: ") else msg
        raise CampaignError(f"{c_path}: {where}: {msg}") from None
    return value


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file (see the module docstring).

    Raises
    ------
    CampaignError
        One message naming the file and the field.
    """
    path = Path(path)
    try:
        text = read_toml_text(path, "campaign file")
    except ScenarioError as exc:
        raise CampaignError(str(exc)) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise CampaignError(f"{path}: nested too deep to be a campaign file") from None
    try:
        spec = CampaignFile.model_validate(raw)
    except ValidationError as exc:
        raise CampaignError(_format(path, exc)) from None
    base_dir = path.resolve().parent
    scenario_path = Path(_resolve_file(base_dir, spec.scenario, "scenario", path))
    try:
        scenario = load_scenario(scenario_path)
    except ScenarioError as exc:
        raise CampaignError(f"{path}: scenario: the base scenario is not usable:\n{exc}") from None
    base_data = tomllib.loads(read_toml_text(scenario_path, "scenario file"))
    full = scenario.model_dump(mode="python")
    _FULL_CACHE[scenario_path] = full
    settings = spec.settings.model_dump()
    for name in _FILE_SETTINGS:
        if settings[name] is not None:
            settings[name] = _resolve_file(base_dir, settings[name], f"settings.{name}", path)
    if spec.run == "model" and scenario.truth is None:
        raise CampaignError(f"{path}: run: 'model' renders from the scenario's true pit, and "
                            f"{scenario_path.name} has no [truth] table")
    if not spec.axis:
        raise CampaignError(f"{path}: axis: no [[axis]] tables; a campaign varies at least one "
                            "axis (e.g. path = \"run.seed\", values = [0, 1, 2])")
    seen: set[str] = set()
    axes = []
    for i, ax in enumerate(spec.axis):
        if ax.path in seen:
            raise CampaignError(f"{path}: axis[{i}].path: {ax.path!r} is varied twice")
        seen.add(ax.path)
        kind = _axis_kind(ax.path)
        if kind == "run" and ax.path[len("run."):] in RunSettingsSpec.model_fields \
                and ax.path[len("run."):] not in SETTINGS_READ[spec.run]:
            reads = ", ".join("run." + s for s in SETTINGS_READ[spec.run]) or "no run setting"
            raise CampaignError(f"{path}: axis[{i}].path: a {spec.run!r} run does not read "
                                f"{ax.path!r}; it reads {reads}")
        if kind == "faults" and spec.run != "mission":
            raise CampaignError(f"{path}: axis[{i}].path: only a 'mission' run has faults")
        axes.append(_check_axis(path, i, ax, spec.sampling.method, scenario_path, base_data,
                                full, base_dir))
    method = spec.sampling.method
    if method == "random" and spec.sampling.n is None:
        raise CampaignError(f"{path}: sampling.n: random sampling needs the number of points")
    if method != "random" and spec.sampling.n is not None:
        raise CampaignError(f"{path}: sampling.n: only for random sampling (a {method} has as "
                            "many points as its values give)")
    if method == "list":
        lengths = {a.path: len(a.values) for a in axes}
        if len(set(lengths.values())) > 1:
            raise CampaignError(f"{path}: axis: list sampling zips the axes, so every axis needs "
                                f"as many values (got {lengths})")
    if method == "grid":
        total = math.prod(len(a.values) for a in axes)
        if total > MAX_RUNS:
            raise CampaignError(f"{path}: axis: the grid has {total} points; at most {MAX_RUNS}")
    if "faults.seed" in seen and settings["faults"] is None and "run.faults" not in seen:
        raise CampaignError(f"{path}: axis: faults.seed varies the fault script's seed, but no "
                            "fault script is given (settings.faults or a run.faults axis)")
    figures = FIGURES[spec.run]
    if spec.record is None:
        record = tuple(figures)
    else:
        for j, name in enumerate(spec.record):
            if name not in figures:
                raise CampaignError(f"{path}: record[{j}]: unknown figure {name!r} of a "
                                    f"{spec.run!r} run; expected any of {', '.join(figures)}")
        if not spec.record:
            raise CampaignError(f"{path}: record: empty; name at least one figure (or leave it "
                                "out for all of them)")
        record = tuple(spec.record)
    assert spec.run in RUN_KINDS
    return Campaign(path=path, name=spec.name, description=spec.description,
                    scenario_path=scenario_path, scenario_data=base_data, run=spec.run,
                    record=record, settings=settings, method=method, n=spec.sampling.n,
                    sampling_seed=spec.sampling.seed, axes=tuple(axes), text=text)
