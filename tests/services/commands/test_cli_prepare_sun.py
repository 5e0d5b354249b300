"""`skylight prepare`'s sun table: per division UTC, local solar time, azimuth, elevation,
and the sunrises and sunsets of the mission, in the text and in --json."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from services.commands.cli import main
from services.commands.prepare import local_solar_time_h

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


@pytest.mark.parametrize("sun, latitude, hours", [
    ((1.0, 0.0, 0.0), 0.0, 6.0),          # east on the horizon at the equator: 06:00
    ((0.0, 0.0, 1.0), 0.0, 12.0),         # overhead: noon
    ((-1.0, 0.0, 0.0), 0.0, 18.0),        # west: 18:00
    ((0.0, -np.sqrt(0.5), np.sqrt(0.5)), 45.0, 12.0),  # due south, 45 deg up, at 45 N: noon
    ((0.0, np.sqrt(0.5), -np.sqrt(0.5)), 45.0, 0.0),   # below the north horizon: midnight
])
def test_local_solar_time_from_the_sun_direction(sun, latitude, hours):
    """The hour angle about the spin axis gives 6, 12, 18 and 0 h where they must be."""
    got = float(local_solar_time_h(np.array([sun]), latitude)[0])
    assert min(abs(got - hours), 24 - abs(got - hours)) < 1e-9


def test_json_has_a_row_per_division(tmp_path, capsys):
    """--json carries the sun table: one row per division, the sun up throughout tiny."""
    code = main(["prepare", str(SCENARIOS / "tiny.toml"), "--json", "--cache-dir",
                 str(tmp_path)])
    s = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = s["sun"]["divisions"]
    assert [r["division"] for r in rows] == list(range(s["divisions"]["total"]))
    assert all(r["elevation_deg"] > 0 for r in rows) and s["sun"]["events"] == []
    assert s["sun"]["sun_all_mission"] == "up"
    assert rows[0]["utc"].startswith("2025-06-02T04:00") and rows[0]["local_solar_time"] < "12"


def test_a_mission_into_the_night_has_its_sunset(tmp_path, capsys):
    """A tiny mission stretched past sunset reports one sunset, where the sun's elevation
    changes sign, in the text table and in JSON."""
    data = tomllib.loads((SCENARIOS / "tiny.toml").read_text())
    data["mission"]["end_utc"] = "2025-06-15T00:00:00Z"
    data["mission"]["n_divisions"] = 6
    path = tmp_path / "long.toml"
    path.write_text(tomli_w.dumps(data))
    code = main(["prepare", str(path), "--json", "--cache-dir", str(tmp_path / "c")])
    s = json.loads(capsys.readouterr().out)
    assert code == 0
    (event,) = s["sun"]["events"]
    assert event["event"] == "sunset"
    rows = s["sun"]["divisions"]
    before = [r for r in rows if r["t_s"] < event["t_s"]]
    after = [r for r in rows if r["t_s"] > event["t_s"]]
    assert before[-1]["elevation_deg"] > 0 > after[0]["elevation_deg"]
    main(["prepare", str(path), "--cache-dir", str(tmp_path / "c")])
    text = capsys.readouterr().out
    assert "LTST" in text and "sunset" in text
