"""Hostile clients and unlucky operators: poison messages, forged senders, journal faults,
authenticated Zenoh with access rules. Each attack is refused and the service keeps running."""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import scheduler_core

from planner.synthetic import random_instance
from schemas import messages as m
from services.onboard.bus import BusSettings, RoverKeys, TlsFiles, free_tcp_endpoint, query_json
from services.onboard.certs import make_certs
from services.onboard.clock import SimClock, clock_refusal
from services.onboard.journal import (
    Journal,
    JournalError,
    JournalMismatch,
    JournalWriteError,
    MessageRow,
)
from services.onboard.scheduler_state import SchedulerCore

ROOT = Path(__file__).resolve().parents[3]
R = "skylight/r1/"
DEEP = b'{"schema_version": 1, "x": ' + b"[" * 200_000 + b"]" * 200_000 + b"}"
NOW_US = m.wall_us()


def _put(bus, key, payload):
    """Publish with congestion control BLOCK: the default DROP can lose a 400 KB payload on a
    loaded host, and the test would then wait for a rejection that never comes."""
    import zenoh

    bus.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


@pytest.fixture
def inst():
    return random_instance(1, n_sites=6, n_divisions=4, n_patches=16)


def _core(inst, path):
    return scheduler_core(inst, path, rover="r1")


@pytest.fixture
def core(inst, tmp_path):
    c = _core(inst, tmp_path / "j.sqlite")
    assert c.replan("start") is not None
    yield c
    c.journal.close()


def _state(seq, t_s=1.0, **kw):
    fields = dict(schema_version=1, sender="r1", seq=seq, stamp_utc="2027-01-01T00:00:00Z",
                  t_s=t_s, site="S0", mode="idle", battery_soc=0.9)
    fields.update(kw)
    return json.dumps(fields).encode()


def _image(inst, seq, rating=10.0, image_id=None):
    node = 0
    sl = inst.views_of(node)
    patches = [{"patch": int(k), "accepted": True, "reason": None,
                "ratings_deg": {n: rating for n in inst.rating_names}}
               for k in inst.view_patch[sl]]
    return json.dumps({"schema_version": 1, "sender": "r1", "seq": seq,
                       "stamp_utc": "2027-01-01T00:00:00Z", "image_id": image_id or f"i{seq}",
                       "t_s": float(inst.node_open_s[node]),
                       "site": inst.site_names[int(inst.node_site[node])], "pan_deg": 0.0,
                       "tilt_deg": -10.0, "patches": patches}).encode()


def _cmd(seq, action="pause"):
    return json.dumps({"schema_version": 1, "sender": "ground", "seq": seq,
                       "stamp_utc": "2027-01-01T00:00:00Z", "action": action}).encode()


# ----- poison messages ----------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["state", "image", "cmd", "clock", "ack", "plan", "event",
                                  "coverage", "status"])
def test_deep_nesting_refused_before_parsing(kind):
    """JSON nested 200,000 deep is refused by decode with a MessageError, not a RecursionError."""
    with pytest.raises(m.MessageError, match="nested deeper"):
        m.decode(kind, DEEP)
    assert m.header_of(DEEP) == (None, None)


def test_depth_check_ignores_brackets_in_strings():
    """Brackets inside strings do not count as nesting; real nesting at the limit passes."""
    assert not m.json_depth_exceeds(json.dumps({"t": "[" * 1000}).encode())
    ok = b"[" * m.MAX_JSON_DEPTH + b"]" * m.MAX_JSON_DEPTH
    assert not m.json_depth_exceeds(ok)
    assert m.json_depth_exceeds(b"[" + ok + b"]")


@pytest.mark.parametrize(("payload", "field"), [
    (_state(2**64), "seq"),
    (_state(2**63 - 1), "seq"),
    (_state(NOW_US + 2 * m.SEQ_AHEAD_US), "seq"),
    (_state(5, t_s=1e308), "t_s"),
    (_state(5, heading_deg=1e9), "heading_deg"),
    (_state(5, odometer_m=1e300), "odometer_m"),
    (_state(5, site="x" * 10_000), "site"),
    (_state(5, plan_version=2**62), "plan_version"),
    (DEEP, "<payload>"),
])
def test_poison_state_refused_and_service_goes_on(core, payload, field):
    """Out-of-range state fields are rejected with the field named; the journal and the next
    message are unaffected."""
    out = core.ingest([(R + "state", payload)])
    ev = [e for e in out.events if e["kind"] == "rejected"]
    assert ev and ev[0]["refs"]["field"] == field, out.events
    out = core.ingest([(R + "state", _state(7))])
    assert core.counters["accepted"] == 1 and out.ack_seqs == {"r1": [7]}


