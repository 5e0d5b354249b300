"""The mission runner: a whole simulated mission, faster than real time, with a fault script.

It plays the part ROS's ``/clock`` plays in a simulation: it publishes mission time on
``skylight/clock`` (``schemas.messages.Clock``, ``clock_hz`` times a wall second) and every
process follows it. It starts the onboard scheduler and the rover simulator as two
subprocesses that meet through the runner's own Zenoh router on a free loopback port
(multicast scouting off; mutual TLS with the access rules and certificates made for the run,
unless ``insecure``: ``services.missions.run_bus``), kills and restarts the scheduler for each ``scheduler_kill`` fault
(the rover applies the other faults itself), and, once mission time has reached the end and
the rover's log is fully acknowledged, stops both with SIGINT.

What the run left behind (the rover's log, the scheduler's journal, the plans and coverage
seen on the wire) goes to ``services.missions.mission_audit``, which tallies the report
(:class:`~services.missions.mission_audit.MissionResult`): model value over time against the offline
plan, images, lost reports, plan checks, replan latencies and each fault's evidence. This
module only runs processes; it reads no table and decodes no payload of its own.

One lunar daylight (~1.28e6 s) at the default target of 30 wall seconds runs at ~43,000
mission seconds per wall second; a Mars scenario's night divisions pass with the rover asleep.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from planner.problem import Instance, save_instance
from scenarios import builtin
from schemas.faults import DATA_FAULT_KINDS, TEAM_FAULT_KINDS
from services.missions.mission_audit import (
    MissionResult,
    RunRecord,
    RunResult,
    audit_run,
    offline_plan,
)
from services.missions.run_bus import RunBus, cert_days, run_bus, run_security_note
from services.onboard.faults import kill_schedule, load_faults
from services.onboard.ground_station import RecorderProcess
from services.onboard.lockstep import Conductor, LockstepParams
from services.onboard.signals import child_env
from services.pipeline.team import load_mission_instance

EventCallback = Callable[[str], None]
#: Lockstep: wall seconds after which a counted offline solve is cut (a guard: it stops by
#: its count long before).
LOCKSTEP_OFFLINE_CAP_WALL_S = 600.0


class RunClock:
    """The clock settings one rover's mission (:class:`MissionSettings`) and a team's
    (``services.missions.mission_team.TeamMissionSettings``) share: the waits for the first
    plan and for the drain, their defaults, and the checks. Each is a frozen dataclass
    holding the fields below; the values mean the same in both."""

    scenario: Path | None
    rate: float | None
    target_wall_s: float
    clock: str
    drain_timeout_s: float | None
    startup_timeout_s: float | None
    clock_hz: float
    rerun: str | None
    #: With the ``wall`` clock, how long the first plan may take by default (wall s).
    WALL_START_S: ClassVar[float] = 30.0

    @property
    def drain_s(self) -> float:
        """``drain_timeout_s`` or its default: 7200 mission s in lockstep, 30 wall s."""
        if self.drain_timeout_s is not None:
            return self.drain_timeout_s
        return 7200.0 if self.clock == "lockstep" else 30.0

    @property
    def start_s(self) -> float:
        """``startup_timeout_s`` or its default: 3600 mission s in lockstep,
        :attr:`WALL_START_S` wall s."""
        if self.startup_timeout_s is not None:
            return self.startup_timeout_s
        return 3600.0 if self.clock == "lockstep" else self.WALL_START_S

    def check_clock(self) -> None:
        """Raise ``ValueError`` naming the first clock setting that cannot work."""
        if self.rerun is not None and self.scenario is None:
            raise ValueError("rerun recording needs a scenario file (an instance has no geometry)")
        if self.rate is not None and not self.rate > 0:
            raise ValueError(f"rate must be > 0 mission seconds per wall second, got {self.rate}")
        if not self.target_wall_s > 0:
            raise ValueError(f"target_wall_s must be > 0, got {self.target_wall_s}")
        if not self.clock_hz > 0 or not (self.drain_timeout_s is None or self.drain_timeout_s > 0):
            raise ValueError("clock_hz and drain_timeout_s must be > 0")
        if self.clock not in ("lockstep", "wall"):
            raise ValueError(f"clock must be 'lockstep' or 'wall', got {self.clock!r}")
        if self.startup_timeout_s is not None and not self.startup_timeout_s > 0:
            raise ValueError(f"startup_timeout_s must be > 0, got {self.startup_timeout_s}")


@dataclass(frozen=True)
class MissionSettings(RunClock):
    """Settings of one mission run (see the module docstring).

    Attributes
    ----------
    scenario, instance_path : Path or None
        Exactly one: a scenario file (prepared and cached) or an instance ``.npz``.
    faults : Path or None
        TOML fault script (None = none).
    report_dir : Path or None
        Where ``mission.json`` (and the runs' logs and databases) are written.
    rate : float or None
        Mission seconds per wall second; None = the mission's length / ``target_wall_s``.
    target_wall_s : float
        Wall time the mission should take when ``rate`` is None.
    compare_fault_free : bool
        Also run the same mission without faults and report the ratio.
    solver : str
        Solver of the offline plan (and named to the scheduler).
    solver_time_limit_s : float
        Wall-time limit of the offline plan (``wall``).
    offline_iterations : int
        Lockstep: the offline plan's budget in search iterations (``ils_iterations`` of the
        routing solver, OR-Tools rounds off), so the report's reference is the same on any
        machine.
    seed : int
        Seed of the rover's models and of the link faults.
    rover : str
    clock : str
        ``lockstep`` (default): the runner steps mission time and waits at each step for the
        scheduler and the rover to have done everything due (``services.onboard.lockstep``),
        so the mission is the same on any machine and under any load; ``wall``: a clock that
        runs at ``rate`` times wall time, as a hardware-in-the-loop run needs.
    lockstep : LockstepParams
        The steps: a message's hop, the longest step, the hang guard.
    drain_timeout_s : float
        After the end, how long to wait for every report to be acknowledged: mission seconds
        in lockstep (the clock runs on past the end for it), wall seconds with ``wall``.
    startup_timeout_s : float
        The scheduler's first plan must come within this: mission seconds from the start in
        lockstep, wall seconds before the clock starts with ``wall``.
    clock_hz : float
        Clock messages per wall second (``wall``).
    objective : str or None
        What the offline plan and the scheduler's repairs maximise (``optwind`` or ``model``,
        ``services.pipeline.objectives``). None: the default objective
        (``DEFAULT_OBJECTIVE``, the predicted reconstruction, as ``skylight plan``) where the
        instance has view geometry, OPTWIND where it has none. The report gives OPTWIND's
        figures either way, and under the model objective also what it predicts.
    scheduler_args : tuple of str
        Extra flags for ``skylight scheduler``.
    rover_args : tuple of str
        Extra flags for ``skylight rover-sim`` (``--render``: images judged by their pixels).
    rerun : str or None
        Record the (faulted) run for review in Rerun: a ``.rrd`` path, ``spawn`` or ``serve``.
        The recorder is ``skylight ground`` as a third process on the mission's router, so
        logging never slows the mission clock; it needs ``scenario`` (for the geometry).
    insecure : bool
        An open bus (plain TCP, no access rules) instead of mutual TLS with certificates made
        for the run.
    """

    scenario: Path | None = None
    instance_path: Path | None = None
    faults: Path | None = None
    report_dir: Path | None = None
    rate: float | None = None
    target_wall_s: float = 30.0
    compare_fault_free: bool = False
    solver: str = "routing"
    solver_time_limit_s: float = 5.0
    offline_iterations: int = 60
    seed: int = 0
    rover: str = "r1"
    clock: str = "lockstep"
    lockstep: LockstepParams = field(default_factory=LockstepParams)
    drain_timeout_s: float | None = None
    startup_timeout_s: float | None = None
    clock_hz: float = 20.0
    objective: str | None = None
    scheduler_args: tuple[str, ...] = ()
    rover_args: tuple[str, ...] = ()
    rerun: str | None = None
    insecure: bool = False

    def __post_init__(self) -> None:
        if (self.scenario is None) == (self.instance_path is None):
            raise ValueError("give exactly one of scenario and instance_path")
        self.check_clock()


# ----- processes ---------------------------------------------------------------------------


def _python() -> list[str]:
    return [sys.executable, "-m", "services.commands.cli"]


def _child_env() -> dict[str, str]:
    env = child_env()  # bound to this process: they die with it, SIGKILL included
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class _Proc:
    """A child process with its output in a log file."""

    def __init__(self, name: str, argv: list[str], log_path: Path):
        self.name, self.argv, self.log_path = name, argv, log_path
        self.exit_codes: list[int] = []
        self.p: subprocess.Popen | None = None

    def start(self, *, held: bool = False) -> None:
        """Start the process; ``held``: a scheduler that waits, loaded, for :meth:`release`
        (``--join-on-stdin``)."""
        log = open(self.log_path, "ab")  # noqa: SIM115 - handed to the child, closed below
        try:
            self.p = subprocess.Popen(self.argv + (["--join-on-stdin"] if held else []),
                                      stdout=log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.PIPE if held else subprocess.DEVNULL,
                                      env=_child_env())
        finally:
            log.close()

    def release(self) -> None:
        """Let a process started ``held`` go on (a no-op for one that was not)."""
        if self.p is not None and self.p.stdin is not None:
            try:
                self.p.stdin.write(b"go\n")
                self.p.stdin.close()
            except OSError:  # it has died: the caller's liveness check says so
                pass

    def alive(self) -> bool:
        return self.p is not None and self.p.poll() is None

    def kill(self) -> None:
        if self.p is not None:
            self.p.send_signal(signal.SIGKILL)
            self.exit_codes.append(self.p.wait())
            self.p = None

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGINT, then SIGKILL if it does not exit within ``timeout_s``."""
        if self.p is None:
            return
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.send_signal(signal.SIGKILL)
                self.p.wait()
        self.exit_codes.append(self.p.returncode)
        self.p = None

    def tail(self, n: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def remove_database(path: Path) -> None:
    """Remove a run's SQLite database (a journal, a rover's log) with its write-ahead files,
    so a run in a used folder starts from nothing."""
    for suffix in ("", "-wal", "-shm"):
        Path(str(path) + suffix).unlink(missing_ok=True)


def _service_clock(clock: str) -> str:
    """The ``--clock`` of a mission's services for the runner's clock."""
    return "lockstep" if clock == "lockstep" else "sim"


def scheduler_argv(inst_args: list[str], rover: str, journal: Path, endpoint: str,
                   solver: str, extra: tuple[str, ...], clock: str = "lockstep") -> list[str]:
    """The ``skylight scheduler`` command line of a mission's scheduler."""
    return [*_python(), "scheduler", *inst_args, "--rover", rover, "--journal", str(journal),
            "--clock", _service_clock(clock), "--solver", solver, "--mode", "client",
            "--connect", endpoint, *extra]


def rover_argv(inst_args: list[str], rover: str, outbox: Path, endpoint: str,
               faults: Path | None, seed: int, extra: tuple[str, ...] = (),
               clock: str = "lockstep") -> list[str]:
    """The ``skylight rover_sim`` command line of a mission's rover."""
    argv = [*_python(), "rover-sim", *inst_args, "--rover", rover, "--outbox", str(outbox),
            "--seed", str(seed), "--clock", _service_clock(clock), "--mode", "client",
            "--connect", endpoint]
    if faults is not None:
        argv += ["--faults", str(faults)]
    return argv + list(extra)


class _Observer:
    """The runner's subscriptions: plans and coverage as they are published."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.plans: list[bytes] = []
        self.coverage: list[bytes] = []
        self.startup: list[bytes] = []  # the scheduler's start-up timing events

    def on_event(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        if b'"what":"startup"' in payload:
            with self.lock:
                self.startup.append(payload)

    def cb(self, which: str) -> Callable[[Any], None]:
        store = getattr(self, which)

        def on_sample(sample: Any) -> None:
            with self.lock:
                store.append(sample.payload.to_bytes())
        return on_sample


def clock_ticker(session: Any) -> Callable[[float, float], None]:
    """The runner's wall clock on ``session`` (one rover's run or a team's):
    ``tick(t_s, rate)`` publishes mission time ``t_s`` on ``skylight/clock`` with ``rate``
    mission seconds per wall second (0: stopped), the messages numbered from 0."""
    from schemas.messages import Clock
    from services.onboard.bus import CLOCK_KEY, SeqCounter

    publisher = session.declare_publisher(CLOCK_KEY)
    seq = SeqCounter()

    def tick(t_s: float, rate: float) -> None:
        publisher.put(Clock(sender="mission", seq=seq(), t_s=t_s, rate=rate).model_dump_json())
    return tick


def launch_recorder(scenario: Path, rovers: str | Sequence[str], record_to: str | Path,
                    endpoint: str, work: Path, faults_path: Path | None,
                    bus_args: Sequence[str] = ()) -> RecorderProcess:
    """A mission's ground recorder (``skylight ground``) launched on its router, writing its
    message log and its own log into ``work``, with ``bus_args`` (its TLS flags,
    ``RunBus.child_args("ground")``); call ``wait_subscribed`` before the clock runs."""
    recorder = RecorderProcess(scenario, rovers, record_to, endpoint,
                               message_log=work / "messages.jsonl",
                               log_path=work / "recorder.log", faults=faults_path,
                               bus_args=bus_args)
    recorder.launch()
    return recorder


def run_once(settings: MissionSettings, inst: Instance, inst_args: list[str], work: Path,
             faults_path: Path | None, label: str, on_event: EventCallback,
             record_to: str | None = None, goal: Any = None) -> RunResult:
    """One mission: clock, scheduler and rover processes, faults, drain, then the tallies.
    With ``record_to``, a ground recorder (``skylight ground``) joins the mission's router
    before the scheduler starts and is stopped after the drain. The run's bus is mutual TLS
    with certificates of its own unless ``settings.insecure`` (``services.missions.run_bus``)."""
    if settings.objective is None:  # called without main(): the same default
        settings, goal = _resolve_objective(settings, inst)
    mission_length_s = inst.n_divisions * inst.division_length_s
    rate = settings.rate or mission_length_s / settings.target_wall_s
    _, faults = load_faults(faults_path, mission_length_s)
    kills = kill_schedule(faults, settings.rover)
    work.mkdir(parents=True, exist_ok=True)
    journal, outbox = work / "journal.sqlite", work / "rover.sqlite"
    remove_database(journal)
    remove_database(outbox)
    planned_wall_s = mission_length_s / rate + settings.start_s + settings.drain_s
    with run_bus((settings.rover,), insecure=settings.insecure,
                 min_days=cert_days(settings.clock, planned_wall_s)) as net:
        return _run_on(settings, inst, inst_args, work, faults_path, label, on_event,
                       record_to, net, journal, outbox, faults, kills, rate, goal)


def _run_on(settings: MissionSettings, inst: Instance, inst_args: list[str], work: Path,
            faults_path: Path | None, label: str, on_event: EventCallback,
            record_to: str | None, net: RunBus, journal: Path, outbox: Path, faults: Any,
            kills: list[tuple[float, float]], rate: float, goal: Any = None) -> RunResult:
    """:func:`run_once` on its bus ``net``; ``goal`` the objective the audit also reports
    (None: OPTWIND's figures only)."""
    import zenoh

    from services.onboard.bus import RoverKeys

    mission_length_s = inst.n_divisions * inst.division_length_s
    endpoint = net.endpoint
    sched = _Proc("scheduler", scheduler_argv(
        inst_args, settings.rover, journal, endpoint, settings.solver,
        ("--objective", str(settings.objective), *settings.scheduler_args,
         *net.child_args(f"scheduler-{settings.rover}")),
        settings.clock), work / "scheduler.log")
    rover = _Proc("rover", rover_argv(inst_args, settings.rover, outbox, endpoint, faults_path,
                                      settings.seed, (*settings.rover_args,
                                                      *net.child_args(settings.rover)),
                                      settings.clock),
                  work / "rover.log")
    obs = _Observer()
    notes: list[str] = []
    keys = RoverKeys(settings.rover)
    wall0 = time.monotonic()
    finished = False
    restarts = 0
    with zenoh.open(net.router.to_config()) as session:
        subs = [session.declare_subscriber(keys.plan, obs.cb("plans")),
                session.declare_subscriber(keys.coverage, obs.cb("coverage")),
                session.declare_subscriber(keys.event, obs.on_event)]
        tick = clock_ticker(session)
        recorder = None
        try:
            if record_to is not None:
                assert settings.scenario is not None  # checked in MissionSettings
                # starts beside the scheduler; waited for before the clock runs
                recorder = launch_recorder(Path(settings.scenario), settings.rover, record_to,
                                           endpoint, work, faults_path,
                                           net.child_args("ground"))
            if settings.clock == "lockstep":
                finished, restarts = _fly_lockstep(
                    settings, session, sched, rover, obs, outbox, kills, mission_length_s,
                    label, on_event, recorder, notes, endpoint)
            else:
                sched.start()
                rover.start()
                on_event(f"[{label}] scheduler and rover started on {endpoint}; waiting for a plan")
                deadline = time.monotonic() + settings.start_s
                # the clock starts once the scheduler has planned and the rover's log exists (a
                # rendering rover first builds its true pit)
                while not (obs.plans and outbox.exists()) and time.monotonic() < deadline:
                    if not sched.alive():
                        raise RuntimeError("the scheduler exited at start:\n" + sched.tail())
                    if not rover.alive():
                        raise RuntimeError("the rover simulator exited at start:\n" + rover.tail())
                    tick(0.0, 0.0)
                    time.sleep(0.05)
                if not obs.plans:
                    raise RuntimeError(f"no plan from the scheduler within "
                                       f"{settings.start_s:.0f} s:\n" + sched.tail())
                if not outbox.exists():
                    raise RuntimeError(f"no rover log from the rover within "
                                       f"{settings.start_s:.0f} s:\n" + rover.tail())
                if recorder is not None:
                    recorder.wait_subscribed(session)
                    on_event(f"[{label}] recording to {record_to}")
                on_event(f"[{label}] first plan; mission clock running at {rate:.0f}x")
                start = time.monotonic()
                pending_kills = list(kills)
                down_until: float | None = None
                period = 1.0 / settings.clock_hz
                while True:
                    t = min(mission_length_s, rate * (time.monotonic() - start))
                    tick(t, rate if t < mission_length_s else 0.0)
                    if pending_kills and down_until is None and t >= pending_kills[0][0]:
                        kill_at, restart_at = pending_kills.pop(0)
                        sched.kill()
                        down_until = restart_at
                        on_event(f"[{label}] t={t:.0f}s: SIGKILL scheduler (restart at "
                                 f"t={restart_at:.0f}s)")
                    if down_until is not None and t >= down_until:
                        sched.start()
                        restarts += 1
                        down_until = None
                        on_event(f"[{label}] t={t:.0f}s: scheduler restarted")
                    if down_until is None and not sched.alive():
                        notes.append(f"scheduler exited unexpectedly at t={t:.0f}s")
                        raise RuntimeError("the scheduler died:\n" + sched.tail())
                    if not rover.alive():
                        raise RuntimeError("the rover simulator died:\n" + rover.tail())
                    if t >= mission_length_s:
                        break
                    time.sleep(period)
                if down_until is not None:  # a kill whose restart falls after the end
                    sched.start()
                    restarts += 1
                on_event(f"[{label}] mission time over; draining the rover's log")
                from services.onboard.rover_outbox import read_stats

                drain_end = time.monotonic() + settings.drain_s
                time.sleep(0.3)  # the rover's last steps (it ticks every 10 ms) and its reports
                clean_polls = 0
                while time.monotonic() < drain_end:
                    tick(mission_length_s, 0.0)
                    clean_polls = clean_polls + 1 if read_stats(outbox)["unacked"] == 0 else 0
                    if clean_polls >= 3:
                        finished = True
                        break
                    time.sleep(0.1)
                if not finished:
                    notes.append(f"{read_stats(outbox)['unacked']} reports still unacknowledged "
                                 f"after {settings.drain_s:.0f} s of draining")
        finally:
            if recorder is not None:
                recorder.stop()
            on_event(f"[{label}] stopping the rover and the scheduler")
            rover.stop()
            sched.stop()
            del subs
    with obs.lock:
        wire_plans, wire_coverage = list(obs.plans), list(obs.coverage)
        startup = list(obs.startup)
    return audit_run(inst, RunRecord(
        label=label, faults_path=faults_path, faults=faults,
        wall_s=time.monotonic() - wall0, rate=rate, finished=finished, rover_log=outbox,
        journal=journal, rover=settings.rover, wire_plans=wire_plans,
        wire_coverage=wire_coverage, restarts=restarts,
        exit_codes={"scheduler": sched.exit_codes, "rover": rover.exit_codes}, notes=notes,
        clock=settings.clock, startup_events=startup), goal)


def _fly_lockstep(settings: MissionSettings, session: Any, sched: _Proc, rover: _Proc,
                  obs: _Observer, outbox: Path, kills: list[tuple[float, float]],
                  mission_length_s: float, label: str, on_event: EventCallback,
                  recorder: RecorderProcess | None, notes: list[str],
                  endpoint: str) -> tuple[bool, int]:
    """The mission in lockstep (``services.onboard.lockstep``): steps mission time, kills and
    restarts the scheduler at step boundaries, runs on past the end until every report is
    acknowledged (at most ``drain_timeout_s`` mission seconds). Returns (drained, restarts)."""
    from services.onboard.bus import RoverKeys
    from services.onboard.rover_outbox import read_stats

    keys = RoverKeys(settings.rover)
    sid = f"scheduler-{settings.rover}"
    params = settings.lockstep
    # the scheduler steps only when it has work (a report, something due): most steps are the
    # rover's alone; from the mission's end on everyone steps (the last coverage goes out)
    conductor = Conductor(session, {keys.rover_done: settings.rover, keys.scheduler_done: sid},
                          params, on_demand=(sid,))
    down_until: float | None = None

    def check() -> None:
        if down_until is None and not sched.alive():
            notes.append(f"scheduler exited unexpectedly at t={conductor.t_s:.0f}s")
            raise RuntimeError("the scheduler died:\n" + sched.tail())
        if not rover.alive():
            raise RuntimeError("the rover simulator died:\n" + rover.tail())

    try:
        sched.start()
        rover.start()
        on_event(f"[{label}] scheduler and rover started on {endpoint}; lockstep clock")
        conductor.wait_joined([settings.rover, sid], check, params.hang_wall_s)
        if recorder is not None:
            recorder.wait_subscribed(session)
        on_event(f"[{label}] scheduler and rover joined; mission clock running in lockstep")
        pending = list(kills)
        restarts, t, drain_end = 0, 0.0, mission_length_s + settings.drain_s
        finished = False
        wall0 = time.monotonic()
        while True:
            due, in_flight = conductor.run_step(t, check, everyone=t >= mission_length_s)
            if not obs.plans and t >= settings.start_s:
                raise RuntimeError(f"no plan from the scheduler within "
                                   f"{settings.start_s:.0f} mission s:\n"
                                   + sched.tail())
            if pending and down_until is None and t >= pending[0][0] - 1e-9:
                _kill_at, down_until = pending.pop(0)
                sched.kill()
                conductor.leave(sid)
                # its successor starts now and waits, loaded, for its mission time: the
                # restart then costs no process start in wall time (the journal is not
                # written while the scheduler is down)
                sched.start(held=True)
                on_event(f"[{label}] t={t:.0f}s: SIGKILL scheduler (restart at "
                         f"t={down_until:.0f}s)")
            elif down_until is not None and t >= down_until - 1e-9:
                sched.release()
                down_until = None  # from here a dead scheduler is an error of the run
                conductor.wait_joined([sid], check, params.hang_wall_s)
                restarts += 1
                on_event(f"[{label}] t={t:.0f}s: scheduler restarted")
            if t >= mission_length_s:
                if down_until is not None:  # a kill whose restart falls after the end
                    sched.release()
                    down_until = None
                    conductor.wait_joined([sid], check, params.hang_wall_s)
                    restarts += 1
                if read_stats(outbox)["unacked"] == 0:
                    finished = True
                    break
                if t >= drain_end:
                    notes.append(f"{read_stats(outbox)['unacked']} reports still "
                                 f"unacknowledged {settings.drain_s:.0f} mission s "
                                 "after the end")
                    break
                t = min(drain_end, t + max(params.hop_s, due - t if due is not None
                                           else params.hop_s))
                continue
            events = [k for k, _r in pending[:1]] + ([down_until] if down_until else [])
            t = conductor.next_time(t, due, in_flight, events, mission_length_s)
        causes = ", ".join(f"{k} {v}" for k, v in sorted(conductor.steps_by_cause.items()))
        waited = ", ".join(f"{p} {s:.1f} s" for p, s in sorted(conductor.waited_wall_s.items()))
        notes.append(f"lockstep: {conductor.step} steps in {time.monotonic() - wall0:.1f} wall s "
                     f"({causes}; waiting last on {waited})")
        if conductor.rejected:
            notes.append(f"lockstep: {conductor.rejected} step acknowledgments refused")
        return finished, restarts
    finally:
        conductor.close()


# ----- the whole mission -------------------------------------------------------------------


def _resolve_objective(settings: MissionSettings, inst: Instance
                       ) -> tuple[MissionSettings, Any]:
    """The settings with their objective named (None: the default objective where the
    instance has view geometry, OPTWIND where it has none) and its ``planner.objective``
    object (None for OPTWIND, the audit's own judge)."""
    from dataclasses import replace

    from services.pipeline.objectives import objective, objective_name_for

    name = objective_name_for(settings.objective, inst)
    return replace(settings, objective=name), (None if name == "optwind" else objective(name))


def main(settings: MissionSettings, on_event: EventCallback | None = None) -> MissionResult:
    """Run the mission (and the fault-free one if asked); write ``mission.json`` to
    ``report_dir`` when given. Returns the report."""
    say = on_event or (lambda _m: None)
    say(run_security_note(settings.insecure))
    inst = load_mission_instance(settings.scenario, settings.instance_path)
    if settings.faults is not None:  # fail early
        _, faults = load_faults(settings.faults, inst.n_divisions * inst.division_length_s)
        team_only = sorted({f.kind for f in faults if f.kind in TEAM_FAULT_KINDS})
        if team_only:
            from services.pipeline.errors import UserError

            raise UserError(f"{settings.faults}: {', '.join(team_only)} faults need a team "
                            "mission (a scenario with [[rovers]])")
        data_only = sorted({f.kind for f in faults if f.kind in DATA_FAULT_KINDS})
        if data_only and not inst.has_data_budget:
            from services.pipeline.errors import UserError

            raise UserError(f"{settings.faults}: {', '.join(data_only)} faults need a scenario "
                            "with a data budget (a [data] table: a downlink to lose)")
    settings, goal = _resolve_objective(settings, inst)
    keep = settings.report_dir is not None
    base = Path(settings.report_dir) if settings.report_dir is not None \
        else Path(tempfile.mkdtemp(prefix="skylight-mission-"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        # both children load the instance the runner has (no second prepare, same hash)
        npz = save_instance(inst, base / "instance.npz")
        inst_args = ["--instance", str(npz.resolve())]
        say(f"offline plan with {settings.solver}")
        params = None
        if settings.clock == "lockstep":  # counted, not timed: the same plan on any machine
            from services.onboard.scheduler import lockstep_solver_params

            params = lockstep_solver_params(settings.offline_iterations)
        offline = offline_plan(inst, settings.solver, settings.solver_time_limit_s
                               if params is None else LOCKSTEP_OFFLINE_CAP_WALL_S,
                               settings.seed, params, goal)
        run = run_once(settings, inst, inst_args, base / "run", settings.faults,
                       "faults" if settings.faults else "run", say, record_to=settings.rerun,
                       goal=goal)
        free = None
        if settings.compare_fault_free:
            free = run_once(settings, inst, inst_args, base / "fault_free", None, "fault-free",
                            say, goal=goal)
        result = MissionResult(
            scenario=str(settings.scenario or settings.instance_path), instance=inst.name,
            mission_length_s=inst.n_divisions * inst.division_length_s,
            n_divisions=inst.n_divisions, offline=offline, run=run, fault_free=free)
        if keep:
            (base / "mission.json").write_text(json.dumps(result.to_dict(), indent=2))
        return result
    finally:
        if not keep:
            shutil.rmtree(base, ignore_errors=True)


def demo_settings(report_dir: Path | None = None, *, wall_s: float = 4.0,
                  compare_fault_free: bool = True) -> MissionSettings:
    """A short, representative mission for ``make demo``: the tiny scenario (three divisions
    of a lunar morning) under the standard fault script (every fault once), ``wall_s`` wall
    seconds per run, plus the fault-free run to compare with. About 20 s in all on 2 cores."""
    return MissionSettings(scenario=builtin("tiny.toml"),
                           faults=builtin("faults", "standard.toml"),
                           report_dir=report_dir, target_wall_s=wall_s,
                           compare_fault_free=compare_fault_free, solver_time_limit_s=2.0)
