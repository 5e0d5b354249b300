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
from ground.readback import by_entity, read_rows, unpack_rgba
from ground.rerun_sink import RerunSink, open_sink
from ground.scene import COVERAGE_COLORS, coverage_states, log_mission_messages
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
              paths.metric("r1", "model_value/now"), paths.metric("r1", "distance_m")):
        assert e in ents, e
    assert ents[paths.WORLD][0].components["ViewCoordinates:xyz"] is not None
    assert all(r.static for r in ents[paths.PIT])
    sun_rows = ents[paths.SUN]
    assert set(sun_rows[0].times) == {MISSION_TIMELINE, UTC_TIMELINE}
    assert set(ents[paths.position("r1")][0].times) == {MISSION_TIMELINE, UTC_TIMELINE,
                                                        PLAN_TIMELINE}
    assert len(RrdReader(path).blueprints()) == 1  # the default layout travels with the file


def test_one_frustum_per_accepted_image(mission):
    """Every accepted image has a Pinhole and a Transform3D entity; rejected ones none."""
    _, msgs, _, ents = mission
    accepted = sum(1 for _, k, m in msgs if k == "image" and any(p.accepted for p in m.patches))
    pinholes = [e for e, rows in ents.items() if e.startswith(paths.IMAGES + "/r1/")
                and any("Pinhole:image_from_camera" in r.components for r in rows)]
    transforms = [e for e, rows in ents.items() if e.startswith(paths.IMAGES + "/r1/")
                  and any("Transform3D:translation" in r.components for r in rows)]
    assert 0 < accepted < sum(1 for _, k, _ in msgs if k == "image")
    assert len(pinholes) == len(transforms) == accepted


def test_coverage_colours_match_the_coverage_messages(mission):
    """The n-th coverage colour row is the colouring of the n-th Coverage message."""
    geom, msgs, _, ents = mission
    coverages = [m for _, k, m in msgs if k == "coverage"]
    rows = [r for r in ents[paths.coverage("r1")] if not r.static]
    assert len(rows) == len(coverages)
    for msg, row in zip(coverages, rows, strict=True):
        state = coverage_states(geom.n_patches, [p.patch for p in msg.patches],
                                [p.views for p in msg.patches], [p.score for p in msg.patches])
        got = np.array([unpack_rgba(c)[:3] for c in row.components["Mesh3D:vertex_colors"]])
        np.testing.assert_array_equal(got[::4], COVERAGE_COLORS[state])
        assert row.times[MISSION_TIMELINE].total_seconds() == pytest.approx(msg.t_s, abs=1e-6)
    # the last coverage has stereo pairs: the test is not comparing all-grey meshes
    assert (got[::4] == COVERAGE_COLORS[2]).all(axis=1).any()


def test_one_plan_version_per_published_plan(mission):
    """The route entity has one row per plan, at that plan's version."""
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
    verifies, is under 50 MB and holds one frustum per distinct accepted image (~45 s)."""
    import signal

    import services.bus as bus
    import services.mission as mission
    from services.ground_station import read_message_log

    repo = Path(__file__).resolve().parents[1]
    scenario = repo / "scenarios" / "lacus_mortis.toml"
    rrd, log = tmp_path / "mission.rrd", tmp_path / "messages.jsonl"
    where: dict = {}
    free = bus.free_tcp_endpoint

    def remember(host: str = "127.0.0.1") -> str:
        where["ep"] = free(host)
        return where["ep"]

    start = mission._Proc.start

    def start_with_ground(self):  # the recorder joins before the scheduler's first plan
        if self.name == "scheduler" and "ground" not in where:
            g = subprocess.Popen(
                [sys.executable, "-m", "services.cli", "ground", str(scenario), "--rover", "r1",
                 "--save", str(rrd), "--message-log", str(log), "--mode", "client",
                 "--connect", where["ep"]], cwd=repo, stderr=subprocess.PIPE, text=True)
            for line in g.stderr:
                if "watching" in line:
                    break
            where["ground"] = g
        start(self)

    monkeypatch.setattr(bus, "free_tcp_endpoint", remember)
    monkeypatch.setattr(mission._Proc, "start", start_with_ground)
    result = mission.main(mission.MissionSettings(scenario=scenario, target_wall_s=30,
                                                  report_dir=tmp_path / "report"))
    g = where["ground"]
    g.send_signal(signal.SIGINT)
    assert g.wait(timeout=60) == 0
    assert result.run.finished
    assert rrd.stat().st_size < 50e6
    msgs = list(read_message_log(log))
    distinct = {m.image_id for _, k, m in msgs if k == "image"
                and any(p.accepted for p in m.patches)}
    ents = by_entity(read_rows(rrd))
    frusta = [e for e in ents if e.startswith(paths.IMAGES + "/r1/") and e != paths.rays("r1")]
    assert len(frusta) == len(distinct) > 0
