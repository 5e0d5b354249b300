"""The lockstep barrier: the runner's choice of the next step, a participant's intake."""

from __future__ import annotations

import threading

import pytest

from services.onboard.lockstep import Conductor, LockstepParams, Participant, Tick


class _Stub:
    """Stands for a Zenoh publisher or subscriber (nothing is sent)."""

    def __init__(self) -> None:
        self.sent: list = []

    def put(self, payload) -> None:
        self.sent.append(payload)

    def undeclare(self) -> None:
        pass


class _Session:
    def __init__(self) -> None:
        self.pubs: dict[str, _Stub] = {}

    def declare_publisher(self, key, **_kw):
        return self.pubs.setdefault(key, _Stub())

    def declare_subscriber(self, _key, _cb):
        return _Stub()


def _conductor(**kw) -> Conductor:
    return Conductor(_Session(), {"skylight/r1/done/rover": "r1"}, LockstepParams(**kw))


@pytest.mark.parametrize("due, in_flight, events, want", [
    (None, False, [], 100.0 + 21600.0),   # nothing due: the longest step
    (5000.0, False, [], 5000.0),          # a participant's next work
    (5000.0, True, [], 101.0),            # a message on its way: one hop
    (100.2, False, [], 101.0),            # never less than a hop
    (None, False, [300.0, 50.0], 300.0),  # the runner's own event (past ones ignored)
    (None, False, [], 1000.0),            # never past the end
])
def test_next_step_is_the_earliest_of_what_is_due(due, in_flight, events, want):
    """The next step: the earliest due work, event or hop, at least a hop, at most the end."""
    c = _conductor()
    end = 1000.0 if want == 1000.0 else 1e9
    assert c.next_time(100.0, due, in_flight, events, end) == pytest.approx(want)


def test_participant_takes_exactly_what_was_sent_before_the_step():
    """Messages of a faster peer's next step already in are left for the next step; the
    others come in arrival order, the ground's commands (not in the barrier) with them."""
    part = Participant(_Session(), me="scheduler-r1", done_key="skylight/r1/done/scheduler",
                       listens=("skylight/r1/state", "skylight/r1/image"))
    part.offer("skylight/r1/state", "lost")  # before "ready": never expected
    part.ready()
    for item in ("s1", "i1", "s2", "i2"):
        part.offer(f"skylight/r1/{'state' if item[0] == 's' else 'image'}", item)
    part.offer("skylight/r1/cmd", "c1")
    got = part.take(Tick(3, 60.0, {"skylight/r1/state": 1, "skylight/r1/image": 2}))
    assert got == ["s1", "i1", "i2", "c1"]
    assert part.take(Tick(4, 61.0, {"skylight/r1/state": 2, "skylight/r1/image": 2})) == ["s2"]


def test_participant_waits_for_a_late_message_then_takes_it():
    """A message the step expects but the bus has not delivered yet is waited for."""
    part = Participant(_Session(), me="r1", done_key="skylight/r1/done/rover",
                       listens=("skylight/r1/plan",))
    part.ready()
    threading.Timer(0.2, part.offer, args=("skylight/r1/plan", "p1")).start()
    assert part.take(Tick(1, 1.0, {"skylight/r1/plan": 1})) == ["p1"]
    assert part.shortfalls == 0


def test_participant_says_done_with_what_it_sent():
    """The done message carries the step, the cumulative sent counts and the next due time."""
    from schemas.messages import decode

    session = _Session()
    part = Participant(session, me="r1", done_key="skylight/r1/done/rover",
                       listens=("skylight/r1/plan",))
    part.count_sent("skylight/r1/state", 2)
    part.done(Tick(7, 70.0, {}), 130.0)
    msg = decode("done", session.pubs["skylight/r1/done/rover"].sent[-1])
    assert (msg.step, msg.t_s, msg.next_due_s) == (7, 70.0, 130.0)
    assert msg.sent == {"skylight/r1/state": 2} and msg.listens == ["skylight/r1/plan"]


