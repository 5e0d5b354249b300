"""Tests of ground.mission_logger: a mission's messages on a memory sink."""

from __future__ import annotations

import numpy as np
import pytest

from ground import paths
from ground.geometry import SceneGeometry
from ground.mission_logger import (
    MissionLogger,
    SchedulerLiveliness,
    log_mission_messages,
    plan_changes,
)
from ground.sink import MemorySink
from ground.synthetic import cylinder_geometry, synthetic_mission
from schemas.messages import Clock, Event, RoverState


@pytest.fixture(scope="module")
def geom() -> SceneGeometry:
    return cylinder_geometry(n_around=8, n_down=2, n_sites=8, n_divisions=4)


def _state(seq: int, t_s: float, site: str | None = None, position=None, mode="idle"):
    return RoverState(sender="r1", seq=seq, t_s=t_s, site=site, position_m=position, mode=mode,
                      battery_soc=0.9)


def test_counts_match_the_messages(geom):
    """One frustum row per image with an accepted patch; every image marked, rejected in red."""
    msgs = synthetic_mission(geom, n_visits=12, reject_prob=0.6, replan_every=4, seed=3)
    s = MemorySink()
    logger = log_mission_messages(s, geom, msgs)
    accepted = sum(1 for _, k, m in msgs if k == "image" and any(p.accepted for p in m.patches))
    rejected = sum(1 for _, k, m in msgs if k == "image") - accepted
    assert logger.images("r1") == (accepted, rejected)
    assert rejected > 0  # the seed makes some images fail entirely
    assert len(s.of("camera", paths.camera("r1"))) == accepted + rejected
    last = s.of("arrows", paths.taken("r1"))[-1].data
    red = (np.asarray(last["colors"]) == [235, 50, 50]).all(axis=1)
    assert len(red) == accepted + rejected and red.sum() == rejected
    assert len(s.of("lines", paths.plan("r1"))) == sum(1 for _, k, _ in msgs if k == "plan")
    latencies = s.of("scalar", paths.latency("r1"))
    assert len(latencies) == sum(1 for _, k, m in msgs if k == "event" and m.kind == "replan")
    times = [r.mission_s for r in s.of("points", paths.position("r1"))]
    assert times == sorted(times)


def test_coverage_pictures_only_when_the_state_changes(geom):
    """A coverage report that changes nothing logs its values but no new colours."""
    msgs = synthetic_mission(geom, n_visits=6, seed=4)
    cov = [m for _, k, m in msgs if k == "coverage"]
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "coverage", cov[-1])
    logger.handle("r1", "coverage", cov[-1].model_copy(update={"seq": cov[-1].seq + 1}))
    assert len(s.of("mesh_colors", paths.coverage("r1"))) == 2  # time 0 and the first report
    assert len(s.of("scalar", paths.value("r1", "achieved"))) == 2


def test_stamps_ahead_of_the_clock_are_clipped(geom):
    """After a clock jump, the rover's times are drawn at the mission clock's, counted once."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "clock", Clock(sender="mission", seq=1, t_s=1000.0, rate=1.0))
    for i in range(5):
        logger.handle("r1", "state", _state(10 + i, 1000.0 + 50_000.0 + i, site="S01"))
    times = [r.mission_s for r in s.of("points", paths.position("r1"))]
    assert max(times) <= 1000.0 + 60.0
    assert max(r.mission_s or 0.0 for r in s.records) <= geom.mission_length_s
    (group,) = [g for g in logger.alert_board("r1").groups.values() if g.kind == "clock"]
    assert group.count == 5
    assert len([r for r in s.of("text", paths.events("r1")) if "[clock]" in r.data["text"]]) == 1


def test_a_flood_of_identical_events_is_grouped(geom):
    """Ten "rover late" faults at one instant: one log line, then one with the count."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    for i in range(10):
        logger.handle("r1", "event", Event(sender="scheduler-r1", seq=i, kind="fault",
                                            text=f"rover late by {300 + i} s"))
    lines = [r.data["text"] for r in s.of("text", paths.events("r1"))]
    assert lines == ["[fault] rover late by 300 s", "[fault] rover late by 309 s (seen 10 times)"]
    assert "| 10 | fault |" in s.of("document", paths.alerts("r1"))[-1].data["markdown"]


