"""Fault injection: a fault script resolved to mission times, and the injectors that apply it.

``schemas.faults`` validates the script; :func:`resolve_faults` turns fractions of the mission
into seconds. Three injectors then read the resolved faults, all seeded and driven by mission
time so a run is reproducible:

- :class:`RoverFaults` answers the rover simulator's questions (stuck? how slow? forced
  rejection? clock offset? malformed payloads due?);
- :class:`FaultyLink` sits on one direction of the rover-scheduler link and drops,
  duplicates, reorders, delays or black-holes what passes;
- :func:`malformed_payloads` makes the bad payloads of each variant.

The scheduler kill is a process fault: the mission runner applies it (``kill_schedule``).
"""

from __future__ import annotations

import heapq
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from schemas.faults import FaultScript, load_fault_script

if TYPE_CHECKING:
    from ground.geometry import FaultWindow

LINK_KINDS = ("drop", "duplicate", "reorder", "delay", "blackout")


@dataclass(frozen=True)
class ResolvedFault:
    """One fault at absolute mission times.

    ``start_s``/``end_s`` are seconds since mission start; ``end_s == start_s`` for instant
    faults (malformed, clock jump), and for ``scheduler_kill`` ``end_s`` is the restart time.
    ``params`` holds the kind's own fields (probability, speed_factor, ...).
    """

    index: int
    kind: str
    start_s: float
    end_s: float
    params: dict = field(default_factory=dict, compare=False)
    rover: str | None = None  # team missions: the rover it applies to (None = every one)

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def describe(self) -> str:
        extra = ", ".join(f"{k}={v}" for k, v in self.params.items() if k != "variants")
        span = (f"t={self.start_s:.0f}s" if self.end_s == self.start_s
                else f"t={self.start_s:.0f}..{self.end_s:.0f}s")
        who = f" on {self.rover}" if self.rover is not None else ""
        return f"{self.kind}{who} {span}" + (f" ({extra})" if extra else "")

    def applies_to(self, rover: str) -> bool:
        """Whether this fault hits ``rover`` (a fault naming no rover hits every one)."""
        return self.rover is None or self.rover == rover


def resolve_faults(script: FaultScript, mission_length_s: float) -> list[ResolvedFault]:
    """Absolute mission times for every fault of ``script``, sorted by start.

    Parameters
    ----------
    script : FaultScript
    mission_length_s : float
        The mission's length (``n_divisions * division_length_s``); ``*_frac`` times scale it.
    """
    if mission_length_s <= 0:
        raise ValueError(f"mission_length_s must be > 0, got {mission_length_s}")
    out = []
    for i, f in enumerate(script.fault):
        d = f.model_dump()
        at_s, at_frac = d.pop("at_s"), d.pop("at_frac")
        at = at_s if at_s is not None else at_frac * mission_length_s
        kind = d.pop("kind")
        rover = d.pop("rover", None)
        if d.get("images") is not None:  # a count-limited burst lasts until it is used up
            d.pop("duration_s"), d.pop("duration_frac")
            end = mission_length_s
        elif "duration_s" in d:
            dur_s, dur_f = d.pop("duration_s"), d.pop("duration_frac")
            end = at + (dur_s if dur_s is not None else dur_f * mission_length_s)
        elif kind == "scheduler_kill":
            down_s, down_f = d.pop("down_s"), d.pop("down_frac")
            end = at + (down_s if down_s is not None else down_f * mission_length_s)
        else:
            end = at
        out.append(ResolvedFault(i, kind, float(at), float(end), d, rover))
    return sorted(out, key=lambda f: (f.start_s, f.index))


def load_faults(path: str | Path | None, mission_length_s: float) -> tuple[FaultScript, list[ResolvedFault]]:
    """Load a TOML fault script (``None`` = no faults) and resolve it."""
    script = FaultScript() if path is None else load_fault_script(path)
    return script, resolve_faults(script, mission_length_s)


def flown_link(instance: Any, faults: Iterable[ResolvedFault]) -> Any:
    """The downlink the mission really has: the instance's windows with every
    ``downlink_lost`` fault's rate factor applied over its span (``planner.downlink.Link``);
    ``None`` for an instance without a data budget."""
    from planner.downlink import degraded, link_of

    if not instance.has_data_budget:
        return None
    spans = [(f.start_s, f.end_s, float(f.params.get("rate_factor", 0.0))) for f in faults
             if f.kind == "downlink_lost"]
    return degraded(link_of(instance), spans)


def kill_schedule(faults: Iterable[ResolvedFault],
                  rover: str | None = None) -> list[tuple[float, float]]:
    """(kill time, restart time) of each scheduler kill, in mission seconds, sorted; with
    ``rover``, only the kills that hit that rover's scheduler. The restart is the end of the
    fault's ``down`` plus its ``restart_delay_s`` (the boot)."""
    return sorted((f.start_s, f.end_s + float(f.params.get("restart_delay_s", 0.0)))
                  for f in faults if f.kind == "scheduler_kill"
                  and (rover is None or f.applies_to(rover)))


