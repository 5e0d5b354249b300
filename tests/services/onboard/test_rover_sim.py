"""The rover simulator (drive, wait, image, quality model, rover faults) and its outbox."""

from __future__ import annotations

import numpy as np
import pytest

from planner.feasibility import route_distance_m, schedule
from planner.synthetic import random_instance
from schemas.faults import parse_fault_script
from schemas.messages import ImageReport, RoverState
from services.onboard.faults import resolve_faults
from services.onboard.rover_outbox import RoverOutbox, image_rows, read_stats
from services.onboard.rover_sim import (
    RANDOM_REASONS,
    DriveModel,
    QualityModel,
    RoverSimSettings,
    RoverSimulator,
)


@pytest.fixture(scope="module")
def inst():
    return random_instance(4, n_sites=5, n_divisions=3, n_patches=10, view_prob=0.6)


def _route(inst):
    """One node per division, moving to another site each time (so there is driving)."""
    nodes, site = [], inst.start_site
    for t in range(inst.n_divisions):
        cands = [n for n in range(inst.n_nodes)
                 if inst.node_division[n] == t and inst.node_site[n] != site]
        nodes.append(cands[0])
        site = int(inst.node_site[cands[0]])
    plan = schedule(inst, nodes)
    assert plan is not None
    return plan


def _run(inst, plan, faults=(), *, step_s=37.0, seed=0, quality=None):
    resolved = resolve_faults(parse_fault_script({"fault": list(faults)}),
                              inst.n_divisions * inst.division_length_s)
    sim = RoverSimulator(inst, resolved, seed=seed, quality=quality or QualityModel(),
                         drive=DriveModel(state_period_s=600.0))
    sim.set_plan(plan.visits, 1)
    reports = []
    for t in np.arange(0.0, inst.n_divisions * inst.division_length_s + step_s, step_s):
        reports += sim.advance(float(t))
    return sim, reports


def test_executes_the_plan_images_every_node_inside_its_window(inst):
    """Every planned node is imaged, each image inside its node's window, odometer = route."""
    plan = _route(inst)
    sim, reports = _run(inst, plan, quality=QualityModel(0.0, 0.0))
    assert sim.done_nodes == set(plan.nodes)
    images = [r for r in reports if r.kind == "image"]
    n_images = sum(inst.images_of(n).stop - inst.images_of(n).start for n in plan.nodes)
    assert len(images) == n_images
    for r in images:
        node = int(r.fields["image_id"].split("-")[0][1:])
        assert inst.node_open_s[node] <= r.t_s <= inst.node_close_s[node] + inst.node_service_s[node]
        assert all(p["accepted"] for p in r.fields["patches"])  # no noise, no random rejects
    np.testing.assert_allclose(sim.odometer_m, route_distance_m(inst, plan.nodes))
    assert {r.fields["mode"] for r in reports if r.kind == "state"} >= {"driving", "imaging",
                                                                         "idle"}


def test_reports_are_valid_wire_messages(inst):
    """State and image fields validate as RoverState / ImageReport with a header, and survive
    the wire (encode, decode) unchanged."""
    from schemas.messages import decode, encode

    _, reports = _run(inst, _route(inst))
    assert {r.kind for r in reports} == {"state", "image"}
    for i, r in enumerate(reports):
        model = RoverState if r.kind == "state" else ImageReport
        msg = model(sender="r1", seq=i, **r.fields)
        back = decode(r.kind, encode(msg))
        assert type(back) is model and back == msg
        assert (back.sender, back.seq) == ("r1", i)
        for name in ("t_s", "site") if r.kind == "state" else ("image_id",):
            assert getattr(back, name) == r.fields[name]