def test_a_scheduler_kill_shows_when_it_happens(geom):
    """The liveliness token going away is a 'lost' state and an error at that moment."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "clock", Clock(sender="mission", seq=1, t_s=1234.0, rate=1.0))
    logger.handle("r1", "liveliness", SchedulerLiveliness(alive=False))
    (lost,) = s.of("state", paths.track("r1", "scheduler"))
    assert (lost.mission_s, lost.data["state"]) == (1234.0, "lost")
    errors = [r for r in s.of("text", paths.events("r1")) if r.data["level"] == "ERROR"]
    assert errors and errors[0].mission_s == 1234.0


def test_driven_trail_follows_the_traverse_graph(geom):
    """From site 0 to site 3 the trail passes sites 1 and 2 (the rim), not the chord."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "state", _state(1, 10.0, site="S00"))
    logger.handle("r1", "state", _state(2, 20.0, site="S03"))
    trail = s.of("lines", paths.trail("r1"))[-1].data["strips_m"][0]
    near = [int(np.argmin(np.linalg.norm(geom.site_xyz_m - p + [0, 0, 0.3], axis=1)))
            for p in trail]
    assert near == [0, 1, 2, 3]


def test_a_rover_between_sites_is_drawn_on_the_path(geom):
    """Half way along the chord to a site two edges away, the rover is drawn on the rim path."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "state", _state(1, 10.0, site="S00"))
    a, b = geom.site_xyz_m[0], geom.site_xyz_m[2]
    logger.handle("r1", "state", _state(2, 20.0, position=tuple(map(float, (a + b) / 2)),
                                        mode="driving"))
    xyz = s.of("points", paths.position("r1"))[-1].data["xyz_m"][0]
    assert np.linalg.norm(xyz[:2] - geom.site_xyz_m[1, :2]) < 1e-6  # the middle of the path


def test_link_goes_silent_on_a_long_gap(geom):
    """Regular states, then a long gap: the link track shows 'silent' then 'up' again."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    for i in range(8):
        logger.handle("r1", "state", _state(i, 10.0 * i, site="S00"))
    logger.handle("r1", "state", _state(99, 5000.0, site="S00"))
    states = [r.data["state"] for r in s.of("state", paths.track("r1", "link"))]
    assert states == ["up", "silent", "up"]


def test_a_rover_that_states_its_heartbeat_is_silent_only_after_missing_it(geom):
    """States every 10 s while imaging, then one a heartbeat (600 s) while idle: the link stays
    up (the gap rule alone called the first idle heartbeat silent: 190-250 false "nothing
    heard" alerts in a lacus_mortis mission); then a gap of three heartbeats is silent."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    t, seq = 0.0, 0
    for dt in [10.0] * 8 + [600.0] * 4 + [10.0] * 4 + [600.0] * 3:
        t, seq = t + dt, seq + 1
        logger.handle("r1", "state", _state(seq, t, site="S00").model_copy(
            update={"heartbeat_s": 600.0}))
    track = paths.track("r1", "link")
    assert [r.data["state"] for r in s.of("state", track)] == ["up"]
    logger.handle("r1", "state", _state(seq + 1, t + 1800.0, site="S00").model_copy(
        update={"heartbeat_s": 600.0}))
    assert [r.data["state"] for r in s.of("state", track)] == ["up", "silent", "up"]
    silent_at = [r.mission_s for r in s.of("state", track)][1]
    assert silent_at == pytest.approx(t + 600.0)  # when the missed heartbeat was due


def test_unknown_site_is_an_alert(geom):
    """A state naming a site the scene does not have becomes a warning, not a crash."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "state", _state(1, 5.0, site="nowhere"))
    assert s.of("text", paths.events("r1"))[0].data["level"] == "WARN"


def test_duplicates_are_counted_not_logged(geom):
    """A re-sent report (same sender and seq) is counted once."""
    msgs = synthetic_mission(geom, n_visits=4, reject_prob=0.0, seed=7)
    images = [t for t in msgs if t[1] == "image"]
    s = MemorySink()
    logger = log_mission_messages(s, geom, msgs + images)
    assert logger.duplicates == len(images)
    assert len(s.of("camera", paths.camera("r1"))) == len(images)


def test_plan_changes_are_logged_and_marked(geom):
    """A replan's added, dropped and moved visits appear in the log and as points."""
    msgs = synthetic_mission(geom, n_visits=12, replan_every=4, seed=5)
    s = MemorySink()
    log_mission_messages(s, geom, msgs)
    diffs = [r.data["text"] for r in s.of("text", paths.events("r1")) if " vs v" in r.data["text"]]
    assert len(diffs) == sum(1 for _, k, _ in msgs if k == "plan") - 1
    assert s.of("points", paths.plan_changes("r1"))


