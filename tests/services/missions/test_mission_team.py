"""Team missions: `skylight mission` on the tiny team scenario under the team fault script, as a
user runs it: the report, what nothing may lose, the team checker, and the Rerun recording."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import run_skylight

from schemas.faults import parse_fault_script
from services.onboard.faults import TeamLink, for_rover, kill_schedule, loss_times, resolve_faults

#: A lockstep mission takes as long as the machine needs: on a host shared at a load of 25
#: the module's missions took over 5 minutes (the suite's default bound).
pytestmark = pytest.mark.timeout(1800)

ROOT = Path(__file__).resolve().parents[3]
TINY_TEAM = ROOT / "scenarios" / "tiny_team.toml"
TEAM_FAULTS = ROOT / "scenarios" / "faults" / "team.toml"
TEAM_LOSS = ROOT / "scenarios" / "faults" / "team_loss.toml"
REFERENCE_TEAM = ROOT / "scenarios" / "lacus_mortis_team.toml"


@pytest.fixture(scope="module")
def team_mission(tmp_path_factory):
    """`skylight mission tiny_team --faults team --rerun`, run once for this module."""
    out = tmp_path_factory.mktemp("team")
    proc = run_skylight("mission", str(TINY_TEAM), "--faults", str(TEAM_FAULTS), "--report",
                     str(out), "--wall-s", "4", "--solver", "greedy", "--rerun",
                     str(out / "team.rrd"))
    return proc, out


def test_team_mission_under_team_faults_loses_nothing(team_mission):
    """The team script's mission exits 0; no accepted view is lost; every plan passes the team
    checker; the partition merged and the lost rover's views are held by the survivor."""
    proc, out = team_mission
    rep = json.loads((out / "mission.json").read_text())
    run = rep["run"]
    why = {k: run[k] for k in ("finished", "accepted_views_lost", "plans_failing_check",
                               "plans_failing_team_check", "team_check_problems", "notes")}
    assert proc.returncode == 0, f"{why}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert run["finished"] and run["rovers"] == ["r1", "r2"] and set(run["lost"]) == {"r2"}
    assert run["accepted_views_lost"] == 0 and run["views_missing"] == {"r1": 0}
    assert run["views_held"] == run["views_accepted"] > 0
    # every journaled version (a restarted scheduler re-publishes its recovered plan on the
    # wire, so the wire holds one more)
    journaled = sum(p["replans"] + 1 for p in run["per_rover"].values())
    assert run["plans_team_checked"] == journaled > 2
    assert run["plans_failing_team_check"] == 0 and run["plans_failing_check"] == 0
    assert run["pairs_agree_with_scoring"]
    kinds = {f["kind"]: f for f in run["team_faults"]}
    assert set(kinds) == {"partition", "rover_lost"}
    assert all(f["survived"] and f["took_effect"] for f in kinds.values()), kinds
    assert kinds["partition"]["effect"]["news_across_inside"] == 0
    lost = kinds["rover_lost"]["effect"]
    assert lost["its_views_held_by_survivors"] == lost["its_accepted_views"]
    r1 = run["per_rover"]["r1"]
    assert r1["exit_codes"]["scheduler"] == [-9, 0] and r1["scheduler_restarts"] == 1
    assert run["per_rover"]["r2"]["exit_codes"] == {"scheduler": [-9], "rover": [-9]}
    assert sorted(f["kind"] for f in r1["faults"]) == sorted(
        k for k in ("malformed", "duplicate", "drop", "scheduler_kill", "reorder", "rover_stuck",
                    "delay", "blackout", "rover_slow", "reject_burst", "clock_jump"))
    assert all(f["survived"] for f in r1["faults"])
    assert run["per_rover"]["r2"]["faults"] == []  # every single-rover fault hit r1 only
    alone = rep["survivors_alone"]
    assert alone["rovers"] == ["r1"] and alone["lost"] == {}
    assert rep["value_ratio_vs_survivors_alone"] == pytest.approx(
        run["value_total"] / alone["value_total"])


def test_team_mission_prints_the_team(team_mission):
    """The printed report has each rover's row, the team's, its fate and the pairs' makers."""
    proc, _out = team_mission
    text = proc.stdout
    for needle in ("team mission tiny_team", "lost at t=", "flew to the end",
                   "survivors alone", "stereo pairs by whose images made them",
                   "re-checked by the team checker", "rover_lost on r2", "partition"):
        assert needle in text, needle


