"""The mission runner: a whole simulated mission, faster than real time, with a fault script.

It plays the part ROS's ``/clock`` plays in a simulation: it publishes mission time on
``skylight/clock`` (``schemas.messages.Clock``, ``clock_hz`` times a wall second) and every
process follows it. It starts the onboard scheduler and the rover simulator as two
subprocesses that meet through the runner's own Zenoh router on a free loopback port
(multicast scouting off), kills and restarts the scheduler for each ``scheduler_kill`` fault
(the rover applies the other faults itself), and, once mission time has reached the end and
the rover's log is fully acknowledged, stops both with SIGINT.

The report (:class:`MissionResult`, JSON-able through :meth:`MissionResult.to_dict`) holds the
model value over time (from the views the rover had accepted by each division end, scored by
``planner.scoring``) against the offline plan (the same solver, planned once up front), the
distance, images taken / accepted / rejected, lost reports (rover log against the scheduler's
journal), plan versions and how many failed ``planner.feasibility.check_plan`` (each against
the planning state the scheduler journaled with it), replans and their latency percentiles,
and each fault injected with the evidence that it took effect (for ``clock_jump``: whether
the scheduler's clock-skew check caught it, from the journal's clipped report times).

One lunar daylight (~1.28e6 s) at the default target of 30 wall seconds runs at ~43,000
mission seconds per wall second; a Mars scenario's night divisions pass with the rover asleep.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.problem import Instance, save_instance
from planner.state import MissionState
from services.faults import ResolvedFault, kill_schedule, load_faults
from services.rover_sim import load_mission_instance

EventCallback = Callable[[str], None]


@dataclass(frozen=True)
class MissionSettings:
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
    seed : int
        Seed of the rover's models and of the link faults.
    rover : str
    drain_timeout_s : float
        Wall seconds to wait after the end for every report to be acknowledged.
    startup_timeout_s : float
        Wall seconds to wait for the scheduler's first plan before the clock starts.
    clock_hz : float
        Clock messages per wall second.
    scheduler_args : tuple of str
        Extra flags for ``skylight scheduler``.
    rover_args : tuple of str
        Extra flags for ``skylight rover-sim`` (``--render``: images judged by their pixels).
    rerun : str or None
        Record the (faulted) run for review in Rerun: a ``.rrd`` path, ``spawn`` or ``serve``.
        The recorder is ``skylight ground`` as a third process on the mission's router, so
        logging never slows the mission clock; it needs ``scenario`` (for the geometry).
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
    seed: int = 0
    rover: str = "r1"
    drain_timeout_s: float = 30.0
    startup_timeout_s: float = 30.0
    clock_hz: float = 20.0
    scheduler_args: tuple[str, ...] = ()
    rover_args: tuple[str, ...] = ()
    rerun: str | None = None

    def __post_init__(self) -> None:
        if (self.scenario is None) == (self.instance_path is None):
            raise ValueError("give exactly one of scenario and instance_path")
        if self.rerun is not None and self.scenario is None:
            raise ValueError("rerun recording needs a scenario file (an instance has no geometry)")
        if self.rate is not None and not self.rate > 0:
            raise ValueError(f"rate must be > 0 mission seconds per wall second, got {self.rate}")
        if not self.target_wall_s > 0:
            raise ValueError(f"target_wall_s must be > 0, got {self.target_wall_s}")
        if not self.clock_hz > 0 or not self.drain_timeout_s > 0:
            raise ValueError("clock_hz and drain_timeout_s must be > 0")


@dataclass
class RunResult:
    """What one run (with or without faults) did. Times in mission seconds unless ``_wall``."""

    label: str
    faults_script: str | None
    wall_s: float
    rate: float
    finished: bool
    value_total: float
    model_value_pct: float
    value_over_time: list[tuple[float, float]]  # (t_s, model value % of accepted views by t)
    distance_m: float
    images_taken: int
    images_with_accepted: int
    patch_views_accepted: int
    patch_views_rejected: int
    reports_sent: int
    resends: int
    unacked_at_end: int
    accepted_images_lost: int
    journal_image_reports: int
    plans_published: int
    plans_failing_check: int
    plan_check_problems: list[str]
    replans: int
    replan_latency_s: dict[str, dict[str, float]]  # start, repair, reoptimise, all -> n, p50..
    scheduler_restarts: int
    faults: list[dict]
    exit_codes: dict[str, list[int]]
    notes: list[str] = field(default_factory=list)


@dataclass
class MissionResult:
    """The mission report: the run under faults, the offline plan, optionally the fault-free run."""

    scenario: str
    instance: str
    mission_length_s: float
    n_divisions: int
    offline: dict
    run: RunResult
    fault_free: RunResult | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.fault_free is not None and self.fault_free.value_total > 0:
            d["value_ratio_vs_fault_free"] = self.run.value_total / self.fault_free.value_total
        if self.offline.get("value_total", 0) > 0:
            d["value_ratio_vs_offline"] = self.run.value_total / self.offline["value_total"]
        return d


# ----- offline plan ------------------------------------------------------------------------


def offline_plan(inst: Instance, solver: str, time_limit_s: float, seed: int) -> dict:
    """Plan once up front; its value, distance, images and value by each division end."""
    from planner.feasibility import route_distance_m
    from planner.scoring import score_route
    from planner.solvers import solve_checked

    plan, score = solve_checked(solver, inst, time_limit_s=time_limit_s, seed=seed)
    ends = division_ends_s(inst)
    over_time = [(t, score_route(inst, [v.node for v in plan.visits if v.depart_s <= t + 1e-6])
                  .model_value_pct) for t in ends]
    n_images = sum(inst.images_of(v.node).stop - inst.images_of(v.node).start for v in plan.visits)
    return {"solver": plan.solver, "solve_time_s": plan.solve_time_s, "visits": len(plan.visits),
            "value_total": score.total, "model_value_pct": score.model_value_pct,
            "distance_m": route_distance_m(inst, plan.nodes), "images": int(n_images),
            "value_over_time": over_time}


def division_ends_s(inst: Instance) -> list[float]:
    return [float((k + 1) * inst.division_length_s) for k in range(inst.n_divisions)]


# ----- reading the rover log and the scheduler journal -------------------------------------


def accepted_views(rover_log: Path, rating_names: tuple[str, ...],
                   until_s: float = float("inf")) -> tuple[np.ndarray, np.ndarray]:
    """(patch, ratings) of every accepted patch view in the rover's log taken by ``until_s``."""
    from services.rover_outbox import image_payloads

    patches, ratings = [], []
    for _seq, t_s, payload in image_payloads(rover_log):
        if t_s > until_s:
            continue
        rep = json.loads(payload)
        for p in rep["patches"]:
            if p["accepted"]:
                patches.append(p["patch"])
                ratings.append([p["ratings_deg"][n] for n in rating_names])
    return (np.array(patches, dtype=np.int64),
            np.array(ratings, dtype=float).reshape(-1, len(rating_names)))


