"""The scheduler as a user runs it: a subprocess over loopback Zenoh (scouting off, free ports),
stopped with SIGINT, killed with SIGKILL and recovered, fed garbage, flooded."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import with_timed_variant

from planner.synthetic import random_instance
from schemas import messages as m
from services.onboard.bus import (
    BusSettings,
    Outbox,
    RoverKeys,
    free_tcp_endpoint,
    publish_json,
    query_json,
)

ROOT = Path(__file__).resolve().parents[3]
SEED = 1
KEYS = RoverKeys("r1")


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                     else "")
    return env


class Scheduler:
    """``skylight scheduler`` in a subprocess, connecting to the test's listening peer."""

    def __init__(self, journal: Path, endpoint: str, log: Path, *extra: str):
        self.argv = [sys.executable, "-m", "services.commands.cli", "scheduler", "--synthetic",
                     str(SEED), "--journal", str(journal), "--connect", endpoint,
                     "--listen", "tcp/127.0.0.1:0", "--reoptimise-time", "0.5", "--insecure",
                     *extra]
        self.log = log
        self.p: subprocess.Popen | None = None

    def start(self) -> float:
        with open(self.log, "ab") as out:
            self.p = subprocess.Popen(self.argv, stdout=out, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, env=_env(), cwd=ROOT)
        return time.monotonic()

    def signal(self, sig) -> int:
        self.p.send_signal(sig)
        return self.p.wait(30)

    def tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


class Bus:
    """The test's own Zenoh peer (listening), with subscriptions to everything published."""

    def __init__(self):
        import zenoh

        self.endpoint = free_tcp_endpoint()
        self.session = zenoh.open(BusSettings(listen=(self.endpoint,)).to_config())
        self.got: dict[str, list[bytes]] = {k: [] for k in ("plan", "event", "ack", "coverage")}
        self.lock = threading.Lock()
        self.subs = [self.session.declare_subscriber(getattr(KEYS, k), self._cb(k))
                     for k in self.got]
        self.rover = Outbox(self.session, "r1")

    def _cb(self, k):
        def cb(sample):
            with self.lock:
                self.got[k].append(sample.payload.to_bytes())
        return cb

    def take(self, k) -> list:
        with self.lock:
            return [json.loads(x) for x in self.got[k]]

    def latest_plan(self, timeout_s=0.3):
        got = query_json(self.session, KEYS.plan_latest, timeout_s)
        return json.loads(got[0]) if got else None

    def status(self):
        got = query_json(self.session, KEYS.status, 1.0)
        return json.loads(got[0]) if got else None

    def close(self):
        self.session.close()


def wait_for(fn, timeout_s, what, proc=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = fn()
        if v:
            return v
        if proc is not None and proc.p.poll() is not None:
            pytest.fail(f"scheduler exited ({proc.p.returncode}) while waiting for {what}:\n"
                        + proc.tail())
        time.sleep(0.02)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}"
                + (":\n" + proc.tail() if proc else ""))


@pytest.fixture
def bus():
    b = Bus()
    yield b
    b.close()


@pytest.fixture
def inst():
    return random_instance(SEED)


def _report(inst, node, t_s, image_id, *, reject_first=False):
    sl = inst.views_of(node)
    patches = []
    for i, (k, r) in enumerate(zip(inst.view_patch[sl], inst.view_ratings_deg[sl], strict=True)):
        ok = not (reject_first and i == 0)
        patches.append(m.PatchResult(patch=int(k), accepted=ok, reason=None if ok else "blur",
                                     ratings_deg=dict(zip(inst.rating_names, map(float, r),
                                                          strict=True))))
    return dict(image_id=image_id, t_s=t_s, site=inst.site_names[int(inst.node_site[node])],
                pan_deg=0.0, tilt_deg=-5.0, patches=patches)


def _node_of(inst, visit):
    return inst.node_index(visit["division"], inst.site_names.index(visit["site"]))


def _acked(bus) -> set[int]:
    return {s for a in bus.take("ack") for s in a["seqs"].get("r1", [])}


def test_sigint_exits_cleanly(bus, tmp_path):
    """Started, it serves a plan, status and liveliness; SIGINT stops it with exit code 0."""
    s = Scheduler(tmp_path / "j.sqlite", bus.endpoint, tmp_path / "log")
    s.start()
    plan = wait_for(bus.latest_plan, 30, "the first plan", s)
    assert plan["version"] >= 1 and plan["visits"]
    st = wait_for(bus.status, 10, "status", s)
    assert st["rover"] == "r1" and st["health"] in ("ok", "starting")
    alive = list(bus.session.liveliness().get(KEYS.liveliness, timeout=2.0))
    assert [str(r.ok.key_expr) for r in alive] == [KEYS.liveliness]
    assert s.signal(signal.SIGINT) == 0, s.tail()
    assert "Traceback" not in s.tail()


