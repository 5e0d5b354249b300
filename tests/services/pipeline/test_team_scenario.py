"""Tests of the scenario's team tables (schemas.scenario ``[[rovers]]``, ``[team]``) and of
services.pipeline.team, which turns them into a planner.team.TeamInstance: strict, clear errors."""

from __future__ import annotations

import tomllib

import helpers
import pytest
import tomli_w

from schemas.scenario import ScenarioError, load_scenario, scenario_dict
from services.pipeline.errors import UserError
from services.pipeline.team import SOLO_ROVER_ID, prepare_team

TEAM = helpers.SCENARIOS / "tiny_team.toml"


def team_data() -> dict:
    return tomllib.loads(TEAM.read_text())


def write(tmp_path, data: dict):
    path = tmp_path / "team.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def scenario_error(tmp_path, data: dict) -> str:
    path = write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    return msg


def test_a_one_rover_scenario_is_unchanged():
    """A scenario without [[rovers]] loads as before, and its hash does not see the team tables."""
    s = load_scenario(helpers.TINY)
    assert s.rovers == () and s.team is None
    assert "rovers" not in scenario_dict(s) and "team" not in scenario_dict(s)


def test_team_fields_default_to_the_rover_table(tmp_path):
    """Rovers take [rover]'s speed and caps where they leave them out; their own where given."""
    data = team_data()
    data["rovers"][1]["speed_m_per_s"] = 0.1
    data["rovers"][1]["max_total_distance_m"] = 50.0
    team = prepare_team(write(tmp_path, data), cache_dir=tmp_path / "c").team
    assert team.rover_ids == ("r1", "r2")
    assert team.rovers[0].speed_m_per_s == 0.05 and team.rovers[1].speed_m_per_s == 0.1
    assert team.rovers[1].max_total_distance_m == 50.0
    assert team.rovers[0].max_distance_per_division_m == 80.0
    assert team.rovers[0].input_hash != team.rovers[1].input_hash


def test_a_one_rover_scenario_is_a_team_of_one(tiny_prepared, tmp_path):
    """Without [[rovers]] the team is the [rover] table, and its node space the instance."""
    team = prepare_team(helpers.TINY, cache_dir=tmp_path / "c").team
    assert team.rover_ids == (SOLO_ROVER_ID,)
    assert team.instance.input_hash == tiny_prepared.instance.input_hash


@pytest.mark.parametrize(("edit", "where", "what"), [
    (lambda d: d["rovers"][0].update(colour="red"), "rovers.0.colour", "unknown key"),
    (lambda d: d["rovers"][1].update(id="r1"), "rovers", "duplicates ['r1']"),
    (lambda d: d["rovers"][0].update(speed_m_per_s=-0.1), "rovers.0.speed_m_per_s", "greater than 0"),
    (lambda d: d["rovers"][1].update(id="r 2"), "rovers.1.id", "pattern"),
    (lambda d: d["rovers"][1].update(start_site="R1_01"), "rovers", "one rover per start site"),
    (lambda d: d["rovers"][0].pop("start_site"), "rovers.0.start_site", "required"),
    (lambda d: d["team"].update(keep_out_m=-1.0), "team.keep_out_m", "greater than or equal"),
    (lambda d: d["team"].update(radius_m=3.0), "team.radius_m", "unknown key"),
    (lambda d: d["rovers"][0].update(camera={"fov_h_deg": 400.0}), "rovers.0.camera.fov_h_deg",
     "less than 180"),
])
def test_bad_team_tables_name_file_and_field(tmp_path, edit, where, what):
    """Every bad team field is refused with the file, the field and what was expected."""
    data = team_data()
    edit(data)
    msg = scenario_error(tmp_path, data)
    assert f": {where}" in msg and what in msg, msg


def test_team_table_needs_rovers(tmp_path):
    """[team] without [[rovers]] is refused."""
    data = tomllib.loads(helpers.TINY.read_text())
    data["team"] = {"keep_out_m": 5.0}
    assert "[team] only together with [[rovers]]" in scenario_error(tmp_path, data)


@pytest.mark.parametrize(("edit", "expect"), [
    (lambda d: d["rovers"][1].update(start_site="R9_99"),
     "rovers.1.start_site: expected one of the 6 site names"),
    (lambda d: d["team"].update(keep_out_m=200.0),
     "rovers.1.start_site: site 'R1_04' is"),
])
def test_team_errors_found_at_prepare_name_the_field(tmp_path, edit, expect):
    """A start site that is not a site, or starts closer than the keep-out, name the field."""
    data = team_data()
    edit(data)
    path = write(tmp_path, data)
    with pytest.raises(UserError) as info:
        prepare_team(path, cache_dir=tmp_path / "c")
    assert str(path) in str(info.value) and expect in str(info.value), str(info.value)


def test_a_rover_with_its_own_camera_gets_its_own_nodes(tmp_path):
    """A rover whose camera differs has its own block of the team's node space."""
    data = team_data()
    cam = dict(data["camera"], fov_h_deg=40.0)
    data["rovers"][1]["camera"] = cam
    team = prepare_team(write(tmp_path, data), cache_dir=tmp_path / "c").team
    n0 = team.rovers[0].n_nodes
    assert team.instance.n_nodes == n0 + team.rovers[1].n_nodes
    assert int(team.node_map[1][0]) == n0
    assert team.rovers[1].n_images != team.rovers[0].n_images  # a narrower view: more images
    # each image keeps its own footprint (the predictor of reconstruction reads them)
    r1 = team.rovers[1]
    first = int(team.instance.node_image_ptr[n0])
    foot = team.instance.image_foot_ptr
    assert foot.shape == (team.instance.n_images + 1,)
    assert team.instance.image_foot_patch[foot[first]:foot[first + r1.n_images]].tolist() == \
        r1.image_foot_patch[: r1.image_foot_ptr[r1.n_images]].tolist()
