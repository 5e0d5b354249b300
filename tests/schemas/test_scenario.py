"""Tests for schemas.scenario: strict loading, defaults, path resolution and clear errors."""

import math
import tomllib
from pathlib import Path

import pytest
import tomli_w

from schemas.scenario import ScenarioError, load_scenario, scenario_dict

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
BUILTIN = sorted(p.name for p in SCENARIOS.glob("*.toml"))


def tiny_data() -> dict:
    return tomllib.loads((SCENARIOS / "tiny.toml").read_text())


def write(tmp_path: Path, data: dict, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data))
    return path


def error_of(tmp_path: Path, data: dict) -> str:
    path = write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    return msg


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_scenarios_load(name):
    """Every built-in scenario file validates."""
    s = load_scenario(SCENARIOS / name)
    k, t_len = s.mission.divisions
    assert k >= 1 and t_len > 0
    assert s.patches.size_m < s.camera.min_footprint_m


def test_defaults_and_divisions():
    """Defaults fill in and n_divisions splits the span evenly."""
    s = load_scenario(SCENARIOS / "tiny.toml")
    k, t_len = s.mission.divisions
    assert k == 3
    assert math.isclose(k * t_len, s.mission.span_s)
    assert scenario_dict(s)["schema_version"] == 1


def test_division_length_instead_of_count(tmp_path):
    """A division length gives floor(span / length) whole divisions."""
    d = tiny_data()
    del d["mission"]["n_divisions"]
    d["mission"]["division_length_s"] = 86400.0 * 2
    s = load_scenario(write(tmp_path, d))
    assert s.mission.divisions == (3, 172800.0)


def test_both_division_fields_is_an_error(tmp_path):
    """Exactly one of n_divisions and division_length_s."""
    d = tiny_data()
    d["mission"]["division_length_s"] = 3600.0
    assert "mission: expected exactly one of n_divisions or division_length_s" in error_of(tmp_path, d)


def test_unknown_key_names_key_and_file(tmp_path):
    """An unknown key is an error naming the key and the file."""
    d = tiny_data()
    d["rover"]["sped_m_per_s"] = 1.0
    msg = error_of(tmp_path, d)
    assert "rover.sped_m_per_s" in msg and "unknown key" in msg


def test_unknown_top_level_table(tmp_path):
    """A misspelt table is reported too."""
    d = tiny_data()
    d["camra"] = {"fov_h_deg": 10}
    assert "camra: unknown key" in error_of(tmp_path, d)


def test_negative_speed(tmp_path):
    """A negative speed names the field and what was expected."""
    d = tiny_data()
    d["rover"]["speed_m_per_s"] = -0.1
    msg = error_of(tmp_path, d)
    assert "rover.speed_m_per_s" in msg and "greater than 0" in msg and "-0.1" in msg


@pytest.mark.parametrize("fov", [0.0, 180.0, 200.0])
def test_fov_out_of_range(tmp_path, fov):
    """A FOV of 0 or at/over 180 degrees is refused."""
    d = tiny_data()
    d["camera"]["fov_h_deg"] = fov
    assert "camera.fov_h_deg" in error_of(tmp_path, d)


def test_missing_meta_kernel(tmp_path):
    """A meta-kernel path that does not exist names the field and the resolved path."""
    d = tiny_data()
    d["sun"] = {"model": "spice", "meta_kernel": "kernels/none.tm"}
    msg = error_of(tmp_path, d)
    assert "sun.meta_kernel" in msg and str(tmp_path / "kernels" / "none.tm") in msg


def test_relative_paths_resolve_against_the_file(tmp_path):
    """A referenced file is found relative to the scenario file, not the working directory."""
    (tmp_path / "k").mkdir()
    (tmp_path / "k" / "mine.tm").write_text("\\begindata\n")
    d = tiny_data()
    d["sun"] = {"model": "spice", "meta_kernel": "k/mine.tm"}
    s = load_scenario(write(tmp_path, d))
    assert s.sun.meta_kernel == (tmp_path / "k" / "mine.tm").resolve()


def test_patch_larger_than_footprint(tmp_path):
    """A patch above the camera footprint at the shortest range states both numbers."""
    d = tiny_data()
    d["patches"]["size_m"] = 5.0
    msg = error_of(tmp_path, d)
    assert "patches.size_m" in msg and "4.142" in msg and "5.0" in msg


def test_missing_required_field(tmp_path):
    """A missing required field is named."""
    d = tiny_data()
    del d["rover"]["start_site"]
    assert "rover.start_site: Field required" in error_of(tmp_path, d)


def test_wrong_prior_kind(tmp_path):
    """An unknown prior kind lists the valid ones."""
    d = tiny_data()
    d["prior"]["kind"] = "sphere"
    msg = error_of(tmp_path, d)
    assert "prior" in msg and "cylinder" in msg


def test_naive_time_refused(tmp_path):
    """A time without a zone is refused (UTC must be explicit)."""
    d = tiny_data()
    d["mission"]["start_utc"] = "2025-06-01T00:00:00"
    assert "mission.start_utc" in error_of(tmp_path, d)


def test_end_before_start(tmp_path):
    """The mission must end after it starts."""
    d = tiny_data()
    d["mission"]["end_utc"] = "2025-05-01T00:00:00Z"
    assert "end_utc after start_utc" in error_of(tmp_path, d)


def test_bad_toml_and_missing_file(tmp_path):
    """Broken TOML and a missing file both name the file."""
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_outline_needs_one_source(tmp_path):
    """An outline prior needs exactly one of a polygon and a KML file."""
    d = tiny_data()
    d["prior"] = {"kind": "outline", "depth_m": 10.0}
    assert "exactly one of outline_xy_m or kml" in error_of(tmp_path, d)


def test_name_must_be_file_safe(tmp_path):
    """The scenario name names cache files, so it may not hold a path separator."""
    d = tiny_data()
    d["name"] = "../evil"
    assert "name: String should match pattern" in error_of(tmp_path, d)


def test_error_path_inside_a_prior(tmp_path):
    """A bad field inside the prior is named prior.<field>, without the kind tag."""
    d = tiny_data()
    d["prior"]["radius_m"] = -3.0
    msg = error_of(tmp_path, d)
    assert ": prior.radius_m: Input should be greater than 0 (got -3.0)" in msg