@pytest.mark.parametrize("kw", [{"hop_s": 0.0}, {"hop_s": 10.0, "max_step_s": 5.0},
                                {"hang_wall_s": 0.0}, {"hop_s": float("nan")}])
def test_params_refuse_bad_values(kw):
    """Lockstep parameters check themselves."""
    with pytest.raises(ValueError):
        LockstepParams(**kw)


class _Sample:
    def __init__(self, key: str, payload: str) -> None:
        self.key_expr, self._payload = key, payload.encode()

    @property
    def payload(self):
        return self

    def to_bytes(self) -> bytes:
        return self._payload


def test_an_on_demand_participant_steps_only_when_it_has_work():
    """The scheduler is in a step when it is due, when a report was sent to it since its
    last step (an ack never wakes it) or when everyone steps; the rover is in every step,
    and the runner waits only for those in the step."""
    from schemas.messages import StepDone, decode

    session = _Session()
    keys = {"skylight/r1/done/rover": "r1", "skylight/r1/done/scheduler": "scheduler-r1"}
    c = Conductor(session, keys, LockstepParams(hang_wall_s=5.0), on_demand=("scheduler-r1",))
    listens = {"r1": ["skylight/r1/plan", "skylight/r1/ack"],
               "scheduler-r1": ["skylight/r1/state", "skylight/r1/x/ack"]}
    sent = {"r1": {}, "scheduler-r1": {}}

    def done(pid: str, step: int, due: float | None, **more: int) -> None:
        sent[pid].update(more)
        key = next(k for k, v in keys.items() if v == pid)
        c._on_done(_Sample(key, StepDone(sender=pid, seq=step + 2, step=step, t_s=0.0,
                                         sent=dict(sent[pid]), listens=listens[pid],
                                         next_due_s=due).model_dump_json()))

    def stepped() -> set[str]:
        return set(decode("clock", session.pubs["skylight/clock"].sent[-1]).expect)

    for pid in keys.values():
        done(pid, -1, None)
    c.wait_joined(keys.values(), lambda: None, 5.0)
    plan = []
    for t, rover_sends, sched_due, want in [
            (0.0, {"skylight/r1/state": 1}, 5000.0, {"r1", "scheduler-r1"}),  # first step
            (1.0, {}, 5000.0, {"r1", "scheduler-r1"}),       # the report sent at t=0
            (100.0, {"skylight/r1/x/ack": 1}, None, {"r1"}),  # the rover's own work
            (101.0, {}, None, {"r1"}),                        # an ack wakes nobody
            (5000.0, {}, 9000.0, {"r1", "scheduler-r1"}),     # the scheduler's due
            (6000.0, {}, None, {"r1"})]:
        plan.append((t, want))
        done("r1", c.step, 200.0, **rover_sends)
        if "scheduler-r1" in want:
            done("scheduler-r1", c.step, sched_due)
        c.run_step(t, lambda: None)
        assert stepped() == want, t
    done("r1", c.step, None)
    done("scheduler-r1", c.step, None)
    c.run_step(7000.0, lambda: None, everyone=True)
    assert stepped() == {"r1", "scheduler-r1"}
    assert decode("clock", session.pubs["skylight/clock"].sent[-1]).expect["scheduler-r1"] \
        == {"skylight/r1/state": 1, "skylight/r1/x/ack": 1}


def test_participant_drops_a_message_its_sender_did_not_count():
    """A message over the link's limit is not counted by its sender (the link drops it); one
    that the bus delivers all the same is dropped, not taken in the place of a counted one."""
    part = Participant(_Session(), me="scheduler-r1", done_key="skylight/r1/done/scheduler",
                       listens=("skylight/r1/state",), max_message_bytes=70_000)
    part.ready()
    part.offer("skylight/r1/state", "huge", 2_000_000)
    part.offer("skylight/r1/state", "s1", 300)
    assert part.take(Tick(1, 1.0, {"skylight/r1/state": 1})) == ["s1"]
    assert part.oversize == 1
