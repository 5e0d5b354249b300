"""Tests of the ground station and `skylight cmd` over loopback Zenoh (scouting off)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from helpers import with_timed_variant

from ground import paths
from ground.mission_logger import MissionLogger
from ground.readback import by_entity, read_rows
from ground.sink import MemorySink
from ground.synthetic import cylinder_geometry, synthetic_mission
from schemas.messages import Clock, Event, RoverState, decode
from services.onboard.bus import (
    CLOCK_KEY,
    BusSettings,
    RoverKeys,
    free_tcp_endpoint,
    in_order,
    publish_json,
)
from services.onboard.ground_station import GroundStation, read_message_log, send_command
from services.pipeline.plan_io import scene_geometry

REPO = Path(__file__).resolve().parents[3]
TINY = REPO / "scenarios" / "tiny.toml"


@pytest.fixture
def router():
    """A Zenoh router on a free loopback port: (endpoint, its session)."""
    ep = free_tcp_endpoint()
    with zenoh.open(BusSettings(mode="router", listen=(ep,)).to_config()) as session:
        yield ep, session


def _client(ep: str) -> zenoh.Session:
    return zenoh.open(BusSettings(mode="client", connect=(ep,)).to_config())


def _payload(msg) -> str:
    return msg.model_dump_json()


def _wait_subscribed(session, key: str, timeout_s: float = 5.0) -> None:
    pub = session.declare_publisher(key)
    t0 = time.monotonic()
    while not pub.matching_status.matching and time.monotonic() - t0 < timeout_s:
        time.sleep(0.02)
    assert pub.matching_status.matching, f"nobody subscribed to {key}"
    pub.undeclare()


def _publish_all(session, msgs) -> None:
    pubs = {}
    for rover, kind, msg in msgs:
        key = getattr(RoverKeys(rover), kind)
        if key not in pubs:
            pubs[key] = session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
        publish_json(pubs[key], _payload(msg))


def _wait(pred, timeout_s: float = 10.0) -> bool:
    t0 = time.monotonic()
    while not pred() and time.monotonic() - t0 < timeout_s:
        time.sleep(0.05)
    return pred()


def test_station_logs_two_rovers_and_a_late_joiners_plan(router):
    """Plan from plan/latest first, then live messages of two rovers; bad payloads counted."""
    ep, rsession = router
    geom = cylinder_geometry(n_around=8, n_down=2, n_sites=5, n_divisions=4)
    msgs = (synthetic_mission(geom, rover="r1", n_visits=6, reject_prob=0.6, faults=False,
                              seed=4)
            + synthetic_mission(geom, rover="r2", n_visits=4, faults=False, seed=5))
    current = msgs[0][2].model_copy(update={"version": 7, "seq": 10**6})
    queryable = rsession.declare_queryable(
        RoverKeys("r1").plan_latest, lambda q: q.reply(q.key_expr, current.model_dump_json()))
    sink = MemorySink()
    logger = MissionLogger(sink, geom)
    with _client(ep) as session:
        station = GroundStation(session, logger.handle, ["r1", "r2"])
        assert station.catch_up(timeout_s=1.0) == 1
        stop = threading.Event()
        worker = threading.Thread(target=station.run, args=(stop,), daemon=True)
        worker.start()
        for rover in ("r1", "r2"):
            _wait_subscribed(rsession, RoverKeys(rover).image)
        _publish_all(rsession, msgs)
        rsession.put(RoverKeys("r1").coverage, b'{"schema_version": 1, "sender": "x"}')
        assert _wait(lambda: station.handled + station.invalid >= len(msgs) + 2)
        stop.set()
        worker.join(5)
        station.close()
    queryable.undeclare()
    assert station.invalid == 1 and station.dropped == 0
    plans_r1 = sink.of("lines", paths.plan("r1"))
    assert plans_r1[0].plan_version == 7  # the late joiner's plan comes first
    assert len(plans_r1) == 1 + sum(1 for r, k, _ in msgs if r == "r1" and k == "plan")
    for rover in ("r1", "r2"):
        images = [m for r, k, m in msgs if r == rover and k == "image"]
        accepted = sum(1 for m in images if any(p.accepted for p in m.patches))
        assert len(sink.of("camera", paths.camera(rover))) == len(images)
        assert logger.images(rover) == (accepted, len(images) - accepted)


def test_every_subscription_is_up_once_the_recorders_probe_matches(router):
    """Once the last rover's event key matches (RecorderProcess's start-up probe), a clock put
    at once still arrives: no subscription is declared after the probed one."""
    ep, rsession = router
    for _ in range(5):  # declared after the probe, the clock missed about half of such puts
        with _client(ep) as session:
            station = GroundStation(session, lambda *_: None, ["r1", "r2"])
            probe = rsession.declare_publisher(RoverKeys("r2").event)
            assert _wait(lambda p=probe: p.matching_status.matching, timeout_s=10.0)
            probe.undeclare()
            rsession.put(RoverKeys("r1").clock, b"{}")
            assert _wait(lambda st=station: st.received == 1, timeout_s=5.0)
            station.close()


def test_a_stopped_station_still_takes_what_was_sent_before_the_stop(router):
    """Stopped, the station syncs before it drains: a message the router sent it before the
    scheduler's answer to the sync query is logged, however late its link delivers it (the
    queryable puts an image just before it answers, as a rover's last image precedes the
    stop)."""
    ep, rsession = router
    sent = []

    def answer(query) -> None:
        rsession.put(RoverKeys("r1").image, b"{}")  # counted (invalid), not lost
        sent.append(1)
        query.reply(query.key_expr, b"{}")

    queryable = rsession.declare_queryable(RoverKeys("r1").plan_latest, answer)
    with _client(ep) as session:
        station = GroundStation(session, lambda *_: None, ["r1"])
        _wait_subscribed(rsession, RoverKeys("r1").event)
        stop = threading.Event()
        stop.set()
        station.run(stop)
        station.close()
    queryable.undeclare()
    assert sent == [1]
    assert station.received == 1 and station.invalid == 1


def test_station_sees_the_scheduler_die_when_it_dies(router):
    """The scheduler's liveliness token going away reaches the logger as 'lost' at once."""
    ep, rsession = router
    geom = cylinder_geometry(n_around=8, n_down=2, n_sites=5, n_divisions=4)
    sink = MemorySink()
    logger = MissionLogger(sink, geom, log_scene=False)
    token = rsession.liveliness().declare_token(RoverKeys("r1").liveliness)
    with _client(ep) as session:
        station = GroundStation(session, logger.handle, ["r1"])
        stop = threading.Event()
        worker = threading.Thread(target=station.run, args=(stop,), daemon=True)
        worker.start()
        track = paths.track("r1", "scheduler")
        assert _wait(lambda: [r.data["state"] for r in sink.of("state", track)] == ["alive"])
        token.undeclare()
        assert _wait(lambda: [r.data["state"] for r in sink.of("state", track)]
                     == ["alive", "lost"])
        stop.set()
        worker.join(5)
        station.close()


