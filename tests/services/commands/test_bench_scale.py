"""`skylight bench scale`: the ladder's smallest rung end to end (the whole ladder is slow)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.commands.cli import main

LADDER = Path(__file__).resolve().parents[3] / "scenarios" / "scale"


def _check_rung(row: dict, solvers: list[str]) -> None:
    p = row["prepare"]
    assert p["nodes"] > 0 and p["views"] > 0 and p["peak_rss_bytes"] > 0
    bound = row["bound"]["bound"]
    assert bound <= p["max_value"] + 1e-9
    for s in solvers:
        r = row[s]
        assert "error" not in r, r
        assert 0 <= r["value"] <= bound + 1e-9  # the bound bounds every plan
        assert r["wall_s"] > 0 and r["peak_rss_bytes"] > 0


def test_ladder_is_a_density_sweep_of_one_pit():
    """Rungs differ only in site spacing and division count, and grow in both."""
    import tomllib

    rungs = [tomllib.loads(p.read_text()) for p in sorted(LADDER.glob("*.toml"))]
    assert len(rungs) >= 4
    spacing = [r["sites"]["spacing_m"] for r in rungs]
    divisions = [r["mission"]["n_divisions"] for r in rungs]
    assert spacing == sorted(spacing, reverse=True) and divisions == sorted(divisions)
    assert spacing[0] >= 35 and spacing[-1] <= 5 and divisions[0] <= 50 and divisions[-1] >= 200
    for r in rungs:
        for key in ("prior", "camera", "thresholds", "scores", "rover"):
            assert r[key] == rungs[0][key]


@pytest.mark.parametrize("path", sorted(LADDER.glob("*.toml")), ids=lambda p: p.stem)
def test_every_rung_is_a_valid_scenario(path):
    """Each rung loads through the strict scenario schema."""
    from schemas.scenario import load_scenario

    sc = load_scenario(path)
    assert sc.name == f"scale_{path.stem}"


def test_smallest_rung_runs_and_plots(tmp_path, capsys):
    """The smallest rung: prepare, bound and two solvers each report time, memory and value,
    every plan stays under the bound, and the plot is written."""
    png, out = tmp_path / "scale.png", tmp_path / "scale.json"
    code = main(["bench", "scale", "--rungs", "1", "--solvers", "greedy", "routing",
                 "--time-limit", "1", "--bound-time-limit", "3", "--png", str(png),
                 "--out", str(out), "--json"])
    assert code == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep == json.loads(out.read_text())
    assert [r["scenario"] for r in rep["rungs"]] == ["r0_35m"]
    _check_rung(rep["rungs"][0], ["greedy", "routing"])
    assert png.stat().st_size > 10_000


def test_bad_arguments_are_user_errors(capsys):
    """An unknown solver or a missing scenario is refused before anything runs."""
    assert main(["bench", "scale", "--solvers", "magic"]) == 2
    assert "magic" in capsys.readouterr().err
    assert main(["bench", "scale", "nowhere.toml"]) == 2
    assert "no such scenario" in capsys.readouterr().err


@pytest.mark.slow
def test_whole_ladder(tmp_path):
    """Every rung with the three solvers at 60 s: none is refused under the default limit."""
    out = tmp_path / "scale.json"
    assert main(["bench", "scale", "--time-limit", "60", "--out", str(out),
                 "--png", str(tmp_path / "scale.png")]) == 0
    rep = json.loads(out.read_text())
    for row in rep["rungs"]:
        _check_rung(row, rep["solvers"])
