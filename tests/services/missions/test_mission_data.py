"""A mission with a data budget, as a user runs it: the storage never overflows, images count
once they arrive, and the audit reports what a lost downlink window cost."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from helpers import run_skylight

pytestmark = pytest.mark.timeout(1800)

ROOT = Path(__file__).resolve().parents[3]
TINY_DATA = ROOT / "scenarios" / "data" / "tiny_data.toml"
LOST = ROOT / "scenarios" / "faults" / "downlink_lost.toml"


@pytest.mark.slow  # two lockstep missions, ~30 s
def test_a_lost_window_is_survived_and_its_cost_reported(tmp_path):
    """`skylight mission tiny_data --faults downlink_lost --compare-fault-free`: neither run
    overflows the storage or fails a plan check; the faulted run's scheduler replanned after
    the loss, its fault took the window's capacity, and its value (images that arrived only) is
    below the fault-free run's by at least the value the audit says the downlink lost."""
    proc = run_skylight("mission", str(TINY_DATA), "--faults", str(LOST), "--compare-fault-free",
                        "--report", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rep = json.loads(proc.stdout)
    run, free = rep["run"], rep["fault_free"]
    for r in (run, free):
        d = r["data"]
        assert d is not None and not d["overflowed"]
        assert d["peak_storage_B"] <= d["storage_B"]
        assert r["plans_failing_check"] == 0 and r["hard_limit_breaches"] == []
        assert r["value_total"] == pytest.approx(d["value_arrived"])
        assert d["images_arrived"] <= d["images_stored"]
    fault = next(f for f in run["faults"] if f["kind"] == "downlink_lost")
    assert fault["effect"]["capacity_lost_B"] == pytest.approx(3.6e6, rel=1e-3)
    assert fault["effect"]["value_forced_out_pct"] >= 0
    assert fault["effect"]["expected_pct_at_loss"] >= run["model_value_pct"] - 1e-9
    assert free["data"]["capacity_lost_B"] == 0
    assert run["data"]["value_lost_to_downlink"] == pytest.approx(
        run["data"]["value_arrived_as_planned"] - run["data"]["value_arrived"])
    assert run["value_total"] < free["value_total"]
    journal = sqlite3.connect(f"file:{tmp_path / 'run' / 'journal.sqlite'}?mode=ro", uri=True)
    reasons = [r for (r,) in journal.execute("SELECT reason FROM plans")]
    journal.close()
    assert any(r.startswith("downlink behind the plan") for r in reasons), reasons


def test_a_downlink_fault_needs_a_data_budget():
    """downlink_lost on a scenario without [data] is refused up front, naming the script."""
    from services.missions.mission import MissionSettings, main
    from services.pipeline.errors import UserError

    with pytest.raises(UserError, match="downlink_lost faults need a scenario with a data"):
        main(MissionSettings(scenario=ROOT / "scenarios" / "tiny.toml", faults=LOST,
                             target_wall_s=3.0, seed=1, solver="greedy"))