def value_of_views(inst: Instance, patch: np.ndarray, ratings: np.ndarray):
    """``planner.scoring`` score of a set of accepted views (no further visits)."""
    from planner.scoring import score_route

    state = MissionState(t_s=0.0, site=inst.start_site, views_patch=patch,
                         views_ratings_deg=np.rint(ratings).astype(np.int32))
    return score_route(inst, [], state)


# ----- processes ---------------------------------------------------------------------------


def _python() -> list[str]:
    return [sys.executable, "-m", "services.cli"]


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    # the children must import this very tree, whatever the caller's working directory
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class _Proc:
    """A child process with its output in a log file."""

    def __init__(self, name: str, argv: list[str], log_path: Path):
        self.name, self.argv, self.log_path = name, argv, log_path
        self.exit_codes: list[int] = []
        self.p: subprocess.Popen | None = None

    def start(self) -> None:
        log = open(self.log_path, "ab")  # noqa: SIM115 - handed to the child, closed below
        try:
            self.p = subprocess.Popen(self.argv, stdout=log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, env=_child_env())
        finally:
            log.close()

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


def scheduler_argv(inst_args: list[str], rover: str, journal: Path, endpoint: str,
                   solver: str, extra: tuple[str, ...]) -> list[str]:
    """The ``skylight scheduler`` command line of a mission's scheduler."""
    return [*_python(), "scheduler", *inst_args, "--rover", rover, "--journal", str(journal),
            "--clock", "sim", "--solver", solver, "--mode", "client", "--connect", endpoint,
            *extra]