def test_team_recording_shows_every_rover_and_the_pairs(team_mission):
    """The recording holds each rover's route, position, images and coverage (non-empty), and
    the wall and table of whose images made each pair, naming both rovers' images."""
    from ground.readback import by_entity, read_rows

    proc, out = team_mission
    rows = by_entity(read_rows(out / "team.rrd"))
    received_images: dict[str, int] = {}
    for line in (out / "run" / "messages.jsonl").read_text().splitlines():
        msg = json.loads(line)
        if msg["kind"] == "image":
            received_images[msg["rover"]] = received_images.get(msg["rover"], 0) + 1
    assert received_images.get("r1", 0) > 0  # the survivor's images reached the ground
    rep = json.loads((out / "mission.json").read_text())
    for r in ("r1", "r2"):
        flew = rep["run"]["per_rover"][r]
        wanted = [f"world/rovers/{r}/plan", f"world/rovers/{r}/position", f"world/coverage/{r}",
                  f"map/rovers/{r}/plan", f"tracks/{r}/scheduler", f"tracks/{r}/mode"]
        if flew["distance_m"] > 0:  # (r2 may be lost before it has driven anywhere)
            wanted += [f"world/rovers/{r}/trail", f"map/rovers/{r}/trail"]
        # a recording shows what reached the ground: the images of r in the recorder's own
        # message log (a rover's log can hold an image whose report never crossed the link)
        if received_images.get(r, 0) > 0:
            wanted += [f"world/images/{r}/taken", f"world/images/{r}/camera"]
        for ent in wanted:
            assert rows.get(ent), f"{ent} is missing or empty"
    if rep["run"]["pairs"]:
        assert rows.get("wall/pairs") and rows.get("pairs")
    makers = {who for who in rep["run"]["pairs_by_maker"]}
    assert makers and makers <= {"r1", "r2", "r1+r2"}