def for_rover(faults: Iterable[ResolvedFault], rover: str) -> list[ResolvedFault]:
    """The faults that hit ``rover`` (those naming it, and those naming no rover)."""
    return [f for f in faults if f.applies_to(rover)]


def loss_times(faults: Iterable[ResolvedFault]) -> dict[str, float]:
    """Rover id -> mission time it is lost (``rover_lost``; the earliest if named twice)."""
    out: dict[str, float] = {}
    for f in faults:
        if f.kind == "rover_lost" and f.rover is not None:
            out[f.rover] = min(out.get(f.rover, f.start_s), f.start_s)
    return out


class TeamLink:
    """Which team-mates a scheduler hears at mission time ``t_s`` under the team faults.

    A ``partition`` splits the team into its groups (a rover in no group is alone) for its
    duration: team messages (news, answers to catch-up queries, liveliness) between groups
    do not pass, in either direction; the receiver applies it, so a message sent inside a
    partition is lost to the other side, as it would be without a link. ``counts`` says how
    many were cut, for the report.
    """

    def __init__(self, faults: Iterable[ResolvedFault]) -> None:
        self._partitions = [f for f in faults if f.kind == "partition"]
        self.counts = {"cut": 0, "passed": 0}

    @staticmethod
    def _group(f: ResolvedFault, rover: str) -> str:
        for i, g in enumerate(f.params["groups"]):
            if rover in g:
                return f"group {i}"
        return f"alone {rover}"  # a group of its own

    def connected(self, a: str, b: str, t_s: float) -> bool:
        """Whether rovers ``a`` and ``b`` hear each other at ``t_s``."""
        return all(self._group(f, a) == self._group(f, b)
                   for f in self._partitions if f.active(t_s))

    def passes(self, sender: str, receiver: str, t_s: float) -> bool:
        """:meth:`connected`, counted."""
        ok = self.connected(sender, receiver, t_s)
        self.counts["passed" if ok else "cut"] += 1
        return ok

    def boundaries_s(self) -> list[float]:
        """Mission times at which who hears whom changes."""
        return sorted({t for f in self._partitions for t in (f.start_s, f.end_s)})


class RoverFaults:
    """What the faults do to the rover itself at mission time ``t_s``."""

    def __init__(self, faults: Iterable[ResolvedFault]):
        self._faults = [f for f in faults if f.kind not in LINK_KINDS
                        and f.kind not in ("scheduler_kill", "rover_lost", "partition")]
        self._malformed_sent: set[int] = set()
        # images still to reject per count-limited burst (a restarted rover starts them anew)
        self._burst_left = {f.index: int(f.params["images"]) for f in self._faults
                            if f.kind == "reject_burst" and f.params.get("images")}

    def _active(self, kind: str, t_s: float) -> list[ResolvedFault]:
        return [f for f in self._faults if f.kind == kind and f.active(t_s)]

    def stuck_until_s(self, t_s: float) -> float | None:
        """End of the stuck spell that holds the rover at ``t_s``, or ``None``."""
        spells = self._active("rover_stuck", t_s)
        return max(f.end_s for f in spells) if spells else None

    def speed_factor(self, t_s: float) -> float:
        """Multiplier on the planned driving speed at ``t_s`` (1 = as planned)."""
        factor = 1.0
        for f in self._active("rover_slow", t_s):
            factor *= f.params["speed_factor"]
        return factor

    def forced_rejection(self, t_s: float) -> str | None:
        """The reason the image taken now (at ``t_s``) is rejected, or ``None``. Call once per
        image: a count-limited burst uses one of its images up."""
        for f in self._active("reject_burst", t_s):
            left = self._burst_left.get(f.index)
            if left is None:
                return f.params["reason"]
            if left > 0:
                self._burst_left[f.index] = left - 1
                return f.params["reason"]
        return None

    def clock_offset_s(self, t_s: float) -> float:
        """Offset of the rover's message stamps from true time at ``t_s``, seconds."""
        return sum(f.params["jump_s"] for f in self._faults
                   if f.kind == "clock_jump" and f.start_s <= t_s)

    def malformed_due(self, t_s: float) -> list[ResolvedFault]:
        """Malformed-payload faults whose time has come and that were not yet sent (once each)."""
        due = [f for f in self._faults if f.kind == "malformed" and f.start_s <= t_s
               and f.index not in self._malformed_sent]
        self._malformed_sent.update(f.index for f in due)
        return due

    def mark_malformed_sent_before(self, t_s: float) -> None:
        """After a restart at ``t_s``, do not replay bad payloads already due before it."""
        self._malformed_sent.update(f.index for f in self._faults
                                    if f.kind == "malformed" and f.start_s < t_s)


