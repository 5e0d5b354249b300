"""The ground station: watches one or more rovers over Zenoh and feeds a telemetry sink.

For each rover it subscribes to ``plan``, ``coverage``, ``state``, ``image`` and ``event`` (and
the shared ``skylight/clock``, and the scheduler's liveliness token, so a killed scheduler
shows when it dies rather than when it recovers), validates every payload with
``schemas.messages.decode`` and hands the messages, in arrival order and from one thread, to a
:class:`ground.scene.MissionLogger`. A late joiner first asks each rover's
``skylight/<rover>/plan/latest`` queryable for the plan in force.

Zenoh callbacks only enqueue (a bounded queue: a slow viewer drops samples, counted, rather
than stalling the network); the logging happens in :meth:`GroundStation.run`. Optionally every
valid message is also appended to a JSON-lines log (``{"rover", "kind", "message"}`` per line)
that ``skylight report`` reads.
"""

from __future__ import annotations

import json
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from services.onboard.bus import BusSettings, RoverKeys, in_order, query_json
from services.onboard.clock_order import ClockOrder
from services.onboard.signals import child_env, install_stop_handlers

#: Message kinds the ground station subscribes to, per rover.
WATCHED = ("plan", "coverage", "state", "image", "event")

#: How long a stopping station waits, after its sync, for the last callbacks' messages.
QUIET_AFTER_SYNC_S = 0.2

#: The kind under which the scheduler's liveliness changes reach the logger.
LIVELINESS = "liveliness"

EventCallback = Callable[[str], None]


@dataclass(frozen=True)
class GroundSettings:
    """Settings of one ground station run.

    Attributes
    ----------
    scenario : Path
        The scenario the rovers fly (prepared, or loaded from the cache): the pit to draw.
    rovers : tuple of str
        Rover ids to watch.
    target : str
        Telemetry target of ``ground.rerun_sink.open_sink``: ``spawn``, ``serve``, a
        ``.rrd`` path, a ``rerun+http://`` URL, or ``null``.
    bus : BusSettings
    message_log : Path or None
        JSON-lines file of every valid message received (for ``skylight report``).
    queue_size : int
        Samples held between the Zenoh callbacks and the logger; more are dropped and counted.
    query_timeout_s : float
        How long to wait for each rover's ``plan/latest`` at start.
    duration_s : float or None
        Stop after this many wall seconds (None: until SIGINT/SIGTERM).
    grpc_port, web_port : int or None
        Ports of the gRPC server and the web viewer with target ``serve`` (Rerun defaults).
    faults : Path or None
        The mission's fault script: its windows are drawn as timeline tracks.
    """

    scenario: Path
    rovers: tuple[str, ...] = ("r1",)
    target: str = "spawn"
    bus: BusSettings = field(default_factory=BusSettings)
    message_log: Path | None = None
    queue_size: int = 10_000
    query_timeout_s: float = 2.0
    duration_s: float | None = None
    grpc_port: int | None = None
    web_port: int | None = None
    faults: Path | None = None

    def __post_init__(self) -> None:
        if not self.rovers:
            raise ValueError("the ground station needs at least one rover id")
        if len(set(self.rovers)) != len(self.rovers):
            raise ValueError(f"rover ids repeat: {list(self.rovers)}")
        for r in self.rovers:
            RoverKeys(r)  # raises ValueError naming a bad id
        if self.queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {self.queue_size}")
        if self.query_timeout_s < 0:
            raise ValueError(f"query_timeout_s must be >= 0, got {self.query_timeout_s}")


