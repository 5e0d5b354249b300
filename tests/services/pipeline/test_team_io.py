"""Tests of services.pipeline.team_io: team plan files round-trip and are checked against their team."""

from __future__ import annotations

import json

import helpers
import pytest

from planner.team import solve_team_checked
from services.pipeline import plan_io, team_io
from services.pipeline.errors import UserError


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The tiny team planned by team greedy, and its plan file."""
    from services.pipeline.team import prepare_team

    team = prepare_team(helpers.SCENARIOS / "tiny_team.toml",
                        cache_dir=tmp_path_factory.mktemp("c")).team
    plans, score = solve_team_checked("greedy", team)
    msg = team_io.team_plan_to_wire(team, plans, score=score, solver="greedy")
    path = plan_io.write_plan_file(tmp_path_factory.mktemp("p") / "team.json", msg)
    return team, plans, score, path


def test_team_plan_file_round_trip(planned):
    """A team plan file reads back as the same routes, one plan per rover, rovers named."""
    team, plans, score, path = planned
    msg, back = team_io.read_team_plan_file(path, team)
    assert [p.nodes for p in back] == [p.nodes for p in plans]
    assert msg.rovers == team.rover_ids and [m.rover for m in msg.plans] == list(team.rover_ids)
    assert msg.score.total == score.total
    assert [m.instance_hash for m in msg.plans] == [r.input_hash for r in team.rovers]


@pytest.mark.parametrize(("edit", "expect"), [
    (lambda d: d.update(team_hash="x"), "team_hash"),
    (lambda d: d.update(rovers=["r2", "r1"]), "plans.0.rover"),
    (lambda d: d.update(keep_out_m=1.0), "keep_out_m"),
    (lambda d: d["plans"][1].update(instance_hash="y"), "plans.1: instance_hash"),
    (lambda d: d.update(plans=d["plans"][:1]), "one plan per rover"),
    (lambda d: d["plans"][0].update(colour=1), "plans.0.colour"),
])
def test_bad_team_plan_files_name_the_field(planned, tmp_path, edit, expect):
    """A tampered team plan file is refused, naming the file and the field."""
    team, _, _, path = planned
    data = json.loads(path.read_text())
    edit(data)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(UserError) as info:
        team_io.read_team_plan_file(bad, team)
    assert str(bad) in str(info.value) and expect in str(info.value), str(info.value)


def test_a_team_plan_breaking_the_keep_out_is_refused(planned, tmp_path):
    """Two rovers given one route (one cell each division) are refused on reading."""
    team, plans, _, _ = planned
    msg = team_io.team_plan_to_wire(team, [plans[0], plans[0]])
    bad = plan_io.write_plan_file(tmp_path / "same.json", msg)
    with pytest.raises(UserError, match="keep-out"):
        team_io.read_team_plan_file(bad, team)
