"""`skylight plan` and `skylight compare` as a user runs them, on the tiny scenario."""

import csv
import json
from pathlib import Path

import pytest

from services.commands.cli import main
from services.pipeline.plan_io import read_plan_file

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
TINY = SCENARIOS / "tiny.toml"


def test_plan_writes_plan_csv_geojson(tmp_path, capsys, tiny_instance):
    """A greedy plan of tiny is written as JSON, CSV and GeoJSON, and reads back against the instance."""
    out, csv_f, gj = tmp_path / "plan.json", tmp_path / "img.csv", tmp_path / "pos.geojson"
    code = main(["plan", str(TINY), "--solver", "greedy", "--time-limit", "2", "--cache-dir",
                 str(tmp_path / "c"), "--out", str(out), "--csv", str(csv_f),
                 "--geojson", str(gj)])
    text = capsys.readouterr().out
    assert code == 0
    for word in ("model value", "patches", "distance", "images", "solver time"):
        assert word in text
    msg, plan = read_plan_file(out, tiny_instance)
    assert msg.solver == "greedy" and len(plan.visits) == len(msg.visits) > 0
    rows = list(csv.DictReader(csv_f.open()))
    assert len(rows) == msg.score.n_images
    feats = json.loads(gj.read_text())["features"]
    assert len(feats) == len(msg.visits) + 2  # start + visits + route line


def test_plan_json_summary(tmp_path, capsys):
    """--json gives one object; under OPTWIND its value matches model_value_pct."""
    code = main(["plan", str(TINY), "--solver", "greedy", "--time-limit", "2", "--json",
                 "--objective", "optwind", "--cache-dir", str(tmp_path)])
    s = json.loads(capsys.readouterr().out)
    assert code == 0 and s["objective"] == "optwind"
    assert s["model_value_pct"] == pytest.approx(100 * s["value"] / s["max_value"])
    assert s["patches_0"] + s["patches_half"] + s["patches_1"] == 39


def test_a_pit_scenario_plans_for_the_model_objective_by_default(tmp_path, capsys):
    """Without --objective a pit scenario's plan maximises the predicted model (the objective
    that predicts the reconstruction: docs/results/objective.md), and says so."""
    from planner.recon.params import ReconParams
    from planner.recon.score import score_model
    from services.pipeline.objectives import DEFAULT_RECON_PARAMS
    from services.pipeline.prepare import prepare

    out = tmp_path / "plan.json"
    code = main(["plan", str(TINY), "--solver", "greedy", "--time-limit", "2", "--json",
                 "--out", str(out), "--cache-dir", str(tmp_path)])
    s = json.loads(capsys.readouterr().out)
    assert code == 0 and s["objective"] == "model"
    assert "upper_bound" not in s  # the bound relaxes eqs. 8-12 only
    inst = prepare(TINY, cache_dir=tmp_path).instance
    nodes = read_plan_file(out, inst)[1].nodes
    again = score_model(inst, nodes, ReconParams.from_file(DEFAULT_RECON_PARAMS))
    assert s["value"] == pytest.approx(again.total) and nodes
    assert s["model_value_pct"] == pytest.approx(again.model_value_pct)


def test_unknown_solver_is_a_user_error(tmp_path, capsys):
    code = main(["plan", str(TINY), "--solver", "magic", "--cache-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "unknown solver 'magic'" in err and "Traceback" not in err


def test_compare_against_exact(tmp_path, capsys):
    """On tiny, exact is optimal, no heuristic beats it, and every plan passed the checker."""
    code = main(["compare", str(TINY), "--solvers", "greedy", "timewindow", "exact",
                 "--time-limit", "5", "--json", "--cache-dir", str(tmp_path)])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = {r["solver"]: r for r in rep["rows"]}
    assert all(r["check"] == "ok" for r in rows.values())
    exact = rows["exact"]
    assert exact["gap_to_exact_pct"] == 0.0
    for name in ("greedy", "timewindow"):
        assert rows[name]["value"] <= exact["value"] + 1e-9
        assert rows[name]["gap_to_exact_pct"] >= -1e-9


def test_compare_table(tmp_path, capsys):
    """The table has one line per solver with value and check."""
    code = main(["compare", str(TINY), "--solvers", "greedy", "--time-limit", "1",
                 "--cache-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0 and "greedy" in out and "model %" in out and out.rstrip().endswith("ok")


def test_compare_several_scenarios_share_one_table(tmp_path, capsys):
    """Two scenarios: one table with a scenario column and a row per (scenario, solver); the
    JSON holds one object per scenario, each with its own rows."""
    tight = SCENARIOS / "variants" / "tiny_tight.toml"
    args = ["compare", str(TINY), str(tight), "--solvers", "greedy", "exact", "--time-limit", "5",
            "--cache-dir", str(tmp_path)]
    assert main(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("scenario") and len(lines) == 1 + 2 * 2
    assert [ln.split()[0] for ln in lines[1:]] == ["tiny", "tiny", "tiny_tight", "tiny_tight"]
    assert all(ln.rstrip().endswith(("ok", "ok (optimal)")) for ln in lines[1:])
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [s["scenario"] for s in doc["scenarios"]] == ["tiny", "tiny_tight"]
    assert all(len(s["rows"]) == 2 for s in doc["scenarios"])


def test_plan_of_a_data_budget_says_what_gets_home(tmp_path, capsys):
    """With [data], `skylight plan` prints and returns the images home, the bytes, the peak
    storage against the storage and the windows' capacity; without, nothing of the kind."""
    code = main(["plan", str(SCENARIOS / "data" / "tiny_data.toml"), "--solver", "timewindow",
                 "--time-limit", "2", "--json", "--cache-dir", str(tmp_path)])
    d = json.loads(capsys.readouterr().out)["data"]
    assert code == 0
    assert 0 < d["images_arrive"] == d["images_stored"]
    assert d["peak_storage_B"] <= d["storage_B"] == 4e6
    assert d["bytes_B"] <= d["downlink_capacity_B"] == pytest.approx(10.8e6)
    code = main(["plan", str(SCENARIOS / "data" / "tiny_data.toml"), "--solver", "greedy",
                 "--time-limit", "2", "--cache-dir", str(tmp_path)])
    assert code == 0 and "images home" in capsys.readouterr().out
    main(["plan", str(TINY), "--solver", "greedy", "--time-limit", "2", "--json",
          "--cache-dir", str(tmp_path)])
    assert "data" not in json.loads(capsys.readouterr().out)