def test_rating_of_3e9_degrees_refused_up_front(core, inst):
    """The image that used to be acked and then brick recovery is refused at once."""
    out = core.ingest([(R + "image", _image(inst, 9, rating=3e9))])
    assert out.events[0]["kind"] == "rejected"
    assert "ratings_deg" in out.events[0]["refs"]["field"]
    assert core.counters["accepted"] == 0
    assert core.replan("after") is not None  # planning goes on


def test_seq_poisoning_command_refused(core):
    """One forged command with seq 2^63-1 (or a day ahead) is refused; real commands still count."""
    for bad in (2**63 - 1, NOW_US + 2 * m.SEQ_AHEAD_US):
        out = core.ingest([(R + "cmd", _cmd(bad))])
        assert out.events[0]["refs"]["field"] == "seq"
    out = core.ingest([(R + "cmd", _cmd(m.wall_us()))])
    assert core.paused and any(e["kind"] == "command" for e in out.events)


@pytest.mark.parametrize("kind", ["image", "cmd"])
def test_deep_nesting_on_every_input_rejected(core, inst, kind):
    """A 200,000-deep payload on image or cmd is journaled as rejected, not a crash."""
    out = core.ingest([(R + kind, DEEP)])
    assert out.events[0]["refs"]["field"] == "<payload>"
    assert core.journal.counts()["rejected"] == 1


def _poison_rows(journal_path: Path, inst) -> None:
    """Rows an older, looser scheduler accepted: a 3e9-degree image and a seq-poisoned cmd."""
    db = sqlite3.connect(journal_path)
    now = "2027-01-01T00:00:00+00:00"
    for key, kind, seq, payload in [(R + "image", "image", 11, _image(inst, 11, rating=3e9)),
                                    (R + "cmd", "cmd", 2**63 - 1, _cmd(2**63 - 1))]:
        db.execute("INSERT INTO messages (received_utc, key, kind, sender, seq, status, t_s, "
                   "size_bytes, payload) VALUES (?, ?, ?, ?, ?, 'accepted', 0.0, ?, ?)",
                   (now, key, kind, "r1" if kind == "image" else "ground", seq, len(payload),
                    payload))
    db.commit()
    db.close()


def test_journal_holding_poison_rows_is_quarantined_on_recovery(inst, tmp_path):
    """A journal that already holds the poison image and a seq-poisoned command recovers: both
    rows are quarantined with an event, the good rows are replayed, real commands count."""
    path = tmp_path / "j.sqlite"
    c = _core(inst, path)
    c.replan("start")
    c.ingest([(R + "image", _image(inst, 5, image_id="good"))])
    c.journal.close()
    _poison_rows(path, inst)
    for _ in range(2):  # and the next restart is clean too
        c = _core(inst, path)
        assert len(c.views_patch) == len(inst.view_patch[inst.views_of(0)])  # the good image
        c.replan("restart")
        c.mission_state()
        c.journal.close()
    c = _core(inst, path)
    assert c.recovery_events == []  # quarantined once, for good
    assert c.journal.counts()["accepted"] == 1
    reasons = [r.reason for r in c.journal.messages("rejected")]
    assert len(reasons) == 2 and all(r.startswith("quarantined at recovery") for r in reasons)
    out = c.ingest([(R + "cmd", _cmd(m.wall_us()))])
    assert c.paused and any(e["kind"] == "command" for e in out.events)
    c.journal.close()


def test_quarantine_event_names_the_row(inst, tmp_path):
    """The first recovery after poisoning reports each quarantined row with its field."""
    path = tmp_path / "j.sqlite"
    _core(inst, path).journal.close()
    _poison_rows(path, inst)
    c = _core(inst, path)
    fields = sorted(e["refs"]["field"] for e in c.recovery_events)
    assert fields[0] == "patches.0.ratings_deg.incidence_deg" or "ratings_deg" in fields[0]
    assert "seq" in fields
    c.journal.close()


@pytest.mark.parametrize(("payload", "field"), [
    (m.Clock(sender="mission", seq=1, t_s=1.0, rate=1.0).model_dump_json().replace(
        '"rate":1.0', '"rate":1e308').encode(), "rate"),
    (DEEP, "<payload>"),
])
def test_poison_clock_refused(payload, field):
    """A clock rate of 1e308 and a deep clock payload are refused naming the field."""
    with pytest.raises(m.MessageError) as err:
        m.decode("clock", payload)
    assert err.value.field == field