def test_team_report_pictures(team_mission, tmp_path):
    """`skylight report` on the team mission writes the team's wall, the wall by whose images
    made each pair (coloured as the recording's), every rover's route and the value."""
    import matplotlib.image as mpimg

    from ground.scene import PAIR_ACROSS_COLOR, PAIR_ROVER_COLORS

    _proc, out = team_mission
    proc = run_skylight("report", str(out), "--out", str(tmp_path / "pics"), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = sorted(p.name for p in (tmp_path / "pics").glob("*.png"))
    assert names == ["map.png", "pairs.png", "value.png", "wall.png"]
    img = (mpimg.imread(tmp_path / "pics" / "pairs.png")[..., :3] * 255).astype(int)
    rep = json.loads((out / "mission.json").read_text())["run"]

    def share(rgb) -> float:
        return float((abs(img - np.asarray(rgb, int)) <= 8).all(axis=-1).mean())

    if rep["pairs_by_maker"].get("r1"):
        assert share(PAIR_ROVER_COLORS[0]) > 0.001
    if rep["pairs_across_rovers"]:
        assert share(PAIR_ACROSS_COLOR) > 0.0005


@pytest.mark.parametrize("fault, words", [
    ({"kind": "rover_lost", "at_frac": 0.5}, "rover_lost needs rover"),
    ({"kind": "partition", "at_frac": 0.1, "duration_frac": 0.1, "groups": [["r1"], ["r1"]]},
     "in two groups"),
    ({"kind": "partition", "at_frac": 0.1, "duration_frac": 0.1, "groups": [["r1"]],
      "rover": "r1"}, "give groups, not rover"),
    ({"kind": "blackout", "at_frac": 0.1, "duration_frac": 0.1, "rover": "bad id!"}, "rover"),
])
def test_team_fault_script_refusals(fault, words):
    """Team faults that make no sense are refused with the field named."""
    with pytest.raises(ValueError, match=words):
        parse_fault_script({"fault": [fault]}, "team.toml")


def test_team_faults_resolve_per_rover():
    """A fault naming a rover hits only it; rover_lost and partitions resolve to times."""
    script = parse_fault_script({"fault": [
        {"kind": "blackout", "at_frac": 0.1, "duration_frac": 0.1, "rover": "r1"},
        {"kind": "scheduler_kill", "at_frac": 0.2, "down_frac": 0.1, "rover": "r2"},
        {"kind": "drop", "at_frac": 0.1, "duration_frac": 0.1, "probability": 0.5},
        {"kind": "rover_lost", "at_frac": 0.5, "rover": "r2"},
        {"kind": "partition", "at_frac": 0.1, "duration_frac": 0.2, "groups": [["r1"], ["r2"]]},
    ]}, "t.toml")
    faults = resolve_faults(script, 1000.0)
    assert sorted(f.kind for f in for_rover(faults, "r1")) == ["blackout", "drop", "partition"]
    # back after its down (100 s) and its boot (restart_delay_s, 60 s by default)
    assert kill_schedule(faults, "r1") == [] and kill_schedule(faults, "r2") == [(200.0, 360.0)]
    assert loss_times(faults) == {"r2": 500.0}
    link = TeamLink(faults)
    assert link.connected("r1", "r2", 50.0) and not link.connected("r1", "r2", 150.0)
    assert link.connected("r1", "r2", 300.0)  # merged again
    assert not link.connected("r1", "r3", 150.0)  # a rover in no group is alone
    assert link.boundaries_s() == [100.0, 300.0]


def test_single_rover_mission_refuses_team_faults(tmp_path):
    """`skylight mission` on a one-rover scenario refuses a rover_lost fault, naming the file."""
    proc = run_skylight("mission", str(ROOT / "scenarios" / "tiny.toml"), "--faults",
                     str(TEAM_LOSS), "--wall-s", "2", timeout=600)
    assert proc.returncode != 0
    assert "team_loss.toml" in proc.stderr and "rover_lost" in proc.stderr


@pytest.mark.slow
def test_reference_team_keeps_the_survivors_value(tmp_path):
    """Benchmark: on the team reference scenario, after r2 is lost at mid-mission the team keeps
    at least 90 % of the value r1 and r3 reach alone from the start; nothing accepted is lost
    and every plan passes the team checker."""
    out = tmp_path / "ref"
    proc = run_skylight("mission", str(REFERENCE_TEAM), "--faults", str(TEAM_LOSS), "--report",
                     str(out), "--wall-s", "60", "--solver", "routing", timeout=1800)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    rep = json.loads((out / "mission.json").read_text())
    print(proc.stdout)
    assert rep["run"]["accepted_views_lost"] == 0
    assert rep["run"]["plans_failing_team_check"] == 0
    assert rep["value_ratio_vs_survivors_alone"] >= 0.9


def test_team_recording_in_the_native_viewer(team_mission, tmp_path):
    """Seen in Rerun's own viewer (headless): the team layout opens with no view in error, the
    pairs wall shows a rover's colour at the end, and the map draws every rover."""
    from ground.scene import PAIR_ACROSS_COLOR, PAIR_ROVER_COLORS
    from ground.screenshots import headless_viewer, viewer_unavailable

    why = viewer_unavailable()
    if why is not None:
        pytest.skip(why)
    import matplotlib.image as mpimg

    _proc, out = team_mission
    rep = json.loads((out / "mission.json").read_text())
    wall_view = "Wall by whose images made each pair"
    with headless_viewer() as viewer:
        viewer.open(out / "team.rrd")
        names = [v.name for v in viewer.views()]
        assert wall_view in names and "Pairs" in names
        viewer.set_time_s("mission_time", rep["mission_length_s"])
        shots = {s.view: s.path for s in viewer.shoot(tmp_path, "end",
                                                      views=[wall_view, "Map (north up)"])}
        problems = [(v.name, r.summary) for v in viewer.views() for r in v.reports]
    assert not problems, problems
    img = (mpimg.imread(shots[wall_view])[..., :3] * 255).astype(int)

    def share(rgb) -> float:
        return float((abs(img - np.asarray(rgb, int)) <= 12).all(axis=-1).mean())

    if rep["run"]["pairs"]:
        assert max(share(PAIR_ROVER_COLORS[0]), share(PAIR_ROVER_COLORS[1]),
                   share(PAIR_ACROSS_COLOR)) > 0.01


@pytest.mark.slow
def test_first_rover_lost_the_next_takes_over(tmp_path):
    """Benchmark: the first rover in the order lost at 40 % of the tiny team's mission: r2
    plans for what r1 left, keeps at least 90 % of what it reaches alone, and loses nothing."""
    script = tmp_path / "r1_lost.toml"
    script.write_text('schema_version = 1\n[[fault]]\nkind = "rover_lost"\nrover = "r1"\n'
                      'at_frac = 0.4\n')
    out = tmp_path / "r1lost"
    proc = run_skylight("mission", str(TINY_TEAM), "--faults", str(script), "--report", str(out),
                     "--wall-s", "4", "--solver", "greedy")
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    rep = json.loads((out / "mission.json").read_text())
    assert rep["run"]["lost"].keys() == {"r1"} and rep["run"]["accepted_views_lost"] == 0
    assert rep["value_ratio_vs_survivors_alone"] >= 0.9


def test_team_mission_refuses_the_model_objective():
    """A team's schedulers maximise OPTWIND only: `--objective model` on a team scenario is
    refused before anything starts, saying so (no silent OPTWIND)."""
    proc = run_skylight("mission", str(TINY_TEAM), "--objective", "model", timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--objective model" in proc.stderr and "OPTWIND" in proc.stderr
    assert "Traceback" not in proc.stderr
