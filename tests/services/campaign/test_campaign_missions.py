"""Missions of a campaign running at the same time on one host never hear each other
(each mission runner's own Zenoh router on a free loopback port, scouting off)."""

from __future__ import annotations

import json

import helpers
import pytest

from services.campaign import LocalEngine, load_campaign, read_table, run_campaign


def test_concurrent_missions_are_isolated(tmp_path):
    """Two missions of different instances fly at once, same rover id: each runner saw only
    its own scheduler's plans and each scheduler journaled only its own rover's images."""
    cf = tmp_path / "m.toml"
    cf.write_text(f'''schema_version = 1
name = "two_missions"
scenario = "{helpers.TINY}"
run = "mission"
[settings]
solver = "greedy"
time_limit_s = 2.0
wall_s = 3.0
faults = "{helpers.SCENARIOS / 'faults' / 'standard.toml'}"
[[axis]]
path = "thresholds.view_h_deg.rel_deg[1]"
values = [50.0, 60.0]
''')
    out = tmp_path / "out"
    result = run_campaign(load_campaign(cf), out, LocalEngine(workers=2, cache_dir=str(out)))
    t = read_table(out / "results.parquet")
    assert t["status"] == ["ok", "ok"], t["error"]
    # both flew at once: the campaign took less than the two missions one after another
    assert result.wall_s < sum(t["wall_s"])
    for rid in t["run_id"]:
        rep = json.loads((out / "runs" / rid / "mission.json").read_text())
        run = rep["run"]
        assert run["finished"] and run["plans_published"] >= 1
        # a plan of the other instance on this runner's keys would be a check problem (the
        # instance hash differs: the two points have different thresholds)
        assert run["plans_failing_check"] == 0 and run["plan_check_problems"] == []
        # the other rover's images in this scheduler's journal would outnumber this rover's
        assert run["journal_image_reports"] == run["images_taken"]
        assert run["accepted_images_lost"] == 0


@pytest.mark.slow
def test_model_runs_record_reconstruction_coverage(tmp_path):
    """A `model` campaign plans, renders, reconstructs and evaluates: coverage in the row."""
    cf = tmp_path / "m.toml"
    cf.write_text(f'''schema_version = 1
name = "model"
scenario = "{helpers.TINY}"
run = "model"
[settings]
solver = "greedy"
dense = false
[[axis]]
path = "run.seed"
values = [0]
''')
    out = tmp_path / "out"
    run_campaign(load_campaign(cf), out, LocalEngine(workers=1, cache_dir=str(out / "cache")))
    t = read_table(out / "results.parquet")
    assert t["status"] == ["ok"], t["error"]
    assert t["registered"][0] >= 3 and t["coverage_pct"][0] > 0
    assert (out / "runs" / t["run_id"][0] / "model.json").is_file()