def test_same_seed_same_reports_and_other_seed_differs(inst):
    """The models are seeded: a re-run gives the same verdicts and ratings."""
    plan = _route(inst)
    q = QualityModel(rating_noise_deg=5.0, random_reject_rate=0.3)

    def verdicts(reports):
        return [(r.fields["image_id"], r.fields["patches"]) for r in reports if r.kind == "image"]

    a = verdicts(_run(inst, plan, seed=1, quality=q)[1])
    b = verdicts(_run(inst, plan, seed=1, quality=q, step_s=101.0)[1])  # other step, same rover
    c = verdicts(_run(inst, plan, seed=2, quality=q)[1])
    assert a == b
    assert a != c


def test_random_rejections_carry_a_reason(inst):
    """With a rejection rate of 1, every patch is rejected with blur, exposure or occlusion."""
    _, reports = _run(inst, _route(inst), quality=QualityModel(0.0, 1.0))
    patches = [p for r in reports if r.kind == "image" for p in r.fields["patches"]]
    assert patches and not any(p["accepted"] for p in patches)
    assert {p["reason"] for p in patches} <= set(RANDOM_REASONS)


def test_threshold_misses_are_rejected_for_that_rating(inst):
    """Huge rating noise pushes ratings out of the thresholds: rejected as exposure/occlusion."""
    _, reports = _run(inst, _route(inst), quality=QualityModel(200.0, 0.0))
    patches = [p for r in reports if r.kind == "image" for p in r.fields["patches"]]
    rejected = [p for p in patches if not p["accepted"]]
    assert len(rejected) > len(patches) // 2
    for p in rejected:
        inc = p["ratings_deg"]["incidence_deg"]
        z = inst.rating_names.index("incidence_deg")
        if not inst.abs_min_deg[z] <= inc <= inst.abs_max_deg[z]:
            assert p["reason"] == "exposure"
        else:
            assert p["reason"] == "occlusion"


def test_reject_burst_rejects_everything_inside_it(inst):
    """During a reject burst every image is rejected with the burst's reason."""
    L = inst.n_divisions * inst.division_length_s
    _, reports = _run(inst, _route(inst), [{"kind": "reject_burst", "at_s": 0.0,
                                            "duration_s": L, "reason": "exposure"}],
                      quality=QualityModel(0.0, 0.0))
    patches = [p for r in reports if r.kind == "image" for p in r.fields["patches"]]
    assert patches and all(p["reason"] == "exposure" for p in patches)


def test_count_limited_burst_rejects_exactly_the_first_images(inst):
    """`images = 1` from the start: the first image's patches are all blurred, no later one."""
    _, reports = _run(inst, _route(inst), [{"kind": "reject_burst", "at_s": 0.0, "images": 1,
                                            "reason": "blur"}],
                      quality=QualityModel(0.0, 0.0))
    images = [r for r in reports if r.kind == "image"]
    assert len(images) >= 2
    assert all(p["reason"] == "blur" for p in images[0].fields["patches"])
    assert not any(p["reason"] == "blur" for r in images[1:] for p in r.fields["patches"])


def test_stuck_rover_makes_no_progress(inst):
    """Stuck from the start for a division: nothing moves, mode stuck, nodes then missed."""
    plan = _route(inst)
    sim, reports = _run(inst, plan, [{"kind": "rover_stuck", "at_s": 0.0,
                                      "duration_s": inst.division_length_s}])
    assert any(r.fields.get("mode") == "stuck" for r in reports if r.kind == "state")
    first = plan.visits[0].node
    assert first in sim.missed_nodes and first not in sim.done_nodes
    assert all(r.t_s >= inst.division_length_s for r in reports if r.kind == "image")


def test_slow_rover_takes_longer_to_drive(inst):
    """At a quarter speed the first leg takes about four times as long."""
    plan = _route(inst)
    first = plan.visits[0]
    normal = RoverSimulator(inst, [], seed=0, drive=DriveModel(speed_noise_frac=0.0))
    slow = RoverSimulator(inst, resolve_faults(parse_fault_script({"fault": [
        {"kind": "rover_slow", "at_s": 0.0, "duration_s": 1e9, "speed_factor": 0.25}]}), 1e9),
        seed=0, drive=DriveModel(speed_noise_frac=0.0))

    def arrival(sim):
        sim.set_plan(plan.visits, 1)
        for t in np.arange(0.0, inst.n_divisions * inst.division_length_s, 5.0):
            for r in sim.advance(float(t)):
                if r.kind == "state" and r.fields["mode"] == "idle" and r.t_s > 0:
                    return r.t_s
        return None

    leg_s = first.arrive_s
    assert arrival(normal) == pytest.approx(leg_s, abs=1.0)
    assert arrival(slow) == pytest.approx(4 * leg_s, abs=4.0)


