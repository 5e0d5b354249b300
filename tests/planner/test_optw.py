"""OPTW benchmark reader: format, exact truncated distances, published optimal routes."""

import csv
from pathlib import Path

import numpy as np
import pytest
from helpers import OPTW

from planner.feasibility import check_plan, schedule
from planner.optw import read_bks, read_optw, truncated_distances
from planner.scoring import score_route

ROUTES = list(csv.DictReader((OPTW / "optimal_routes_solomon100.csv").open()))


def test_there_are_27_published_routes():
    """The golden data is all there."""
    assert len(ROUTES) == 27


@pytest.mark.parametrize("row", ROUTES, ids=[r["instance"] for r in ROUTES])
def test_published_optimal_route_is_reproduced(row):
    """Every start time (to 0.01) and the score of Righini & Salani's optimal route."""
    inst = read_optw(OPTW / "solomon_100" / f"{row['instance']}.txt")
    nodes = [int(c) - 1 for c in row["route_customer_ids_in_visit_order"].split()]
    plan = schedule(inst, nodes)
    assert plan is not None, "the published optimal route must be feasible"
    assert check_plan(inst, plan) == []
    expected = np.array([float(t) for t in row["start_of_service_times"].split()])
    np.testing.assert_allclose([v.start_s for v in plan.visits], expected, atol=0.01, rtol=0)
    assert score_route(inst, nodes).total == pytest.approx(float(row["prize"]), abs=0.01)


def test_instance_layout():
    """Depot is site 0 and the end; node i-1 is customer i with its window and score."""
    inst = read_optw(OPTW / "solomon_100" / "c101.txt")
    assert (inst.n_nodes, inst.n_sites, inst.n_patches) == (100, 101, 100)
    assert inst.start_site == inst.end_site == 0 and inst.end_by_s == 1236
    # customer 1: "1 45.00 68.00 90.00 10.00 1 1 1 912 967"
    assert inst.node_site[0] == 1
    assert (inst.node_open_s[0], inst.node_close_s[0], inst.node_service_s[0]) == (912, 967, 90)
    assert inst.score_single[0] == 10 and inst.score_stereo.sum() == 0
    assert inst.meta["distance_decimals"] == 1
    assert read_optw(OPTW / "cordeau_pr01_10" / "pr01.txt").meta["distance_decimals"] == 2


def test_truncation_is_exact_and_not_rounding():
    """sqrt(2) truncates to 1.4 / 1.41; a 3-4-5 triangle stays exactly 5."""
    from decimal import Decimal as D

    x, y = [D("0"), D("1"), D("3")], [D("0"), D("1"), D("4")]
    np.testing.assert_array_equal(truncated_distances(x, y, 1)[0], [0.0, 1.4, 5.0])
    np.testing.assert_array_equal(truncated_distances(x, y, 2)[0], [0.0, 1.41, 5.0])
    # 0.666... truncates down, where rounding would give 0.67
    d = truncated_distances([D("0"), D("0.666")], [D("0"), D("0")], 2)
    assert d[0, 1] == 0.66


def test_bks():
    """37 best-known scores; r104 and r108 have none."""
    bks = read_bks(OPTW / "bks.csv")
    assert len(bks) == 37
    assert bks["c101"].best_known_score == 320 and bks["c101"].proven_optimal
    assert not bks["pr06"].proven_optimal
    assert "r104" not in bks and "r108" not in bks


GOOD = "4 10 2 1\n0 200\n 0 0 0 0 0 0 0 0 100\n 1 3 4 5 10 1 1 1 0 50\n 2 0 4 5 7 1 1 1 10 60\n"


def test_small_file_round_trip(tmp_path):
    """A hand-made file reads as expected; header may be on any lines (6 tokens)."""
    p = tmp_path / "tiny.txt"
    p.write_text(GOOD.replace("\n0 200", " 0 200"))
    inst = read_optw(p)
    assert inst.n_nodes == 2 and inst.distance_m[1, 2] == 3.0 and inst.end_by_s == 100


