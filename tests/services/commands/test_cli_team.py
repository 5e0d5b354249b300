"""`skylight plan`, `skylight compare` and `skylight bench optw --vehicles` on team inputs, as
a user runs them."""

from __future__ import annotations

import csv
import json

import helpers
import pytest

from services.commands.cli import main

TEAM = helpers.SCENARIOS / "tiny_team.toml"


def test_plan_on_a_team_scenario_writes_a_plan_per_rover(tmp_path, capsys):
    """A team plan file holds one checked plan per rover and its CSVs one file per rover."""
    from services.pipeline.team import prepare_team
    from services.pipeline.team_io import read_team_plan_file

    out, img = tmp_path / "team.json", tmp_path / "img.csv"
    code = main(["plan", str(TEAM), "--solver", "greedy", "--cache-dir", str(tmp_path / "c"),
                 "--out", str(out), "--csv", str(img)])
    text = capsys.readouterr().out
    assert code == 0
    assert "team plan tiny_team with greedy" in text and "rover r1" in text and "rover r2" in text
    team = prepare_team(TEAM, cache_dir=tmp_path / "c").team
    msg, plans = read_team_plan_file(out, team)  # checked against the team on reading
    assert msg.rovers == ("r1", "r2") and len(plans) == 2
    for rid, m in zip(msg.rovers, msg.plans, strict=True):
        rows = list(csv.DictReader((tmp_path / f"img.{rid}.csv").open()))
        assert len(rows) == m.score.n_images


def test_plan_team_json_summary_adds_up(tmp_path, capsys):
    """--json on a team scenario gives the team's value and each rover's figures."""
    code = main(["plan", str(TEAM), "--solver", "routing", "--time-limit", "1", "--json",
                 "--cache-dir", str(tmp_path)])
    s = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [r["rover"] for r in s["rovers"]] == ["r1", "r2"]
    assert s["model_value_pct"] == pytest.approx(100 * s["value"] / s["max_value"])
    assert s["value"] >= max(r["value_alone"] for r in s["rovers"])


@pytest.mark.parametrize(("argv", "message"), [
    (["--solver", "timewindow"], "unknown team solver 'timewindow'"),
    (["--kml", "x.kml"], "--kml: not available for a team scenario"),
])
def test_plan_team_refusals_are_one_line(tmp_path, capsys, argv, message):
    """A one-rover-only solver or output is refused for a team scenario, in one line."""
    assert main(["plan", str(TEAM), "--cache-dir", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_compare_on_a_team_scenario_shows_each_rover_and_the_team(tmp_path, capsys):
    """compare runs each rover alone and the two together, each row checked, with the ratios
    to the first rover and to the best rover alone."""
    code = main(["compare", str(TEAM), "--solvers", "greedy", "--json", "--cache-dir",
                 str(tmp_path)])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = {tuple(r["rover_ids"]): r for r in doc["rows"]}
    assert set(rows) == {("r1",), ("r2",), ("r1", "r2")}
    assert all(r["check"] == "ok" for r in rows.values())
    assert rows[("r1",)]["times_one_rover"] == 1.0
    both, best = rows[("r1", "r2")], max(rows[("r1",)]["value"], rows[("r2",)]["value"])
    assert both["times_one_rover"] == pytest.approx(both["value"] / rows[("r1",)]["value"])
    assert both["times_best_one_rover"] == pytest.approx(both["value"] / best)


def test_a_rover_alone_in_compare_is_a_team_of_one(tmp_path):
    """The one-rover compare and a team's rover-alone row take their figures from one
    function (``compare.plan_figures``): greedy on rover r1's instance and team greedy on r1
    alone (the same rule) give the same value, distance, visits, images and patches."""
    from types import SimpleNamespace

    from services.commands.compare import compare, plan_figures
    from services.commands.compare_team import compare_team
    from services.pipeline.team import prepare_team

    team = prepare_team(TEAM, cache_dir=tmp_path).team
    (one,) = compare(team.rovers[0], ["greedy"], time_limit_s=5.0, seed=0)
    alone = next(r for r in compare_team(team, ["greedy"], time_limit_s=5.0, seed=0)
                 if r["rover_ids"] == ["r1"])
    nothing = SimpleNamespace(total=0.0, model_value_pct=0.0, n_zero=0, n_single=0, n_pair=0)
    figures = set(plan_figures([], [], nothing))  # the figures of no plan: their names
    assert figures == {"value", "model_value_pct", "distance_m", "visits", "images",
                       "patches_0", "patches_half", "patches_1"}
    assert one["check"] == alone["check"] == "ok"
    assert {k: one[k] for k in figures} == {k: alone[k] for k in figures}


def test_bench_optw_vehicles_as_a_user_runs_it(capsys, optw_dir):
    """`bench optw --vehicles 2` scores team routing and PyVRP against bks_team.csv."""
    pytest.importorskip("pyvrp")
    code = main(["bench", "optw", str(optw_dir / "cordeau_pr01_10"), "--instances", "pr01",
                 "--vehicles", "2", "--time-limit", "0.5", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    row = out["instances"][0]
    assert (row["instance"], row["vehicles"], row["best_known"]) == ("pr01", 2, 502)
    for solver in ("routing", "pyvrp"):
        assert row[solver]["checked"] and 0 < row[solver]["score"] <= 502
    assert row["routing"]["ils_iterations"] > 0 and row["routing"]["packings_taken"] >= 0
    assert set(out["mean_gap_pct_by_vehicles"]["2 routes"]) == {"routing", "pyvrp"}


@pytest.mark.parametrize(("value", "message"), [("2,x", "comma-separated"), ("0", "1..16")])
def test_bench_optw_bad_vehicles_is_one_line(capsys, value, message):
    """A bad --vehicles list exits with code 2 and a one-line message."""
    assert main(["bench", "optw", "--vehicles", value, "--no-pyvrp"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
