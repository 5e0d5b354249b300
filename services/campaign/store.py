"""The output folder of a campaign: what ran, keyed by run id, written so a killed driver
never leaves a half-recorded run.

Layout::

    OUT/campaign.toml            the campaign file as given
    OUT/campaign.json            name, kind, axes, figures, and the run ids in table order
    OUT/runs/<run_id>/spec.json  the run's spec
    OUT/runs/<run_id>/...        its artefacts (plan.json, mission.json, traceback.txt)
    OUT/runs/<run_id>/result.json   written last (atomic rename): the run is finished
    OUT/results.parquet, OUT/results.csv   the table (services.campaign.table)
    OUT/cache/                   the prepare cache shared by the local runs

A run is finished exactly when its ``result.json`` exists; a resumed campaign skips it, and
because the file is keyed by the run id and replaced atomically, a run is never counted twice.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from services.campaign.execute import RunOutcome
from services.campaign.runspec import RunSpec
from services.campaign.spec import Campaign

RESULT = "result.json"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class CampaignStore:
    """Reads and writes one campaign's output folder (see the module docstring)."""

    def __init__(self, out_dir: Path):
        self.out = Path(out_dir)
        self.runs = self.out / "runs"

    @property
    def cache_dir(self) -> Path:
        return self.out / "cache"

    def run_dir(self, run_id: str) -> Path:
        return self.runs / run_id

    def begin(self, campaign: Campaign, specs: list[RunSpec]) -> None:
        """Write the campaign's description (idempotent: a resume writes the same)."""
        self.runs.mkdir(parents=True, exist_ok=True)
        _atomic_write(self.out / "campaign.toml", campaign.text.encode())
        meta = {"name": campaign.name, "description": campaign.description,
                "campaign_file": str(campaign.path), "scenario": str(campaign.scenario_path),
                "run": campaign.run, "method": campaign.method,
                "axes": list(campaign.axis_paths), "record": list(campaign.record),
                "run_ids": [s.run_id for s in specs]}
        _atomic_write(self.out / "campaign.json", json.dumps(meta, indent=1).encode())

    def finished(self, run_id: str) -> dict[str, Any] | None:
        """The result of a finished run, or None (also for an unreadable one: it is redone)."""
        try:
            return json.loads((self.run_dir(run_id) / RESULT).read_text())
        except (OSError, ValueError):
            return None

    def record(self, spec: RunSpec, outcome: RunOutcome) -> None:
        """Write a finished run: artefacts and spec first, the result last."""
        d = self.run_dir(spec.run_id)
        d.mkdir(parents=True, exist_ok=True)
        for name, data in outcome.artefacts.items():
            _atomic_write(d / Path(name).name, data)
        _atomic_write(d / "spec.json", json.dumps(asdict(spec), indent=1).encode())
        _atomic_write(d / RESULT, json.dumps(outcome.result_dict(), indent=1).encode())


def read_meta(out_dir: Path) -> dict[str, Any]:
    """``campaign.json`` of a campaign folder (ValueError when it is not one)."""
    path = Path(out_dir) / "campaign.json"
    try:
        meta = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{out_dir}: not a campaign folder (no readable campaign.json: "
                         f"{exc.strerror})") from None
    except ValueError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(meta, dict) or not {"axes", "run_ids", "run"} <= set(meta):
        raise ValueError(f"{path}: not a campaign description (no axes, run_ids, run)")
    return meta