def test_rover_leaves_at_the_plans_departure_not_before(inst):
    """Under a per-division cap a leg into the next division waits at its origin for the
    plan's ``depart_s``: at each division boundary the rover has driven exactly the legs
    charged to the divisions before it, and it imaged every node."""
    import dataclasses

    capped = dataclasses.replace(inst, max_distance_per_division_m=1e6)
    plan = _route(capped)
    waits = [a for a, b in zip(plan.visits, plan.visits[1:], strict=False)
             if a.depart_s > a.start_s + capped.node_service_s[a.node] + 1.0]
    assert waits  # the plan holds a wait at an origin, so the test can see an early leg
    sim = RoverSimulator(capped, [], seed=0, drive=DriveModel(speed_noise_frac=0.0))
    sim.set_plan(plan.visits, 1)
    length = capped.division_length_s
    for k in range(1, capped.n_divisions + 1):
        sim.advance(k * length)
        charged = route_distance_m(capped, [v.node for v in plan.visits
                                            if capped.node_division[v.node] < k])
        assert sim.odometer_m == pytest.approx(charged, abs=1e-6), k
    assert sim.done_nodes == set(plan.nodes)


def test_rover_sleeps_through_night(inst):
    """In a night division with nothing to do the rover reports sleeping."""
    import dataclasses

    night = dataclasses.replace(inst, division_sun_up=np.array([True, False, True]))
    sim, reports = _run(night, _route(inst))
    sleep = [r for r in reports if r.kind == "state" and r.fields["mode"] == "sleeping"]
    assert sleep and all(inst.division_length_s <= r.t_s < 2 * inst.division_length_s
                         for r in sleep)


def test_older_plan_version_is_ignored(inst):
    """A plan whose version is not newer than the current one is not adopted."""
    sim = RoverSimulator(inst)
    assert sim.set_plan(_route(inst).visits, 3)
    assert not sim.set_plan((), 2) and not sim.set_plan((), 3)
    assert sim.plan_version == 3 and sim.plan


def test_snapshot_round_trip(inst):
    """A restarted rover resumes where its snapshot left it."""
    sim, _ = _run(inst, _route(inst))
    again = RoverSimulator(inst)
    again.restore(sim.snapshot())
    assert again.snapshot() == sim.snapshot()


# ----- outbox -------------------------------------------------------------------------------


def _add(box, kind="image", n_ok=1):
    return box.add(kind, f"skylight/r1/{kind}", 1.0, lambda seq: f'{{"seq": {seq}}}'.encode(),
                   image_id="x", n_patches=2, n_accepted=n_ok)


def test_outbox_keeps_reports_until_acked_and_survives_reopen(tmp_path):
    """Reports stay due until their seq is acked; seqs keep increasing after a reopen."""
    path = tmp_path / "rover.sqlite"
    with RoverOutbox(path, "r1", window=2) as box:
        seqs = [_add(box) for _ in range(3)]
        assert seqs == sorted(seqs) and len(set(seqs)) == 3
        due = box.due(0.0, 1.0)
        assert [d.seq for d in due] == seqs[:2]  # the window
        box.mark_sent([d.seq for d in due], 0.0)
        assert box.due(0.5, 1.0) == []           # not yet time to re-send
        assert [d.seq for d in box.due(1.5, 1.0)] == seqs[:2]
        assert box.ack([seqs[1]]) == 1           # selective: the first stays due
        assert [d.seq for d in box.due(1.5, 1.0)] == [seqs[0], seqs[2]]
    with RoverOutbox(path, "r1") as box:
        assert box.pending == 2
        assert _add(box, "state") > seqs[-1]
        box.ack(seqs)
    stats = read_stats(path)
    assert stats["reports"] == 4 and stats["unacked"] == 1 and stats["images"] == 3
    assert [r[0] for r in image_rows(path)] == seqs


