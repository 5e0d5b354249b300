"""The team mission runner: one scheduler and one rover per team member, a fault script.

Like ``services.missions.mission`` (one rover), it publishes mission time on ``skylight/clock`` and
runs every process as a child on its own Zenoh router; here there is a scheduler and a rover
simulator *per rover of the team*, each scheduler with its own journal and plan, sharing
accepted views and commitments with the others (``services.onboard.scheduler_team``). Nothing central
plans or relays: the runner only keeps time and injects faults, and the mission goes on with
any subset of the rovers (the runner itself stands for the environment, not for a component
of the system).

Faults (``scenarios/faults/team.toml``): every single-rover fault, aimed at one rover by its
``rover`` field (each rover simulator applies those that hit it; the runner SIGKILLs and
restarts the scheduler named by ``scheduler_kill``); ``rover_lost`` (the runner SIGKILLs that
rover's simulator and scheduler for good); ``partition`` (each scheduler cuts the team news
across the partition's groups itself, ``services.onboard.faults.TeamLink``).

The audit (``services.missions.mission_team_audit``) reads what every rover left behind and reports
the team: value over time, whose images made each patch's pair, nothing accepted lost, every
plan checked.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

from planner.problem import Instance, save_instance
from planner.team import TeamInstance
from services.missions.mission import (
    RunClock,
    _Observer,
    _Proc,
    clock_ticker,
    launch_recorder,
    remove_database,
    rover_argv,
    scheduler_argv,
)
from services.missions.run_bus import RunBus, cert_days, run_bus, run_security_note
from services.onboard.faults import for_rover, kill_schedule, load_faults, loss_times
from services.onboard.lockstep import Conductor, LockstepParams

EventCallback = Callable[[str], None]


@dataclass(frozen=True)
class TeamMember:
    """One rover of the team: its id and its own instance (start site, speed, caps)."""

    rover: str
    instance: Instance


@dataclass(frozen=True)
class TeamMissionSettings(RunClock):
    """Settings of a team mission run.

    Attributes
    ----------
    scenario : Path or None
        The team scenario (for the recording's geometry and the report's name).
    faults : Path or None
        TOML fault script (None = none).
    report_dir : Path or None
        Where ``mission.json`` and each rover's logs and databases are written.
    rate : float or None
        Mission seconds per wall second; None = the mission's length / ``target_wall_s``.
    target_wall_s : float
    solver : str
        The schedulers' re-optimisation solver.
    seed : int
        Seed of the rovers' models (rover ``k`` gets ``seed + k``).
    keep_out_m : float
        The team's keep-out distance.
    alone_baseline : bool
        With a ``rover_lost`` fault: also fly the surviving rovers alone from the start (no
        faults) and report the team's value against theirs.
    clock : str
        ``lockstep`` (default) or ``wall``, as in ``services.missions.mission.MissionSettings``.
    lockstep : LockstepParams
    drain_timeout_s, startup_timeout_s, clock_hz : float
        As in ``services.missions.mission.MissionSettings`` (mission seconds in lockstep).
    scheduler_args, rover_args : tuple of str
        Extra flags for every scheduler / rover simulator.
    rerun : str or None
        Record the faulted run (every rover) through ``skylight ground``: a ``.rrd`` path,
        ``spawn`` or ``serve``; needs ``scenario``.
    insecure : bool
        An open bus instead of mutual TLS with certificates made for the run.
    """

    scenario: Path | None = None
    faults: Path | None = None
    report_dir: Path | None = None
    rate: float | None = None
    target_wall_s: float = 30.0
    solver: str = "greedy"
    seed: int = 0
    keep_out_m: float = 0.0
    alone_baseline: bool = True
    clock: str = "lockstep"
    lockstep: LockstepParams = field(default_factory=LockstepParams)
    drain_timeout_s: float | None = None
    startup_timeout_s: float | None = None
    clock_hz: float = 20.0
    scheduler_args: tuple[str, ...] = ()
    rover_args: tuple[str, ...] = ()
    rerun: str | None = None
    insecure: bool = False
    extra: dict = field(default_factory=dict, compare=False)

    #: With the ``wall`` clock the first plans may take twice one rover's wait by default:
    #: every scheduler's first plan waits for the plans of the rovers before it.
    WALL_START_S: ClassVar[float] = 60.0

    def __post_init__(self) -> None:
        self.check_clock()
        if self.keep_out_m < 0:
            raise ValueError(f"keep_out_m must be >= 0 m, got {self.keep_out_m}")


@dataclass
class TeamRunRecord:
    """What the runner knows of one team run when it ends (the audit reads the rest)."""

    label: str
    faults_path: Path | None
    wall_s: float
    rate: float
    finished: bool
    work: Path
    rovers: list[str]
    lost: dict[str, float]  # rover -> mission time it was lost
    restarts: dict[str, int]
    exit_codes: dict[str, dict[str, list[int]]]
    wire_plans: dict[str, list[bytes]]
    wire_coverage: dict[str, list[bytes]]
    notes: list[str] = field(default_factory=list)

    def journal(self, rover: str) -> Path:
        return self.work / rover / "journal.sqlite"

    def rover_log(self, rover: str) -> Path:
        return self.work / rover / "rover.sqlite"


def run_team_once(settings: TeamMissionSettings, team: Sequence[TeamMember], work: Path,
                  faults_path: Path | None, label: str, on_event: EventCallback,
                  record_to: str | None = None) -> TeamRunRecord:
    """One team mission: clock, a scheduler and a rover per member, faults, drain.

    Raises ``RuntimeError`` when a process that should be alive died (its log tail says why)
    or nothing came up in time. The run's bus is mutual TLS with certificates of its own
    unless ``settings.insecure`` (``services.missions.run_bus``)."""
    length_s = team[0].instance.n_divisions * team[0].instance.division_length_s
    planned_wall_s = length_s / (settings.rate or length_s / settings.target_wall_s) \
        + settings.start_s + settings.drain_s
    with run_bus(tuple(mb.rover for mb in team), insecure=settings.insecure,
                 min_days=cert_days(settings.clock, planned_wall_s)) as net:
        return _run_team_on(settings, team, work, faults_path, label, on_event, record_to, net)


def _run_team_on(settings: TeamMissionSettings, team: Sequence[TeamMember], work: Path,
                 faults_path: Path | None, label: str, on_event: EventCallback,
                 record_to: str | None, net: RunBus) -> TeamRunRecord:
    """:func:`run_team_once` on its bus ``net``."""
    import zenoh

    from services.onboard.bus import RoverKeys
    from services.onboard.rover_outbox import read_stats

    inst0 = team[0].instance
    mission_length_s = inst0.n_divisions * inst0.division_length_s
    rate = settings.rate or mission_length_s / settings.target_wall_s
    _, faults = load_faults(faults_path, mission_length_s)
    ids = [mb.rover for mb in team]
    unknown = sorted({f.rover for f in faults if f.rover is not None} - set(ids))
    if unknown:
        raise ValueError(f"{faults_path}: faults name rovers {unknown}, not in the team {ids}")
    lost_at = {r: t for r, t in loss_times(faults).items() if r in ids}
    endpoint = net.endpoint
    team_arg = ",".join(ids)
    scheds: dict[str, _Proc] = {}
    rovers: dict[str, _Proc] = {}
    outboxes: dict[str, Path] = {}
    for k, mb in enumerate(team):
        d = work / mb.rover
        d.mkdir(parents=True, exist_ok=True)
        journal, outbox = d / "journal.sqlite", d / "rover.sqlite"
        remove_database(journal)
        remove_database(outbox)
        outboxes[mb.rover] = outbox
        npz = save_instance(mb.instance, d / "instance.npz")
        args = ["--instance", str(npz.resolve())]
        extra = ("--team", team_arg, "--keep-out", str(settings.keep_out_m),
                 *(("--faults", str(faults_path)) if faults_path else ()),
                 *settings.scheduler_args, *net.child_args(f"scheduler-{mb.rover}"))
        scheds[mb.rover] = _Proc(f"scheduler-{mb.rover}", scheduler_argv(
            args, mb.rover, journal, endpoint, settings.solver, extra, settings.clock),
            d / "scheduler.log")
        rovers[mb.rover] = _Proc(mb.rover, rover_argv(
            args, mb.rover, outbox, endpoint, faults_path, settings.seed + k,
            (*settings.rover_args, *net.child_args(mb.rover)), settings.clock),
            d / "rover.log")
    observers = {r: _Observer() for r in ids}
    ready: set[str] = set()  # schedulers whose first re-optimisation is done

    def watch_events(rover: str) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            try:
                refs = json.loads(sample.payload.to_bytes()).get("refs", {})
            except (ValueError, AttributeError):
                return
            if isinstance(refs, dict) and refs.get("what") == "first_reoptimise":
                ready.add(rover)
        return cb
    notes: list[str] = []
    restarts = dict.fromkeys(ids, 0)
    lost: dict[str, float] = {}
    kills = {r: kill_schedule(for_rover(faults, r), r) for r in ids}
    wall0 = time.monotonic()
    finished = False
    with zenoh.open(net.router.to_config()) as session:
        subs = []
        for r in ids:
            keys = RoverKeys(r)
            subs.append(session.declare_subscriber(keys.plan, observers[r].cb("plans")))
            subs.append(session.declare_subscriber(keys.coverage, observers[r].cb("coverage")))
            subs.append(session.declare_subscriber(keys.event, watch_events(r)))
        tick = clock_ticker(session)
        recorder = None
        try:
            if record_to is not None:
                assert settings.scenario is not None  # checked in the settings
                recorder = launch_recorder(Path(settings.scenario), ids, record_to, endpoint,
                                           work, faults_path, net.child_args("ground"))
            if settings.clock == "lockstep":
                finished = _fly_team_lockstep(
                    settings, session, ids, scheds, rovers, observers, outboxes, kills,
                    lost_at, lost, restarts, mission_length_s, label, on_event, recorder,
                    notes)
            else:
                for r in ids:
                    scheds[r].start()
                    rovers[r].start()
                on_event(f"[{label}] {len(ids)} schedulers and rovers started on {endpoint}")
                deadline = time.monotonic() + settings.start_s
                # the clock starts once every scheduler has planned and re-optimised once (each
                # first plan waits for the plans of the rovers before it) and every rover's log
                # exists
                while time.monotonic() < deadline:
                    if all(observers[r].plans and outboxes[r].exists() and r in ready
                           for r in ids):
                        break
                    for r in ids:
                        for p in (scheds[r], rovers[r]):
                            if not p.alive():
                                raise RuntimeError(f"{p.name} exited at start:\n" + p.tail())
                    tick(0.0, 0.0)
                    time.sleep(0.05)
                else:
                    missing = [r for r in ids if not observers[r].plans]
                    if missing:
                        raise RuntimeError(f"no first plan from {missing} within "
                                           f"{settings.start_s:.0f} s")
                    notes.append(f"the clock started without the first re-optimisation of "
                                 f"{sorted(set(ids) - ready)} (not within "
                                 f"{settings.start_s:.0f} s)")
                if recorder is not None:
                    recorder.wait_subscribed(session)
                    on_event(f"[{label}] recording to {record_to}")
                on_event(f"[{label}] first plans; mission clock running at {rate:.0f}x")
                start = time.monotonic()
                down_until: dict[str, float] = {}
                period = 1.0 / settings.clock_hz
                while True:
                    t = min(mission_length_s, rate * (time.monotonic() - start))
                    tick(t, rate if t < mission_length_s else 0.0)
                    for r in ids:
                        if r in lost:
                            continue
                        if r in lost_at and t >= lost_at[r]:
                            rovers[r].kill()
                            scheds[r].kill()
                            lost[r] = t
                            down_until.pop(r, None)
                            on_event(f"[{label}] t={t:.0f}s: rover {r} lost (SIGKILL rover and "
                                     "scheduler, for good)")
                            continue
                        if kills[r] and r not in down_until and t >= kills[r][0][0]:
                            _kill_at, restart_at = kills[r].pop(0)
                            scheds[r].kill()
                            down_until[r] = restart_at
                            on_event(f"[{label}] t={t:.0f}s: SIGKILL scheduler-{r} (restart at "
                                     f"t={restart_at:.0f}s)")
                        if r in down_until and t >= down_until[r]:
                            scheds[r].start()
                            restarts[r] += 1
                            del down_until[r]
                            on_event(f"[{label}] t={t:.0f}s: scheduler-{r} restarted")
                        if r not in down_until and not scheds[r].alive():
                            raise RuntimeError(f"scheduler-{r} died:\n" + scheds[r].tail())
                        if not rovers[r].alive():
                            raise RuntimeError(f"rover {r} died:\n" + rovers[r].tail())
                    if t >= mission_length_s:
                        break
                    time.sleep(period)
                for r in list(down_until):  # a kill whose restart falls after the end
                    scheds[r].start()
                    restarts[r] += 1
                on_event(f"[{label}] mission time over; draining the rovers' logs")
                live = [r for r in ids if r not in lost]
                drain_end = time.monotonic() + settings.drain_s
                time.sleep(0.3)
                clean_polls = 0
                while time.monotonic() < drain_end:
                    tick(mission_length_s, 0.0)
                    clean = all(read_stats(outboxes[r])["unacked"] == 0 for r in live)
                    clean_polls = clean_polls + 1 if clean else 0
                    if clean_polls >= 3:
                        finished = True
                        break
                    time.sleep(0.1)
                if not finished:
                    left = {r: read_stats(outboxes[r])["unacked"] for r in live}
                    notes.append(f"reports still unacknowledged after {settings.drain_s:.0f}"
                                 f" s of draining: {left}")
                # the team news of the last images: one heartbeat period for every scheduler to
                # share them (they share within ms of applying; this is the slack for a loaded host)
                time.sleep(1.0)
        finally:
            if recorder is not None:
                recorder.stop()
            on_event(f"[{label}] stopping the rovers and the schedulers")
            for r in ids:
                rovers[r].stop()
                scheds[r].stop()
            del subs
    plans, coverage = {}, {}
    for r in ids:
        with observers[r].lock:
            plans[r], coverage[r] = list(observers[r].plans), list(observers[r].coverage)
    return TeamRunRecord(
        label=label, faults_path=faults_path, wall_s=time.monotonic() - wall0, rate=rate,
        finished=finished, work=work, rovers=ids, lost=lost, restarts=restarts,
        exit_codes={r: {"scheduler": scheds[r].exit_codes, "rover": rovers[r].exit_codes}
                    for r in ids},
        wire_plans=plans, wire_coverage=coverage, notes=notes)


def _fly_team_lockstep(settings: TeamMissionSettings, session: Any, ids: list[str],
                       scheds: dict[str, _Proc], rovers: dict[str, _Proc],
                       observers: dict[str, _Observer], outboxes: dict[str, Path],
                       kills: dict[str, list[tuple[float, float]]], lost_at: dict[str, float],
                       lost: dict[str, float], restarts: dict[str, int],
                       mission_length_s: float, label: str, on_event: EventCallback,
                       recorder: Any, notes: list[str]) -> bool:
    """The team mission in lockstep (``services.onboard.lockstep``); kills, restarts and
    losses at step boundaries; after the end, steps on until every live rover's log is
    acknowledged and the schedulers have shared their last news. Returns whether it drained."""
    from services.onboard.bus import RoverKeys
    from services.onboard.rover_outbox import read_stats

    params = settings.lockstep
    done_keys = {}
    for r in ids:
        done_keys[RoverKeys(r).rover_done] = r
        done_keys[RoverKeys(r).scheduler_done] = f"scheduler-{r}"
    conductor = Conductor(session, done_keys, params)
    down_until: dict[str, float] = {}

    def check() -> None:
        for r in ids:
            if r in lost:
                continue
            if r not in down_until and not scheds[r].alive():
                raise RuntimeError(f"scheduler-{r} died:\n" + scheds[r].tail())
            if not rovers[r].alive():
                raise RuntimeError(f"rover {r} died:\n" + rovers[r].tail())

    try:
        for r in ids:
            scheds[r].start()
            rovers[r].start()
        on_event(f"[{label}] {len(ids)} schedulers and rovers started; lockstep clock")
        conductor.wait_joined([*ids, *(f"scheduler-{r}" for r in ids)], check,
                              params.hang_wall_s)
        if recorder is not None:
            recorder.wait_subscribed(session)
        on_event(f"[{label}] every process joined; mission clock running in lockstep")
        t, drain_end, quiet = 0.0, mission_length_s + settings.drain_s, 0
        wall0 = time.monotonic()
        finished = False
        while True:
            due, in_flight = conductor.run_step(t, check)
            missing = [r for r in ids if r not in lost and not observers[r].plans]
            if missing and t >= settings.start_s:
                raise RuntimeError(f"no first plan from {missing} within "
                                   f"{settings.start_s:.0f} mission s")
            for r in ids:
                if r in lost:
                    continue
                if r in lost_at and t >= lost_at[r] - 1e-9:
                    rovers[r].kill()
                    scheds[r].kill()
                    conductor.leave(r)
                    conductor.leave(f"scheduler-{r}")
                    lost[r] = t
                    down_until.pop(r, None)
                    on_event(f"[{label}] t={t:.0f}s: rover {r} lost (SIGKILL rover and "
                             "scheduler, for good)")
                elif kills[r] and r not in down_until and t >= kills[r][0][0] - 1e-9:
                    _kill_at, down_until[r] = kills[r].pop(0)
                    scheds[r].kill()
                    conductor.leave(f"scheduler-{r}")
                    scheds[r].start(held=True)  # loaded by its restart (as in mission.py)
                    on_event(f"[{label}] t={t:.0f}s: SIGKILL scheduler-{r} (restart at "
                             f"t={down_until[r]:.0f}s)")
                elif r in down_until and (t >= down_until[r] - 1e-9 or t >= mission_length_s):
                    scheds[r].release()
                    del down_until[r]
                    conductor.wait_joined([f"scheduler-{r}"], check, params.hang_wall_s)
                    restarts[r] += 1
                    on_event(f"[{label}] t={t:.0f}s: scheduler-{r} restarted")
            if t >= mission_length_s:
                live = [r for r in ids if r not in lost]
                clean = not down_until and all(read_stats(outboxes[r])["unacked"] == 0
                                               for r in live)
                # two more steps once clean: the last news shared, then journaled by the mates
                quiet = quiet + 1 if clean else 0
                if quiet >= 3:
                    finished = True
                    break
                if t >= drain_end:
                    left = {r: read_stats(outboxes[r])["unacked"] for r in live}
                    notes.append(f"reports still unacknowledged {settings.drain_s:.0f} "
                                 f"mission s after the end: {left}")
                    break
                t = min(drain_end, t + params.hop_s)
                continue
            events = [ks[0][0] for r, ks in kills.items() if ks and r not in lost] + \
                list(down_until.values()) + [v for r, v in lost_at.items() if r not in lost]
            t = conductor.next_time(t, due, in_flight, events, mission_length_s)
        causes = ", ".join(f"{k} {v}" for k, v in sorted(conductor.steps_by_cause.items()))
        waited = ", ".join(f"{p} {s:.1f} s" for p, s in sorted(conductor.waited_wall_s.items()))
        notes.append(f"lockstep: {conductor.step} steps in {time.monotonic() - wall0:.1f} wall s "
                     f"({causes}; waiting last on {waited})")
        return finished
    finally:
        conductor.close()


def members_from_instance(inst: Instance, rovers: Sequence[tuple[str, int]]) -> list[TeamMember]:
    """A team on one instance: rover ``(id, start site index)`` pairs (tests, synthetic)."""
    return [TeamMember(r, replace(inst, start_site=int(site))) for r, site in rovers]


def members_of(team: TeamInstance) -> list[TeamMember]:
    """The members of a ``planner.team.TeamInstance``: each rover with its own instance."""
    return [TeamMember(r, inst) for r, inst in zip(team.rover_ids, team.rovers, strict=True)]


def scenario_team(scenario: Path) -> TeamInstance:
    """The team of a scenario with ``[[rovers]]`` (``services.pipeline.team.prepare_team``, cached)."""
    from services.pipeline.team import prepare_team

    return prepare_team(scenario).team


def main(settings: TeamMissionSettings, team: Sequence[TeamMember] | None = None,
         on_event: EventCallback | None = None, *,
         team_instance: TeamInstance | None = None) -> dict:
    """Fly the team mission (and, with a rover lost and ``alone_baseline``, the survivors
    alone); write ``mission.json`` to ``report_dir`` when given. Returns the report dict.

    The team is ``team`` (members on instances of one node space), or ``team_instance``'s, or
    the scenario's ``[[rovers]]``; the team's keep-out distance is ``team_instance``'s when
    it is given or read from the scenario, else ``settings.keep_out_m``."""
    from services.missions.mission_team_audit import audit_team_run, team_report

    say = on_event or (lambda _m: None)
    say(run_security_note(settings.insecure))
    if team is None:
        if team_instance is None:
            if settings.scenario is None:
                raise ValueError("give a team, a team instance or a scenario with [[rovers]]")
            team_instance = scenario_team(settings.scenario)
        team = members_of(team_instance)
    if team_instance is not None and team_instance.keep_out_m is not None:
        settings = replace(settings, keep_out_m=float(team_instance.keep_out_m))
    if not team:
        raise ValueError("a team mission needs at least one rover")
    inst0 = team[0].instance
    mission_length_s = inst0.n_divisions * inst0.division_length_s
    _, faults = load_faults(settings.faults, mission_length_s)  # fail early, naming the file
    keep = settings.report_dir is not None
    base = Path(settings.report_dir) if settings.report_dir is not None \
        else Path(tempfile.mkdtemp(prefix="skylight-team-"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        rec = run_team_once(settings, team, base / "run", settings.faults,
                            "faults" if settings.faults else "run", say,
                            record_to=settings.rerun)
        run = audit_team_run(team, rec, faults, settings.keep_out_m, team_instance)
        alone = None
        lost = set(loss_times(faults)) & {mb.rover for mb in team}
        if lost and settings.alone_baseline:
            survivors = [mb for mb in team if mb.rover not in lost]
            if survivors:
                arec = run_team_once(settings, survivors, base / "survivors_alone", None,
                                     "survivors alone", say)
                alone = audit_team_run(survivors, arec, [], settings.keep_out_m,
                                       team_instance)
        report = team_report(settings, team, run, alone)
        if keep:
            (base / "mission.json").write_text(json.dumps(report, indent=2))
        return report
    finally:
        if not keep:
            shutil.rmtree(base, ignore_errors=True)
