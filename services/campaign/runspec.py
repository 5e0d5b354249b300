"""One run of a campaign as data: everything it needs, JSON-able, hashed to its run id.

A :class:`RunSpec` carries the scenario itself (the base with the point's values set), the
run settings the kind reads, and the contents (not the paths) of the solver parameters and
the fault script, so a run is a pure function of its spec and can be sent to any worker of a
cluster. The run id is a hash of the spec's canonical JSON: the same point of the same
campaign has the same id on every engine and after every resume, and changing anything a
run depends on (a value, a file's contents, a setting it reads) gives a new one.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from datetime import date, datetime, time
from pathlib import Path
from typing import Any

from schemas.scenario import parse_scenario
from services.campaign.figures import SETTINGS_READ
from services.campaign.spec import (
    PIT_AXIS,
    Campaign,
    apply_overrides,
    pit_scenario,
    scenario_for_point,
)

#: Part of every run id: bump it when a run's meaning changes for the same spec.
SPEC_VERSION = 1


def jsonable(v: Any) -> Any:
    """TOML data as JSON data (times as ISO-8601 text, UTC as ``Z``)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if isinstance(v, datetime | date | time):
        return v.isoformat().replace("+00:00", "Z")
    return v


@dataclass(frozen=True)
class RunSpec:
    """What one run does (see the module docstring).

    Attributes
    ----------
    index : int
        The point's place in the campaign (the table's order); not part of the id.
    point : dict
        ``{axis path: value}`` of the point (JSON-able).
    kind : str
        prepare, plan, mission or model.
    scenario_path : str
        The base scenario file: names it in messages and anchors its relative file paths.
    scenario : dict
        The point's scenario data (JSON-able TOML data).
    settings : dict
        The run settings the kind reads; ``params`` and ``faults`` are the files' data.
    record : tuple of str
        The figures to keep in the row.
    """

    index: int
    point: dict[str, Any]
    kind: str
    scenario_path: str
    scenario: dict[str, Any]
    settings: dict[str, Any]
    record: tuple[str, ...] = ()
    run_id: str = field(default="", compare=False)

    def identity(self) -> dict[str, Any]:
        """What the run depends on (hashed into the id)."""
        return {"spec_version": SPEC_VERSION, "kind": self.kind, "scenario": self.scenario,
                "settings": self.settings}


def run_id_of(identity: dict[str, Any]) -> str:
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _toml_file(path: str) -> dict[str, Any]:
    return tomllib.loads(Path(path).read_text(encoding="utf-8"))


def build_specs(campaign: Campaign, pts: list[dict[str, Any]]) -> list[RunSpec]:
    """The run specs of ``pts`` (from :func:`services.campaign.sampling.points`)."""
    read = SETTINGS_READ[campaign.run]
    files: dict[str, dict[str, Any]] = {}

    def file_data(p: str | None) -> dict[str, Any] | None:
        if p is None:
            return None
        if p not in files:
            files[p] = jsonable(_toml_file(p))
        return json.loads(json.dumps(files[p]))  # a copy

    specs = []
    for i, pt in enumerate(pts):
        scen = {k: v for k, v in pt.items()
                if not k.startswith(("run.", "faults.")) and k != PIT_AXIS}
        scenario_path = str(campaign.scenario_path)
        if PIT_AXIS in pt:
            pit_data, pit_file = pit_scenario(pt[PIT_AXIS])
            if pit_file is not None:
                scenario_path = str(pit_file)
            full = parse_scenario(pit_data, Path(scenario_path)).model_dump(mode="python")
            data = jsonable(apply_overrides(pit_data, full, scen))
        else:
            data = jsonable(scenario_for_point(campaign, scen))
        settings = dict(campaign.settings)
        settings.update({k[len("run."):]: v for k, v in pt.items() if k.startswith("run.")})
        settings = {k: settings[k] for k in read}
        if settings.get("objective") == "optwind":
            del settings["objective"]  # the default: runs from before it existed keep their ids
        for name in ("params", "faults"):
            if name in settings:
                settings[name] = file_data(settings[name])
        if "faults.seed" in pt and settings.get("faults") is not None:
            settings["faults"]["seed"] = int(pt["faults.seed"])
        spec = RunSpec(index=i, point=jsonable(pt), kind=campaign.run,
                       scenario_path=scenario_path, scenario=data,
                       settings=settings, record=campaign.record)
        specs.append(_with_id(spec))
    return specs


def _with_id(spec: RunSpec) -> RunSpec:
    from dataclasses import replace

    return replace(spec, run_id=run_id_of(spec.identity()))