def test_outbox_payload_carries_its_own_seq(tmp_path):
    """The payload is built with the seq it is stored under."""
    with RoverOutbox(tmp_path / "o.sqlite", "r1") as box:
        seq = _add(box)
        assert box.due(0.0, 1.0)[0].payload == f'{{"seq": {seq}}}'.encode()


def test_outbox_refuses_another_senders_log(tmp_path):
    """A log written by rover r1 is refused for rover r2."""
    RoverOutbox(tmp_path / "o.sqlite", "r1").close()
    with pytest.raises(ValueError, match="belongs to sender 'r1'"):
        RoverOutbox(tmp_path / "o.sqlite", "r2")


@pytest.mark.parametrize("kw, msg", [
    ({}, "exactly one"), ({"scenario": "a", "instance_path": "b"}, "exactly one"),
    ({"instance_path": "b", "clock": "moon"}, "clock"), ({"instance_path": "b", "rate": 0}, "rate"),
])
def test_settings_refuse_bad_values(kw, msg):
    """Bad settings are refused with a message naming the setting."""
    with pytest.raises(ValueError, match=msg):
        RoverSimSettings(**kw)


@pytest.mark.parametrize("cls, kw", [
    (QualityModel, {"rating_noise_deg": -1.0}), (QualityModel, {"random_reject_rate": 1.5}),
    (DriveModel, {"speed_noise_frac": 0.7}), (DriveModel, {"state_period_s": 0.0}),
])
def test_model_parameters_check_themselves(cls, kw):
    """Model parameter dataclasses refuse out-of-range values."""
    with pytest.raises(ValueError):
        cls(**kw)


def test_outbox_backs_off_and_resets_after_a_silence(tmp_path):
    """Re-sends back off exponentially; a reset makes the retried reports due at once."""
    with RoverOutbox(tmp_path / "o.sqlite", "r1", window=4) as box:
        old, new = _add(box), _add(box)
        for now in (0.0, 1.0, 3.0):  # sends at 0, 1 (after 1 s), 3 (after 2 s)
            assert old in [d.seq for d in box.due(now, 1.0)]
            box.mark_sent([old], now)
        assert [d.seq for d in box.due(5.0, 1.0)] == [new]  # old waits 4 s now
        assert old in [d.seq for d in box.due(7.0, 1.0)]
        box.mark_sent([new], 5.0)
        box.reset_send_times(retried_only=True)
        assert [d.seq for d in box.due(5.1, 1.0)] == [old]  # new was sent once: not retried


def test_outbox_batch_stores_reports_and_snapshot_together(tmp_path):
    """A batch of reports and the simulator snapshot they lead to commit as one."""
    from services.onboard.rover_outbox import NewReport

    with RoverOutbox(tmp_path / "o.sqlite", "r1") as box:
        seqs = box.add_batch([NewReport("state", "k", 1.0, lambda s: b"a"),
                              NewReport("image", "k", 2.0, lambda s: b"b", "i0", 1, 1)],
                             {"sim_snapshot": '{"t_s": 2.0}'})
        assert seqs[1] == seqs[0] + 1

        def boom(seq: int) -> bytes:
            raise RuntimeError("payload failed")

        with pytest.raises(RuntimeError):
            box.add_batch([NewReport("state", "k", 3.0, lambda s: b"c"),
                           NewReport("state", "k", 4.0, boom)], {"sim_snapshot": "{}"})
        assert box.get_meta("sim_snapshot") == '{"t_s": 2.0}' and box.pending == 2
        assert _add(box) == seqs[1] + 1  # the failed batch used no seqs


# ----- the service as a user runs it ---------------------------------------------------------