@pytest.mark.parametrize("text, message", [
    ("4 10 2\n", "header must be 6"),
    ("4 10 x 1\n0 200\n", "N .* integer"),
    (GOOD.rsplit("\n", 2)[0] + "\n", "expected 3 node rows"),
    (GOOD.replace(" 2 0 4", " 7 0 4"), r"tiny.txt:5: node id '7', expected 2"),
    (GOOD.replace("10 60", "60 10"), r"tiny.txt:5: window close"),
    (GOOD.replace(" 1 3 4 5", " 1 3 q 5"), r"tiny.txt:4: y 'q' is not a number"),
    (GOOD.replace(" 1 3 4 5 10 1 1 1 0 50", " 1 3 4 5"), r"tiny.txt:4: .*7 tokens"),
    (GOOD + " 3 1 1 1 1 1 1 1 1 1\n", r"tiny.txt:6: unexpected row"),
])
def test_bad_files_name_file_and_line(tmp_path, text, message):
    """Malformed files raise ValueError naming the file (and the line where there is one)."""
    p = tmp_path / "tiny.txt"
    p.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_optw(p)


def test_bad_bks(tmp_path):
    """A bks file with a non-numeric score names the file and line."""
    p = tmp_path / "bks.csv"
    p.write_text("instance,customers,best_known_score,proven_optimal\nc1,100,abc,yes\n")
    with pytest.raises(ValueError, match=r"bks.csv:2"):
        read_bks(p)