def test_plan_changes_by_site(geom):
    """Added, dropped and moved are told apart by site, division and start time."""
    plan = next(m for _, k, m in synthetic_mission(geom, n_visits=4, seed=1) if k == "plan")
    v = list(plan.visits)
    a = v[0].model_copy(update={"site": "A", "division": 0, "start_s": 0.0})
    b = v[0].model_copy(update={"site": "B", "division": 0, "start_s": 0.0})
    c = v[0].model_copy(update={"site": "C", "division": 1, "start_s": 0.0})
    b_moved = b.model_copy(update={"division": 2})
    change = plan_changes([a, b], [b_moved, c], geom.division_length_s)
    assert (change.added, change.dropped, change.moved) == (["C"], ["A"], ["B"])


def test_team_pairs_paint_the_wall_by_who_made_them(geom):
    """A team's coverage naming each pair's images paints the pairs wall a colour per rover and
    one across rovers, and tables every pair; unchanged pairs are not logged again."""
    from ground.scene import COVERAGE_COLORS, PAIR_ACROSS_COLOR, PAIR_ROVER_COLORS
    from schemas.messages import Coverage, PatchCoverage

    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.add_rover("r1")
    logger.add_rover("r2")
    pairs = {0: ["r1/n1-i0", "r1/n2-i0"], 1: ["r1/n1-i0", "r2/n7-i1"], 2: ["r2/n7-i0", "r2/n8-i0"]}
    entries = [PatchCoverage(patch=k, views=2, score=1.0, pair=pairs.get(k, []))
               for k in range(4)]
    cov = Coverage(sender="scheduler-r2", seq=5, t_s=10.0, plan_version=1, patches=entries,
                   model_value_pct=10.0, model_value_if_plan_completes_pct=20.0)
    logger.handle("r2", "coverage", cov)
    logger.handle("r1", "coverage", cov.model_copy(update={"sender": "scheduler-r1"}))
    walls = s.of("image", paths.WALL_PAIRS)
    assert len(walls) == 1  # the second report tells the same pairs
    img = np.asarray(walls[0].data["rgb"]).reshape(-1, 3)
    present = {tuple(int(x) for x in c) for c in np.unique(img, axis=0)}
    for color in (PAIR_ROVER_COLORS[0], PAIR_ROVER_COLORS[1], PAIR_ACROSS_COLOR,
                  COVERAGE_COLORS[0]):
        assert tuple(int(x) for x in color) in present
    doc = s.of("document", paths.PAIRS)[-1].data["markdown"]
    assert "| 1 | r1/n1-i0 | r2/n7-i1 |" in doc and "r1 + r2: 1" in doc


def test_the_storage_on_board_is_a_time_series_when_the_rover_reports_it(geom):
    """With a data budget each state carries stored_B: the plot gets it in megabytes; without
    one (no stored_B) nothing is logged there."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    for i, stored in enumerate([0.0, 2.5e6, 4.0e6, 1.0e6]):
        st = _state(1 + i, 100.0 * i, site="S01").model_copy(update={"stored_B": stored})
        logger.handle("r1", "state", st)
    got = [r.data["value"] for r in s.of("scalar", paths.storage("r1"))]
    assert got == pytest.approx([0.0, 2.5, 4.0, 1.0])
    plain = MemorySink()
    MissionLogger(plain, geom, log_scene=False).handle("r1", "state", _state(9, 0.0, site="S01"))
    assert plain.of("scalar", paths.storage("r1")) == []
    assert plain.of("scalar", paths.distance("r1"))  # the state was logged


def test_value_legend_names_the_schedulers_objective(geom):
    """The value plot's legend says OPTWIND until a coverage report says the scheduler flies
    the model objective; then it names the predicted model, once."""
    cov = [m for _, k, m in synthetic_mission(geom, n_visits=4, seed=5) if k == "coverage"]
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "coverage", cov[0])
    names = [r.data["name"] for r in s.of("series_style", paths.value("r1", "achieved"))]
    assert names == ["r1 OPTWIND value, achieved"]
    for i, msg in enumerate(cov[1:3]):
        logger.handle("r1", "coverage", msg.model_copy(update={"objective": "model",
                                                                "seq": msg.seq + 100 + i}))
    names = [r.data["name"] for r in s.of("series_style", paths.value("r1", "achieved"))]
    assert names == ["r1 OPTWIND value, achieved", "r1 predicted model, achieved"]
    (projected,) = [r.data["name"] for r in s.of("series_style", paths.value("r1", "projected"))
                    if "predicted" in r.data["name"]]
    assert projected == "r1 predicted model, if the plan completes"
