"""Tests of services.onboard.clock_order: lockstep reports put back behind their step's clock."""

from __future__ import annotations

import pytest

from schemas.messages import Clock, RoverState
from services.onboard.clock_order import ClockOrder


class FakeWall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _clock(step: int | None, t_s: float) -> Clock:
    return Clock(sender="mission", seq=int(t_s), t_s=t_s, rate=0.0, step=step)


def _state(seq: int, t_s: float) -> RoverState:
    return RoverState(sender="r1", seq=seq, t_s=t_s, site="S0", mode="idle", battery_soc=0.9)


def _times(items) -> list[tuple[str, float]]:
    return [(kind, msg.t_s) for _, kind, msg in items]


def test_a_report_that_beat_its_clock_comes_after_it():
    order = ClockOrder(now=FakeWall())
    assert _times(order.push("r1", "clock", _clock(0, 0.0))) == [("clock", 0.0)]
    assert order.push("r1", "state", _state(1, 60.0)) == []  # its step's clock is on its way
    assert len(order) == 1
    assert _times(order.push("r1", "clock", _clock(1, 60.0))) == [("clock", 60.0),
                                                                 ("state", 60.0)]
    assert (order.reordered, order.timed_out, len(order)) == (1, 0, 0)


def test_what_arrives_behind_a_held_report_waits_behind_it():
    """A sender's order is kept: a report not ahead of the clock, arrived after a held one,
    is not handed on before it."""
    order = ClockOrder(now=FakeWall())
    order.push("r1", "clock", _clock(0, 0.0))
    assert order.push("r1", "state", _state(1, 60.0)) == []
    assert order.push("r1", "state", _state(2, 0.0)) == []
    out = order.push("r1", "clock", _clock(1, 60.0))
    assert [msg.seq for _, kind, msg in out if kind == "state"] == [1, 2]


def test_a_rover_whose_own_clock_is_ahead_waits_two_clocks_not_until_its_stamp():
    """A clock jump of six hours: the report goes on after two clocks, still ahead (the ground
    then draws it at the clock with its alert), instead of hours later."""
    order = ClockOrder(now=FakeWall())
    order.push("r1", "clock", _clock(0, 0.0))
    assert order.push("r1", "state", _state(1, 21_600.0 + 60.0)) == []
    assert _times(order.push("r1", "clock", _clock(1, 60.0))) == [("clock", 60.0)]
    assert _times(order.push("r1", "clock", _clock(2, 120.0))) == [("clock", 120.0),
                                                                  ("state", 21_660.0)]
    assert (order.reordered, order.timed_out) == (0, 1)


def test_a_hold_runs_out_in_wall_time_when_no_clock_comes():
    wall = FakeWall()
    order = ClockOrder(hold_wall_s=0.25, now=wall)
    order.push("r1", "clock", _clock(9, 900.0))
    assert order.push("r1", "state", _state(1, 960.0)) == []
    wall.t = 0.1
    assert order.due() == [] and order.wait_s() == pytest.approx(0.15)
    wall.t = 0.3
    assert _times(order.due()) == [("state", 960.0)]
    assert order.wait_s() is None and order.timed_out == 1


def test_nothing_is_held_outside_lockstep():
    """A free-running clock (no step) promises nothing about stamps: reports pass at once."""
    order = ClockOrder(now=FakeWall())
    order.push("r1", "clock", _clock(None, 0.0))
    assert _times(order.push("r1", "state", _state(1, 600.0))) == [("state", 600.0)]
    before_any_clock = ClockOrder(now=FakeWall())
    assert len(before_any_clock.push("r1", "state", _state(1, 600.0))) == 1


def test_flush_hands_on_everything_held_in_order():
    order = ClockOrder(now=FakeWall())
    order.push("r1", "clock", _clock(0, 0.0))
    order.push("r1", "state", _state(1, 60.0))
    order.push("r1", "liveliness", object())  # no stamp: waits behind the held report
    assert [kind for _, kind, _ in order.flush()] == ["state", "liveliness"]
    assert len(order) == 0


@pytest.mark.parametrize("kwargs", [{"hold_wall_s": -1.0}, {"hold_wall_s": float("nan")},
                                    {"hold_clocks": 0}])
def test_bad_holds_are_refused(kwargs):
    with pytest.raises(ValueError, match="hold_"):
        ClockOrder(**kwargs)