def test_clock_jump_and_future_refused():
    """A clock message past the mission's end, or jumping beyond the bound, is refused."""
    clock = SimClock()
    assert clock_refusal(clock, 1e15, 1.0, 86_400.0)[0] == "t_s"
    assert clock_refusal(clock, 50_000.0, 100.0, 86_400.0) is None  # a restart mid-mission
    clock.set(100.0, 10.0)
    assert clock_refusal(clock, 130.0, 10.0, 86_400.0) is None
    assert "jumps" in clock_refusal(clock, 50_000.0, 10.0, 86_400.0)[1]


@pytest.mark.parametrize("kind", ["plan", "ack"])
def test_rover_inputs_bounded(inst, kind):
    """The rover's plan and ack decoding refuses forged versions and deep payloads cleanly."""
    from services.onboard.rover_sim import plan_visits

    with pytest.raises(ValueError, match="nested deeper"):
        if kind == "plan":
            plan_visits(DEEP, inst)
        else:
            m.decode("ack", DEEP)
    forged = m.Ack(sender="scheduler-r1", seq=1, highest_seq={"r1": 1}).model_dump()
    forged["highest_seq"] = {"r1": 2**64}
    with pytest.raises(m.MessageError, match="highest_seq"):
        m.decode("ack", json.dumps(forged, default=str).encode())


def test_forged_plan_sender_refused_by_rover(inst):
    """A plan not from the rover's own scheduler is refused by ``plan_visits``."""
    from planner.plan import Plan
    from services.onboard.rover_sim import plan_visits
    from services.pipeline.plan_io import plan_to_wire

    wire = plan_to_wire(inst, Plan(visits=()), version=2**40, based_on_state_seq=None,
                        sender="mallory", seq=1, made_at_s=0.0).model_dump_json().encode()
    with pytest.raises(ValueError, match="not 'scheduler-r1'"):
        plan_visits(wire, inst, sender="scheduler-r1")


# ----- journal faults -----------------------------------------------------------------------

def _journal(path, **kw):
    return Journal(path, scenario="s", instance_hash="h", rover="r1", **kw)


def _row(seq):
    return MessageRow(key=R + "state", kind="state", status="accepted", payload=_state(seq),
                      sender="r1", seq=seq)


def test_empty_journal_refused_unless_new(tmp_path):
    """A zero-length journal is refused with its path and --new; --new moves it aside."""
    path = tmp_path / "j.sqlite"
    path.write_bytes(b"")
    with pytest.raises(JournalError, match=f"{path}.*empty.*--new"):
        _journal(path)
    with _journal(path, new=True) as j:
        assert j.moved_aside is not None and j.moved_aside.exists()
        assert j.n_messages() == 0


def _filled(path, n=300):
    with _journal(path) as j:
        j.record([_row(i) for i in range(1, n + 1)])
    # checkpoint so that the main file holds the rows (a WAL would hide a truncation)
    db = sqlite3.connect(path)
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.close()


def test_truncated_journal_refused(tmp_path):
    """A journal cut short is refused naming the path, not met mid-recovery."""
    path = tmp_path / "j.sqlite"
    _filled(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 100])
    with pytest.raises(JournalError, match=f"{path} is truncated"):
        _journal(path)
    path.write_bytes(data[: len(data) // 2 // 4096 * 4096])  # whole pages, still short
    with pytest.raises(JournalError, match="truncated"):
        _journal(path)


def test_corrupt_journal_refused(tmp_path):
    """A journal with scribbled pages is refused as corrupt, with the path and what to do."""
    path = tmp_path / "j.sqlite"
    _filled(path)
    data = bytearray(path.read_bytes())
    for off in range(4096 * 2, len(data), 4096):
        data[off:off + 64] = os.urandom(64)
    path.write_bytes(bytes(data))
    with pytest.raises(JournalError, match=f"{path}.*(corrupt|not a SQLite)"):
        _journal(path)


def test_second_user_and_other_rover_refused(tmp_path):
    """One process per journal (an exclusive lock); another rover's journal is refused."""
    path = tmp_path / "j.sqlite"
    with _journal(path):
        with pytest.raises(JournalError, match="in use by another process"):
            _journal(path)
        with pytest.raises(JournalError, match="in use"):
            _journal(path, new=True)  # not even moved aside while in use
    with pytest.raises(JournalMismatch, match="rover 'r1', not 'r2'"):
        Journal(path, scenario="s", instance_hash="h", rover="r2")
    _journal(path).close()  # released on close


def test_second_process_refused(tmp_path):
    """Another process opening a journal in use gets the clear refusal."""
    path = tmp_path / "j.sqlite"
    code = ("import sys; from services.onboard.journal import Journal\n"
            "try:\n Journal(sys.argv[1], scenario='s', instance_hash='h')\n"
            "except ValueError as e:\n print(e); sys.exit(3)\n")
    with _journal(path):
        p = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                           text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                           timeout=60)
    assert p.returncode == 3 and "in use by another process" in p.stdout


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()}): needs root in a "
                    "container that allows mounts")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_read_only_file_system_refused(tmp_path):
    """A journal on a file system remounted read-only is refused naming the path."""
    with _tmpfs(tmp_path / "mnt", "4m") as mnt:
        path = mnt / "j.sqlite"
        _filled(path, 10)
        r = subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True)
        if r.returncode != 0:
            pytest.skip("cannot remount read-only here")
        with pytest.raises(JournalError, match=f"{path}.*read-only"):
            _journal(path)


