"""Tests of the campaign pictures (ground.campaign_report) and of `skylight report` on a
campaign folder."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import numpy as np
import pytest

from ground.campaign_report import CampaignTable, best_start, write_campaign_report


def _png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def launch_table() -> CampaignTable:
    """Start dates x seeds; the 3rd date is best by value, the 1st by percentage."""
    dates = [f"2025-06-{d:02d}T00:00:00Z" for d in (1, 3, 5, 7)]
    value = {0: 10.0, 1: 20.0, 2: 40.0, 3: 30.0}
    pct = {0: 100.0, 1: 80.0, 2: 70.0, 3: 60.0}
    cols: dict[str, list] = {"status": [], "mission.start_utc": [], "run.seed": [],
                             "value": [], "model_value_pct": [], "max_value": []}
    for i, d in enumerate(dates):
        for seed in range(3):
            cols["status"].append("ok")
            cols["mission.start_utc"].append(d)
            cols["run.seed"].append(seed)
            cols["value"].append(value[i] + seed)
            cols["model_value_pct"].append(pct[i])
            cols["max_value"].append(value[i] + 5)
    cols["status"][-1] = "failed"
    cols["value"][-1] = None
    return CampaignTable("lw", "plan", ("mission.start_utc", "run.seed"), cols)


def test_best_start_is_by_absolute_value():
    """The best start date is the one with the best median plan value, not percentage."""
    when, value = best_start(launch_table())
    assert when == datetime(2025, 6, 5, tzinfo=UTC) and value == pytest.approx(41.0)


def test_pictures_of_each_kind_of_campaign(tmp_path):
    """A launch window, a threshold grid and a fault Monte Carlo each give their pictures."""
    made = write_campaign_report(launch_table(), tmp_path / "lw")
    assert {p.name for p in made} == {"value_vs_mission_start_utc.png", "launch_window.png"}
    thr = {"status": ["ok"] * 6, "thresholds.a[0]": [0.0, 5.0, 10.0] * 2,
           "thresholds.b[1]": [60.0] * 3 + [80.0] * 3,
           "model_value_pct": [90.0, 80.0, 70.0, 95.0, 85.0, 75.0],
           "value": [9.0, 8.0, 7.0, 9.5, 8.5, 7.5]}
    made = write_campaign_report(
        CampaignTable("thr", "plan", ("thresholds.a[0]", "thresholds.b[1]"), thr),
        tmp_path / "thr")
    assert {p.name for p in made} >= {"threshold_heatmap.png", "threshold_heatmap_value.png"}
    rng = np.random.default_rng(0)
    mc = {"status": ["ok"] * 40, "faults.seed": list(range(40)),
          "mission_model_value_pct": list(rng.uniform(40, 90, 40)),
          "model_value_pct": [98.0] * 40}
    made = write_campaign_report(CampaignTable("mc", "mission", ("faults.seed",), mc),
                                 tmp_path / "mc")
    assert [p.name for p in made] == ["fault_distribution.png"]
    for p in (tmp_path / "lw").iterdir():
        assert _png(p), p


def test_report_command_on_a_campaign_folder(tmp_path):
    """`skylight report OUT --out PICS` reads a campaign folder's table and draws it."""
    from services.campaign import write_table
    from services.commands.cli import main

    t = launch_table()
    rows = [dict(zip(t.columns, vals, strict=True)) for vals in zip(*t.columns.values(),
                                                                   strict=True)]
    for i, r in enumerate(rows):
        r.update(point=i, run_id=f"id{i}", error="")
    write_table(rows, tmp_path)
    (tmp_path / "campaign.json").write_text(json.dumps(
        {"name": "lw", "run": "plan", "axes": list(t.axes), "run_ids": [r["run_id"] for r in rows]}))
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "pics")]) == 0
    assert _png(tmp_path / "pics" / "launch_window.png")
    (tmp_path / "results.parquet").unlink()
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "pics")]) == 2
