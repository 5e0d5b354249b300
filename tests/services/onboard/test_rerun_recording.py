"""Tests of ground.rerun_sink: a recorded mission read back from its .rrd file."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from ground import paths
from ground.mission_logger import log_mission_messages
from ground.readback import by_entity, read_rows, unpack_rgba
from ground.rerun_sink import RerunSink, open_sink
from ground.scene import COVERAGE_COLORS, coverage_states
from ground.sink import MISSION_TIMELINE, PLAN_TIMELINE, UTC_TIMELINE, MemorySink, NullSink
from ground.synthetic import cylinder_geometry, synthetic_mission


def _rerun_cli() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """A synthetic mission recorded to an .rrd, with the messages it was made from."""
    geom = cylinder_geometry(n_around=12, n_down=3, n_sites=6, n_divisions=6)
    msgs = synthetic_mission(geom, n_visits=15, reject_prob=0.5, replan_every=5, seed=1)
    path = tmp_path_factory.mktemp("rrd") / "mission.rrd"
    sink = open_sink(path)
    assert isinstance(sink, RerunSink)
    log_mission_messages(sink, geom, msgs)
    sink.close()
    return geom, msgs, path, by_entity(read_rows(path))


def test_rrd_verifies_with_the_rerun_cli(mission):
    """`rerun rrd verify` accepts the file."""
    cli = _rerun_cli()
    if cli is None:
        pytest.skip("rerun CLI not installed")
    done = subprocess.run([cli, "rrd", "verify", str(mission[2])], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def test_recording_has_the_scene_entities_and_timelines(mission):
    """Pit, sites, sun, patches, route, trail; the three timelines on temporal rows."""
    _, _, path, ents = mission
    for e in (paths.PIT, paths.SITES, paths.SUN, paths.LIGHTING, paths.coverage("r1"),
              paths.plan("r1"), paths.trail("r1"), paths.position("r1"), paths.events("r1"),
              paths.value("r1", "achieved"), paths.distance("r1"), paths.MAP_RIM,
              paths.map_plan("r1"), paths.wall_coverage("r1"), paths.WALL_LIGHTING,
              paths.track("r1", "mode"), paths.alerts("r1"), paths.taken("r1")):
        assert e in ents, e
    assert ents[paths.WORLD][0].components["ViewCoordinates:xyz"] is not None
    assert all(r.static for r in ents[paths.PIT])
    sun_rows = ents[paths.SUN]
    assert set(sun_rows[0].times) == {MISSION_TIMELINE, UTC_TIMELINE}
    assert set(ents[paths.position("r1")][0].times) == {MISSION_TIMELINE, UTC_TIMELINE,
                                                        PLAN_TIMELINE}
    assert len(RrdReader(path).blueprints()) == 1  # the default layout travels with the file


def test_one_camera_pose_per_image_and_nothing_under_the_pinhole(mission):
    """The camera entity moves once per image report; no entity lies under a pinhole (the
    viewer cannot draw 3-D content there)."""
    _, msgs, _, ents = mission
    n_images = sum(1 for _, k, _ in msgs if k == "image")
    cam = ents[paths.camera("r1")]
    assert sum(1 for r in cam if "Transform3D:translation" in r.components) == n_images
    pinholes = {e for e, rows in ents.items()
                if any("Pinhole:image_from_camera" in r.components for r in rows)}
    assert pinholes == {paths.camera("r1")}
    assert not [e for e in ents for p in pinholes if e.startswith(p + "/")]


def test_patch_meshes_are_static_without_colours(mission):
    """Static patch meshes hold positions only, so their colours can change over time."""
    _, _, _, ents = mission
    for e in (paths.LIGHTING, paths.coverage("r1")):
        static = [r for r in ents[e] if r.static]
        assert static and all("Mesh3D:vertex_colors" not in r.components for r in static), e


def test_coverage_colours_match_the_coverage_messages(mission):
    """The n-th coverage colour row is the colouring of the n-th Coverage message."""
    geom, msgs, _, ents = mission
    rows = [r for r in ents[paths.coverage("r1")] if not r.static]
    assert rows[0].times[MISSION_TIMELINE].total_seconds() == 0.0  # all grey at the start
    first = np.array([unpack_rgba(c)[:3] for c in rows[0].components["Mesh3D:vertex_colors"]])
    assert (first == COVERAGE_COLORS[0]).all()
    changes, last = [], None
    for m in (m for _, k, m in msgs if k == "coverage"):
        state = coverage_states(geom.n_patches, [p.patch for p in m.patches],
                                [p.views for p in m.patches], [p.score for p in m.patches])
        if last is None or not np.array_equal(state, last):
            changes.append((m, state))
        last = state
    assert len(rows) == 1 + len(changes)
    for (msg, state), row in zip(changes, rows[1:], strict=True):
        got = np.array([unpack_rgba(c)[:3] for c in row.components["Mesh3D:vertex_colors"]])
        np.testing.assert_array_equal(got[::4], COVERAGE_COLORS[state])
        assert row.times[MISSION_TIMELINE].total_seconds() == pytest.approx(msg.t_s, abs=1e-6)
    # the last coverage has stereo pairs: the test is not comparing all-grey meshes
    assert (got[::4] == COVERAGE_COLORS[2]).all(axis=1).any()


def test_one_plan_version_per_published_plan(mission):
    """The route entity has one row per plan, at that plan's version (0 is never used)."""
    _, msgs, _, ents = mission
    versions = [m.version for _, k, m in msgs if k == "plan"]
    rows = ents[paths.plan("r1")]
    assert [r.times[PLAN_TIMELINE] for r in rows] == versions
    assert len(set(versions)) == len(versions) > 1