def test_full_disk_at_open_and_at_run_time(tmp_path):
    """On a full disk a write is rolled back whole and reported with the path (not hidden by a
    failed rollback); nothing of it is stored, everything stored before is kept, and writing
    resumes once there is room."""
    with _tmpfs(tmp_path / "mnt", "256k") as mnt:
        path = mnt / "j.sqlite"
        j = _journal(path)
        stored = []
        filler = mnt / "filler"
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
        with contextlib.suppress(OSError):  # fill the disk to the last byte
            while True:
                os.write(fd, b"\0" * 4096)
        os.close(fd)
        seq, failed = 1, None
        while failed is None and seq < 10_000:
            batch = [_row(s) for s in range(seq, seq + 20)]
            try:
                stored += [r.seq for r in j.record(batch)]
            except JournalWriteError as exc:
                failed = exc
            seq += 20
        assert failed is not None and str(path) in str(failed) and "full" in str(failed)
        fresh = mnt / "fresh.sqlite"
        with pytest.raises(JournalError, match=f"{fresh}.*full"):
            _journal(fresh)  # at open: refused, and no empty file left behind
        assert not fresh.exists()
        assert sorted(r.seq for r in j.messages()) == stored  # all or nothing per batch
        filler.unlink()
        j.record([_row(seq)])
        assert [r.seq for r in j.messages()][-1] == seq
        j.close()
        with _journal(path) as again:
            assert again.n_messages() == len(stored) + 1


# ----- authenticated Zenoh ------------------------------------------------------------------

@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls") / "certs"
    make_certs(d, ("r1",))
    other = tmp_path_factory.mktemp("tls") / "other"
    make_certs(other, ("r1",))
    return d, other


def _open(ep, certs_dir, ident, mode="client"):
    import zenoh

    return zenoh.open(BusSettings(mode=mode, connect=(ep,) if mode == "client" else (),
                                  listen=(ep,) if mode == "router" else (),
                                  tls=TlsFiles.from_dir(certs_dir, ident),
                                  acl_rovers=("r1",) if mode == "router" else ()).to_config())


@pytest.fixture
def tls_router(certs):
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    router = _open(ep, certs[0], "router", mode="router")
    yield ep
    router.close()


def test_unauthenticated_connect_refused(tls_router, certs):
    """Plain TCP, TLS without a client certificate, and a certificate of another CA are all
    refused by the router."""
    import zenoh

    conf = BusSettings(mode="client", connect=(tls_router.replace("tls/", "tcp/"),)).to_config()
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([tls_router]))
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs[0] / "ca" / "ca.pem")))
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)  # no client certificate
    with pytest.raises(zenoh.ZError):
        _open(tls_router, certs[1], "ground")  # a stranger's CA


def _collect(session, key):
    got: list[bytes] = []
    session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got