@with_timed_variant
def test_sigkill_recovery(bus, tmp_path, inst, speed_target, timing):
    """After SIGKILL a restarted scheduler serves a plan (within 2 s of being up: asserted under
    -m timed), publishes the same coverage, loses no journal row, and still treats re-sent
    reports as duplicates."""
    journal = tmp_path / "j.sqlite"
    s = Scheduler(journal, bus.endpoint, tmp_path / "log")
    s.start()
    plan = wait_for(bus.latest_plan, 30, "the first plan", s)
    visits = plan["visits"][:3]
    sent = []
    for i, v in enumerate(visits):
        msg = bus.rover.put(KEYS.image, m.ImageReport,
                            **_report(inst, _node_of(inst, v), v["start_s"], f"img-{i}",
                                      reject_first=(i == 1)))
        sent.append(msg)
    wait_for(lambda: {x.seq for x in sent} <= _acked(bus), 20, "acks of every report", s)
    n_accepted = sum(r.accepted for x in sent for r in x.patches)
    # acknowledged means journaled, not yet applied: wait for a coverage that counts every
    # accepted view of the reports, not for a sleep to pass
    wait_for(lambda: bus.take("coverage") and sum(
        p["views"] for p in bus.take("coverage")[-1]["patches"]) == n_accepted > 0,
             20, "coverage of every accepted view", s)
    time.sleep(0.3)  # let any in-flight re-plan finish publishing
    before_cov = bus.take("coverage")[-1]
    rows_before = sqlite3.connect(journal).execute("SELECT COUNT(*) FROM messages").fetchone()[0]
    assert s.signal(signal.SIGKILL) == -signal.SIGKILL
    with bus.lock:
        for k in bus.got:
            bus.got[k].clear()
    t0 = s.start()
    wait_for(bus.latest_plan, 30, "the recovered plan", s)
    t_plan = time.monotonic() - t0
    cov = wait_for(lambda: bus.take("coverage"), 10, "coverage after restart", s)[0]
    assert cov["patches"] == before_cov["patches"]
    assert cov["model_value_pct"] == before_cov["model_value_pct"]
    rows_after = sqlite3.connect(journal).execute("SELECT COUNT(*) FROM messages").fetchone()[0]
    assert rows_after == rows_before == len(sent)
    # a re-send of an acknowledged report is a duplicate, applied once
    bus.rover.publish(KEYS.image, sent[0])
    wait_for(lambda: sent[0].seq in _acked(bus), 10, "ack of the re-sent report", s)
    st = wait_for(bus.status, 10, "status", s)
    assert st["counters"]["duplicates"] == 1 and st["counters"]["accepted"] == len(sent)
    assert s.signal(signal.SIGINT) == 0
    print(f"\nrecovery: first plan served {t_plan:.2f} s after the restart began")
    # from process start (Python, imports, Zenoh and all): the 2 s target
    speed_target(t_plan < 2.0, f"recovery took {t_plan:.2f} s, target 2 s")


def test_malformed_payloads_answered_with_events(bus, tmp_path):
    """Garbage never stops the scheduler: each is journaled, counted, and answered by an Event
    naming the field and the reason."""
    journal = tmp_path / "j.sqlite"
    s = Scheduler(journal, bus.endpoint, tmp_path / "log", "--max-payload", "100000")
    s.start()
    wait_for(bus.latest_plan, 30, "the first plan", s)
    good = json.loads(m.encode(m.RoverState(sender="r1", seq=1, t_s=0.0, site="S0",
                                            mode="idle", battery_soc=1.0)))
    bad = [
        (KEYS.state, b"\x00not json", "<payload>"),
        (KEYS.state, json.dumps({**good, "schema_version": 99}).encode(), "schema_version"),
        (KEYS.state, json.dumps({**good, "battery_soc": "lots"}).encode(), "battery_soc"),
        (KEYS.image, b'{"schema_version": 1, "x": "' + b"a" * 200_000 + b'"}', "<payload>"),
        (KEYS.cmd, m.encode(m.Command(sender="r1", seq=5, action="pause")), "sender"),
    ]
    for key, payload, _ in bad:
        publish_json(bus.session, payload, key)  # BLOCK: a loaded host must not drop it
    events = wait_for(lambda: [e for e in bus.take("event") if e["kind"] == "rejected"]
                      if len([e for e in bus.take("event") if e["kind"] == "rejected"]) >= 5
                      else None, 20, "five rejection events", s)
    assert sorted(e["refs"]["field"] for e in events) == sorted(f for _, _, f in bad)
    assert all(e["refs"]["reason"] for e in events)
    st = wait_for(bus.status, 10, "status", s)
    assert st["counters"]["rejected"] == 5
    db = sqlite3.connect(journal)
    assert db.execute("SELECT COUNT(*) FROM messages WHERE status='rejected'").fetchone()[0] == 5
    assert s.signal(signal.SIGINT) == 0