class GroundStation:
    """Subscriptions of the watched rovers on an open session, and the logging loop.

    Parameters
    ----------
    session : zenoh.Session
    handle : callable(rover, kind, message)
        Where valid messages go (``MissionLogger.handle``), always from :meth:`run`'s thread.
    rovers : sequence of str
    queue_size : int
    on_invalid : callable(rover, kind, reason), optional
        Called (from :meth:`run`'s thread) for every payload that fails validation.
    message_log : text file, optional
        Every valid message is appended as one JSON line.
    """

    def __init__(self, session: Any, handle: Callable[[str, str, Any], None],
                 rovers: tuple[str, ...] | list[str], *, queue_size: int = 10_000,
                 on_invalid: Callable[[str, str, str], None] | None = None,
                 message_log: IO[str] | None = None) -> None:
        self.session, self.handle = session, handle
        self.rovers = tuple(rovers)
        self.on_invalid = on_invalid or (lambda *_: None)
        self.message_log = message_log
        self._queue: queue.Queue[tuple[str, str, bytes]] = queue.Queue(maxsize=queue_size)
        self.received = 0
        self.dropped = 0
        self.invalid = 0
        self.handled = 0
        #: lockstep reports that beat their step's clock here wait for it (see ClockOrder)
        self.order = ClockOrder()
        self._subs = []
        # the clock is shared; give it to the first rover's stream (it only moves time). It is
        # declared first: RecorderProcess.wait_subscribed probes the last rover's event key, so
        # every data subscription must be declared before that one (declared after it, the
        # clock's subscription could still be on its way when the first clock message went)
        self._subs.append(session.declare_subscriber(RoverKeys(self.rovers[0]).clock,
                                                     in_order(self._enqueue(self.rovers[0],
                                                                            "clock"))))
        for rover in self.rovers:
            keys = RoverKeys(rover)
            for kind in WATCHED:
                self._subs.append(session.declare_subscriber(
                    getattr(keys, kind), in_order(self._enqueue(rover, kind))))
            self._subs.append(session.liveliness().declare_subscriber(
                keys.liveliness, in_order(self._on_liveliness(rover)), history=True))

    def _on_liveliness(self, rover: str) -> Callable[[Any], None]:
        import zenoh

        def on_sample(sample: Any) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            try:
                self._queue.put_nowait((rover, LIVELINESS, b"1" if alive else b"0"))
            except queue.Full:
                self.dropped += 1
        return on_sample

    def _enqueue(self, rover: str, kind: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            self.received += 1
            try:
                self._queue.put_nowait((rover, kind, sample.payload.to_bytes()))
            except queue.Full:
                self.dropped += 1
        return on_sample

    def catch_up(self, timeout_s: float = 2.0) -> int:
        """Ask every rover's ``plan/latest`` queryable for the plan in force; returns how many
        plans were received (they are queued ahead of anything newer)."""
        n = 0
        for rover in self.rovers:
            for payload in query_json(self.session, RoverKeys(rover).plan_latest, timeout_s):
                self._process(rover, "plan", payload)
                n += 1
        return n

    def _process(self, rover: str, kind: str, payload: bytes) -> None:
        from schemas.messages import MessageError, decode

        if kind == LIVELINESS:  # no payload to validate, nothing to log for `report`
            from ground.mission_logger import SchedulerLiveliness

            msg: Any = SchedulerLiveliness(alive=payload == b"1")
        else:
            try:
                msg = decode(kind, payload)
            except (MessageError, ValueError) as exc:
                self.invalid += 1
                self.on_invalid(rover, kind, str(exc))
                return
        self._deliver(self.order.push(rover, kind, msg))

    def _deliver(self, items: list[tuple[str, str, Any]]) -> None:
        """Log and hand on messages in the order :class:`ClockOrder` gives them."""
        for rover, kind, msg in items:
            if self.message_log is not None and kind != LIVELINESS:
                self.message_log.write(json.dumps({"rover": rover, "kind": kind,
                                                   "message": msg.model_dump(mode="json")})
                                       + "\n")
            self.handle(rover, kind, msg)
            self.handled += 1

    def run(self, stop: threading.Event, *, until_s: float | None = None,
            poll_s: float = 0.1, sync_timeout_s: float = 2.0) -> None:
        """Log queued messages until ``stop`` is set (or the monotonic clock passes
        ``until_s``), then :meth:`sync` and drain what is queued."""
        while not stop.is_set() and (until_s is None or time.monotonic() < until_s):
            held = self.order.wait_s()
            try:
                item = self._queue.get(timeout=poll_s if held is None else min(poll_s, held))
            except queue.Empty:
                self._deliver(self.order.due())
                continue
            self._process(*item)
            self._deliver(self.order.due())
        self.sync(sync_timeout_s)
        # a subscription callback may still be putting what arrived before the answer (when
        # Zenoh ran each on a thread of its own, once, under load, a test saw a message
        # counted as received but not yet queued; they now run on the receiving thread, and
        # the quiet spell stays as a guard): take in whatever comes within it, then the rest
        while True:
            try:
                item = self._queue.get(timeout=QUIET_AFTER_SYNC_S)
            except queue.Empty:
                break
            self._process(*item)
        self.drain()

    def sync(self, timeout_s: float = 2.0) -> int:
        """Wait until every message the router forwarded to this station before now is in its
        queue; returns how many answers came back (0: nobody answered, nothing to wait for).

        A stop comes when the mission runner has seen every report acknowledged, but the same
        reports reach this station over its own link, which may lag behind the scheduler's on a
        loaded host: stopped at once, the recorder lost a rover's last image (twice in a team
        recording test). A query to the schedulers' ``plan/latest`` goes out now; its answer
        comes back over the same link and priority, behind everything the router queued for
        this station before it. The callbacks of those messages run on the receiving thread
        (``in_order``), and :meth:`run` still waits a quiet spell after the sync. The
        answers themselves are not logged again."""
        return sum(len(query_json(self.session, RoverKeys(rover).plan_latest, timeout_s))
                   for rover in self.rovers)

    def drain(self) -> None:
        """Log everything queued now, and everything held for a clock (it will not come)."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            self._process(*item)
        self._deliver(self.order.flush())

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()


def read_message_log(path: Path) -> Iterator[tuple[str, str, Any]]:
    """``(rover, kind, message)`` of a JSON-lines log written by the ground station.

    Messages are validated again (a log is input like any other); a bad line is an error
    naming the file and line.
    """
    from schemas.messages import MessageError, decode

    with path.open(encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
                rover, kind, body = obj["rover"], obj["kind"], obj["message"]
                msg = decode(kind, json.dumps(body).encode())
            except (ValueError, KeyError, TypeError, MessageError) as exc:
                raise ValueError(f"{path}:{lineno}: not a ground-station message line "
                                 f"({exc})") from None
            yield rover, kind, msg


def main(settings: GroundSettings, *, on_event: EventCallback | None = None,
         stop: threading.Event | None = None) -> int:
    """Run the ground station until SIGINT/SIGTERM, ``stop`` or ``duration_s``. Returns 0."""
    import zenoh

    from ground import paths
    from ground.blueprint import default_blueprint
    from ground.mission_logger import MissionLogger
    from ground.rerun_sink import open_sink
    from services.onboard.faults import fault_windows
    from services.pipeline.plan_io import scene_geometry
    from services.pipeline.prepare import prepare

    say = on_event or (lambda _msg: None)
    stop = stop or threading.Event()
    install_stop_handlers(stop)
    prep = prepare(settings.scenario)
    geom = scene_geometry(prep)
    try:
        faults = fault_windows(settings.faults, geom.mission_length_s)
    except ValueError as exc:  # a bad script is the user's to fix, not a traceback
        from services.pipeline.errors import UserError

        raise UserError(f"--faults {settings.faults}: {exc}") from None
    sink = open_sink(settings.target, grpc_port=settings.grpc_port, web_port=settings.web_port,
                     blueprint=default_blueprint(geom, rovers=settings.rovers,
                                                 live=not str(settings.target).endswith(".rrd"),
                                                 data_budget=prep.instance.has_data_budget))
    log_fh = None
    try:
        logger = MissionLogger(sink, geom, faults=faults)
        for rover in settings.rovers:
            logger.add_rover(rover)

        def invalid(rover: str, kind: str, reason: str) -> None:
            sink.log_text(paths.events(rover), f"ground: dropped invalid {kind}: {reason}",
                          level="WARN")
            say(f"invalid {kind} from {rover}: {reason}")

        if settings.message_log is not None:
            settings.message_log.parent.mkdir(parents=True, exist_ok=True)
            log_fh = settings.message_log.open("a", encoding="utf-8", buffering=1)  # lines
        with zenoh.open(settings.bus.to_config()) as session:
            station = GroundStation(session, logger.handle, settings.rovers,
                                    queue_size=settings.queue_size, on_invalid=invalid,
                                    message_log=log_fh)
            got = station.catch_up(settings.query_timeout_s)
            say(f"watching {', '.join(settings.rovers)} -> {settings.target} "
                f"({got} current plan{'s' if got != 1 else ''} fetched)")
            until = (time.monotonic() + settings.duration_s
                     if settings.duration_s is not None else None)
            station.run(stop, until_s=until)
            station.close()
            say(f"stopped: {station.received} received, {station.handled} logged, {station.invalid} invalid, "
                f"{station.dropped} dropped; {station.order.reordered} came before their "
                f"step's clock and waited for it, {station.order.timed_out} still ahead of it")
    finally:
        if log_fh is not None:
            log_fh.close()
        sink.close()  # finalises the .rrd even on SIGTERM (docker compose stop)
    return 0


# ----- commanding ----------------------------------------------------------------------------

@dataclass(frozen=True)
class CommandOutcome:
    """What became of a command.

    Attributes
    ----------
    acknowledged, refused : bool
        The scheduler answered with an Event of kind ``command`` (obeyed) or ``rejected``.
        Both False: no answer within the timeout.
    by : str
        Sender of the answer (``scheduler-<rover>``), empty without one.
    text : str
        The answer's text, or why there was none.
    wait_s : float
        Wall seconds from publishing to the answer (or to the timeout).
    seq : int
        The command's sequence number.
    """

    acknowledged: bool
    refused: bool
    by: str
    text: str
    wait_s: float
    seq: int


def _answers(event: Any, action: str, seq: int, ground_id: str) -> str | None:
    """``"ack"``/``"refused"`` if ``event`` answers our command, else None.

    The scheduler's refs name the command (``action``, and ``seq``/``sender`` where it gives
    them); refs it does not give are not held against the match.
    """
    refs = event.refs or {}
    if "seq" in refs and refs["seq"] != seq:
        return None
    if "sender" in refs and refs["sender"] != ground_id:
        return None
    if event.kind == "command" and refs.get("action", action) == action:
        return "ack"
    if event.kind == "rejected" and ("seq" in refs or str(refs.get("key", "")).endswith("/cmd")):
        return "refused"
    return None


def send_command(bus: BusSettings, rover: str, action: str, *, ground_id: str,
                 constraints: dict | None = None, match_shift: float | None = None,
                 match_view_angle_scale_deg: float | None = None,
                 timeout_s: float = 10.0) -> CommandOutcome:
    """Publish a :class:`schemas.messages.Command` and wait for the scheduler's Event.

    Raises ``ValueError`` (naming the field) for a command the schema refuses.
    """
    import zenoh
    from pydantic import ValidationError

    from schemas.messages import Command, Constraints, MessageError, decode
    from services.onboard.bus import SeqCounter

    keys = RoverKeys(rover)
    try:
        msg = Command(sender=ground_id, seq=SeqCounter()(), action=action,  # type: ignore[arg-type]
                      constraints=Constraints(**constraints) if constraints else None,
                      match_shift=match_shift,
                      match_view_angle_scale_deg=match_view_angle_scale_deg)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in err["loc"]) or "command"
        raise ValueError(f"command {action}: {where}: {err['msg']}") from None
    answers: queue.Queue[bytes] = queue.Queue()
    with zenoh.open(bus.to_config()) as session:
        sub = session.declare_subscriber(keys.event, lambda s: answers.put(s.payload.to_bytes()))
        pub = session.declare_publisher(keys.cmd, encoding=zenoh.Encoding.APPLICATION_JSON,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        t0 = time.monotonic()
        # wait for the route to the scheduler before publishing: a put with nobody matching
        # yet is lost, and the user would wait for nothing
        while not _matching(pub) and time.monotonic() - t0 < min(timeout_s / 2, 3.0):
            time.sleep(0.02)
        matched = _matching(pub)
        pub.put(msg.model_dump_json())
        sent = time.monotonic()
        deadline = t0 + timeout_s
        try:
            while (left := deadline - time.monotonic()) > 0:
                try:
                    payload = answers.get(timeout=left)
                except queue.Empty:
                    break
                try:
                    event = decode("event", payload)
                except MessageError:
                    continue
                if event.sender != f"scheduler-{rover}":
                    continue  # only this rover's scheduler answers for it (a forged event)
                verdict = _answers(event, action, msg.seq, ground_id)
                if verdict is not None:
                    return CommandOutcome(verdict == "ack", verdict == "refused", event.sender,
                                          event.text, time.monotonic() - sent, msg.seq)
        finally:
            pub.undeclare()
            sub.undeclare()
    why = ("no answer" if matched else f"nobody subscribes to {keys.cmd}")
    return CommandOutcome(False, False, "", why, time.monotonic() - sent, msg.seq)


# ----- a recorder process for other services -------------------------------------------------

def _matching(entity: Any) -> bool:
    """Whether a publisher (or querier) has a matching subscriber (or queryable) now.

    zenoh 1.10's ``matching_status`` is a ``MatchingStatus`` whose ``.matching`` answers; its
    type stub says ``bool``, and a ``MatchingStatus`` object is always truthy.
    """
    return bool(getattr(entity.matching_status, "matching"))  # noqa: B009 (stub is wrong)


class RecorderProcess:
    """``skylight ground`` as a child process on a given router: how the mission runner
    records a mission (``skylight mission --rerun out/mission.rrd``).

    Usage, inside the runner's ``with zenoh.open(...) as session`` and before it starts the
    scheduler and the rover::

        rec = RecorderProcess(scenario, "r1", "out/mission.rrd", endpoint)
        rec.start(session)      # returns once the recorder's subscriptions are visible
        ...                     # run the mission, drain

    or ``rec.launch()`` first, other start-up work, then ``rec.wait_subscribed(session)``.
        rec.stop()              # SIGINT: the recorder drains its queue and finalises the .rrd

    Logging happens in the child, so the runner's clock loop never waits for Rerun.
    """

    def __init__(self, scenario: Path, rover: str | Sequence[str], target: str | Path,
                 endpoint: str, *, message_log: Path | None = None, log_path: Path | None = None,
                 faults: Path | None = None, bus_args: Sequence[str] = ()) -> None:
        import sys

        rovers = [rover] if isinstance(rover, str) else list(rover)
        # bus_args: its TLS flags (--tls-dir ...), or --insecure on an open run
        self.argv = [sys.executable, "-m", "services.commands.cli", "ground", str(scenario),
                     *(x for r in rovers for x in ("--rover", r)), "--mode", "client",
                     "--connect", endpoint, *bus_args, "--quiet"]
        target = str(target)
        if target.endswith(".rrd"):
            self.argv += ["--save", target]
        elif target == "serve":
            self.argv += ["--serve"]
        elif target == "spawn":
            self.argv += ["--spawn"]
        else:
            self.argv += ["--connect-viewer", target]
        if message_log is not None:
            self.argv += ["--message-log", str(message_log)]
        if faults is not None:
            self.argv += ["--faults", str(faults)]
        self.keys = RoverKeys(rovers[-1])  # the probe: the last rover's subscriptions come last
        self.log_path = log_path
        self.proc: Any = None

    def start(self, session: Any, timeout_s: float = 60.0) -> None:
        """Start the child and wait until it subscribes to the rover's keys."""
        self.launch()
        self.wait_subscribed(session, timeout_s)

    def launch(self) -> None:
        """Start the child without waiting (it takes seconds to import and load the scene);
        call :meth:`wait_subscribed` before anything it must not miss. A plan published in
        between reaches it all the same: it asks ``plan/latest`` once subscribed."""
        import subprocess

        env = child_env()  # the recorder dies with the runner, however the runner ends
        out = self.log_path.open("w") if self.log_path is not None else subprocess.DEVNULL
        self.proc = subprocess.Popen(self.argv, stdout=out, stderr=subprocess.STDOUT, env=env)

    def wait_subscribed(self, session: Any, timeout_s: float = 60.0) -> None:
        """Wait until the launched child subscribes to the rover's keys.

        The probe is the ``event`` key, which only ground stations subscribe to: the
        scheduler's own subscriptions (state, image) would match at once.
        """
        probe = session.declare_publisher(self.keys.event)
        try:
            deadline = time.monotonic() + timeout_s
            while not _matching(probe):
                if self.proc.poll() is not None:
                    raise RuntimeError(f"the ground recorder exited with {self.proc.returncode} "
                                       f"at start ({' '.join(self.argv)})")
                if time.monotonic() > deadline:
                    self.proc.kill()
                    raise RuntimeError(f"the ground recorder did not subscribe within "
                                       f"{timeout_s:.0f} s")
                time.sleep(0.05)
        finally:
            probe.undeclare()

    def stop(self, timeout_s: float = 60.0) -> int:
        """SIGINT the child and wait for it (killed after ``timeout_s``); its exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except Exception:  # noqa: BLE001 - a hung recorder must not hang the mission
                self.proc.kill()
                self.proc.wait()
        return int(self.proc.returncode)