def test_a_lockstep_rovers_reports_reach_the_logger_behind_their_steps_clock(router):
    """The ground hears the runner's clock and a rover's answers to it from two senders; each
    report must reach the logger after the clock of its step, as it was made. Before, every
    subscription's callback ran on a thread of its own and 1-2 % of the reports came first
    (up to 57 steps first in a lacus_mortis mission): false "stamps ahead of the mission
    clock" and "nothing heard" alerts. The runner waits for each answer, as in lockstep."""
    ep, rsession = router
    n_steps = 1500
    handled: list[tuple[str, float]] = []
    answered = threading.Event()
    with _client(ep) as rover, _client(ep) as ground:
        station = GroundStation(ground, lambda _r, kind, msg: handled.append((kind, msg.t_s)),
                                ["r1"])
        state_pub = rover.declare_publisher(RoverKeys("r1").state,
                                            congestion_control=zenoh.CongestionControl.BLOCK)

        def on_clock(sample) -> None:
            clock = decode("clock", sample.payload.to_bytes())
            state_pub.put(RoverState(sender="r1", seq=clock.step, t_s=clock.t_s, site="S0",
                                     mode="idle", battery_soc=0.9).model_dump_json())
            answered.set()

        rover_sub = rover.declare_subscriber(CLOCK_KEY, in_order(on_clock))
        _wait_subscribed(rsession, RoverKeys("r1").event)
        _wait_subscribed(rsession, RoverKeys("r1").state)
        stop = threading.Event()
        worker = threading.Thread(target=station.run, args=(stop,), daemon=True)
        worker.start()
        clock_pub = rsession.declare_publisher(CLOCK_KEY,
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        for step in range(n_steps):
            answered.clear()
            clock_pub.put(Clock(sender="mission", seq=step, t_s=10.0 * step, rate=0.0,
                                step=step).model_dump_json())
            assert answered.wait(5), f"the rover did not answer step {step}"
        assert _wait(lambda: sum(k == "state" for k, _ in handled) == n_steps)
        stop.set()
        worker.join(5)
        station.close()
        rover_sub.undeclare()
    # before its first clock the station cannot know the mission is in lockstep, so the first
    # step's report may come first (it is drawn at its own stamp, under no alert)
    clock_s: float | None = None
    early = []
    for kind, t_s in handled:
        if kind == "clock":
            clock_s = t_s
        elif clock_s is not None and t_s > clock_s:
            early.append(t_s)
    assert sum(k == "clock" for k, _ in handled) == n_steps
    assert early == [], f"{len(early)} of {n_steps} reports reached the logger before their clock"


def test_ground_cli_records_and_stops_cleanly_on_sigint(router, tmp_path, tiny_prepared):
    """`skylight ground --save` as a user runs it: records, writes the message log, exits 0."""
    ep, rsession = router
    geom = scene_geometry(tiny_prepared)
    msgs = synthetic_mission(geom, n_visits=5, faults=False, seed=6)
    rrd, log = tmp_path / "live.rrd", tmp_path / "messages.jsonl"
    env = {**os.environ, "RERUN": "on"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.commands.cli", "ground", str(TINY), "--rover", "r1",
         "--save", str(rrd), "--message-log", str(log), "--mode", "client", "--connect", ep,
         "--insecure"],
        cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    try:
        # publish once the station says it is watching (subscribed and caught up)
        for line in proc.stderr:
            if "watching" in line:
                break
        _wait_subscribed(rsession, RoverKeys("r1").image, timeout_s=30)
        _publish_all(rsession, msgs)
        assert _wait(lambda: log.exists() and len(log.read_text().splitlines()) == len(msgs),
                     timeout_s=20), "the ground station did not log every message"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    ents = by_entity(read_rows(rrd))
    images = sum(1 for _, k, _ in msgs if k == "image")
    poses = [r for r in ents[paths.camera("r1")] if "Transform3D:translation" in r.components]
    assert len(poses) == images > 0
    # order is kept per key (zenoh orders one publisher's samples), not across keys
    logged = list(read_message_log(log))
    for kind in {k for _, k, _ in msgs}:
        assert [m.seq for _, k, m in logged if k == kind] == [m.seq for _, k, m in msgs
                                                              if k == kind]


def _fake_scheduler(session, rover: str, verdict: str):
    """Answer every Command on rover's cmd key with an Event of kind ``verdict``."""
    keys = RoverKeys(rover)
    pub = session.declare_publisher(keys.event)

    def on_cmd(sample):
        cmd = decode("cmd", sample.payload.to_bytes())
        refs = {"action": cmd.action, "seq": cmd.seq, "sender": cmd.sender}
        if verdict == "rejected":
            refs = {"key": keys.cmd, "seq": cmd.seq, "reason": "sender not the ground id"}
        pub.put(Event(sender=f"scheduler-{rover}", seq=1, kind=verdict,
                      text=f"{cmd.action} from {cmd.sender}", refs=refs).model_dump_json())
    return session.declare_subscriber(keys.cmd, on_cmd), pub


@pytest.mark.parametrize("verdict", ["command", "rejected"])
def test_send_command_waits_for_the_schedulers_answer(router, verdict):
    """An obeyed command is acknowledged, a refused one reported as refused."""
    ep, rsession = router
    sub, pub = _fake_scheduler(rsession, "r1", verdict)
    out = send_command(BusSettings(mode="client", connect=(ep,)), "r1", "pause",
                       ground_id="ground", timeout_s=5)
    assert (out.acknowledged, out.refused) == (verdict == "command", verdict == "rejected")
    assert out.by == "scheduler-r1"


@with_timed_variant
def test_send_command_times_out_without_a_scheduler(router, speed_target, timing):
    """Nobody listening: no acknowledgment, and the outcome says nobody subscribes (and it gave
    up near its 1 s timeout: asserted under -m timed)."""
    ep, _ = router
    t0 = time.monotonic()
    out = send_command(BusSettings(mode="client", connect=(ep,)), "r9", "replan",
                       ground_id="ground", timeout_s=1.0)
    assert not out.acknowledged and not out.refused
    assert "nobody subscribes" in out.text and out.by == ""
    waited_s = time.monotonic() - t0
    speed_target(waited_s < 6.0, f"gave up after {waited_s:.2f} s, timeout 1 s")


def test_cmd_cli_exit_codes(router):
    """`skylight cmd` exits 0 when acknowledged and 2 with a clear message on a timeout."""
    ep, rsession = router
    sub, pub = _fake_scheduler(rsession, "r1", "command")
    base = [sys.executable, "-m", "services.commands.cli", "cmd", "--mode", "client", "--connect", ep,
            "--insecure"]
    ok = subprocess.run([*base, "resume", "--rover", "r1"], cwd=REPO, capture_output=True,
                        text=True, timeout=30)
    assert ok.returncode == 0, ok.stderr
    assert "acknowledged by scheduler-r1" in ok.stdout
    late = subprocess.run([*base, "pause", "--rover", "r2", "--timeout", "1"], cwd=REPO,
                          capture_output=True, text=True, timeout=30)
    assert late.returncode == 2
    assert "no answer to pause from rover r2" in late.stderr
    tuned = subprocess.run([*base, "tune_match", "--match-shift", "0.46", "--rover", "r1"],
                           cwd=REPO, capture_output=True, text=True, timeout=30)
    assert tuned.returncode == 0, tuned.stderr
    assert "tune_match acknowledged" in tuned.stdout
    for argv, says in ((["tune_match"], "tune_match needs --match-shift"),
                       (["replan", "--match-shift", "1"], "replan takes no --match-shift"),
                       (["tune_match", "--match-shift", "9"], "match_shift"),
                       (["tune_match", "--match-shift", "0.1", "--match-view-angle-scale",
                         "0"], "match_view_angle_scale_deg"),
                       (["pause", "--match-view-angle-scale", "30"], "pause takes no")):
        bad = subprocess.run([*base, *argv, "--timeout", "1"], cwd=REPO, capture_output=True,
                             text=True, timeout=30)
        assert bad.returncode == 2 and says in bad.stderr and "Traceback" not in bad.stderr


def test_recorder_process_starts_subscribed_and_finalises_the_rrd(router, tmp_path,
                                                                   tiny_prepared):
    """RecorderProcess: start() returns once subscribed; stop() exits 0 with a valid .rrd."""
    from services.onboard.ground_station import RecorderProcess

    ep, rsession = router
    geom = scene_geometry(tiny_prepared)
    msgs = synthetic_mission(geom, n_visits=3, reject_prob=0.0, faults=False, seed=9)
    rrd = tmp_path / "m.rrd"
    rec = RecorderProcess(TINY, "r1", rrd, ep, message_log=tmp_path / "m.jsonl",
                          bus_args=("--insecure",))
    rec.start(rsession, timeout_s=60)
    _publish_all(rsession, msgs)
    assert _wait(lambda: len((tmp_path / "m.jsonl").read_text().splitlines()) == len(msgs),
                 timeout_s=30.0)  # a loaded host: the recorder writes behind the publisher
    assert rec.stop() == 0
    images = sum(1 for _, k, _ in msgs if k == "image")
    ents = by_entity(read_rows(rrd))
    poses = [r for r in ents[paths.camera("r1")] if "Transform3D:translation" in r.components]
    assert len(poses) == images


def test_ground_cli_refuses_a_bad_fault_script(tmp_path, capsys):
    """A fault script that does not parse is a one-line error naming it, exit code 2."""
    from services.commands.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[[fault]]\nkind = 'nonsense'\n")
    code = main(["ground", str(TINY), "--save", str(tmp_path / "x.rrd"), "--faults", str(bad),
                 "--duration", "0.1", "--insecure"])
    err = capsys.readouterr().err
    assert code == 2 and "bad.toml" in err and "Traceback" not in err
