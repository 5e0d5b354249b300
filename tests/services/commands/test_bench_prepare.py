"""`skylight bench prepare` runs end to end and reports coherent figures (tiny scenario)."""

import json
from pathlib import Path

from services.commands.cli import main

TINY = Path(__file__).resolve().parents[3] / "scenarios" / "tiny.toml"


def test_bench_prepare_json_reports_every_stage_and_ray_rates(capsys):
    """Every stage is timed, the cache load is timed, and ray rates are positive and derived
    from the stage's own ray count and time."""
    assert main(["bench", "prepare", str(TINY), "--repeat", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["stages"]) >= {"terrain", "patches", "sun", "lighting", "sites",
                                  "visibility", "instance"}
    assert out["cache_load_median_s"] > 0
    for stage in ("lighting", "visibility"):
        r = out["rays"][stage]
        assert r["rays"] > 0 and r["rays_per_s"] > 0
        assert abs(r["rays_per_s"] - r["rays"] / r["stage_median_s"]) < 1e-6 * r["rays_per_s"]
        assert r["occlusion_rays_per_s"] > 0


def test_bench_prepare_refuses_a_missing_scenario(capsys, tmp_path):
    """A scenario path that does not exist is a clear error, not a traceback."""
    assert main(["bench", "prepare", str(tmp_path / "nope.toml"), "--repeat", "1"]) == 2
    assert "nope.toml" in capsys.readouterr().err