def test_access_rules_follow_who_may_say_what(tls_router, certs):
    """Only ground's commands, the rover's reports, the scheduler's acks and plans and the
    runner's clock get through; a rover cannot read coverage; every forgery is dropped."""
    d = certs[0]
    sched, rover, ground, runner = (_open(tls_router, d, i) for i in
                                    ("scheduler-r1", "r1", "ground", "mission"))
    try:
        k = RoverKeys("r1")
        at_sched = {x: _collect(sched, getattr(k, x)) for x in ("cmd", "state", "image")}
        at_sched["clock"] = _collect(sched, k.clock)
        at_rover = {x: _collect(rover, getattr(k, x)) for x in ("ack", "plan", "coverage")}
        at_rover["clock"] = _collect(rover, k.clock)
        at_ground = {x: _collect(ground, getattr(k, x)) for x in ("event", "coverage", "state")}
        time.sleep(0.5)
        for who, key, what in [(rover, k.cmd, b"rover-cmd"), (ground, k.cmd, b"ground-cmd"),
                               (rover, k.state, b"rover-state"), (ground, k.state, b"g-state"),
                               (ground, k.ack, b"forged-ack"), (sched, k.ack, b"sched-ack"),
                               (ground, k.plan, b"forged-plan"), (sched, k.plan, b"sched-plan"),
                               (rover, k.clock, b"forged-clock"),
                               (ground, k.clock, b"ground-clock"),
                               (runner, k.clock, b"runner-clock"),
                               (sched, k.coverage, b"coverage"), (sched, k.event, b"event"),
                               (rover, k.event, b"forged-event")]:
            who.put(key, what)
        time.sleep(0.7)
        assert at_sched["cmd"] == [b"ground-cmd"]
        assert at_sched["state"] == [b"rover-state"]
        assert at_sched["clock"] == [b"runner-clock"]
        assert at_rover["ack"] == [b"sched-ack"] and at_rover["plan"] == [b"sched-plan"]
        # (a session sees its own puts: the rover's own forgery reaches only itself)
        assert [c for c in at_rover["clock"] if c != b"forged-clock"] == [b"runner-clock"]
        assert at_rover["coverage"] == []  # the rover reads only its plan, ack, cmd, clock
        assert at_ground["event"] == [b"event"] and at_ground["coverage"] == [b"coverage"]
        assert [x for x in at_ground["state"] if x != b"g-state"] == [b"rover-state"]
    finally:
        for s in (sched, rover, ground, runner):
            s.close()


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _scheduler(journal, ep, log, *extra):
    argv = [sys.executable, "-m", "services.commands.cli", "scheduler", "--synthetic", "1", "--journal",
            str(journal), "--connect", ep, "--reoptimise-time", "0.3",
            *extra, *(() if "--tls-dir" in extra else ("--insecure",))]
    with open(log, "ab") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=_env(), cwd=ROOT)


def _wait(fn, timeout_s, what, proc=None, log=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = fn()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"exited ({proc.returncode}) waiting for {what}:\n"
                        + (log.read_text()[-3000:] if log else ""))
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}" + (":\n" + log.read_text()[-3000:] if log else ""))


def test_scheduler_over_tls_obeys_only_ground_and_is_one_of_a_kind(tls_router, certs, tmp_path):
    """A scheduler over mutual TLS: the rover's forged pause and an outsider's forged clock
    have no effect, ground's pause is obeyed; a second scheduler for the rover refuses to
    start; poison reports are refused and it keeps answering."""
    import zenoh

    d = certs[0]
    tls = ["--tls-dir", str(d)]
    log = tmp_path / "s.log"
    s = _scheduler(tmp_path / "j.sqlite", tls_router, log, *tls)
    rover = _open(tls_router, d, "r1")
    ground = _open(tls_router, d, "ground")
    k = RoverKeys("r1")
    try:
        def status():
            got = query_json(ground, k.status, 0.5)
            return json.loads(got[0]) if got else None
        _wait(lambda: (st := status()) and st["plan_version"] >= 1, 60, "a plan", s, log)
        assert query_json(rover, k.plan_latest, 1.0)  # the rover may fetch its plan
        assert query_json(rover, k.status, 0.5) == []  # ... but not the scheduler's status
        _put(rover, k.cmd, _cmd(m.wall_us()))  # the rover's identity claiming to be ground
        _put(rover, k.clock, m.Clock(sender="mission", seq=m.wall_us(), t_s=1e6,
                                     rate=1.0).model_dump_json())
        for p in (DEEP, _state(2**64), _state(2**63 - 1), _image(random_instance(1), 7, 3e9)):
            _put(rover, k.image if b"image_id" in p else k.state, p)
        # a loaded host may take more than a second to refuse all four: wait for them, bounded
        _wait(lambda: (st := status()) and st["counters"]["rejected"] >= 4, 20, "four rejections",
              s, log)
        st = status()
        assert st["health"] != "paused" and st["t_s"] < 1e5
        assert st["counters"]["rejected"] >= 4
        ground.put(k.cmd, _cmd(m.wall_us()))
        _wait(lambda: status()["health"] == "paused", 10, "the ground's pause", s, log)
        log2 = tmp_path / "s2.log"
        s2 = _scheduler(tmp_path / "j2.sqlite", tls_router, log2, *tls)
        assert s2.wait(60) == 2
        assert "already running" in log2.read_text()
        assert s.poll() is None and status() is not None
    finally:
        rover.close()
        ground.close()
        s.send_signal(2)
        s.wait(30)
    assert "Zenoh over mutual TLS as 'scheduler-r1'" in log.read_text()
    del zenoh