@with_timed_variant
def test_flood_of_image_reports(bus, tmp_path, inst, speed_target, timing):
    """1,000 image reports sent as fast as possible are all journaled and acknowledged, none
    dropped (faster than 1,000 per second: asserted under -m timed)."""
    journal = tmp_path / "j.sqlite"
    s = Scheduler(journal, bus.endpoint, tmp_path / "log")
    s.start()
    wait_for(bus.latest_plan, 30, "the first plan", s)
    n = 1000
    fields = [_report(inst, i % inst.n_nodes,
                      float(inst.node_open_s[i % inst.n_nodes]), f"flood-{i}")
              for i in range(n)]
    msgs = [bus.rover.make(m.ImageReport, **f) for f in fields]
    payloads = [m.encode(x) for x in msgs]  # made beforehand: the rover's cost is not measured
    seqs = {x.seq for x in msgs}
    t0 = time.monotonic()
    for p in payloads:
        publish_json(bus.session, p, key=KEYS.image)  # congestion control BLOCK: none dropped
    wait_for(lambda: seqs <= _acked(bus), 60, "acks of all 1000 reports", s)
    elapsed = time.monotonic() - t0
    st = wait_for(bus.status, 10, "status", s)
    rows = sqlite3.connect(journal).execute(
        "SELECT COUNT(*) FROM messages WHERE kind='image'").fetchone()[0]
    assert rows == n
    assert st["counters"]["dropped"] == 0
    assert st["counters"]["accepted"] == n
    assert s.signal(signal.SIGINT) == 0
    print(f"\nflood: {n} reports journaled and acknowledged in {elapsed:.2f} s "
          f"({n / elapsed:.0f}/s)")
    speed_target(n / elapsed > 1000, f"{n / elapsed:.0f} reports/s, target 1000/s")


def _plan_events(bus):
    return [e for e in bus.take("event") if e["kind"] == "replan"]


def test_clock_division_boundary_and_ground_commands(bus, tmp_path):
    """The simulated clock crossing a division boundary re-plans; the ground's pause holds
    plans back, resume and replan bring them, and status says paused meanwhile."""
    s = Scheduler(tmp_path / "j.sqlite", bus.endpoint, tmp_path / "log", "--clock", "sim")
    s.start()
    wait_for(bus.latest_plan, 30, "the first plan", s)
    clock = Outbox(bus.session, "mission")
    ground = Outbox(bus.session, "ground")
    inst = random_instance(SEED)
    clock.put(KEYS.clock, m.Clock, t_s=inst.division_length_s + 5.0, rate=0.0)
    wait_for(lambda: any("division 1 begins" in e["refs"]["reason"] for e in _plan_events(bus)),
             20, "the division-boundary re-plan", s)
    ground.put(KEYS.cmd, m.Command, action="pause")
    wait_for(lambda: (bus.status() or {}).get("health") == "paused", 10, "paused status", s)
    n = len(_plan_events(bus))
    clock.put(KEYS.clock, m.Clock, t_s=2 * inst.division_length_s + 5.0, rate=0.0)
    time.sleep(0.5)
    assert len(_plan_events(bus)) == n  # paused: no new plan
    ground.put(KEYS.cmd, m.Command, action="resume")
    wait_for(lambda: len(_plan_events(bus)) > n, 10, "a plan after resume", s)
    ground.put(KEYS.cmd, m.Command, action="replan")
    wait_for(lambda: any("commanded" in e["refs"]["reason"] for e in _plan_events(bus)),
             10, "the commanded re-plan", s)
    assert [e for e in bus.take("event") if e["kind"] == "command"]
    assert s.signal(signal.SIGINT) == 0


def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "services.commands.cli", "scheduler", *args,
                           "--insecure"],
                          capture_output=True, text=True, env=_env(), cwd=ROOT, timeout=timeout)