@pytest.mark.parametrize("target, kind", [("memory", MemorySink), ("null", NullSink)])
def test_open_sink_modes(target, kind):
    """'memory' and 'null' give the in-process sinks: memory keeps what is logged."""
    sink = open_sink(target)
    assert type(sink) is kind
    sink.log_scalar("value", 1.0)
    if kind is MemorySink:
        assert [r.data["value"] for r in sink.of("scalar", "value")] == [1.0]


def test_open_sink_rejects_unknown_targets():
    """An unknown target says what is accepted."""
    with pytest.raises(ValueError, match=r"\.rrd"):
        open_sink("out/plan.txt")


@pytest.mark.slow
def test_reference_mission_recording_is_small_and_complete(tmp_path, monkeypatch):
    """A Lacus Mortis mission recorded by `skylight ground` on the mission's router: the .rrd
    is under 50 MB, holds a camera pose per image report and nothing after the mission's end
    (~45 s)."""
    import signal

    import services.missions.mission as mission
    import services.missions.run_bus as run_bus
    from services.onboard.ground_station import read_message_log

    repo = Path(__file__).resolve().parents[3]
    scenario = repo / "scenarios" / "lacus_mortis.toml"
    rrd, log = tmp_path / "mission.rrd", tmp_path / "messages.jsonl"
    where: dict = {}
    free = run_bus.free_tcp_endpoint

    def remember(host: str = "127.0.0.1") -> str:
        where["ep"] = free(host)
        return where["ep"]

    start = mission._Proc.start

    def start_with_ground(self):  # the recorder joins before the scheduler's first plan
        if self.name == "scheduler" and "ground" not in where:
            g = subprocess.Popen(
                [sys.executable, "-m", "services.commands.cli", "ground", str(scenario), "--rover", "r1",
                 "--save", str(rrd), "--message-log", str(log), "--mode", "client",
                 "--connect", where["ep"], "--insecure"], cwd=repo, stderr=subprocess.PIPE, text=True)
            for line in g.stderr:
                if "watching" in line:
                    break
            where["ground"] = g
        start(self)

    monkeypatch.setattr(run_bus, "free_tcp_endpoint", remember)
    monkeypatch.setattr(mission._Proc, "start", start_with_ground)
    result = mission.main(mission.MissionSettings(scenario=scenario, target_wall_s=30,
                                                  report_dir=tmp_path / "report",
                                                  insecure=True))
    g = where["ground"]
    g.send_signal(signal.SIGINT)
    assert g.wait(timeout=60) == 0
    assert result.run.finished
    assert rrd.stat().st_size < 50e6
    msgs = list(read_message_log(log))
    distinct = {m.image_id for _, k, m in msgs if k == "image"}
    rows = read_rows(rrd)
    ents = by_entity(rows)
    poses = [r for r in ents[paths.camera("r1")] if "Transform3D:translation" in r.components]
    assert len(distinct) <= len(poses) <= sum(1 for _, k, _ in msgs if k == "image")
    end_s = result.mission_length_s
    assert max(r.times[MISSION_TIMELINE].total_seconds() for r in rows
               if MISSION_TIMELINE in r.times) <= end_s + 1e-6
    # the recorder was listening before the clock ran: the rover's track starts at the start
    first = min(r.times[MISSION_TIMELINE].total_seconds() for r in ents[paths.position("r1")])
    assert first <= end_s / 50
    # a fault-free lockstep mission raises no clock or link alert on the ground (it raised 16
    # to 26 "stamps ahead of the mission clock" and 190 to 250 "nothing heard" before the
    # ground kept its reports behind their steps' clocks and measured silence in heartbeats)
    from ground.mission_logger import MissionLogger
    from ground.sink import NullSink
    from services.pipeline.plan_io import scene_geometry
    from services.pipeline.prepare import prepare

    replay = MissionLogger(NullSink(), scene_geometry(prepare(scenario)))
    for rover, kind, msg in msgs:
        replay.handle(rover, kind, msg)
    board = replay.alert_board("r1")
    assert board is not None
    alerts = [g for g in board.groups.values() if g.kind in ("clock", "link")]
    assert alerts == []


@pytest.mark.slow
def test_mission_rerun_records_from_the_start(tmp_path):
    """`skylight mission --rerun` (tiny, standard faults): the recorder, launched beside the
    scheduler, is listening before the clock runs, so the track starts at mission time ~0 and
    the scheduler's kill is on its track (~25 s)."""
    import services.missions.mission as mission

    repo = Path(__file__).resolve().parents[3]
    rrd = tmp_path / "mission.rrd"
    result = mission.main(mission.MissionSettings(
        scenario=repo / "scenarios" / "tiny.toml",
        faults=repo / "scenarios" / "faults" / "standard.toml", target_wall_s=6,
        solver_time_limit_s=2.0, report_dir=tmp_path / "report", rerun=str(rrd)))
    assert result.run.finished
    ents = by_entity(read_rows(rrd))
    first = min(r.times[MISSION_TIMELINE].total_seconds() for r in ents[paths.position("r1")])
    assert first <= result.mission_length_s / 50
    states = [r.components.get("StateChange:state") for r in ents[paths.track("r1", "scheduler")]]
    assert ["lost"] in states or "lost" in states