def test_bench_optw_command_as_a_user_runs_it(capsys, optw_dir):
    """`skylight bench optw` prints per-instance scores, gaps and PyVRP's re-checked column."""
    import json

    from services.commands.cli import main

    pytest.importorskip("pyvrp")  # a dev dependency: the peer column needs it
    code = main(["bench", "optw", str(optw_dir), "--instances", "pr01", "--time-limit", "0.5",
                 "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    row = out["instances"][0]
    assert row["instance"] == "pr01" and row["best_known"] == 308
    for solver in ("routing", "pyvrp"):
        assert row[solver]["checked"]
        assert 0 < row[solver]["score"] <= 308
        assert row[solver]["gap_pct"] == pytest.approx(100 * (308 - row[solver]["score"]) / 308)
    assert set(out["mean_gap_pct_by_set"]["cordeau_pr01_10"]) == {"routing", "pyvrp"}
    assert row["routing"]["search"] == "compiled" and row["routing"]["ils_iterations"] > 0


def test_one_route_and_team_benchmarks_share_their_figures(optw_dir):
    """The OPTW benchmark and its team form (``--vehicles``) find their best-known files,
    compute gaps, sum them up and print PyVRP's column with the same functions."""
    from types import SimpleNamespace

    from services.commands.bench_optw import (
        find_bks,
        fmt,
        gap_pct,
        gap_stats,
        peer_cells,
        peer_column,
    )

    one_set = optw_dir / "cordeau_pr01_10"
    assert find_bks(one_set) == optw_dir / "bks.csv"
    assert find_bks(one_set, "bks_team.csv").name == "bks_team.csv"
    assert gap_pct(75.0, 100.0) == 25.0 and gap_pct(75.0, None) is None
    rows = [{"routing": {"gap_pct": 10.0}}, {"routing": {"gap_pct": 20.0}},
            {"routing": {"gap_pct": None}}]
    assert gap_stats(rows, ["routing"]) == {"routing": {"mean_gap_pct": 15.0,
                                                        "median_gap_pct": 15.0, "n": 2}}
    assert fmt(None, "6.2f") == fmt(float("nan"), "6.2f") == "-"
    res = SimpleNamespace(score=75.0, solve_time_s=0.5, pyvrp_feasible=True, nodes=[1, 2])
    col = peer_column(res, 100.0, checked=False)
    assert col == {"score": 75.0, "gap_pct": 25.0, "time_s": 0.5, "checked": False,
                   "pyvrp_feasible": True, "visits": 2}
    assert peer_cells(col, "routes").endswith("(pyvrp routes REJECTED by our schedule)")
    assert "REJECTED" not in peer_cells({**col, "checked": True}, "route")


@pytest.mark.parametrize("argv, message", [
    (["/nonexistent/optw"], "not a folder"),
    ([str(OPTW), "--instances", "nope"], "no file for nope"),
    ([str(OPTW), "--time-limit", "0"], "--time-limit must be > 0"),
])
def test_bench_optw_bad_input_is_one_line(capsys, argv, message):
    """User mistakes exit with code 2 and a one-line message, no traceback."""
    from services.commands.cli import main

    assert main(["bench", "optw", *argv, "--no-pyvrp"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_data_is_inside_the_checkout():
    """The OPTW folder the tests and the command use is the repository's, with its provenance."""
    from scenarios import builtin

    root = Path(__file__).resolve().parents[2]
    assert builtin("optw") == OPTW == root / "scenarios" / "optw"
    for name in ("README.md", "bks.csv", "bks_team.csv", "optimal_routes_solomon100.csv"):
        assert (OPTW / name).is_file(), name
    counts = {d: len(list((OPTW / d).glob("*.txt")))
              for d in ("solomon_100", "cordeau_pr01_10", "solomon_100_first50")}
    assert counts == {"solomon_100": 29, "cordeau_pr01_10": 10, "solomon_100_first50": 29}


def test_tuning_instances_name_files_and_leave_some_out():
    """Every instance that tuned routing exists here; pr01 and the 50-customer set are held out."""
    from planner.optw import TUNING_INSTANCES, used_for_tuning

    stems = {p.stem for p in OPTW.rglob("*.txt")}
    assert TUNING_INSTANCES <= stems
    assert {p.stem for p in (OPTW / "solomon_100").glob("*.txt")} <= TUNING_INSTANCES
    assert not used_for_tuning("pr01") and used_for_tuning("pr02") and used_for_tuning("rc105")
    assert not any(used_for_tuning(p.stem) for p in (OPTW / "solomon_100_first50").glob("*"))


def test_bench_optw_defaults_to_the_repository_data_and_splits_held_out(capsys):
    """Without DIR the command reads scenarios/optw; tuned-on and held-out gaps come apart."""
    import json

    from services.commands.cli import main

    code = main(["bench", "optw", "--instances", "pr01,pr02", "--time-limit", "0.3", "--json",
                 "--no-pyvrp", "--seed", "1"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["instance"]: r for r in out["instances"]}
    assert rows["pr01"]["used_for_tuning"] is False and rows["pr02"]["used_for_tuning"] is True
    split = out["by_tuning"]
    assert split["held_out"]["instances"] == ["pr01"]
    assert split["tuned_on"]["instances"] == ["pr02"]
    for group, name in (("held_out", "pr01"), ("tuned_on", "pr02")):
        got = split[group]["by_solver"]["routing"]
        assert got["n"] == 1
        assert got["mean_gap_pct"] == pytest.approx(rows[name]["routing"]["gap_pct"])


def test_bench_optw_help_names_the_in_repository_path(capsys):
    """`skylight bench optw --help` points at scenarios/optw, never outside the checkout."""
    from services.commands.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "optw", "--help"])
    text = capsys.readouterr().out
    assert "scenarios/optw" in text and "shared" not in text


def test_missing_pyvrp_is_one_clear_message(monkeypatch):
    """Without PyVRP the peer raises a UserError naming the package and --no-pyvrp."""
    import sys

    from services.pipeline.errors import UserError
    from services.pipeline.optw_peer import require_pyvrp

    monkeypatch.setitem(sys.modules, "pyvrp", None)  # import pyvrp now raises ImportError
    with pytest.raises(UserError, match=r"pyvrp==0\.14.*--no-pyvrp"):
        require_pyvrp()