def rover_argv(inst_args: list[str], rover: str, outbox: Path, endpoint: str,
               faults: Path | None, seed: int, extra: tuple[str, ...] = ()) -> list[str]:
    """The ``skylight rover_sim`` command line of a mission's rover."""
    argv = [*_python(), "rover-sim", *inst_args, "--rover", rover, "--outbox", str(outbox),
            "--seed", str(seed), "--clock", "sim", "--mode", "client", "--connect", endpoint]
    if faults is not None:
        argv += ["--faults", str(faults)]
    return argv + list(extra)


class _Observer:
    """The runner's subscriptions: plans and coverage as they are published."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.plans: list[bytes] = []
        self.coverage: list[bytes] = []

    def cb(self, which: str) -> Callable[[Any], None]:
        store = getattr(self, which)

        def on_sample(sample: Any) -> None:
            with self.lock:
                store.append(sample.payload.to_bytes())
        return on_sample


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, dtype=float)
    return {"n": float(a.size), "p50": float(np.percentile(a, 50)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def run_once(settings: MissionSettings, inst: Instance, inst_args: list[str], work: Path,
             faults_path: Path | None, label: str, on_event: EventCallback,
             record_to: str | None = None) -> RunResult:
    """One mission: clock, scheduler and rover processes, faults, drain, then the tallies.
    With ``record_to``, a ground recorder (``skylight ground``) joins the mission's router
    before the scheduler starts and is stopped after the drain."""
    import zenoh

    from schemas.messages import Clock
    from services.bus import BusSettings, SeqCounter, free_tcp_endpoint

    mission_length_s = inst.n_divisions * inst.division_length_s
    rate = settings.rate or mission_length_s / settings.target_wall_s
    _, faults = load_faults(faults_path, mission_length_s)
    kills = kill_schedule(faults)
    work.mkdir(parents=True, exist_ok=True)
    journal, outbox = work / "journal.sqlite", work / "rover.sqlite"
    for p in (journal, outbox):
        for suffix in ("", "-wal", "-shm"):
            Path(str(p) + suffix).unlink(missing_ok=True)
    endpoint = free_tcp_endpoint()
    sched = _Proc("scheduler", scheduler_argv(inst_args, settings.rover, journal, endpoint,
                                              settings.solver, settings.scheduler_args),
                  work / "scheduler.log")
    rover = _Proc("rover", rover_argv(inst_args, settings.rover, outbox, endpoint, faults_path,
                                      settings.seed, settings.rover_args), work / "rover.log")
    obs = _Observer()
    notes: list[str] = []
    keys_root = f"skylight/{settings.rover}"
    bus = BusSettings(mode="router", listen=(endpoint,))
    seq = SeqCounter()
    wall0 = time.monotonic()
    finished = False
    restarts = 0
    with zenoh.open(bus.to_config()) as session:
        subs = [session.declare_subscriber(f"{keys_root}/plan", obs.cb("plans")),
                session.declare_subscriber(f"{keys_root}/coverage", obs.cb("coverage"))]
        clock_pub = session.declare_publisher("skylight/clock")

        def tick(t_s: float, r: float) -> None:
            clock_pub.put(Clock(sender="mission", seq=seq(), t_s=t_s, rate=r).model_dump_json())

        recorder = None
        try:
            if record_to is not None:
                from services.ground_station import RecorderProcess

                assert settings.scenario is not None  # checked in MissionSettings
                recorder = RecorderProcess(Path(settings.scenario), settings.rover, record_to,
                                           endpoint, message_log=work / "messages.jsonl",
                                           log_path=work / "recorder.log")
                recorder.start(session)
                on_event(f"[{label}] recording to {record_to}")
            sched.start()
            rover.start()
            on_event(f"[{label}] scheduler and rover started on {endpoint}; waiting for a plan")
            deadline = time.monotonic() + settings.startup_timeout_s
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
                                   f"{settings.startup_timeout_s:.0f} s:\n" + sched.tail())
            if not outbox.exists():
                raise RuntimeError(f"no rover log from the rover within "
                                   f"{settings.startup_timeout_s:.0f} s:\n" + rover.tail())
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
            from services.rover_outbox import read_stats

            drain_end = time.monotonic() + settings.drain_timeout_s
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
                             f"after {settings.drain_timeout_s:.0f} s of draining")
        finally:
            if recorder is not None:
                recorder.stop()
            on_event(f"[{label}] stopping the rover and the scheduler")
            rover.stop()
            sched.stop()
            del subs
    wall_s = time.monotonic() - wall0
    return _tally(inst, label, faults_path, faults, wall_s, rate, finished, outbox, journal,
                  obs, restarts, {"scheduler": sched.exit_codes, "rover": rover.exit_codes},
                  notes, settings.rover)


# ----- tallies -----------------------------------------------------------------------------


def read_journal(journal: Path) -> dict:
    """The scheduler journal's messages and plans, read directly (read-only SQLite).

    Returns ``{"messages": [(kind, sender, seq, status), ...], "plans": [(version, t_s,
    based_on_state_seq, method, reason, latency_s, visits, state, committed), ...],
    "clipped": [(kind, rover_t_s, believed_t_s), ...]}`` (``services.journal``'s tables: the
    file is the contract between the two processes). ``state`` is the plan's journaled
    planning state (``services.journal.state_to_json``; None in a migrated format-1 journal);
    ``clipped`` holds the accepted reports whose rover time the scheduler did not believe
    (more than its skew bound ahead of its clock: it journals the clock's time instead).
    """
    import sqlite3

    if not journal.exists():
        return {"messages": [], "plans": [], "clipped": []}
    db = sqlite3.connect(f"file:{journal}?mode=ro", uri=True)
    try:
        messages = db.execute("SELECT kind, sender, seq, status FROM messages").fetchall()
        cols = {r[1] for r in db.execute("PRAGMA table_info(plans)")}
        extra = ", state, committed" if "state" in cols else ", NULL, 0"
        plans = [(int(v), float(t), b, m, r, float(lat), json.loads(vis),
                  json.loads(st) if st is not None else None, int(c))
                 for v, t, b, m, r, lat, vis, st, c
                 in db.execute("SELECT version, t_s, based_on_state_seq, method, reason, "
                               f"latency_s, visits{extra} FROM plans ORDER BY version")]
        clipped = []
        for kind, t_s, payload in db.execute(
                "SELECT kind, t_s, payload FROM messages WHERE status = 'accepted' AND "
                "kind IN ('state', 'image') AND t_s IS NOT NULL"):
            rover_t = json.loads(payload).get("t_s")
            if isinstance(rover_t, int | float) and rover_t > float(t_s) + 1e-6:
                clipped.append((kind, float(rover_t), float(t_s)))
    finally:
        db.close()
    return {"messages": messages, "plans": plans, "clipped": clipped}


def _rover_odometer_by_seq(rover_log: Path) -> dict[int, float]:
    import sqlite3

    db = sqlite3.connect(f"file:{rover_log}?mode=ro", uri=True)
    try:
        return {int(s): float(json.loads(p)["odometer_m"]) for s, p in
                db.execute("SELECT seq, payload FROM report WHERE kind = 'state'")}
    finally:
        db.close()


def check_journal_plans(inst: Instance, plans: list, odometer_by_seq: dict[int, float]) -> list[str]:
    """``planner.feasibility.check_plan`` on every plan version the scheduler journaled.

    A plan is checked against the planning state journaled with it, as the scheduler checked
    it before publishing: from the rover's site at the state's time (so its first leg is
    checked), with the distance already driven in total and in the current division, the
    nodes visited and those the ground excluded. The first ``committed`` visits (the visit in
    progress, kept from the previous version) precede that state: they must be the state's
    site and among its visited nodes.

    A plan without a journaled state (a journal migrated from format 1) can only be checked
    from its first visit on, with the odometer of the rover state it was based on; its
    problems say so.

    ``plans`` rows are :func:`read_journal`'s; rows of seven fields (no state) are accepted.
    """
    from planner.feasibility import check_plan
    from planner.plan import Plan, Visit
    from services.journal import state_from_json

    problems = []
    for row in plans:
        version, _t_s, based_on, _m, _r, _lat, visits = row[:7]
        state_json, committed = (row[7], int(row[8])) if len(row) > 8 else (None, 0)
        vs = tuple(Visit(int(n), float(a), float(s), float(d)) for n, a, s, d in visits)
        if state_json is None:
            if not vs:
                continue
            first = vs[0]
            state = MissionState(t_s=first.arrive_s, site=int(inst.node_site[first.node]),
                                 distance_travelled_m=odometer_by_seq.get(based_on, 0.0)
                                 if based_on is not None else 0.0)
            for p in check_plan(inst, Plan(vs), state):
                problems.append(f"plan version {version}: {p} (no journaled state: checked "
                                "from its first visit only)")
            continue
        try:
            state = state_from_json(state_json, inst.n_ratings)
        except ValueError as exc:
            problems.append(f"plan version {version}: {exc}")
            continue
        if not 0 <= committed <= len(vs):
            problems.append(f"plan version {version}: committed {committed} of {len(vs)} visits")
            continue
        for i, v in enumerate(vs[:committed]):
            if not 0 <= v.node < inst.n_nodes:
                problems.append(f"plan version {version}: committed visit {i}: node {v.node} "
                                f"is not an index 0..{inst.n_nodes - 1}")
            elif v.node not in state.visited_nodes or int(inst.node_site[v.node]) != state.site:
                problems.append(f"plan version {version}: committed visit {i} (node {v.node}) "
                                "is not where the journaled state says the rover is after it")
        for p in check_plan(inst, Plan(vs[committed:]), state):
            problems.append(f"plan version {version}: {p}")
    return problems


def check_wire_plans(inst: Instance, payloads: list[bytes],
                     odometer_by_seq: dict[int, float], journaled: list | None = None
                     ) -> list[str]:
    """The same check on every plan seen on ``skylight/<rover>/plan`` (decoded through
    ``services.plan_io``, so a plan that does not belong to the instance is a problem too).

    A published version is checked against the planning state journaled with that version
    (``journaled``: :func:`read_journal`'s plan rows), and must be the route journaled; a
    version the journal does not hold is checked from its first visit only, and says so.
    """
    from schemas.messages import decode
    from services.errors import UserError
    from services.plan_io import plan_from_wire

    by_version = {row[0]: row for row in journaled or []}
    problems, rows = [], []
    for i, payload in enumerate(payloads):
        try:
            msg = decode("plan", payload)
            plan = plan_from_wire(inst, msg, source=f"published plan {i}")
        except (ValueError, UserError) as exc:
            problems.append(f"published plan {i}: {exc}")
            continue
        visits = [[v.node, v.arrive_s, v.start_s, v.depart_s] for v in plan.visits]
        row = by_version.get(msg.version)
        state, committed = (row[7], row[8]) if row is not None and len(row) > 8 else (None, 0)
        if row is not None and not _same_route(row[6], visits):
            problems.append(f"plan version {msg.version}: the published route is not the "
                            "journaled one")
        rows.append((msg.version, 0.0, msg.based_on_state_seq, "", "", 0.0, visits, state,
                     committed))
    return problems + check_journal_plans(inst, rows, odometer_by_seq)


def _same_route(a: list, b: list, tol_s: float = 1e-6) -> bool:
    return len(a) == len(b) and all(
        int(x[0]) == int(y[0]) and all(abs(float(p) - float(q)) <= tol_s
                                       for p, q in zip(x[1:], y[1:], strict=True))
        for x, y in zip(a, b, strict=True))


def lost_accepted_images(rover_log: Path, journal: dict, rover: str) -> tuple[list[int], set[int]]:
    """Seqs of image reports with an accepted patch in the rover's log that the scheduler's
    journal does not hold as accepted (the lost ones), and the accepted image seqs it holds."""
    from services.rover_outbox import image_rows

    in_journal = {seq for kind, sender, seq, status in journal["messages"]
                  if kind == "image" and sender == rover and status == "accepted"}
    rover_accepted = [seq for seq, _id, _t, _n, n_ok in image_rows(rover_log) if n_ok > 0]
    return [s for s in rover_accepted if s not in in_journal], in_journal


def fault_effects(faults: list[ResolvedFault], rover_log: Path, journal: dict,
                  link_counts: dict, restarts: int) -> list[dict[str, int]]:
    """Evidence that each fault did something, from the rover log, the journal and the link.

    Link faults share their counters (one link per direction), so two faults of the same kind
    report the same totals.
    """
    import sqlite3

    db = sqlite3.connect(f"file:{rover_log}?mode=ro", uri=True)
    try:
        rows = [(kind, float(t), json.loads(p)) for kind, t, p in
                db.execute("SELECT kind, t_s, payload FROM report ORDER BY seq")]
    finally:
        db.close()
    statuses: dict[str, int] = {}
    for _kind, _sender, _seq, status in journal["messages"]:
        statuses[status] = statuses.get(status, 0) + 1
    up, down = link_counts.get("up", {}), link_counts.get("down", {})
    link_key = {"drop": "dropped", "duplicate": "duplicated", "reorder": "reordered",
                "delay": "delayed", "blackout": "blacked_out"}
    out = []
    for f in faults:
        inside = [(k, t, p) for k, t, p in rows if f.start_s <= t < max(f.end_s, f.start_s + 1e-9)]
        if f.kind in link_key:
            c = link_key[f.kind]
            e = {f"up_{c}": up.get(c, 0), f"down_{c}": down.get(c, 0)}
            if f.kind == "duplicate":
                e["journal_duplicates"] = statuses.get("duplicate", 0)
        elif f.kind == "malformed":
            e = {"journal_rejected": statuses.get("rejected", 0)}
        elif f.kind == "scheduler_kill":
            e = {"restarts": restarts, "plans_after_restart": sum(
                1 for _v, t, *_ in journal["plans"] if t >= f.end_s - 1e-6)}
        elif f.kind == "rover_stuck":
            e = {"stuck_states": sum(1 for k, _t, p in inside
                                     if k == "state" and p["mode"] == "stuck")}
        elif f.kind == "rover_slow":
            e = {"driving_states": sum(1 for k, _t, p in inside
                                       if k == "state" and p["mode"] == "driving")}
        elif f.kind == "reject_burst":
            e = {"patches_rejected": sum(1 for k, _t, p in inside if k == "image"
                                         for q in p["patches"] if q["reason"] == f.params["reason"])}
        elif f.kind == "clock_jump":
            # shifted: what the rover stamped wrong; caught: what the scheduler's clock check
            # clipped (journaled at its clock's time), counted from the jump on
            caught = [rt - bt for _k, rt, bt in journal.get("clipped", []) if bt >= f.start_s]
            e = {"reports_shifted": sum(1 for _k, t, p in rows if t >= f.start_s
                                        and abs(p["t_s"] - t) > 1.0),
                 "reports_caught_clock_skew": len(caught),
                 "max_skew_caught_s": int(round(max(caught, default=0.0)))}
        else:
            e = {}
        out.append(e)
    return out


def _tally(inst: Instance, label: str, faults_path: Path | None, faults: list[ResolvedFault],
           wall_s: float, rate: float, finished: bool, outbox: Path, journal: Path,
           obs: _Observer, restarts: int, exit_codes: dict[str, list[int]], notes: list[str],
           rover: str) -> RunResult:
    from services.rover_outbox import read_stats

    stats = read_stats(outbox)
    j = read_journal(journal)
    lost, accepted_in_journal = lost_accepted_images(outbox, j, rover)
    patch, ratings = accepted_views(outbox, inst.rating_names)
    score = value_of_views(inst, patch, ratings)
    over_time = []
    for t in division_ends_s(inst):
        p_t, r_t = accepted_views(outbox, inst.rating_names, until_s=t)
        over_time.append((t, value_of_views(inst, p_t, r_t).model_value_pct))
    odometer = _rover_odometer_by_seq(outbox)
    problems = check_journal_plans(inst, j["plans"], odometer)
    with obs.lock:
        wire_plans, coverage = list(obs.plans), list(obs.coverage)
    problems += [f"{p} (as published)"
                 for p in check_wire_plans(inst, wire_plans, odometer, j["plans"])]
    failing = {p.split(":")[0] for p in problems}
    if coverage:
        last = json.loads(coverage[-1])
        notes.append(f"scheduler's last Coverage: model value {last['model_value_pct']:.1f} % "
                     f"(plan v{last['plan_version']}, "
                     f"{last['model_value_if_plan_completes_pct']:.1f} % if it completes)")
    # in the order the report prints them; kinds with no plan are dropped below
    latency: dict[str, list[float]] = {"start": [], "repair": [], "reoptimise": [], "all": []}
    for _v, _t, _b, method, reason, lat, *_ in j["plans"]:
        # the first plan is made at start with its own, larger budget and answers no event:
        # counted apart, so the repair percentiles are those of repairs
        latency.setdefault("start" if reason == "start" else method, []).append(lat)
        latency["all"].append(lat)
    import sqlite3

    db = sqlite3.connect(f"file:{outbox}?mode=ro", uri=True)
    try:
        row = db.execute("SELECT value FROM meta WHERE key = 'sim_snapshot'").fetchone()
        link = db.execute("SELECT value FROM meta WHERE key = 'link_counts'").fetchone()
    finally:
        db.close()
    snap = json.loads(row[0]) if row else {}
    link_counts = json.loads(link[0]) if link else {}
    if link_counts:
        notes.append(f"link counters: {link[0]}")
    effects = fault_effects(faults, outbox, j, link_counts, restarts)
    fault_rows = [{"kind": f.kind, "start_s": f.start_s, "end_s": f.end_s,
                   "survived": bool(finished and not lost and not problems),
                   # a fault that hit nothing (a reject burst while no image was taken) was
                   # survived trivially: say so rather than count it as exercised
                   "took_effect": any(v > 0 for v in effects[i].values()),
                   # a fault the scheduler should notice by itself: did it?
                   "caught": effects[i].get("reports_caught_clock_skew", 0) > 0
                   if f.kind == "clock_jump" else None,
                   "effect": effects[i], "what": f.describe()} for i, f in enumerate(faults)]
    return RunResult(
        label=label, faults_script=str(faults_path) if faults_path else None, wall_s=wall_s,
        rate=rate, finished=finished, value_total=score.total,
        model_value_pct=score.model_value_pct, value_over_time=over_time,
        distance_m=float(snap.get("odometer_m", 0.0)), images_taken=stats["images"],
        images_with_accepted=stats["images_with_accepted"],
        patch_views_accepted=stats["patch_views_accepted"],
        patch_views_rejected=stats["patch_views_rejected"], reports_sent=stats["reports"],
        resends=stats["resends"], unacked_at_end=stats["unacked"],
        accepted_images_lost=len(lost), journal_image_reports=len(accepted_in_journal),
        plans_published=len(obs.plans), plans_failing_check=len(failing),
        plan_check_problems=problems[:20], replans=max(0, len(j["plans"]) - 1),
        replan_latency_s={m: _percentiles(v) for m, v in latency.items() if v},
        scheduler_restarts=restarts,
        faults=fault_rows, exit_codes=exit_codes, notes=notes)


# ----- the whole mission -------------------------------------------------------------------


def main(settings: MissionSettings, on_event: EventCallback | None = None) -> MissionResult:
    """Run the mission (and the fault-free one if asked); write ``mission.json`` to
    ``report_dir`` when given. Returns the report."""
    say = on_event or (lambda _m: None)
    inst = load_mission_instance(settings.scenario, settings.instance_path)
    if settings.faults is not None:
        load_faults(settings.faults, inst.n_divisions * inst.division_length_s)  # fail early
    keep = settings.report_dir is not None
    base = Path(settings.report_dir) if settings.report_dir is not None \
        else Path(tempfile.mkdtemp(prefix="skylight-mission-"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        # both children load the instance the runner has (no second prepare, same hash)
        npz = save_instance(inst, base / "instance.npz")
        inst_args = ["--instance", str(npz.resolve())]
        say(f"offline plan with {settings.solver}")
        offline = offline_plan(inst, settings.solver, settings.solver_time_limit_s, settings.seed)
        run = run_once(settings, inst, inst_args, base / "run", settings.faults,
                       "faults" if settings.faults else "run", say, record_to=settings.rerun)
        free = None
        if settings.compare_fault_free:
            free = run_once(settings, inst, inst_args, base / "fault_free", None, "fault-free",
                            say)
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


#: The built-in scenarios and fault scripts (package data next to the code).
SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"


def demo_settings(report_dir: Path | None = None, *, wall_s: float = 4.0,
                  compare_fault_free: bool = True) -> MissionSettings:
    """A short, representative mission for ``make demo``: the tiny scenario (three divisions
    of a lunar morning) under the standard fault script (every fault once), ``wall_s`` wall
    seconds per run, plus the fault-free run to compare with. About 20 s in all on 2 cores."""
    return MissionSettings(scenario=SCENARIOS_DIR / "tiny.toml",
                           faults=SCENARIOS_DIR / "faults" / "standard.toml",
                           report_dir=report_dir, target_wall_s=wall_s,
                           compare_fault_free=compare_fault_free, solver_time_limit_s=2.0)
