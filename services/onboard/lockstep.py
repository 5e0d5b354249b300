"""Lockstep simulated time: the barrier between the mission runner and the processes it runs.

A simulated mission must not depend on how fast the machine is. In lockstep the mission runner
(the :class:`Conductor`) owns mission time and moves it in steps; each process that takes part
(a scheduler, a rover simulator: a :class:`Participant`) does all the work due up to the
step's time and says so before the clock moves on, as co-simulations do with a published
simulation time and per-participant acknowledgments. Wall time then only stretches a mission:
the same scenario, fault script and seeds give the same messages, plans and report.

The protocol, over the bus (``services.onboard.bus``: the keys, and the access rules that let
only the runner read the acknowledgments):

1. A participant declares its subscriptions, then publishes ``StepDone(step=-1)`` ("ready")
   on its own done key (``skylight/<rover>/done/rover`` or ``.../done/scheduler``), with the
   key expressions it ``listens`` to, and repeats it until the runner's steps include it.
2. The runner publishes ``Clock(step=k, t_s, rate=0, expect)`` on ``skylight/clock``. For each
   participant, ``expect`` says how many messages of each key it listens to were published
   before this step since it joined; the participant takes in exactly those (whatever order
   the bus delivered them in, and even when a faster peer's messages of step ``k`` are
   already in), applies them, does its work due up to ``t_s``, publishes its outputs and
   then ``StepDone(step=k, sent=..., next_due_s=...)``, where ``sent`` counts every message
   it has published per key since it started.
3. When every participant has sent its ``StepDone`` of step ``k``, the runner picks the next
   time: the earliest ``next_due_s`` of any participant or event of its own (a scheduler kill
   or restart), at most ``max_step_s`` ahead, and, when a message is on its way to a
   participant, one hop (``hop_s``, the mission-time latency of a message on the link) ahead
   (an ``ack`` excepted: it only stops re-sends, so it is taken in at the receiver's next
   step, whenever that is). Every step is at least one hop long, so a message arrives at
   least a hop after it was sent.

A participant that joins late (a restarted scheduler) sends "ready" between two steps, while
every other participant waits for the next one, so nothing it could have half-received is in
flight; its ``expect`` counts from its join.

Participants that hear nothing for ``hang_wall_s`` wall seconds, or a runner whose
participants do not answer, say so instead of hanging without a word.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from services.onboard.bus import (
    CLOCK_KEY,
    DEFAULT_MAX_MESSAGE_BYTES,
    LINK_OVERHEAD_BYTES,
    SeqCounter,
)

#: Wall seconds between two "ready" messages of a participant not yet included in the steps.
READY_EVERY_WALL_S = 0.5
#: Key suffixes of messages that need not reach their receiver before its next step of its
#: own: an ``ack`` only stops re-sends, and the re-send is itself a step of the sender's, by
#: which time the ack is taken in. Every other message makes the next step one hop away.
LAZY_SUFFIXES = ("/ack",)


@dataclass(frozen=True)
class LockstepParams:
    """How the runner steps mission time.

    Attributes
    ----------
    hop_s : float
        Mission seconds a message takes from one process to another (the least step).
    max_step_s : float
        Longest step, mission seconds, however idle every participant says it is.
    hang_wall_s : float
        Wall seconds the runner waits for the acknowledgments of one step before it gives up
        (a guard against a hung process, not a time limit of the mission).
    """

    hop_s: float = 1.0
    max_step_s: float = 21600.0
    hang_wall_s: float = 600.0

    def __post_init__(self) -> None:
        if not (self.hop_s > 0 and math.isfinite(self.hop_s)):
            raise ValueError(f"hop_s must be a positive number of mission seconds, got {self.hop_s}")
        if not self.max_step_s >= self.hop_s:
            raise ValueError(f"max_step_s ({self.max_step_s}) must be >= hop_s ({self.hop_s})")
        if not self.hang_wall_s > 0:
            raise ValueError(f"hang_wall_s must be > 0 wall seconds, got {self.hang_wall_s}")


@dataclass(frozen=True)
class Tick:
    """One step as a participant sees it: the step number, its mission time, and how many
    messages of each key it listens to it must have taken in (since it joined)."""

    step: int
    t_s: float
    expect: dict[str, int]


class Participant:
    """A process's side of the barrier (see the module docstring).

    Parameters
    ----------
    session : zenoh.Session
    me : str
        This process's sender id (the key of its ``Clock.expect`` entry).
    done_key : str
        Its ``StepDone`` key (``RoverKeys.rover_done`` / ``scheduler_done``).
    listens : sequence of str
        Key expressions whose messages it takes in step order (:meth:`offer` them).
    clock_sender : str
        The only sender whose ``Clock`` messages count (the mission runner).
    say : callable
        Log lines (a refused clock message, a wait past ``hang_wall_s``).
    hang_wall_s : float
        Wall seconds to wait for the messages a step expects before going on with a warning
        (a message lost on the way; shorter than the runner's own guard, so a loss is said
        and counted in ``shortfalls`` rather than stopping the mission).
    max_message_bytes : int
        The link's largest message (``BusSettings.max_message_bytes``). A sender counts no
        larger message as sent (``services.onboard.bus.fits_link``: the link drops it), so
        one that the bus delivers all the same is dropped here: taken in, it would stand in
        the place of a counted message, and which one depends on when each arrived.
    """

    def __init__(self, session: Any, *, me: str, done_key: str, listens: Sequence[str],
                 clock_sender: str = "mission", say: Callable[[str], None] | None = None,
                 hang_wall_s: float = 120.0,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> None:
        import zenoh

        self.me, self.listens = me, tuple(listens)
        self.max_message_bytes = max_message_bytes
        self.oversize = 0  # messages dropped as the link would have
        self.clock_sender = clock_sender
        self.say = say or (lambda _m: None)
        self.hang_wall_s = hang_wall_s
        self._cond = threading.Condition()
        self._fifo: dict[str, deque] = {k: deque() for k in self.listens}
        self._arrived: Counter[str] = Counter()  # since ready, per listened key
        self._taken: Counter[str] = Counter()
        self._other: deque = deque()  # messages of keys not in the barrier (ground commands)
        self._order = itertools.count()
        self._ticks: deque = deque()
        self._ready = False
        self.joined = False
        self.last_step = -1
        self.steps = 0  # steps this process took part in
        self.sent: Counter[str] = Counter()
        self.shortfalls = 0  # steps that went on without every expected message
        self.busy_wall_s = 0.0  # wall time spent on steps (from the tick to the done)
        self._tick_wall = 0.0
        self._seq = SeqCounter()
        self._pub = session.declare_publisher(done_key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        self._sub = session.declare_subscriber(CLOCK_KEY, self._on_clock)

    # --- inputs (Zenoh callback threads) ---
    def offer(self, key: str, item: Any, size_bytes: int = 0) -> None:
        """A message of ``size_bytes`` that arrived on ``key`` (``item``: whatever the service
        keeps of it)."""
        with self._cond:
            if not self._ready:
                return  # before "ready": published before this process joined, never expected
            if size_bytes + LINK_OVERHEAD_BYTES > self.max_message_bytes:
                self.oversize += 1  # never counted by its sender (see max_message_bytes)
                return
            if key in self._fifo:
                self._fifo[key].append((next(self._order), item))
                self._arrived[key] += 1
            else:
                self._other.append((next(self._order), item))
            self._cond.notify_all()

    def _on_clock(self, sample: Any) -> None:
        from schemas.messages import decode

        try:
            msg = decode("clock", sample.payload.to_bytes())
        except ValueError as exc:
            self.say(f"ignored a bad clock message: {exc}")
            return
        if msg.sender != self.clock_sender or msg.step is None:
            self.say(f"ignored a clock message from {msg.sender!r}: "
                     + ("not a lockstep step" if msg.step is None else "not the mission runner"))
            return
        with self._cond:
            self._ticks.append(msg)
            self._cond.notify_all()

    def count_sent(self, key: str, n: int = 1) -> None:
        """Count ``n`` messages this process published on ``key`` (every publish must)."""
        with self._cond:
            self.sent[key] += n

    # --- the step loop ---
    def ready(self, t_s: float = 0.0) -> None:
        """Say "ready" (again): subscriptions are declared, start-up is done."""
        with self._cond:
            self._ready = True
        self._publish(-1, t_s, None)

    def next_tick(self, stop: threading.Event) -> Tick | None:
        """The next step that includes this process (None once ``stop`` is set); re-sends
        "ready" until the runner includes it."""
        last_ready = time.monotonic()
        while not stop.is_set():
            with self._cond:
                while self._ticks:
                    msg = self._ticks.popleft()
                    if self.me in msg.expect and msg.step > self.last_step:
                        self.joined = True
                        self._tick_wall = time.perf_counter()
                        return Tick(msg.step, float(msg.t_s), dict(msg.expect[self.me]))
                self._cond.wait(0.05)
            if not self.joined and time.monotonic() - last_ready >= READY_EVERY_WALL_S:
                self.ready()
                last_ready = time.monotonic()
        return None

    def take(self, tick: Tick, stop: threading.Event | None = None) -> list[Any]:
        """Exactly the messages published before this step on the listened keys, and every
        other message that has arrived, in the order they arrived."""
        deadline = time.monotonic() + self.hang_wall_s
        with self._cond:
            while True:
                short = {k: n - self._taken[k] - len(self._fifo[k])
                         for k, n in tick.expect.items() if k in self._fifo}
                short = {k: v for k, v in short.items() if v > 0}
                if not short or (stop is not None and stop.is_set()):
                    break
                if time.monotonic() >= deadline:
                    self.shortfalls += 1
                    self.say(f"lockstep step {tick.step} (t={tick.t_s:.0f}s): still missing "
                             f"{short} after {self.hang_wall_s:.0f} wall s; going on without")
                    break
                self._cond.wait(0.05)
            got: list[tuple[int, Any]] = []
            for k, n in tick.expect.items():
                fifo = self._fifo.get(k)
                while fifo and self._taken[k] < n:
                    got.append(fifo.popleft())
                    self._taken[k] += 1
            got.extend(self._other)
            self._other.clear()
        got.sort(key=lambda x: x[0])
        return [item for _, item in got]

    def done(self, tick: Tick, next_due_s: float | None) -> None:
        """Say that every piece of work due up to ``tick.t_s`` is done."""
        self.last_step = tick.step
        self.steps += 1
        self._publish(tick.step, tick.t_s, next_due_s)
        self.busy_wall_s += time.perf_counter() - self._tick_wall

    def _publish(self, step: int, t_s: float, next_due_s: float | None) -> None:
        from schemas.messages import StepDone

        with self._cond:
            sent = dict(self.sent)
        due = None if next_due_s is None or not math.isfinite(next_due_s) \
            else max(0.0, float(next_due_s))
        msg = StepDone(sender=self.me, seq=self._seq(), step=step, t_s=max(0.0, t_s),
                       sent=sent, listens=list(self.listens), next_due_s=due)
        self._pub.put(msg.model_dump_json())

    def close(self) -> None:
        self.say(f"lockstep: {self.steps} steps (to step {self.last_step}), "
                 f"{self.busy_wall_s:.1f} wall s busy "
                 f"on them" + (f", {self.shortfalls} with messages missing"
                               if self.shortfalls else "")
                 + (f", {self.oversize} oversize messages dropped" if self.oversize else ""))
        self._sub.undeclare()
        self._pub.undeclare()


@dataclass
class _Member:
    listens: tuple[str, ...]
    sent: dict[str, int] = field(default_factory=dict)  # this incarnation's cumulative counts
    baseline: dict[str, int] = field(default_factory=dict)  # totals when it joined
    done_step: int = -2
    next_due_s: float | None = None
    done_wall: float = 0.0  # perf_counter when its last acknowledgment was taken in
    told: dict[str, int] = field(default_factory=dict)  # its expect at its last step


class Conductor:
    """The runner's side of the barrier: publishes steps, collects acknowledgments.

    Parameters
    ----------
    session : zenoh.Session
    done_keys : mapping of str to str
        Each participant's done key -> the sender id that alone may use it.
    params : LockstepParams
    sender : str
        The runner's sender id on ``skylight/clock``.
    on_demand : iterable of str
        Participants stepped only when they have something to do: their first step, a step
        at or past the ``next_due_s`` they gave, a message on a key they listen to (an ``ack``
        excepted) sent since their last step, or a step the runner gives to everyone. The
        rest take part in every step. A participant whose step with nothing to take in and
        nothing due changes nothing but its clock (a scheduler) can be on demand; a rover
        simulator, whose state moves with every step, cannot without changing the mission.
    """

    def __init__(self, session: Any, done_keys: dict[str, str], params: LockstepParams,
                 sender: str = "mission", on_demand: Iterable[str] = ()) -> None:
        import queue

        import zenoh

        self.params, self.sender = params, sender
        self._on_demand = frozenset(on_demand)
        self._done_keys = dict(done_keys)
        self._inbox: queue.Queue = queue.Queue()
        self._members: dict[str, _Member] = {}
        self._total: Counter[str] = Counter()
        self._seq = SeqCounter()
        self.step = 0
        self.t_s = 0.0
        self.steps_by_cause: Counter[str] = Counter()
        #: wall seconds of steps, each charged to the member whose acknowledgment came last
        self.waited_wall_s: defaultdict[str, float] = defaultdict(float)
        self.rejected = 0
        # BLOCK, as every report is (the default DROP may lose a step a participant then
        # waits for until hang_wall_s)
        self._clock = session.declare_publisher(CLOCK_KEY,
                                                encoding=zenoh.Encoding.APPLICATION_JSON,
                                                congestion_control=zenoh.CongestionControl.BLOCK)
        self._subs = [session.declare_subscriber(k, self._on_done) for k in self._done_keys]

    def _on_done(self, sample: Any) -> None:
        from schemas.messages import decode

        key = str(sample.key_expr)
        try:
            msg = decode("done", sample.payload.to_bytes())
        except ValueError:
            self.rejected += 1
            return
        if self._done_keys.get(key) != msg.sender:
            self.rejected += 1  # a StepDone must come from the participant its key names
            return
        self._inbox.put(msg)

    @property
    def members(self) -> tuple[str, ...]:
        return tuple(self._members)

    def leave(self, pid: str) -> None:
        """``pid`` is gone (killed): the steps no longer wait for it."""
        self._members.pop(pid, None)

    def _apply(self, msg: Any) -> None:
        pid = msg.sender
        mem = self._members.get(pid)
        if mem is None:
            if msg.step != -1:
                return  # a late word of a process that has left
            mem = _Member(listens=tuple(msg.listens))
            mem.baseline = {k: self._total[k] for k in mem.listens}
            self._members[pid] = mem
        for k, n in msg.sent.items():
            self._total[k] += max(0, n - mem.sent.get(k, 0))
        mem.sent = dict(msg.sent)
        if msg.step >= 0 and msg.step > mem.done_step:
            mem.done_step = msg.step
            mem.next_due_s = msg.next_due_s
            mem.done_wall = time.perf_counter()

    def _drain(self, block_s: float) -> None:
        import queue

        try:
            self._apply(self._inbox.get(timeout=block_s))
        except queue.Empty:
            return
        while True:
            try:
                self._apply(self._inbox.get_nowait())
            except queue.Empty:
                return

    def wait_joined(self, pids: Iterable[str], check: Callable[[], None],
                    timeout_wall_s: float) -> None:
        """Wait until every one of ``pids`` has said "ready" (``check`` raises if a process
        died); ``RuntimeError`` naming the missing ones after ``timeout_wall_s``."""
        want = set(pids)
        deadline = time.monotonic() + timeout_wall_s
        while not want <= set(self._members):
            check()
            if time.monotonic() >= deadline:
                missing = sorted(want - set(self._members))
                raise RuntimeError(f"{', '.join(missing)} did not join the lockstep clock "
                                   f"within {timeout_wall_s:.0f} wall s")
            self._drain(0.05)

    def expect(self) -> dict[str, dict[str, int]]:
        return {pid: {k: self._total[k] - mem.baseline.get(k, 0) for k in mem.listens}
                for pid, mem in self._members.items()}

    def _wanted(self, pid: str, mem: _Member, t_s: float, expect: dict[str, int]) -> bool:
        """Whether ``pid`` takes part in the step at ``t_s`` (see ``on_demand``)."""
        if pid not in self._on_demand or mem.done_step < 0:
            return True
        if mem.next_due_s is not None and mem.next_due_s <= t_s + 1e-9:
            return True
        return any(n > mem.told.get(k, 0) for k, n in expect.items()
                   if not k.endswith(LAZY_SUFFIXES))

    def run_step(self, t_s: float, check: Callable[[], None], *,
                 everyone: bool = False) -> tuple[float | None, bool]:
        """Publish the step at ``t_s`` and wait for the acknowledgment of every member that
        takes part in it (all of them with ``everyone``; see ``on_demand``).

        Returns the earliest ``next_due_s`` of the members (None: none has any) and whether a
        message is on its way to a member (published in this step on a key it listens to).
        """
        from schemas.messages import Clock

        before = dict(self._total)
        self.t_s = t_s
        expect = {pid: exp for pid, exp in self.expect().items()
                  if everyone or self._wanted(pid, self._members[pid], t_s, exp)}
        stepping = [self._members[pid] for pid in expect]
        msg = Clock(sender=self.sender, seq=self._seq(), t_s=t_s, rate=0.0, step=self.step,
                    expect=expect)
        wall0 = time.perf_counter()
        self._clock.put(msg.model_dump_json())
        deadline = time.monotonic() + self.params.hang_wall_s
        while any(m.done_step < self.step for m in stepping):
            check()
            if time.monotonic() >= deadline:
                late = sorted(p for p in expect if self._members[p].done_step < self.step)
                raise RuntimeError(f"lockstep step {self.step} at t={t_s:.0f}s: no word from "
                                   f"{', '.join(late)} within {self.params.hang_wall_s:.0f} "
                                   "wall s")
            self._drain(0.05)
        for pid, exp in expect.items():
            self._members[pid].told = exp
        self.step += 1
        listened = {k for m in self._members.values() for k in m.listens
                    if not k.endswith(LAZY_SUFFIXES)}
        in_flight = any(self._total[k] > before.get(k, 0) for k in listened)
        dues = [m.next_due_s for m in self._members.values() if m.next_due_s is not None]
        if expect:  # the step's wall time, charged to the member that answered last
            last = max(expect, key=lambda pid: self._members[pid].done_wall)
            self.waited_wall_s[last] += time.perf_counter() - wall0
        return (min(dues) if dues else None), in_flight

    def next_time(self, t_s: float, next_due_s: float | None, in_flight: bool,
                  events_s: Iterable[float], end_s: float) -> float:
        """The time of the next step after one at ``t_s`` (see the module docstring)."""
        p = self.params
        cands = [(t_s + p.max_step_s, "max_step"), (end_s, "end")]
        if next_due_s is not None:
            cands.append((next_due_s, "due"))
        cands += [(e, "event") for e in events_s if e > t_s]
        if in_flight:
            cands.append((t_s + p.hop_s, "message"))
        t_next, cause = min(cands)
        if t_next < t_s + p.hop_s:
            t_next, cause = t_s + p.hop_s, cause
        self.steps_by_cause[cause] += 1
        return min(t_next, end_s)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._clock.undeclare()
