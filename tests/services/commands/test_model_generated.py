"""The whole loop on a generated pit nobody tuned on (slow: renders and reconstructs)."""

from __future__ import annotations

import json

import pytest

from services.commands.cli import main


@pytest.mark.slow
def test_the_loop_runs_on_a_generated_pit(tmp_path):
    """skylight generate, then skylight model on it: a model in one piece, the whole-wall
    headline from the rover's estimates beside the true-pose upper bound, both voxels."""
    scen = tmp_path / "gen8.toml"
    assert main(["generate", "--seed", "8", "--out", str(scen)]) == 0
    out = tmp_path / "model"
    assert main(["model", str(scen), "--solvers", "greedy", "--references", "none",
                 "--time-limit", "2", "--out", str(out), "--json"]) == 0
    row = json.loads((out / "table1.json").read_text())["rows"][0]
    assert row["registered"] >= 0.8 * row["images"]
    assert row["matcher"] == "pairs"
    assert 5.0 < row["wall_coverage_pct"] <= 100.0
    assert row["upper_bound_wall_coverage_pct"] is not None
    assert set(row["by_voxel"]) == {"0.2", "0.4"}
    assert 0.0 < row["lit_share_under_views_pct"] <= 100.0