def test_liveliness_squatting_by_another_identity_does_not_stop_the_scheduler(tls_router,
                                                                             certs, tmp_path):
    """Over TLS the rover's (or the ground's) certificate cannot hold the scheduler's
    liveliness token, so a squatter does not stop the real scheduler from starting."""
    d = certs[0]
    squatters = [_open(tls_router, d, i) for i in ("r1", "ground")]
    tokens = [s.liveliness().declare_token(RoverKeys("r1").liveliness) for s in squatters]
    log = tmp_path / "s.log"
    s = _scheduler(tmp_path / "j.sqlite", tls_router, log, "--tls-dir", str(d))
    try:
        _wait(lambda: "up:" in log.read_text(), 60, "start-up", s, log)
        assert s.poll() is None and "already running" not in log.read_text()
    finally:
        s.send_signal(2)
        s.wait(30)
        del tokens
        for x in squatters:
            x.close()


def test_open_bus_says_so_once(tmp_path):
    """Without TLS the scheduler says at start-up, once, that the bus is open."""
    ep = free_tcp_endpoint()
    log = tmp_path / "s.log"
    s = _scheduler(tmp_path / "j.sqlite", ep, log, "--listen", ep.replace(ep.split(":")[-1],
                                                                          "0"))
    try:
        _wait(lambda: "up:" in log.read_text(), 60, "start-up", s, log)
    finally:
        s.send_signal(2)
        s.wait(30)
    assert log.read_text().count("Zenoh is open") == 1


# ----- the services under attack on an open bus ----------------------------------------------

def test_rover_survives_poison_and_ignores_forged_acks_and_plans(tmp_path):
    """The rover simulator keeps running through 200,000-deep plans, acks and clocks; a forged
    Ack (another sender, or the scheduler's name with no journal to show for it) deletes
    nothing and forged plans (version 2^62, or 10^6 with no plan/latest to confirm it) are
    not adopted; its own scheduler's Ack counts
    for exactly the reports its ``journaled`` queryable says it holds."""
    import zenoh

    from planner.plan import Plan
    from planner.problem import save_instance
    from services.pipeline.plan_io import plan_to_wire

    inst = random_instance(1)
    npz = save_instance(inst, tmp_path / "i.npz")
    outbox, ep = tmp_path / "rover.sqlite", free_tcp_endpoint()
    k = RoverKeys("r1")
    log = tmp_path / "rover.log"
    with zenoh.open(BusSettings(mode="router", listen=(ep,)).to_config()) as session:
        seen: list[int] = []
        session.declare_subscriber(k.state, lambda s: seen.append(
            json.loads(s.payload.to_bytes())["seq"]))
        with open(log, "wb") as out:
            rover = subprocess.Popen(
                [sys.executable, "-m", "services.commands.cli", "rover-sim", "--instance", str(npz),
                 "--outbox", str(outbox), "--clock", "wall", "--rate", "20000", "--mode",
                 "client", "--connect", ep, "--insecure"], cwd=ROOT, env=_env(), stdout=out,
                stderr=subprocess.STDOUT)
        try:
            _wait(lambda: len(seen) >= 3, 30, "rover reports", rover, log)
            for key in (k.plan, k.ack, k.clock):
                session.put(key, DEEP)
            forged = m.Ack(sender="mallory", seq=m.wall_us(), highest_seq={"r1": max(seen)},
                           seqs={"r1": list(seen)})
            session.put(k.ack, forged.model_dump_json())
            bad = forged.model_dump()
            bad["sender"], bad["highest_seq"] = "scheduler-r1", {"r1": 2**64}
            session.put(k.ack, json.dumps(bad, default=str))
            plan = plan_to_wire(inst, Plan(visits=()), version=5, based_on_state_seq=None,
                                sender="mallory", seq=m.wall_us(), made_at_s=0.0).model_dump()
            session.put(k.plan, json.dumps(plan, default=str))  # a forged sender
            plan["version"], plan["sender"] = 2**62, "scheduler-r1"
            session.put(k.plan, json.dumps(plan, default=str))  # a version out of range
            plan["version"] = 10**6
            session.put(k.plan, json.dumps(plan, default=str))  # a forged version jump
            time.sleep(1.0)
            assert rover.poll() is None, log.read_text()
            db = sqlite3.connect(outbox)
            assert db.execute("SELECT COUNT(*) FROM report WHERE acked = 1").fetchone()[0] == 0
            first, second = seen[0], seen[1]
            # an ack claiming the scheduler, with no journal to show for it (the scheduler
            # down): not taken
            session.put(k.ack, m.Ack(sender="scheduler-r1", seq=m.wall_us(),
                                     highest_seq={"r1": second}, seqs={"r1": [first, second]})
                        .model_dump_json())
            time.sleep(1.0)
            assert db.execute("SELECT COUNT(*) FROM report WHERE acked = 1").fetchone()[0] == 0
            journal = {first}  # the scheduler's journal holds the first report only

            def journaled(query):
                asked = m.decode("journaled", query.payload.to_bytes())
                held = [q for q in asked.seqs["r1"] if q in journal]
                query.reply(k.journaled, m.JournalCheck(sender="scheduler-r1", seq=m.wall_us(),
                                                        seqs={"r1": held}).model_dump_json())
            q = session.declare_queryable(k.journaled, journaled)
            session.put(k.ack, m.Ack(sender="scheduler-r1", seq=m.wall_us(),
                                     highest_seq={"r1": second}, seqs={"r1": [first, second]})
                        .model_dump_json())
            _wait(lambda: sqlite3.connect(outbox).execute(
                "SELECT acked FROM report WHERE seq = ?", (first,)).fetchone() == (1,), 10,
                "the real ack", rover, log)
            assert sqlite3.connect(outbox).execute(
                "SELECT acked FROM report WHERE seq = ?", (second,)).fetchone() == (0,)
            q.undeclare()
        finally:
            rover.send_signal(2)
            assert rover.wait(30) == 0
    text = log.read_text()
    assert "Zenoh is open" in text and "not 'scheduler-r1'" in text
    assert "plan version 1000000 (holding vNone) not confirmed" in text
    assert "plan version 1000000:" not in text and "plan version 5:" not in text


