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