def _rover_proc(npz, outbox, endpoint):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    return subprocess.Popen(
        [sys.executable, "-m", "services.commands.cli", "rover_sim", "--instance", str(npz), "--outbox",
         str(outbox), "--clock", "wall", "--rate", "20000", "--mode", "client", "--connect",
         endpoint, "--quiet", "--insecure"], cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_rover_process_keeps_reports_across_sigkill_and_resends_them(tmp_path):
    """With no scheduler the rover logs reports unacknowledged; killed and restarted, it
    re-sends every one of them to an acknowledging listener and exits 0 on SIGINT."""
    import json
    import signal
    import sqlite3
    import threading
    import time

    import zenoh

    from planner.problem import save_instance
    from schemas.messages import Ack, JournalCheck, decode, wall_us
    from services.onboard.bus import BusSettings, free_tcp_endpoint

    npz = save_instance(random_instance(1), tmp_path / "i.npz")
    outbox, endpoint = tmp_path / "rover.sqlite", free_tcp_endpoint()
    with zenoh.open(BusSettings(mode="router", listen=(endpoint,)).to_config()) as session:
        first = _rover_proc(npz, outbox, endpoint)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if read_stats(outbox)["reports"] >= 3:
                    break
            except sqlite3.OperationalError:  # the rover has not created its log yet
                pass
            time.sleep(0.1)
        first.send_signal(signal.SIGKILL)
        first.wait()
        before = read_stats(outbox)
        logged_before = {q for (q,) in sqlite3.connect(outbox).execute("SELECT seq FROM report")}
        before_t_s = json.loads(sqlite3.connect(outbox).execute(
            "SELECT value FROM meta WHERE key = 'sim_snapshot'").fetchone()[0])["t_s"]
        assert before["reports"] >= 3 and before["unacked"] == before["reports"]

        got: set[int] = set()
        lock = threading.Lock()
        ack_pub = session.declare_publisher("skylight/r1/ack")

        def on_report(sample):
            msg = decode("state", sample.payload.to_bytes())
            with lock:
                got.add(msg.seq)
            ack_pub.put(Ack(sender="scheduler-r1", seq=msg.seq, highest_seq={"r1": msg.seq},
                            seqs={"r1": [msg.seq]}).model_dump_json())

        def on_journaled(query):  # the listener "journals" what it got: it says so when asked
            asked = decode("journaled", query.payload.to_bytes())
            with lock:
                held = [q for q in asked.seqs.get("r1", []) if q in got]
            query.reply("skylight/r1/journaled", JournalCheck(
                sender="scheduler-r1", seq=wall_us(), seqs={"r1": held}).model_dump_json())

        sub = session.declare_subscriber("skylight/r1/state", on_report)
        journaled = session.declare_queryable("skylight/r1/journaled", on_journaled)
        second = _rover_proc(npz, outbox, endpoint)
        try:
            deadline = time.monotonic() + 30
            def unacked_from_before() -> int:
                db = sqlite3.connect(outbox)
                acked = {q for (q,) in db.execute("SELECT seq FROM report WHERE acked = 1")}
                db.close()
                return len(logged_before - acked)

            while time.monotonic() < deadline and unacked_from_before() > 0:
                time.sleep(0.1)
            assert unacked_from_before() == 0
        finally:
            second.send_signal(signal.SIGINT)
            assert second.wait(20) == 0, second.stderr.read()
        del sub, journaled
    snap = json.loads(sqlite3.connect(outbox).execute(
        "SELECT value FROM meta WHERE key = 'sim_snapshot'").fetchone()[0])
    assert snap["t_s"] > before_t_s  # the wall-clock rover resumed, it did not start over
    seqs = [r[0] for r in image_rows(outbox)]
    assert seqs == []  # no plan, no images: only states
    assert logged_before <= got  # every report from before the kill arrived after the restart


def _far_plan(inst):
    """A hand-made plan of two nodes at other sites, as the scheduler would time it."""
    plan = _route(inst)
    return plan, route_distance_m(inst, plan.nodes)


def test_rover_refuses_a_leg_past_the_drive_budget_whatever_the_plan(inst):
    """A plan that drives past the total budget: the rover stops short and says it held."""
    import dataclasses

    plan, dist = _far_plan(inst)
    first_leg = float(inst.distance_m[inst.start_site, inst.node_site[plan.nodes[0]]])
    tight = dataclasses.replace(inst, max_total_distance_m=first_leg + 1e-3)
    sim, reports = _run(tight, plan, quality=QualityModel(0.0, 0.0))
    assert dist > first_leg  # the plan really asks for more than the budget
    assert sim.odometer_m <= tight.max_total_distance_m + 1e-6
    assert sim.holds.get("distance_budget", 0) >= 1
    held = [r for r in reports if r.kind == "state" and r.fields["held"] == "distance_budget"]
    assert held and RoverState(sender="r1", seq=1, **held[0].fields).held == "distance_budget"
    assert plan.nodes[0] in sim.done_nodes and plan.nodes[1] not in sim.done_nodes


def test_rover_refuses_a_leg_past_the_division_cap(inst):
    """The division's distance cap holds the rover too (a plan with a leg longer than it)."""
    import dataclasses

    plan, _ = _far_plan(inst)
    legs = [float(inst.distance_m[a, b]) for a, b in zip(
        [inst.start_site, *inst.node_site[plan.nodes[:-1]]], inst.node_site[plan.nodes],
        strict=True)]
    capped = dataclasses.replace(inst, max_distance_per_division_m=min(legs) - 1.0)
    sim, _reports = _run(capped, plan, quality=QualityModel(0.0, 0.0))
    assert sim.odometer_m == 0.0 and sim.holds.get("division_cap", 0) >= 1


def test_rover_holds_on_a_stale_plan_until_its_scheduler_speaks(inst):
    """No word from the scheduler for longer than the bound: no new leg; word: it drives."""
    from services.onboard.rover_sim import RoverLimits

    plan, _ = _far_plan(inst)
    sim = RoverSimulator(inst, [], seed=0, quality=QualityModel(0.0, 0.0),
                         drive=DriveModel(state_period_s=600.0),
                         limits=RoverLimits(stale_plan_s=60.0))
    sim.set_plan(plan.visits, 1)
    sim.advance(plan.visits[1].arrive_s)  # the second leg leaves long after the bound
    assert sim.holds == {"stale_plan": 1} and plan.nodes[1] not in sim.done_nodes
    held_at = sim.odometer_m
    sim.heard_scheduler(sim.t_s)  # an ack: the plan is current again
    sim.advance(inst.n_divisions * inst.division_length_s)
    assert sim.odometer_m > held_at


def test_older_plan_after_a_newer_one_is_dropped(inst):
    """A stale plan (lower version) arriving after a newer one changes nothing."""
    plan, _ = _far_plan(inst)
    sim = RoverSimulator(inst, [], seed=0)
    assert sim.set_plan(plan.visits, 5)
    assert not sim.set_plan(plan.visits[:1], 4) and not sim.set_plan((), 5)
    assert sim.plan == tuple(plan.visits) and sim.plan_version == 5


def test_next_event_is_where_the_rover_next_acts(inst):
    """Stepping the rover only to its announced next events gives the same reports as small
    steps (a lockstep runner may skip the time in between)."""
    plan = _route(inst)
    _sim, small = _run(inst, plan, step_s=5.0)
    sim = RoverSimulator(inst, [], seed=0, quality=QualityModel(),
                         drive=DriveModel(state_period_s=600.0))
    sim.set_plan(plan.visits, 1)
    end = inst.n_divisions * inst.division_length_s
    big = []
    while sim.t_s < end - 1e-6:
        big += sim.advance(min(end, max(sim.next_event_s(), sim.t_s + 1.0)))
    assert [(r.kind, round(r.t_s, 3)) for r in big if r.kind == "image"] == \
        [(r.kind, round(r.t_s, 3)) for r in small if r.kind == "image"]
