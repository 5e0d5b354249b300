"""Solver parameters from a TOML file: one table per solver, each a checked dataclass.

In the manner of PyVRP's ``SolveParams.from_file``. A file holds any of the tables
``[greedy]``, ``[timewindow]``, ``[routing]``, ``[exact]`` and ``[repair]``; each key is a
field of that solver's parameter dataclass (:class:`~planner.solvers.greedy.GreedyParams`,
:class:`~planner.solvers.timewindow.TimewindowParams`,
:class:`~planner.solvers.routing.RoutingParams`, :class:`~planner.solvers.exact.ExactParams`,
:class:`~planner.replan.RepairParams`); what is left out keeps its default. For example, the
deterministic routing mode (every stage stopped by counts, not by the clock)::

    [routing]
    ortools_solution_limit = 30
    ils_iterations = 400

Every mistake is one ``ValueError`` naming the file, the table and key, and what was expected:
an unknown table or key, a value of the wrong type, or one the dataclass's own check refuses.
"""

from __future__ import annotations

import dataclasses
import importlib
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

#: table -> (module, class) of its parameter dataclass (imported lazily: OR-Tools)
_TABLES = {
    "greedy": ("planner.solvers.greedy", "GreedyParams"),
    "timewindow": ("planner.solvers.timewindow", "TimewindowParams"),
    "routing": ("planner.solvers.routing.params", "RoutingParams"),
    "exact": ("planner.solvers.exact", "ExactParams"),
    "repair": ("planner.replan", "RepairParams"),
}


def _params_class(table: str) -> type:
    module, name = _TABLES[table]
    return getattr(importlib.import_module(module), name)


def _convert(value: Any, hint: Any, where: str) -> Any:
    """``value`` as type ``hint`` (bool, int, float, str, tuple[X, ...], or one of them or
    None: TOML has no null, so a key given is the type and a key left out the default) or a
    ValueError."""
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) and type(None) in args and len(args) == 2:
        hint = next(a for a in args if a is not type(None))
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif typing.get_origin(hint) is tuple:
        (item, *_) = typing.get_args(hint)
        if isinstance(value, list):
            return tuple(_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    name = getattr(hint, "__name__", str(hint))
    if typing.get_origin(hint) is tuple:
        name = f"an array of {getattr(typing.get_args(hint)[0], '__name__', '?')}"
    raise ValueError(f"{where}: expected {name}, got {value!r}")


def params_from_table(cls: type, table: Mapping[str, Any], where: str) -> Any:
    """An instance of the parameter dataclass ``cls`` from one TOML table.

    ``where`` prefixes every message (``"file.toml [routing]"``).
    """
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls) if f.init}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r}; expected one of "
                         f"{', '.join(sorted(known))}")
    kw = {k: _convert(v, hints[k], f"{where} {k}") for k, v in table.items()}
    try:
        return cls(**kw)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class SolverParams:
    """The parameters of every solver (and of the re-planner's repair), defaults unless set."""

    tables: Mapping[str, Any] = field(default_factory=dict)  # table name -> params instance
    source: str = ""  # the file they came from, for messages

    def of(self, table: str) -> Any:
        """The parameters of ``table`` (a solver name or ``repair``): from the file or default."""
        if table not in _TABLES:
            raise ValueError(f"no parameters for {table!r}; expected one of {', '.join(_TABLES)}")
        got = self.tables.get(table)
        return got if got is not None else _params_class(table)()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> SolverParams:
        tables: dict[str, Any] = {}
        for name, table in data.items():
            if name not in _TABLES:
                raise ValueError(f"{source}: unknown table [{name}]; expected any of "
                                 f"{', '.join(f'[{t}]' for t in _TABLES)}")
            if not isinstance(table, Mapping):
                raise ValueError(f"{source}: {name} must be a table ([{name}]), got {table!r}")
            tables[name] = params_from_table(_params_class(name), table, f"{source} [{name}]")
        return cls(tables=tables, source=source)

    @classmethod
    def from_file(cls, path: str | Path) -> SolverParams:
        """Read a TOML file of the module docstring's shape (``ValueError`` naming file/key)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ValueError(f"{path}: cannot read the parameters file: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_dict(data, str(path))

    def replace(self, table: str, params: Any) -> SolverParams:
        """A copy with ``table``'s parameters set to ``params``."""
        return dataclasses.replace(self, tables={**self.tables, table: params})