class FaultyLink:
    """One direction of the rover-scheduler link under the link faults.

    Items are offered with the mission time at which they are sent; :meth:`pump` returns the
    items that arrive by mission time ``t_s``, in arrival order. With no active fault an item
    passes straight through (it is returned by the ``offer`` call itself).

    Counters (``dropped``, ``duplicated``, ``delayed``, ``reordered``, ``blacked_out``) say
    what was done, for the mission report.
    """

    def __init__(self, faults: Iterable[ResolvedFault], seed: int | tuple[int, ...] = 0):
        self._faults = [f for f in faults if f.kind in LINK_KINDS]
        self._rng = np.random.default_rng(seed)
        self._delayed: list[tuple[float, int, Any]] = []  # heap of (release_s, order, item)
        self._held: list[Any] = []
        self._held_window = 0
        self._order = 0
        self.counts = {"dropped": 0, "duplicated": 0, "delayed": 0, "reordered": 0,
                       "blacked_out": 0, "passed": 0}

    def _active(self, kind: str, t_s: float) -> list[ResolvedFault]:
        return [f for f in self._faults if f.kind == kind and f.active(t_s)]

    def offer(self, t_s: float, item: Any) -> list[Any]:
        """Send ``item`` at ``t_s``; returns what arrives now (possibly nothing, or twice)."""
        if self._active("blackout", t_s):
            self.counts["blacked_out"] += 1
            return []
        for f in self._active("drop", t_s):
            if self._rng.random() < f.params["probability"]:
                self.counts["dropped"] += 1
                return []
        copies = [item]
        for f in self._active("duplicate", t_s):
            if self._rng.random() < f.params["probability"]:
                copies.append(item)
                self.counts["duplicated"] += 1
        delays = self._active("delay", t_s)
        if delays:
            release = t_s + max(f.params["delay_s"] for f in delays)
            for c in copies:
                heapq.heappush(self._delayed, (release, self._order, c))
                self._order += 1
                self.counts["delayed"] += 1
            return self.pump(t_s)
        reorder = self._active("reorder", t_s)
        if reorder:
            self._held_window = reorder[0].params["window"]
            self._held.extend(copies)
            out = self.pump(t_s)
            if len(self._held) >= self._held_window:
                out += self._release_held()
            return out
        out = self.pump(t_s)
        self.counts["passed"] += len(copies)
        return out + copies

    def _release_held(self) -> list[Any]:
        held, self._held = self._held, []
        order = self._rng.permutation(len(held))
        if len(held) > 1 and np.all(order == np.arange(len(held))):
            order = order[::-1]  # a reorder fault that happens to keep the order tests nothing
        self.counts["reordered"] += len(held)
        return [held[i] for i in order]

    def pump(self, t_s: float) -> list[Any]:
        """Items whose delay has passed by ``t_s``; held (reordered) items once the fault ends."""
        out = []
        while self._delayed and self._delayed[0][0] <= t_s:
            out.append(heapq.heappop(self._delayed)[2])
        if self._held and not self._active("reorder", t_s):
            out += self._release_held()
        return out

    def next_release_s(self) -> float:
        """When the next delayed item arrives (``inf``: none is delayed; held, reordered items
        go when their fault ends, one of the rover's fault boundaries)."""
        return self._delayed[0][0] if self._delayed else math.inf

    @property
    def in_flight(self) -> int:
        """Items delayed or held, not yet delivered."""
        return len(self._delayed) + len(self._held)


def malformed_payloads(variant: str, good: dict, *, huge_bytes: int = 2_000_000) -> bytes:
    """A bad payload of ``variant`` built from a good message dict ``good``.

    ``not_json``: bytes that do not parse; ``wrong_version``: ``schema_version`` far in the
    future; ``wrong_types``: ``seq`` and ``t_s`` as strings of words; ``huge``: a valid-looking
    JSON object padded to ``huge_bytes`` (over any sane size limit).
    """
    if variant == "not_json":
        return b"\x00\xffnot json {" + b"}" * 3
    if variant == "wrong_version":
        return json.dumps({**good, "schema_version": 999}).encode()
    if variant == "wrong_types":
        bad = dict(good)
        bad["seq"] = "seven"
        if "t_s" in bad:
            bad["t_s"] = "noon"
        return json.dumps(bad).encode()
    if variant == "huge":
        return json.dumps({**good, "padding": "x" * huge_bytes}).encode()
    raise ValueError(f"unknown malformed variant {variant!r}; expected not_json, "
                     "wrong_version, wrong_types or huge")


def fault_windows(path: Path | None, mission_length_s: float) -> list[FaultWindow]:
    """The fault script at ``path`` as :class:`ground.geometry.FaultWindow` (none for None)."""
    from ground.geometry import FaultWindow

    if path is None:
        return []
    _, faults = load_faults(path, mission_length_s)
    return [FaultWindow(f.kind, f.start_s, f.end_s, f.describe()) for f in faults]