def test_journal_of_another_scenario_refused_at_start(tmp_path):
    """Started on a journal made for another instance, the scheduler exits 2 with a message
    naming both, and no traceback."""
    from services.onboard.journal import Journal

    journal = tmp_path / "j.sqlite"
    Journal(journal, scenario="lacus_mortis", instance_hash="abc").close()
    r = _cli("--synthetic", "1", "--journal", str(journal), "--listen", free_tcp_endpoint())
    assert r.returncode == 2
    assert "belongs to scenario 'lacus_mortis'" in r.stderr and "random-1" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(("args", "words"), [
    (["--journal", "j.sqlite"], "exactly one of"),
    (["--synthetic", "1", "--instance", "x.npz", "--journal", "j.sqlite"], "exactly one of"),
    (["--synthetic", "1", "--journal", "j.sqlite", "--rover", "a/b"], "rover id"),
    (["--synthetic", "1", "--journal", "j.sqlite", "--max-clock-skew", "0"],
     "--max-clock-skew: expected a number > 0"),
])
def test_bad_arguments_are_clear_errors(tmp_path, args, words):
    """Bad command lines exit 2 with a one-line reason."""
    r = _cli(*[str(tmp_path / a) if a.endswith((".sqlite", ".npz")) else a for a in args])
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr


def test_queue_overflow_drops_unacknowledged_and_resends_recover(bus, tmp_path, inst):
    """With a tiny input queue a burst overflows: what was dropped is not acknowledged, and
    re-sending exactly the unacknowledged reports gets every one journaled once."""
    journal = tmp_path / "j.sqlite"
    s = Scheduler(journal, bus.endpoint, tmp_path / "log", "--queue-size", "16")
    s.start()
    wait_for(bus.latest_plan, 30, "the first plan", s)
    msgs = [bus.rover.make(m.ImageReport, **_report(inst, i % inst.n_nodes,
                                                    float(inst.node_open_s[i % inst.n_nodes]),
                                                    f"burst-{i}")) for i in range(300)]
    payloads = {x.seq: m.encode(x) for x in msgs}
    for p in payloads.values():
        publish_json(bus.session, p, key=KEYS.image)
    for _round in range(300):  # the rover's store-and-forward, by hand, a few at a time
        time.sleep(0.05)
        missing = set(payloads) - _acked(bus)
        if not missing:
            break
        for seq in sorted(missing)[:8]:
            publish_json(bus.session, payloads[seq], key=KEYS.image)
    assert set(payloads) <= _acked(bus)
    st = wait_for(bus.status, 10, "status", s)
    db = sqlite3.connect(journal)
    accepted = db.execute("SELECT COUNT(*) FROM messages WHERE kind='image' AND "
                          "status='accepted'").fetchone()[0]
    assert accepted == len(payloads) == st["counters"]["accepted"]
    assert s.signal(signal.SIGINT) == 0
    print(f"\noverflow: {st['counters']['dropped']} dropped at the queue, all re-sent and "
          f"journaled once ({st['counters']['duplicates']} duplicates)")


class _FakeSession:
    """Just enough of a ``zenoh.Session`` for the service in-process: every put, timed."""

    def __init__(self):
        self.lock = threading.Lock()
        self.puts: list[tuple[float, str, bytes]] = []

    def put(self, key, payload, **_kw):
        with self.lock:
            self.puts.append((time.monotonic(), str(key), bytes(payload)))

    def declare_publisher(self, key, **_kw):
        session = self

        class _Pub:
            def put(self, payload, **_kw):
                session.put(key, payload.encode() if isinstance(payload, str) else payload)
        return _Pub()

    def acks(self) -> list[tuple[float, set[int]]]:
        with self.lock:
            return [(t, set(json.loads(p)["seqs"].get("r1", []))) for t, k, p in self.puts
                    if k == KEYS.ack]


class _NoReoptimiser:
    def __init__(self, _instance, _objective=None):
        pass

    def request(self, _job):
        pass

    def results(self):
        return []

    def close(self):
        pass