def test_scheduler_on_a_full_disk_keeps_running_and_acks_nothing_unjournaled(tmp_path):
    """The scheduler's journal fills its disk mid-run: reports are not acknowledged, a fault
    event names the journal, the service keeps answering; with room again the re-sent
    reports are journaled and acknowledged, none lost."""
    import zenoh

    with _tmpfs(tmp_path / "mnt", "2m") as mnt:
        journal = mnt / "j.sqlite"
        ep = free_tcp_endpoint()
        log = tmp_path / "s.log"
        bus = zenoh.open(BusSettings(listen=(ep,)).to_config())
        k = RoverKeys("r1")
        acked: set[int] = set()
        events: list[dict] = []
        bus.declare_subscriber(k.ack, lambda s: acked.update(
            json.loads(s.payload.to_bytes())["seqs"].get("r1", [])))
        bus.declare_subscriber(k.event, lambda s: events.append(json.loads(s.payload.to_bytes())))
        s = _scheduler(journal, ep, log, "--listen", "tcp/127.0.0.1:0")
        inst = random_instance(1)
        try:
            _wait(lambda: query_json(bus, k.plan_latest, 0.3), 60, "a plan", s, log)
            fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * 65536)
            os.close(fd)
            reports = {seq: _image(inst, seq) for seq in range(m.wall_us(), m.wall_us() + 400)}
            for p in reports.values():  # until the journal cannot take them
                _put(bus, k.image, p)
            _wait(lambda: any(e["refs"].get("what") == "journal_write_failed" for e in events),
                  20, "the journal fault event", s, log)
            assert s.poll() is None and query_json(bus, k.status, 1.0)
            journaled = {q for (q,) in sqlite3.connect(journal).execute(
                "SELECT seq FROM messages")}
            assert acked <= journaled  # nothing acknowledged that is not journaled
            lost = set(reports) - acked
            assert lost  # the disk filled before all were taken
            (mnt / "filler").unlink()
            deadline = time.monotonic() + 30
            while set(reports) - acked and time.monotonic() < deadline:
                for seq in sorted(set(reports) - acked):  # the rover's re-send
                    _put(bus, k.image, reports[seq])
                time.sleep(0.5)
            assert set(reports) <= acked
        finally:
            s.send_signal(2)
            s.wait(30)
            bus.close()
        ev = next(e for e in events if e["refs"].get("what") == "journal_write_failed")
        assert str(journal) in ev["text"] and "full" in ev["text"]


