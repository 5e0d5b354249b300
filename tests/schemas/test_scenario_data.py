"""The scenario's [data] table: the data budget, and clear errors naming the field."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
import tomli_w

from schemas.scenario import ScenarioError, load_scenario, scenario_dict

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
WINDOW = {"start_utc": "2025-06-02T06:00:00Z", "end_utc": "2025-06-02T07:00:00Z",
          "rate_bps": 8000.0}


def _with_data(**data) -> dict:
    d = tomllib.loads((SCENARIOS / "tiny.toml").read_text())
    d["data"] = {"storage_B": 4e6, "downlink": [dict(WINDOW)], **data}
    return d


def _error(tmp_path: Path, d: dict) -> str:
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(d))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    return str(info.value)


def test_the_data_scenarios_load_and_tiny_has_no_budget():
    """scenarios/data/*.toml validate; a scenario without [data] has none."""
    for path in sorted((SCENARIOS / "data").glob("*.toml")):
        s = load_scenario(path)
        assert s.data is not None and s.data.downlink
    assert load_scenario(SCENARIOS / "tiny.toml").data is None


def test_the_budget_leaves_the_instance_hash_alone(tmp_path):
    """[data] is laid on the cached instance: the scenario's hashed form does not hold it, so
    every scenario without it hashes as before and the geometry is never rebuilt for it."""
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(_with_data()))
    with_data = scenario_dict(load_scenario(path))
    assert "data" not in with_data
    assert with_data == scenario_dict(load_scenario(SCENARIOS / "tiny.toml"))


def test_a_team_has_no_data_budget_yet(tmp_path):
    """[data] with [[rovers]] is refused, saying why."""
    d = tomllib.loads((SCENARIOS / "tiny_team.toml").read_text())
    d["data"] = {"storage_B": 4e6, "downlink": [dict(WINDOW)]}
    assert "one rover only" in _error(tmp_path, d)


@pytest.mark.parametrize(("change", "field", "says"), [
    ({"downlink": [dict(WINDOW, rate_bps=-1.0)]}, "data.downlink.0.rate_bps", "greater than 0"),
    ({"downlink": [dict(WINDOW, end_utc="2025-06-02T05:00:00Z")]}, "data.downlink.0",
     "end_utc after start_utc"),
    ({"downlink": [dict(WINDOW), dict(WINDOW, start_utc="2025-06-02T06:30:00Z",
                                      end_utc="2025-06-02T08:00:00Z")]},
     "data", "not overlapping (downlink[1] starts"),
    ({"storage_B": 0.0}, "data.storage_B", "greater than 0"),
    ({"image_size_B": -5.0}, "data.image_size_B", "greater than 0"),
    ({"compression_ratio": 0.5}, "data.compression_ratio", "greater than or equal to 1"),
    ({"far_side": True}, "data", "relay windows only"),
    ({"downlink": [dict(WINDOW, via="orbiter")]}, "data.downlink.0.via", "'earth' or 'relay'"),
    ({"downlink": [dict(WINDOW, start_utc="2026-01-01T00:00:00Z",
                        end_utc="2026-01-01T01:00:00Z")]}, "data.downlink[0]", "inside the mission"),
    ({"downlink_rate": 3}, "data.downlink_rate", "unknown key"),
])
def test_bad_data_input_names_the_field(tmp_path, change, field, says):
    """Negative rates, windows ending before they start or overlapping, zero storage, a far
    side with a direct window, a window outside the mission, unknown keys: one clear error."""
    msg = _error(tmp_path, _with_data(**change))
    assert field in msg and says in msg, msg