def test_ack_is_not_held_up_by_a_repair(tmp_path, monkeypatch, inst):
    """A report is acknowledged while a repair runs (the first plan, then one its own rejected
    image caused), not after it: Ack means journaled, not applied. Each repair is held at a
    gate until the test has seen the Ack, so the check is about order, not wall time; the
    measured delays (a few ms, against the rover's 0.25 s re-send time) are printed with ``-s``."""
    from services.onboard import scheduler as sched
    from services.onboard.journal import Journal
    from services.onboard.scheduler_state import CoreSettings, SchedulerCore

    monkeypatch.setattr(sched, "_Reoptimiser", _NoReoptimiser)
    settings = sched.SchedulerSettings(journal=tmp_path / "j.sqlite", synthetic_seed=SEED)
    journal = Journal(settings.journal, scenario=inst.name, instance_hash="h")
    clock = sched.SimClock()
    core = SchedulerCore(inst, journal, CoreSettings(), clock.now_s, observe_t=clock.observe)
    core.recover()
    real_replan = core.replan
    started = threading.Semaphore(0)  # one release per repair that has begun
    gate = threading.Semaphore(0)  # one release per repair the test lets finish
    in_repair = threading.Event()

    def gated_replan(*a, **kw):
        in_repair.set()
        started.release()
        gate.acquire(timeout=60)  # held until the test has seen the Ack (or gives up)
        in_repair.clear()
        return real_replan(*a, **kw)
    monkeypatch.setattr(core, "replan", gated_replan)
    session = _FakeSession()
    svc = sched._Service(settings, session, core, lambda _m: None)
    svc.core_clock = clock
    svc.s = settings
    stop = threading.Event()
    runner = threading.Thread(target=svc.run, args=(stop,))
    rover = Outbox(session, "r1")
    seq = iter(range(1, 1000))

    def send(model, **fields) -> tuple[int, float]:
        msg = rover.make(model, **fields)
        msg = msg.model_copy(update={"seq": next(seq)})
        svc.inbox.put((KEYS.image if model is m.ImageReport else KEYS.state, m.encode(msg)))
        return msg.seq, time.monotonic()

    def ack_while_repairing(s: int, t0: float) -> float:
        """The Ack's delay; it must come while the gated repair is still running."""
        deadline = t0 + 30.0  # liveness only: on a sane machine it takes milliseconds
        while time.monotonic() < deadline:
            got = [t for t, seqs in session.acks() if s in seqs]
            if got:
                assert in_repair.is_set(), "the Ack came only after the repair"
                return got[0] - t0
            time.sleep(0.005)
        pytest.fail(f"no Ack of report {s} while a repair was running")

    state = dict(t_s=0.0, site=inst.site_names[inst.start_site], mode="idle",
                 battery_soc=0.9, odometer_m=0.0)
    try:
        runner.start()
        assert started.acquire(timeout=30), "the first plan's repair did not begin"
        delays = [ack_while_repairing(*send(m.RoverState, **state))]
        gate.release()
        while core.current is None:
            time.sleep(0.02)
        node = core.current.plan.visits[0].node
        send(m.ImageReport, **_report(inst, node, 1.0, "img-1", reject_first=True))
        assert started.acquire(timeout=30), "the rejected image's repair did not begin"
        delays.append(ack_while_repairing(*send(m.RoverState, **{**state, "t_s": 2.0})))
    finally:
        for _ in range(100):
            gate.release()  # let every held (or later) repair finish so the service can stop
        stop.set()
        runner.join(10)
        journal.close()
    print(f"ack delays while a repair runs: {[round(d, 4) for d in delays]} s")


def _rss_kib(pid: int) -> tuple[int, int]:
    """(VmRSS, VmHWM) of a process, KiB (Linux /proc)."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text()
                  .splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]), int(fields["VmHWM"].split()[0])


def test_a_flood_of_oversize_messages_leaves_the_schedulers_memory_flat(tmp_path):
    """30 messages of 30 MB on the scheduler's inputs: Zenoh drops each as its fragments pass
    the link's limit (services.onboard.bus.DEFAULT_MAX_MESSAGE_BYTES), so the scheduler's peak
    memory grows by far less than one of them, and it goes on answering."""
    bus = Bus()
    sched = Scheduler(tmp_path / "j.sqlite", bus.endpoint, tmp_path / "s.log")
    sched.start()
    try:
        wait_for(bus.latest_plan, 120, "a first plan", sched)
        time.sleep(2.0)  # let start-up allocations settle
        _, peak_before = _rss_kib(sched.p.pid)
        blob = b"x" * 30_000_000
        for key in (KEYS.state, KEYS.image, KEYS.cmd) * 10:
            bus.session.put(key, blob)
        time.sleep(5.0)
        rss_after, peak_after = _rss_kib(sched.p.pid)
        print(f"scheduler peak RSS {peak_before / 1024:.0f} -> {peak_after / 1024:.0f} MiB "
              f"(RSS now {rss_after / 1024:.0f} MiB) after 30 x 30 MB")
        assert sched.p.poll() is None, sched.tail()
        assert peak_after - peak_before < 15 * 1024, (peak_before, peak_after)  # < half of one
        assert wait_for(bus.status, 30, "its status after the flood", sched)
    finally:
        sched.signal(signal.SIGINT)
        bus.close()
