"""The campaign driver: points to specs, skip what is finished, run the rest on an engine,
record each run as it ends, keep the table and the progress up to date.

A driver killed at any moment (SIGKILL included) loses only the runs in flight: every run
that had ended was recorded under its run id before the next was taken, and a resumed
campaign (``resume=True``) skips exactly those.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.campaign.engines import Engine
from services.campaign.execute import RunOutcome
from services.campaign.progress import Progress, ProgressCallback
from services.campaign.runspec import RunSpec, build_specs
from services.campaign.sampling import points
from services.campaign.spec import Campaign
from services.campaign.store import CampaignStore
from services.campaign.table import build_rows, write_table
from services.pipeline.errors import UserError


@dataclass
class CampaignResult:
    """What a campaign session did and where its table is."""

    out_dir: Path
    total: int
    skipped: int
    done: int
    failed: int
    wall_s: float
    parquet: Path
    csv: Path


def plan_specs(campaign: Campaign) -> list[RunSpec]:
    """Every run of the campaign, in table order."""
    return build_specs(campaign, points(campaign))


def run_campaign(campaign: Campaign, out_dir: Path, engine: Engine, *, resume: bool = False,
                 retry_failed: bool = False, on_progress: ProgressCallback | None = None,
                 table_every_s: float = 2.0) -> CampaignResult:
    """Run (or continue) ``campaign`` into ``out_dir`` on ``engine``.

    Parameters
    ----------
    resume : continue a campaign folder that has finished runs (without it such a folder is
        refused, so two campaigns never mix in one folder by accident).
    retry_failed : on resume, run again the runs that failed (default: keep their rows).
    on_progress : called after each run ends (and once at the start).
    table_every_s : at most this often the table is rewritten while runs end (and always at
        the end).
    """
    store = CampaignStore(out_dir)
    specs = plan_specs(campaign)
    ids = [s.run_id for s in specs]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise UserError(f"{campaign.path}: two points give the same run (id {dup}); an axis "
                        "lists a value twice")
    results: dict[str, dict[str, Any]] = {}
    for s in specs:
        r = store.finished(s.run_id)
        if r is not None and not (retry_failed and r.get("status") == "failed"):
            results[s.run_id] = r
    if results and not resume:
        raise UserError(f"{out_dir}: holds {len(results)} finished runs of this campaign; give "
                        "--resume to continue it, or another --out")
    store.begin(campaign, specs)
    todo = [s for s in specs if s.run_id not in results]
    progress = Progress(total=len(specs), skipped=len(results), workers=engine.workers)
    say = on_progress or (lambda _p: None)
    say(progress)
    by_id = {s.run_id: s for s in specs}
    last_table = time.monotonic()
    if todo:
        for outcome in engine.run(todo):
            _record(store, by_id[outcome.run_id], outcome, results, progress)
            say(progress)
            if time.monotonic() - last_table >= table_every_s:
                write_table(build_rows(specs, results, campaign.record), store.out)
                last_table = time.monotonic()
    pq, csv = write_table(build_rows(specs, results, campaign.record), store.out)
    return CampaignResult(out_dir=store.out, total=len(specs), skipped=progress.skipped,
                          done=progress.done, failed=progress.failed,
                          wall_s=progress.elapsed_s, parquet=pq, csv=csv)


def _record(store: CampaignStore, spec: RunSpec, outcome: RunOutcome,
            results: dict[str, dict[str, Any]], progress: Progress) -> None:
    store.record(spec, outcome)
    results[spec.run_id] = outcome.result_dict()
    if outcome.status == "ok":
        progress.done += 1
    else:
        progress.failed += 1
