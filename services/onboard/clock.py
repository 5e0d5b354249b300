"""Mission time for services: the wall clock, or a simulated clock that follows ``skylight/clock``.

Both answer :meth:`now_s` in seconds since mission start (``t_s``), the planner's time.

- :class:`WallClock`: real time, ``now_utc - mission_start_utc`` (an actual mission), with an
  optional rate for demos.
- :class:`SimClock`: the mission runner publishes ``Clock`` messages (``t_s``, ``rate``) like
  ROS ``/clock``; between two messages time runs on at ``rate`` from the last one, so a
  process does not stall when one message is late. Time never runs backwards: a clock message
  older than what was already shown is ignored (a restarted runner must not rewind services).
  :meth:`SimClock.observe` also lets a rover's reported ``t_s`` push time forward when no
  clock is published.
"""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime, timedelta


def parse_utc(text: str) -> datetime:
    """An ISO-8601 UTC time (``Z`` or an offset); ``ValueError`` naming the text otherwise."""
    try:
        t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"not an ISO-8601 time: {text!r}") from None
    if t.tzinfo is None:
        raise ValueError(f"time {text!r} has no timezone; write it in UTC with a trailing Z")
    return t.astimezone(UTC)


#: A clock message may move time ahead of where the receiver's clock already is by at most
#: this many mission seconds ...
CLOCK_JUMP_FLOOR_S = 3600.0
#: ... or this many wall seconds at the larger of the clock's and the message's rates (the
#: mission runner ticks 20 times a wall second: a legitimate tick is a few hundredths of a wall
#: second ahead of the extrapolated time, a stalled machine a second or so).
CLOCK_JUMP_WALL_S = 2.0


def clock_refusal(clock: SimClock, t_s: float, rate: float,
                  mission_end_s: float) -> tuple[str, str] | None:
    """Why a ``Clock`` message (``t_s``, ``rate``) must not be applied, as ``(field, reason)``,
    or None when it may.

    Refused: a time past the mission's end (the runner stops there; one forged 1e15 s would
    leave a service in the future for good), and, once the clock has had a message, a jump
    ahead of it beyond :data:`CLOCK_JUMP_FLOOR_S` or :data:`CLOCK_JUMP_WALL_S` at the rate.
    """
    if t_s > mission_end_s * 1.001 + CLOCK_JUMP_FLOOR_S:
        return "t_s", f"{t_s:.6g} s is past the mission's end ({mission_end_s:.6g} s)"
    if clock.updates:
        now = clock.now_s()
        bound = max(CLOCK_JUMP_FLOOR_S, CLOCK_JUMP_WALL_S * max(clock.rate, rate))
        if t_s - now > bound:
            return "t_s", (f"{t_s:.6g} s jumps {t_s - now:.6g} s ahead of the clock "
                           f"({now:.6g} s), beyond the bound of {bound:.6g} s")
    return None


class WallClock:
    """Mission time from the wall clock.

    Parameters
    ----------
    mission_start_utc : str
        ISO-8601 UTC of ``t_s = 0``.
    rate : float
        Mission seconds per wall second (1 for a real mission).
    """

    def __init__(self, mission_start_utc: str, rate: float = 1.0) -> None:
        if not rate > 0:
            raise ValueError(f"clock rate must be > 0, got {rate}")
        self._start = parse_utc(mission_start_utc)
        self._rate = rate
        self._wall0 = datetime.now(UTC)
        self._mono0 = time.monotonic()

    def now_s(self) -> float:
        elapsed = (self._wall0 - self._start).total_seconds() * self._rate \
            + (time.monotonic() - self._mono0) * self._rate
        return max(0.0, elapsed)

    @property
    def rate(self) -> float:
        return self._rate


class SimClock:
    """Mission time driven by ``Clock`` messages (and, optionally, observed report times).

    Parameters
    ----------
    t_s : float
        Mission time before the first message.
    rate : float
        Mission seconds per wall second before the first message (0 = stands still until told).
    """

    def __init__(self, t_s: float = 0.0, rate: float = 0.0) -> None:
        if t_s < 0 or rate < 0:
            raise ValueError(f"SimClock needs t_s >= 0 and rate >= 0, got {t_s}, {rate}")
        self._lock = threading.Lock()
        self._t_s, self._rate, self._mono = float(t_s), float(rate), time.monotonic()
        self._shown = float(t_s)
        self.updates = 0

    def _raw(self) -> float:
        return self._t_s + self._rate * (time.monotonic() - self._mono)

    def now_s(self) -> float:
        with self._lock:
            self._shown = max(self._shown, self._raw())
            return self._shown

    @property
    def rate(self) -> float:
        with self._lock:
            return self._rate

    def set(self, t_s: float, rate: float) -> bool:
        """Apply a clock message; returns False (ignored) if it would run time backwards."""
        if t_s < 0 or rate < 0:
            raise ValueError(f"clock message needs t_s >= 0 and rate >= 0, got {t_s}, {rate}")
        with self._lock:
            shown = max(self._shown, self._raw())
            self.updates += 1
            if t_s < shown - 1e-9:
                # keep the rate (a pause must still pause) but not the rewind
                self._t_s, self._rate, self._mono = shown, float(rate), time.monotonic()
                self._shown = shown
                return False
            self._t_s, self._rate, self._mono = float(t_s), float(rate), time.monotonic()
            self._shown = float(t_s)
            return True

    def observe(self, t_s: float) -> None:
        """Push time forward to at least ``t_s`` (a report from the rover proves it is that late)."""
        with self._lock:
            if t_s > self._raw():
                self._t_s, self._mono = float(t_s), time.monotonic()
                self._shown = max(self._shown, float(t_s))


def _duration(seconds: float) -> str:
    seconds = abs(seconds)
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def check_wall_clock_span(mission_start_utc: str, mission_length_s: float, *, rate: float = 1.0,
                          now_utc: datetime | None = None) -> str | None:
    """Whether a :class:`WallClock` started now falls inside the mission's span.

    A scheduler on the wall clock after its mission has ended would run with health "ok" and
    an empty plan, forever; before its start, its clock stands at ``t_s = 0`` until the start.

    Parameters
    ----------
    mission_start_utc : str
        ISO-8601 UTC of ``t_s = 0``.
    mission_length_s : float
        ``n_divisions * division_length_s``.
    rate : float
        Mission seconds per wall second of the clock.
    now_utc : datetime or None
        Now (default: the system clock); for tests.

    Returns
    -------
    str or None
        None inside the span; a warning with the times when the mission has not begun.

    Raises
    ------
    UserError
        The span is already over: the message gives the start, the end and now.
    """
    from services.pipeline.errors import UserError

    start = parse_utc(mission_start_utc)
    now = (now_utc or datetime.now(UTC)).astimezone(UTC).replace(microsecond=0)
    t_s = (now - start).total_seconds() * rate
    end = start + timedelta(seconds=mission_length_s / rate)
    span = f"{start.isoformat()} to {end.isoformat()}"
    if t_s >= mission_length_s:
        raise UserError(f"--clock wall: the mission ran from {span} (UTC); it is now "
                        f"{now.isoformat()}, {_duration((now - end).total_seconds())} after its "
                        "end, so there is nothing left to plan or fly. Use --clock sim (a "
                        "mission runner's clock), or a scenario whose start_utc is not past")
    if t_s < 0:
        return (f"--clock wall: the mission runs from {span} (UTC) and has not begun: it "
                f"starts in {_duration((start - now).total_seconds())}; until then mission "
                "time stays at t = 0 s")
    return None
