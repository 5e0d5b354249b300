"""Puts a lockstep mission's reports back behind the clock of their step, at the ground.

In lockstep (``services.onboard.lockstep``) a rover reports what it did in a step only after it
has heard the runner's ``Clock`` of that step, so every report's stamp is at most the clock's
time. The ground hears both from the runner's router, but the router sends a clock to every
subscriber in turn, and on a loaded host the rover's answer to it can reach the ground before
the ground's own copy of the clock does: a few reports per lacus_mortis mission did, after
the ground's callbacks were put in arrival order (``services.onboard.bus.in_order``). Taken as
they came, those reports stood up to a step ahead of the ground's clock and were drawn at the
clock's time, under a false "stamps ahead of the mission clock" alert.

:class:`ClockOrder` holds such a report until a clock at or past its stamp has come, then
passes it on after that clock. The hold is short in both senses: at most ``hold_clocks``
clock messages (a report answers the step whose clock lost the race, so the next clock or
the one after covers it) and at most ``hold_wall_s`` wall seconds (no clock may come: the
mission's end). A report still ahead when its hold runs out is passed on as it is, and the
ground draws it at the clock with its alert: a rover whose own clock really is ahead (the
fault script's ``clock_jump``, six hours) must not wait for the clock to reach its stamp,
which in lockstep takes the runner only a fraction of a wall second and would draw its
reports hours after they happened. Everything that arrives behind a held message waits
behind it, so each sender's order is kept.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

#: Wall seconds a report stamped ahead of the ground's clock waits for that clock. A lockstep
#: step takes milliseconds of wall time; the clock that lost the race is that close behind.
HOLD_WALL_S = 0.25

#: Clock messages a report stamped ahead of the clock waits for.
HOLD_CLOCKS = 2

#: Mission seconds a stamp may lead the clock and still count as at it (float rounding).
_TOL_S = 1e-6

Item = tuple[str, str, Any]  # (rover, kind, message) as the ground station handles them


@dataclass
class _Held:
    item: Item
    t_s: float | None
    deadline_wall_s: float
    ahead: bool  # held for its own stamp, not only behind another
    clocks_left: int


class ClockOrder:
    """A reorder buffer keyed on the lockstep clock.

    Parameters
    ----------
    hold_wall_s : float
        Longest wall time a report waits for its step's clock.
    hold_clocks : int
        Most clock messages a report waits through for one at or past its stamp.
    now : callable
        The wall clock, monotonic seconds (a test's own).

    Notes
    -----
    Outside lockstep (no ``Clock`` with a ``step`` heard yet) nothing is held: a free-running
    clock gives no promise that a stamp is behind it.
    """

    def __init__(self, hold_wall_s: float = HOLD_WALL_S, hold_clocks: int = HOLD_CLOCKS,
                 now: Callable[[], float] = time.monotonic) -> None:
        if not hold_wall_s >= 0:
            raise ValueError(f"hold_wall_s must be >= 0 wall seconds, got {hold_wall_s}")
        if hold_clocks < 1:
            raise ValueError(f"hold_clocks must be >= 1, got {hold_clocks}")
        self.hold_wall_s, self.hold_clocks, self._now = float(hold_wall_s), hold_clocks, now
        self.clock_s: float | None = None
        self.lockstep = False
        self._held: deque[_Held] = deque()
        self.reordered = 0  # reports that waited for a clock and got it
        self.timed_out = 0  # reports still ahead of the clock when their hold ran out

    def push(self, rover: str, kind: str, msg: Any) -> list[Item]:
        """Take one message in arrival order; returns what may be handled now, in order."""
        item = (rover, kind, msg)
        if kind == "clock":
            self.clock_s = max(float(msg.t_s), self.clock_s or 0.0)
            self.lockstep = msg.step is not None
            for h in self._held:
                h.clocks_left -= 1
            return [item, *self._release()]
        t = getattr(msg, "t_s", None)
        stamp = None if t is None else float(t)
        ahead = self.lockstep and stamp is not None and self._ahead(stamp)
        if self._held or ahead:
            self._held.append(_Held(item, stamp, self._now() + self.hold_wall_s, ahead,
                                    self.hold_clocks))
            return self._release()
        return [item]

    def due(self) -> list[Item]:
        """What may be handled now that wall time has passed (holds run out)."""
        return self._release()

    def flush(self) -> list[Item]:
        """Everything held, in order (the station is stopping)."""
        out = [h.item for h in self._held]
        self._held.clear()
        return out

    def wait_s(self) -> float | None:
        """Wall seconds until the first hold runs out (None: nothing held)."""
        if not self._held:
            return None
        return max(0.0, self._held[0].deadline_wall_s - self._now())

    def __len__(self) -> int:
        return len(self._held)

    def _ahead(self, stamp: float) -> bool:
        return self.clock_s is not None and stamp > self.clock_s + _TOL_S

    def _release(self) -> list[Item]:
        out: list[Item] = []
        now = self._now()
        while self._held:
            h = self._held[0]
            if h.t_s is not None and self._ahead(h.t_s):
                if h.deadline_wall_s > now and h.clocks_left > 0:
                    break
                self.timed_out += 1
            elif h.ahead:
                self.reordered += 1
            out.append(self._held.popleft().item)
        return out