def test_scheduler_refuses_poison_on_every_input_and_keeps_running(tmp_path):
    """On an open bus: 200,000-deep cmd, image, state and clock payloads, seq 2^64, a clock at
    t = 1e15 s, a clock rate of 1e308 and a clock from another sender are each refused with an
    event naming the field; the scheduler's time stays put and it answers after all of them."""
    import zenoh

    ep = free_tcp_endpoint()
    log = tmp_path / "s.log"
    k = RoverKeys("r1")
    with zenoh.open(BusSettings(listen=(ep,)).to_config()) as bus:
        events: list[dict] = []
        bus.declare_subscriber(k.event, lambda s: events.append(json.loads(s.payload.to_bytes())))
        s = _scheduler(tmp_path / "j.sqlite", ep, log, "--listen", "tcp/127.0.0.1:0")
        try:
            _wait(lambda: query_json(bus, k.plan_latest, 0.3), 60, "a plan", s, log)
            clock = m.Clock(sender="mission", seq=m.wall_us(), t_s=100.0, rate=1.0)
            _put(bus, k.clock, clock.model_dump_json())
            for key in (k.cmd, k.image, k.state, k.clock):
                _put(bus, key, DEEP)
            _put(bus, k.state, _state(2**64))
            _put(bus, k.cmd, _cmd(2**63 - 1))
            for t_s, rate, sender in [(1e15, 1.0, "mission"), (200.0, 1e308, "mission"),
                                      (200.0, 1.0, "mallory")]:
                raw = clock.model_dump() | {"t_s": t_s, "rate": rate, "sender": sender,
                                            "seq": m.wall_us()}
                _put(bus, k.clock, json.dumps(raw, default=str))
            _wait(lambda: sum(e["kind"] == "rejected" for e in events) >= 9, 20,
                  "nine rejections", s, log)
            st = json.loads(query_json(bus, k.status, 1.0)[0])
            assert st["t_s"] < 1000 and st["health"] != "paused"
            clock_fields = sorted(e["refs"]["field"] for e in events
                                  if e["kind"] == "rejected" and e["refs"]["key"] == k.clock)
            assert clock_fields == ["<payload>", "rate", "sender", "t_s"]
        finally:
            s.send_signal(2)
            assert s.wait(30) == 0


def test_row_that_fails_to_apply_is_quarantined_once(inst, tmp_path, monkeypatch):
    """A journaled row whose apply raises at recovery is quarantined with an event, not
    replayed at every restart; the other rows are applied."""
    path = tmp_path / "j.sqlite"
    c = _core(inst, path)
    c.ingest([(R + "image", _image(inst, 5, image_id="bad")),
              (R + "state", _state(6))])
    c.journal.close()
    real = SchedulerCore._apply_image

    def failing(self, msg, *a, **kw):
        if msg.image_id == "bad":
            raise OverflowError("boom")
        return real(self, msg, *a, **kw)
    monkeypatch.setattr(SchedulerCore, "_apply_image", failing)
    c = _core(inst, path)
    assert [e["refs"]["field"] for e in c.recovery_events] == ["<apply>"]
    assert c.last_state is not None and c.last_state.seq == 6
    c.journal.close()
    c = _core(inst, path)
    assert c.recovery_events == [] and c.journal.counts()["accepted"] == 1
    c.journal.close()


@pytest.mark.parametrize(("forger", "counted"), [("mallory", False), ("scheduler-r2", False),
                                                 ("scheduler-r1", True)])
def test_cmd_counts_only_its_schedulers_answer(forger, counted):
    """``skylight cmd`` takes an acknowledgement only from ``scheduler-<rover>`` (on an open
    bus the name can still be forged; with TLS the access rules stop that)."""
    import zenoh

    from services.onboard.ground_station import send_command

    ep = free_tcp_endpoint()
    k = RoverKeys("r1")
    with zenoh.open(BusSettings(listen=(ep,)).to_config()) as bus:
        def answer(sample):
            cmd = json.loads(sample.payload.to_bytes())
            ev = m.Event(sender=forger, seq=m.wall_us(), kind="command", text="obeyed",
                         refs={"action": cmd["action"], "seq": cmd["seq"]})
            _put(bus, k.event, ev.model_dump_json())
        bus.declare_subscriber(k.cmd, answer)
        out = send_command(BusSettings(connect=(ep,)), "r1", "pause", ground_id="ground",
                           timeout_s=1.5)
    assert out.acknowledged is counted
