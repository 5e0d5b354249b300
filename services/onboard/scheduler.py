"""The onboard scheduler service: holds the plan, takes the rover's reports, re-plans, journals.

Threads and queues (zenoh-python's ``z_sub.py``/``z_queryable.py`` shapes):

- Zenoh callbacks only put ``(key, payload)`` on a bounded queue (``put_nowait``: a callback
  never blocks or plans). A message that finds the queue full is *dropped and not
  acknowledged*; the rover's store-and-forward re-sends it (``Ack.seqs`` is selective).
- The ingest thread drains that queue in batches, applies clock messages, journals each
  batch in one committed transaction (``services.onboard.journal``) and publishes the Ack of exactly
  the journaled seqs at once: an Ack means *journaled* (the end-to-end guarantee of
  docs/architecture.md), so no repair, coverage or plan encoding ever stands between a report
  and its Ack (the rover re-sends after 0.25 s without one). It hands the journaled batch to
  the handler.
- The handler thread (the caller of :func:`main`) applies journaled batches in order, publishes
  events, and re-plans (``planner.replan.repair``) when something calls for it: a rejected
  image, the rover late beyond the plan's slack or off the plan, a command, a new time
  division. A crash between the Ack and the apply loses nothing: recovery replays the journal.
- A worker *process* re-optimises (``planner.replan.reoptimise``) after each repair, so the
  solver never holds the handler's GIL (a repair stays fast while a solve runs) and can be
  terminated at stop; its plan is published only if it is still valid for the state when it
  finishes and worth more (:meth:`SchedulerCore.offer`).

Keys (``services.onboard.bus.RoverKeys``): subscribes ``state``, ``image``, ``cmd`` and
``skylight/clock``; publishes ``plan``, ``coverage``, ``event`` and ``ack`` (the end-to-end
acknowledgment); queryables ``plan/latest``, ``status`` and ``journaled`` (which of the asked
seqs the journal holds: the rover confirms an Ack there before it stops re-sending); a
liveliness token on ``status`` (the key table of docs/architecture.md).

A team mission (``team``: every rover of the team, in priority order): the scheduler also
shares its rover's accepted views and its plan's commitments with its team-mates on
``skylight/<rover>/team`` (``TeamNews``: after every applied batch that added views, with
every plan, and as a heartbeat every ``team_period_s``), answers ``skylight/<rover>/team/latest``
with all of it (a catch-up, in chunks), subscribes to its team-mates' news (journaled and
applied like any input: ``services.onboard.scheduler_team``), watches their liveliness tokens, and
re-plans on their news as on its own rover's. A team-mate is in contact while its token is
alive and no partition (``TeamLink``, from the fault script) is between them; a gap in its
views, or its coming back into contact, makes the scheduler query its ``team/latest``.

One of each: the journal is held under an exclusive lock (``services.onboard.journal``), and a
scheduler refuses to start while another's liveliness token for its rover is alive. Trust:
commands count only from the ground id, reports only from the rover id, clock messages only
from the mission runner (``clock_sender``) and only within the mission's span and a bounded
jump (``services.onboard.clock.clock_refusal``); with ``--tls-dir`` the router's access rules make
those identities real (``services.onboard.bus.access_control``). A journal write that fails (a full
disk) is reported as a fault event and not acknowledged; the service stays up and catches up
from the rover's re-sends.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from planner.feasibility import division_of
from planner.problem import Instance
from planner.replan import reoptimise, repair
from schemas import messages as m
from services.onboard.bus import BusSettings, Outbox, RoverKeys, fits_link, publish_json
from services.onboard.clock import SimClock, WallClock, clock_refusal
from services.onboard.journal import Journal, JournalWriteError
from services.onboard.scheduler_state import CoreSettings, PublishedPlan, SchedulerCore
from services.onboard.signals import install_stop_handlers
from services.pipeline.errors import UserError


@dataclass(frozen=True)
class SchedulerSettings:
    """Everything the scheduler service needs (built by ``skylight scheduler``).

    Attributes
    ----------
    journal : Path
        SQLite journal (created if missing; refused if it belongs to another scenario).
    scenario : Path or None
        Scenario file (prepared and cached by ``services.pipeline.prepare``). Exactly one of
        ``scenario``, ``instance_path`` and ``synthetic_seed``.
    instance_path : Path or None
        A saved instance ``.npz``.
    synthetic_seed : int or None
        ``planner.synthetic.random_instance(seed)``, for tests.
    rover, ground : str
        Rover id; sender id whose commands are obeyed.
    bus : BusSettings
    clock : str
        ``lockstep`` (take part in the mission runner's stepped clock,
        ``services.onboard.lockstep``: the same mission on any machine), ``sim`` (follow a
        free-running ``skylight/clock``) or ``wall`` (UTC since the mission start).
    solver : str
        Re-optimisation solver (``planner.solvers``).
    objective : str or None
        What repairs and re-optimisations maximise: ``optwind`` or ``model``
        (``services.pipeline.objectives``; the model objective reads ``recon_params``).
        None: the default objective (``DEFAULT_OBJECTIVE``, as ``skylight plan`` and
        ``skylight mission``) for one rover on an instance with view geometry; OPTWIND for a
        team or an instance without view geometry (the model objective cannot score those).
    recon_params : Path or None
        The predictor's parameters (None: the repository's file).
    reoptimise_time_s : float
        Wall-time budget of one background re-optimisation (``sim``, ``wall``).
    reoptimise_iterations : int
        Lockstep: the re-optimisation's budget in counted search iterations (the routing
        solver's ``ils_iterations``, OR-Tools rounds off), so its plan does not depend on how
        fast the CPU is.
    reoptimise_charge_s : float
        Lockstep: mission seconds a re-optimisation takes (the rover computer's time for it);
        its plan is offered that long after it was asked for, and the clock waits for it.
    queue_size, batch_max : int
        Bounded input queue length; most messages journaled in one transaction.
    max_payload_bytes : int
    max_clock_skew_s : float or None
        A rover ``t_s`` further than this ahead of the clock is a clock fault (clipped to the
        clock for planning). None (the default) = :func:`sim_skew_bound_s` of the clock's rate
        in ``sim`` mode, no bound in ``wall`` mode (whose clock is only as good as the
        scheduler's own, so the operator sets it).
    coverage_period_s : float
        Least wall time between two coverage messages caused by reports alone.
    min_replan_interval_s : float
        Least wall time between two event-driven repairs (reasons in between are merged).
    first_plan_budget_s : float
        Repair budget of the very first plan (built from nothing; later repairs get 0.1 s).
    clock_sender : str
        The only sender whose ``skylight/clock`` messages are followed (the mission runner).
    new_journal : bool
        Start a fresh journal even if ``journal`` exists (moved aside, never deleted); without
        it an existing file must be a healthy journal of this scenario and rover.
    team : tuple of str
        A team mission: every rover of the team in priority order, ``rover`` included.
    keep_out_m : float
        The team's keep-out distance between rovers, metres.
    team_period_s : float or None
        Wall seconds between two heartbeat team news (None: 0.2 s with ``clock="sim"``, where
        a wall second is hours of mission, 10 s with ``clock="wall"``).
    team_start_wait_s : float
        Wall seconds the first plan waits for the plans of the rovers before this one.
    faults : Path or None
        The mission's fault script: its ``partition`` faults cut team news (a simulation of
        the link; ``services.onboard.faults.TeamLink``).
    join_on_stdin : bool
        Load the instance, recover the journal and start the re-optimisation process, then
        wait for a line (or the end) on standard input before joining the bus: a lockstep
        mission runner starts a killed scheduler's successor at the kill, so the restart it
        releases at its mission time costs no imports and no process start in wall time
        (nobody writes the journal while its scheduler is down, so recovering early reads
        what recovering at the restart would).
    """

    journal: Path
    scenario: Path | None = None
    instance_path: Path | None = None
    synthetic_seed: int | None = None
    rover: str = "r1"
    ground: str = "ground"
    bus: BusSettings = field(default_factory=BusSettings)
    clock: str = "sim"
    solver: str = "routing"
    objective: str | None = None
    recon_params: Path | None = None
    reoptimise_time_s: float = 2.0
    reoptimise_iterations: int = 20
    reoptimise_charge_s: float = 600.0
    queue_size: int = 50_000
    batch_max: int = 2_000
    max_payload_bytes: int = m.MAX_PAYLOAD_BYTES
    max_clock_skew_s: float | None = None
    coverage_period_s: float = 1.0
    min_replan_interval_s: float = 0.2
    first_plan_budget_s: float = 1.0
    new_journal: bool = False
    clock_sender: str = "mission"
    team: tuple[str, ...] = ()
    keep_out_m: float = 0.0
    team_period_s: float | None = None
    team_start_wait_s: float = 10.0
    faults: Path | None = None
    join_on_stdin: bool = False

    def __post_init__(self) -> None:
        given = [x is not None for x in (self.scenario, self.instance_path, self.synthetic_seed)]
        if sum(given) != 1:
            raise ValueError("give exactly one of a scenario, --instance or --synthetic")
        if self.clock not in ("lockstep", "sim", "wall"):
            raise ValueError(f"clock must be lockstep, sim or wall, got {self.clock!r}")
        if not self.reoptimise_time_s > 0:
            raise ValueError(f"reoptimise_time_s must be > 0, got {self.reoptimise_time_s}")
        if self.reoptimise_iterations < 1 or not self.reoptimise_charge_s > 0:
            raise ValueError("reoptimise_iterations must be >= 1 and reoptimise_charge_s > 0 "
                             f"mission seconds, got {self.reoptimise_iterations} and "
                             f"{self.reoptimise_charge_s}")
        if self.queue_size < 1 or self.batch_max < 1:
            raise ValueError("queue_size and batch_max must be >= 1")
        if self.max_clock_skew_s is not None and not self.max_clock_skew_s > 0:
            raise ValueError(f"max_clock_skew_s must be > 0 s, got {self.max_clock_skew_s}")
        RoverKeys(self.rover)  # validates the id
        if self.team and self.rover not in self.team:
            raise ValueError(f"rover {self.rover!r} is not in its team {list(self.team)}")
        if self.team_period_s is not None and not self.team_period_s > 0 or self.keep_out_m < 0:
            raise ValueError("team_period_s must be > 0 and keep_out_m >= 0")
        if self.objective not in (None, "optwind", "model"):
            raise ValueError(f"objective must be optwind or model, got {self.objective!r}")
        if self.objective == "model" and self.team:
            raise ValueError("the model objective plans one rover's images; a team's "
                             "schedulers maximise the OPTWIND objective")


#: Sim-mode clock-skew bound, mission seconds: the least (one image's imaging time on the
#: built-in scenarios, 60 s: a report less ahead than that cannot leave the visit it belongs
#: to) ...
SIM_SKEW_FLOOR_S = 60.0
#: ... and wall seconds of clock difference tolerated between two processes following the
#: same ``skylight/clock``. In sim mode clocks differ by the rate times a wall delay, not by a
#: fixed mission time: each process extrapolates from the last tick at the rate, so they
#: differ by the rate times the difference in tick delivery (well under 1 ms on loopback),
#: while a report's delivery delay (stamped, logged, sent: a few ms) makes it look *older*,
#: never newer. A clock step of J mission seconds is seen as J - rate * delay, so the bound
#: must stay well below it: at the runner's rates (2e4 to 2e5 mission s per wall s) 5 ms is
#: 100 to 1,000 s, and the standard script's one-hour step is caught even at the tiny
#: scenario's 3-wall-second test (where it is only 18 ms of wall time).
SIM_SKEW_WALL_S = 0.005


def sim_skew_bound_s(rate: float) -> float:
    """The sim-mode skew bound at a clock ``rate`` (mission s per wall s), in mission seconds:
    ``max(SIM_SKEW_FLOOR_S, SIM_SKEW_WALL_S * rate)``."""
    return max(SIM_SKEW_FLOOR_S, SIM_SKEW_WALL_S * rate)


def load_instance_for(settings: SchedulerSettings) -> tuple[Instance, str]:
    """The instance and its identity for the journal (``instance.input_hash`` or a stand-in)."""
    if settings.synthetic_seed is not None:
        from planner.synthetic import random_instance

        inst = random_instance(settings.synthetic_seed)
        return inst, inst.input_hash or f"synthetic-{settings.synthetic_seed}"
    if settings.instance_path is not None:
        from planner.problem import load_instance

        inst = load_instance(settings.instance_path)
    else:
        from services.pipeline.team import load_mission_instance

        assert settings.scenario is not None  # __post_init__: exactly one source
        inst = load_mission_instance(settings.scenario, None, rover=settings.rover)
    return inst, inst.input_hash or inst.name


def team_of_scenario(settings: SchedulerSettings) -> SchedulerSettings:
    """A scheduler given a team scenario (``[[rovers]]``) and no ``team``: the scenario's team
    in its order and its keep-out distance."""
    if settings.scenario is None or settings.team:
        return settings
    from dataclasses import replace

    from services.pipeline.team import scenario_team_of

    team = scenario_team_of(settings.scenario)
    if team is None:
        return settings
    return replace(settings, team=tuple(team.rover_ids),
                   keep_out_m=float(team.keep_out_m or 0.0))


# ----- wire forms ------------------------------------------------------------------------

def wire_plan(instance: Instance, pub: PublishedPlan, sender: str, seq: int,
              score: Any = None) -> bytes:
    """The ``schemas.plan.Plan`` JSON of a plan version (``services.pipeline.plan_io`` converts).

    ``score`` is the plan's ``planner.scoring.Score`` with the committed visit counted
    (computed from ``pub.state`` when not given)."""
    from services.pipeline.plan_io import plan_to_wire

    return plan_to_wire(instance, pub.plan, version=pub.version,
                        based_on_state_seq=pub.based_on_state_seq, sender=sender, seq=seq,
                        made_at_s=pub.t_s, state=pub.state,
                        score=score).model_dump_json().encode()


# ----- the service -----------------------------------------------------------------------

class _Service:
    """The running service: session, queues, worker; see the module docstring."""

    def __init__(self, settings: SchedulerSettings, session: Any, core: SchedulerCore,
                 say: Callable[[str], None], reoptimiser: _Reoptimiser | None = None) -> None:
        self.s, self.session, self.core, self.say = settings, session, core, say
        self.keys = RoverKeys(settings.rover)
        self.part: Any = None  # the lockstep Participant (services.onboard.lockstep), if any
        self.out = Outbox(session, sender=core.settings.sender, on_publish=self._count_sent)
        self._reopt_due: float | None = None  # lockstep: when the solve in flight lands
        self._reopt_waiting: tuple | None = None
        self._want_reopt = False
        self.startup: dict[str, float] = {}  # where start-up time went, wall seconds
        self.inbox: queue.Queue = queue.Queue(maxsize=settings.queue_size)
        self.lock = threading.Lock()  # guards what the query callbacks read
        self.latest_plan: bytes | None = None
        self.status_cache: dict = core.status_fields(0)
        self.dropped_lock = threading.Lock()
        self.dropped = 0
        self.reoptimiser = reoptimiser or _Reoptimiser(core.base_instance, core.objective)
        self._last_coverage = 0.0
        self._last_coverage_t_s = -math.inf  # mission time of the last coverage message
        self._coverage_dirty = False
        self._high: dict[str, int] = core.journal.highest_seq()
        self._pending: list[str] = []
        self._last_replan = -math.inf
        self.core_clock: SimClock | WallClock | None = None
        self.journaled: queue.Queue = queue.Queue()  # ingest -> handler, in journal order
        self.ingest_error: BaseException | None = None
        self._last_journal_fault = -math.inf
        self.mission_end_s = core.instance.n_divisions * core.instance.division_length_s
        # team: what has been shared, who is alive, who is cut off
        self.team_link: Any = None  # services.onboard.faults.TeamLink of the fault script
        self._shared_views = 0  # own views already in a published TeamNews
        self._shared_plan = -1  # the plan version last published with its visits
        self._last_plan_news = -math.inf
        self._last_news = -math.inf
        self._alive_lock = threading.Lock()
        self._alive: dict[str, bool] = {r: False for r in core.team.mates}
        self._last_catchup: dict[str, float] = {}
        self.team_cut = 0
        self._reoptimised_once = False
        self.team_pub: Any = None  # the publisher of our TeamNews (declared in main)
        self.team_queries: queue.Queue = queue.Queue(maxsize=64)  # team/latest, to answer
        self.team_period_s = settings.team_period_s if settings.team_period_s is not None \
            else (0.2 if settings.clock == "sim" else 10.0)

    def _count_sent(self, key: str, n: int = 1) -> None:
        if self.part is not None:
            self.part.count_sent(key, n)

    def put_json(self, key: str, payload: bytes, target: Any = None) -> None:
        """Publish a payload made elsewhere (a plan, team news) on ``key``, counted."""
        if target is None:
            publish_json(self.session, payload, key=key)
        else:
            publish_json(target, payload)
        if fits_link(payload, self.s.bus.max_message_bytes):  # an oversize one never arrives
            self._count_sent(key)

    # --- Zenoh callbacks: never block, never plan ---
    def enqueue(self, sample: Any) -> None:
        # stamped with the mission clock on arrival (the skew check compares with it)
        clock = self.core_clock
        t_s = clock.now_s() if clock is not None else None
        key = str(sample.key_expr)
        if self.part is not None:  # lockstep: taken in step order, stamped when taken
            payload = sample.payload.to_bytes()
            self.part.offer(key, (key, payload), len(payload))
            return
        mate = self.core.team.rover_of_key(key)
        if mate is not None and not self.hears(mate, t_s):
            with self.dropped_lock:
                self.team_cut += 1
            return
        try:
            self.inbox.put_nowait((key, sample.payload.to_bytes(), t_s))
        except queue.Full:
            with self.dropped_lock:
                self.dropped += 1

    def hears(self, mate: str, t_s: float | None) -> bool:
        """Whether a team-mate's messages reach us now (no partition between us)."""
        link = self.team_link
        return link is None or t_s is None or link.connected(self.s.rover, mate, t_s)

    def on_mate_liveliness(self, mate: str) -> Callable[[Any], None]:
        import zenoh

        def on_sample(sample: Any) -> None:
            with self._alive_lock:
                self._alive[mate] = sample.kind == zenoh.SampleKind.PUT
        return on_sample

    def on_team_query(self, query: Any) -> None:
        """``team/latest``: answered by the handler thread (the core is not thread-safe), which
        holds the query until it has replied; a full queue drops it (the asker asks again)."""
        try:
            self.team_queries.put_nowait(query)
        except queue.Full:
            pass

    def answer_team_queries(self) -> None:
        """Reply to the waiting ``team/latest`` queries: everything from view 0, in chunks
        under the payload limit (built once for all of them)."""
        waiting = []
        while True:
            try:
                waiting.append(self.team_queries.get_nowait())
            except queue.Empty:
                break
        if not waiting:
            return
        payloads = self.team_news_payloads(0, chunk=TEAM_CHUNK_VIEWS)
        for q in waiting:
            try:
                for payload in payloads:
                    q.reply(self.keys.team_latest, payload)
            except Exception as exc:  # noqa: BLE001 - a querier gone away must not stop us
                self.say(f"team/latest reply failed: {exc}")
            finally:
                q.drop()

    def on_catchup_reply(self, reply: Any) -> None:
        ok = reply.ok
        if ok is None:
            return
        self.enqueue(ok)

    def on_plan_query(self, query: Any) -> None:
        with self.lock:
            payload = self.latest_plan
        if payload is None:
            query.reply_err(b'{"error": "no plan yet"}')
        else:
            query.reply(self.keys.plan_latest, payload)

    def on_journaled_query(self, query: Any) -> None:
        """``journaled``: which of the asked seqs the journal holds (the rover asks before it
        takes an Ack as final; an Ack is published only after its rows are committed)."""
        payload = query.payload
        try:
            asked = m.decode("journaled", payload.to_bytes() if payload is not None else b"")
            held = {s: self.core.journal.holds(s, q) for s, q in asked.seqs.items()}
        except Exception as exc:  # noqa: BLE001 - no question may stop the service
            query.reply_err(str(exc)[:m.MAX_TEXT].encode())
            return
        msg = self.out.make(m.JournalCheck, seqs=held)
        query.reply(self.keys.journaled, msg.model_dump_json().encode())

    def on_status_query(self, query: Any) -> None:
        with self.lock:
            fields = dict(self.status_cache)
        fields["queue_depth"] = self.inbox.qsize()
        msg = self.out.make(m.Status, **fields)
        query.reply(self.keys.status, msg.model_dump_json().encode())

    # --- publishing ---
    def event(self, kind: str, text: str, refs: dict | None = None) -> None:
        self.out.put(self.keys.event, m.Event, kind=kind, text=text[:m.MAX_TEXT],
                     refs=_bounded_refs(refs or {}))

    def publish_plan(self, pub: PublishedPlan) -> None:
        coverage = self.out.make(m.Coverage, **self.core.coverage_fields())
        payload = wire_plan(self.core.instance, pub, self.out.sender, self.out.seq(),
                            score=self.core.last_plan_score)
        cov_bytes = m.encode(coverage)
        try:
            self.core.journal_plan(pub, payload, cov_bytes)  # journaled before anyone sees it
        except JournalWriteError as exc:
            self.core.withdraw(pub)  # never seen, so never was: the previous plan stands
            self._journal_fault(exc)
            return
        with self.lock:
            self.latest_plan = payload
        self.put_json(self.keys.plan, payload)
        self.out.publish(self.keys.coverage, coverage)
        self._last_coverage, self._coverage_dirty = time.monotonic(), False
        self._last_coverage_t_s = self.core.now_s()
        self.publish_news()  # the team hears of the new commitments at once
        self.event("replan", f"plan v{pub.version} ({pub.method}, {len(pub.plan.visits)} visits) "
                   f"after {pub.latency_s * 1e3:.1f} ms: {pub.reason}",
                   {"version": pub.version, "method": pub.method, "reason": pub.reason[:200],
                    "latency_s": pub.latency_s, "visits": len(pub.plan.visits),
                    "model_value_if_plan_completes_pct":
                        coverage.model_value_if_plan_completes_pct})

    def team_news_payloads(self, first_view: int, chunk: int | None = None, *,
                           with_plan: bool = True) -> list[bytes]:
        """This rover's ``TeamNews`` from ``first_view`` (split into chunks of ``chunk``
        views, each with the plan unless ``with_plan`` is False: any one alone is whole news)."""
        fields = self.core.news_fields(first_view, with_plan=with_plan)
        views = fields["views"]
        step = chunk or max(1, len(views))
        out = []
        for i in range(0, max(1, len(views)), step):
            part = {**fields, "views": views[i:i + step], "first_view": fields["first_view"] + i}
            out.append(m.encode(self.out.make(m.TeamNews, **part)))
        return out

    def publish_news(self) -> None:
        """Share what is new since the last news (views, the current plan) with the team."""
        if not self.core.team.mates:
            return
        first = self._shared_views
        version = self.core.current.version if self.core.current is not None else 0
        # the plan goes with its first news, and again now and then for whoever missed it
        # (a receiver that hears of a version it lacks asks team/latest at once)
        wall = self._now_for_period()
        with_plan = version != self._shared_plan or \
            wall - self._last_plan_news >= (5.0 if self.part is None else self.team_period_s)
        for payload in self.team_news_payloads(first, chunk=TEAM_CHUNK_VIEWS,
                                               with_plan=with_plan):
            self.put_json(self.keys.team, payload, target=self.team_pub)
        self._shared_views = len(self.core.views_patch)
        self._last_news = wall
        if with_plan:
            self._shared_plan, self._last_plan_news = version, wall

    def _now_for_period(self) -> float:
        """The clock of periodic work: mission time in lockstep, wall time otherwise."""
        if self.part is not None and self.core_clock is not None:
            return self.core_clock.now_s()
        return time.monotonic()

    def team_tick(self) -> None:
        """Contact with each team-mate, catch-up queries, the heartbeat news."""
        core = self.core
        if not core.team.mates:
            return
        self.answer_team_queries()
        now_t = self.core_clock.now_s() if self.core_clock is not None else None
        with self._alive_lock:
            alive = dict(self._alive)
        wall = time.monotonic()
        for mate in core.team.mates:
            contact = alive.get(mate, False) and self.hears(mate, now_t)
            reason = core.team.set_contact(mate, contact, now_t or 0.0)
            if reason:
                self.event("info", reason, {"what": "team_contact", "rover": mate,
                                            "contact": contact})
                self.want_replan(reason)
                if contact:
                    self.catch_up(mate, wall, force=True)
        for mate in core.team.gaps():
            self.catch_up(mate, wall)
        if len(core.views_patch) > self._shared_views or \
                self._now_for_period() - self._last_news >= self.team_period_s:
            self.publish_news()

    def wait_for_team(self, stop: threading.Event) -> None:
        """Before the first plan: hear the plans of the rovers before us in the order (so it
        plans around them), for at most ``team_start_wait_s`` (a mate that never comes must
        not keep us from planning: no single point whose loss stops the others)."""
        team = self.core.team
        if not team.before:
            return
        deadline = time.monotonic() + self.s.team_start_wait_s
        while not stop.is_set() and time.monotonic() < deadline:
            self.apply_journaled()
            self.team_tick()
            if all(team.contact.get(r) and r in team.plans for r in team.before):
                return
        waiting = [r for r in team.before if not (team.contact.get(r) and r in team.plans)]
        if waiting:
            self.event("warning", f"first plan without the plans of {waiting} (not heard "
                       f"within {self.s.team_start_wait_s:.0f} s)", {"what": "team_start"})

    def catch_up(self, mate: str, wall: float, *, force: bool = False) -> None:
        """Ask a team-mate's ``team/latest`` for all its news (at most once a second)."""
        if not force and wall - self._last_catchup.get(mate, -math.inf) < 1.0:
            return
        self._last_catchup[mate] = wall
        try:
            self.session.get(RoverKeys(mate).team_latest, self.on_catchup_reply, timeout=5.0)
        except Exception as exc:  # noqa: BLE001 - the next gap check asks again
            self.say(f"catch-up query to {mate} failed: {exc}")

    def publish_coverage(self) -> None:
        self.out.put(self.keys.coverage, m.Coverage, **self.core.coverage_fields())
        self._last_coverage, self._coverage_dirty = time.monotonic(), False
        self._last_coverage_t_s = self.core.now_s()

    def reoptimise_budget_s(self) -> float:
        """Wall seconds for a re-optimisation: the setting, capped to half the wall time left
        in the current division (at the clock's rate) so the plan lands inside it."""
        inst, now = self.core.instance, self.core.now_s()
        rate = self.core_clock.rate if self.core_clock is not None else 0.0
        left_s = (division_of(inst, now) + 1) * inst.division_length_s - now
        if rate <= 0:
            return self.s.reoptimise_time_s
        return max(0.2, min(self.s.reoptimise_time_s, 0.5 * left_s / rate))

    def request_reoptimise(self) -> None:
        inst, state, warm, forbidden = self.core.reoptimise_inputs()
        caps = {"max_total_distance_m": inst.max_total_distance_m,
                "max_distance_per_division_m": inst.max_distance_per_division_m}
        # the match rule goes with each job: the process holds the file's, and a tune_match
        # command moves it here
        match = self.core.match_params()
        if self.part is not None:  # lockstep: a counted budget, charged as mission time
            job = (caps, state, warm, forbidden, LOCKSTEP_SOLVE_CAP_WALL_S, self.s.solver,
                   self.s.reoptimise_iterations, match)
            if self._reopt_due is None:
                self.reoptimiser.request(job)
                self._reopt_due = self.core.now_s() + self.s.reoptimise_charge_s
            else:
                self._reopt_waiting = job  # only the latest state is worth solving for
            return
        self.reoptimiser.request((caps, state, warm, forbidden, self.reoptimise_budget_s(),
                                  self.s.solver, None, match))

    def lockstep_reoptimised(self, t_s: float, stop: threading.Event) -> None:
        """Lockstep: once the solve in flight is due, wait for it (the clock waits too),
        offer its plan, and start the one waiting."""
        if self._reopt_due is None or t_s < self._reopt_due - 1e-9:
            return
        deadline = time.monotonic() + LOCKSTEP_SOLVE_CAP_WALL_S + 60.0
        got: list[tuple] = []
        while not got and not stop.is_set() and time.monotonic() < deadline:
            got = self.reoptimiser.results(block_s=0.05)
        if not got:
            self.event("warning", "re-optimisation gave no result in time; the plan stands",
                       {"what": "reoptimise"})
        self._reopt_due = None
        self._offer_reoptimised(got)
        if self._reopt_waiting is not None:
            job, self._reopt_waiting = self._reopt_waiting, None
            self.reoptimiser.request(job)
            self._reopt_due = t_s + self.s.reoptimise_charge_s

    # --- the handler ---
    def want_replan(self, reason: str) -> None:
        """Ask for a re-plan; reasons arriving within ``min_replan_interval_s`` of the last
        re-plan are merged into one (a burst of rejections must not starve the handler)."""
        self._pending.append(reason)
        if reason.startswith(("division", "replan commanded", "constraints set")):
            self._want_reopt = True

    def maybe_replan(self) -> None:
        if self._pending and \
                time.monotonic() - self._last_replan >= self.s.min_replan_interval_s:
            reasons, self._pending = self._pending, []
            self.do_replan("; ".join(dict.fromkeys(reasons)))

    def do_replan(self, reason: str, *, budget_s: float | None = None) -> None:
        self._last_replan = time.monotonic()
        if self.part is not None:
            budget_s = LOCKSTEP_REPAIR_BUDGET_S  # a guard: the repair stops by its own counts
        try:
            pub = self.core.replan(reason, budget_s)
        except Exception as exc:  # a planning bug must not stop the service: keep the plan
            self.event("warning", f"repair failed, plan kept: {type(exc).__name__}: {exc}",
                       {"what": "repair_failed"})
            return
        if pub is None:
            return
        self.publish_plan(pub)
        # in lockstep a re-optimisation costs mission time and its counted budget real CPU:
        # asked for at start, after a restart, when a division begins and on command
        if self.part is None or self._want_reopt or reason in ("start", "restart"):
            self._want_reopt = False
            self.request_reoptimise()

    def ingest_batch(self, batch: list[tuple]) -> None:
        """The ingest thread's step: clocks, journal, Ack, message events; apply is queued."""
        clocks = [b for b in batch if b[0] == self.keys.clock]
        inputs = [b for b in batch if b[0] != self.keys.clock]
        for item in clocks:
            self.apply_clock(item[1])
        if not inputs:
            return
        try:
            out, journaled = self.core.journal_batch(inputs)
        except JournalWriteError as exc:
            # not journaled, so not acknowledged: the senders keep and re-send them; the
            # service stays up and retries with their re-sends once the journal is writable
            with self.dropped_lock:
                self.dropped += len(inputs)
            self._journal_fault(exc)
            time.sleep(self.JOURNAL_RETRY_S)
            return
        self.refresh_status()  # before the Ack: whoever sees the Ack sees these counters
        acks = {s: sorted(set(q)) for s, q in out.ack_seqs.items()}
        if acks:
            self.out.put(self.keys.ack, m.Ack, highest_seq=self._highest(acks), seqs=acks)
        self._events(out)
        self.journaled.put(journaled)

    #: Wall seconds the ingest thread waits after a failed journal write before the next batch.
    JOURNAL_RETRY_S = 0.5

    def _journal_fault(self, exc: BaseException) -> None:
        """One warning event (at most every 2 s) and a log line about an unwritable journal."""
        now = time.monotonic()
        if now - self._last_journal_fault < 2.0:
            return
        self._last_journal_fault = now
        self.say(f"{exc}; retrying")
        try:
            self.event("fault", f"{exc}; not acknowledged, retrying",
                       {"what": "journal_write_failed", "path": str(self.core.journal.path)})
        except Exception:  # noqa: BLE001 - the bus may be down too; the log line was said
            pass

    def apply_journaled(self) -> None:
        """The handler's step: apply every journaled batch waiting (in order)."""
        try:
            first = self.journaled.get(timeout=0.05)
        except queue.Empty:
            return
        batches = [first]
        while True:
            try:
                batches.append(self.journaled.get_nowait())
            except queue.Empty:
                break
        for j in batches:
            out = self.core.apply_journaled(j)
            self._events(out)
            for reason in out.replan_reasons:
                self.want_replan(reason)
        self._coverage_dirty = True

    def handle_batch(self, batch: list[tuple]) -> None:
        """Ingest and apply one batch on the calling thread (tests, tools)."""
        self.ingest_batch(batch)
        while not self.journaled.empty():
            self.apply_journaled()

    def _events(self, out: Any) -> None:
        for ev in out.events:
            self.event(ev["kind"], ev["text"], {k: v for k, v in ev["refs"].items()
                                                if isinstance(v, str | int | float | bool)
                                                or v is None})

    def ingest_loop(self, stop: threading.Event) -> None:
        """The ingest thread: runs until ``stop``; an error (the journal cannot be written)
        stops the service rather than leave it planning without acknowledging."""
        try:
            while not stop.is_set():
                batch = self._take_batch()
                if batch:
                    self.ingest_batch(batch)
        except BaseException as exc:
            self.ingest_error = exc
            stop.set()

    def _highest(self, acks: dict[str, list[int]]) -> dict[str, int]:
        for sender, seqs in acks.items():
            self._high[sender] = max(self._high.get(sender, -1), max(seqs))
        return dict(self._high)

    def apply_clock(self, payload: bytes) -> None:
        clock = self.core_clock
        if not isinstance(clock, SimClock):
            return
        try:
            msg = m.decode("clock", payload)
            if msg.sender != self.s.clock_sender:
                raise m.MessageError("clock", "sender", f"{msg.sender!r} is not the mission "
                                     f"runner {self.s.clock_sender!r}")
            refused = clock_refusal(clock, msg.t_s, msg.rate, self.mission_end_s)
            if refused:
                raise m.MessageError("clock", *refused)
        except m.MessageError as exc:
            self.event("rejected", f"rejected {self.keys.clock}: {exc}",
                       {"key": self.keys.clock, "field": exc.field, "reason": exc.reason[:200]})
            return
        clock.set(msg.t_s, msg.rate)

    def run(self, stop: threading.Event) -> None:
        t_start = time.perf_counter()
        ingest = threading.Thread(target=self.ingest_loop, args=(stop,), name="ingest",
                                  daemon=True)
        ingest.start()  # before the first plan: reports are acknowledged while it is built
        try:
            self._handle(stop, t_start)
        finally:
            stop.set()
            ingest.join(5)
        if self.ingest_error is not None:
            raise self.ingest_error

    def run_lockstep(self, stop: threading.Event) -> None:
        """Lockstep: one step at a time, every piece of work on this thread (see
        ``services.onboard.lockstep``): take the step's messages, journal and acknowledge
        them, apply them, re-plan, land a re-optimisation that is due, publish, say done."""
        part, clock = self.part, self.core_clock
        assert part is not None and isinstance(clock, SimClock)
        part.ready()
        started = False
        t_start = time.perf_counter()
        while not stop.is_set():
            tick = part.next_tick(stop)
            if tick is None:
                break
            t = min(tick.t_s, self.mission_end_s)
            clock.set(t, 0.0)
            items = []
            for key, payload in part.take(tick, stop):
                mate = self.core.team.rover_of_key(key)
                if mate is not None and not self.hears(mate, t):
                    self.team_cut += 1  # a partition: the news never reached us
                    continue
                items.append((key, payload, t))
            if items:
                self.ingest_batch(items)
                while not self.journaled.empty():
                    self.apply_journaled()
            if not started:
                started = self._lockstep_start(t, t_start)
            if started:
                reason = self.core.on_tick()
                if reason:
                    self.want_replan(reason)
                self.team_tick()
                if self._pending:
                    reasons, self._pending = self._pending, []
                    self.do_replan("; ".join(dict.fromkeys(reasons)))
                self.lockstep_reoptimised(t, stop)
                if self._coverage_dirty and (
                        t - self._last_coverage_t_s >= LOCKSTEP_COVERAGE_PERIOD_S
                        or t >= self.mission_end_s):
                    self.publish_coverage()
            else:
                self.team_tick()
            self.refresh_status()
            part.done(tick, self._next_due_s(t) if started else t)
            if self.ingest_error is not None:
                raise self.ingest_error

    def _lockstep_start(self, t_s: float, t_start: float) -> bool:
        """The start-up planning of a lockstep scheduler at its first step (True once done):
        the recovered plan, or the first plan once the team-mates before it have been heard
        (at most ``team_start_wait_s`` mission seconds)."""
        team = self.core.team
        if self.core.current is None and team.before and t_s < self.s.team_start_wait_s:
            if not all(team.contact.get(r) and r in team.plans for r in team.before):
                return False
        self.core.on_tick()  # the division it starts in begins no re-plan
        self._start(t_start, wait_team=False)
        return True

    def _next_due_s(self, t_s: float) -> float | None:
        """Lockstep: when this scheduler next has work of its own (a division begins, a
        re-optimisation lands, team news is due)."""
        inst = self.core.instance
        cands = [(division_of(inst, t_s) + 1) * inst.division_length_s]
        if self._reopt_due is not None:
            cands.append(self._reopt_due)
        if self.core.team.mates:
            cands.append(self._last_news + self.team_period_s)
        due = min(cands)
        return due if due < self.mission_end_s else None

    def _start(self, t_start: float, *, wait_team: bool = True,
               stop: threading.Event | None = None) -> None:
        """Start-up: quarantined rows said, then the recovered plan republished and repaired
        (a restart) or the first plan made."""
        for ev in self.core.recovery_events:  # rows quarantined at recovery, said once
            self.event(ev["kind"], ev["text"], ev["refs"])
        t0 = time.perf_counter()
        if self.core.current is not None:  # restarted: the same plan and coverage at once
            pub = self.core.current
            payload = wire_plan(self.core.instance, pub, self.out.sender, self.out.seq())
            with self.lock:
                self.latest_plan = payload
            self.put_json(self.keys.plan, payload)
            self.publish_coverage()
            self.publish_news()  # after a restart: everything, from view 0 (a team-mate
            # that has it all journals it as nothing new)
            self.event("recovered", f"recovered from the journal: plan v{pub.version}, "
                       f"{self.core.counters['journal_rows']} rows",
                       {"rows": self.core.counters["journal_rows"], "version": pub.version,
                        "duration_s": time.perf_counter() - t_start})
            self.do_replan("restart")
        else:
            if wait_team and stop is not None:
                self.wait_for_team(stop)
            self.do_replan("start", budget_s=self.s.first_plan_budget_s)
        self.startup["first_plan_s"] = time.perf_counter() - t0
        self.say("start-up: " + ", ".join(f"{k} {v:.3f} s" for k, v in self.startup.items()))
        self.event("info", "start-up times (wall s): " + ", ".join(
            f"{k} {v:.3f}" for k, v in self.startup.items()),
            {"what": "startup", **{k: round(v, 4) for k, v in self.startup.items()}})

    def _handle(self, stop: threading.Event, t_start: float) -> None:
        self._start(t_start, stop=stop)
        while not stop.is_set():
            self.apply_journaled()
            reason = self.core.on_tick()
            if reason:
                self.want_replan(reason)
            self.team_tick()
            self.maybe_replan()
            self._take_reoptimised()
            if self._coverage_dirty and \
                    time.monotonic() - self._last_coverage >= self.s.coverage_period_s:
                self.publish_coverage()
            self.refresh_status()

    def refresh_status(self) -> None:
        with self.dropped_lock:
            self.core.counters["dropped"] = self.dropped
        depth = self.inbox.qsize()
        fields = self.core.status_fields(depth, backlog=depth > self.s.queue_size // 2)
        with self.lock:
            self.status_cache = fields

    def _take_batch(self) -> list[tuple]:
        try:
            first = self.inbox.get(timeout=0.05)
        except queue.Empty:
            return []
        batch = [first]
        while len(batch) < self.s.batch_max:
            try:
                batch.append(self.inbox.get_nowait())
            except queue.Empty:
                break
        return batch

    def _take_reoptimised(self) -> None:
        self._offer_reoptimised(self.reoptimiser.results())

    def _offer_reoptimised(self, results: list[tuple]) -> None:
        for plan, elapsed, error in results:
            if error:
                self.event("warning", f"re-optimisation: {error}", {"what": "reoptimise"})
            if plan is not None:
                pub = self.core.offer(plan, elapsed)
                if pub is not None:
                    self.publish_plan(pub)
            if not self._reoptimised_once:
                # a mission runner starts its clock on this (a first plan that is only the
                # repair of a greedy route would send the rover off before the solver spoke)
                self._reoptimised_once = True
                self.startup["first_reoptimise_s"] = elapsed
                self.event("info", f"first re-optimisation done after {elapsed:.2f} s",
                           {"what": "first_reoptimise", "published": pub is not None
                            if plan is not None else False})


#: Views per TeamNews of a catch-up answer (about 100 bytes each: well under the 1 MB limit).
TEAM_CHUNK_VIEWS = 5_000


def _bounded_refs(refs: dict) -> dict:
    """Event refs within the Event schema's ranges (an event about a hostile message must not
    fail to be made: texts cut, non-finite numbers and oversized integers said as text)."""
    out: dict = {}
    for k, v in list(refs.items())[:64]:
        key = str(k)[:64]
        if isinstance(v, str):
            v = v[:m.MAX_TEXT]
        elif isinstance(v, float) and not math.isfinite(v) or \
                isinstance(v, int) and not isinstance(v, bool) and abs(v) > m.MAX_SEQ:
            v = str(v)
        out[key] = v
    return out


# ----- the re-optimisation process ---------------------------------------------------------

#: Lockstep: wall seconds a repair or a counted re-optimisation may take before it is cut (a
#: guard against a hung solver; both stop by their own counts long before, and a cut one is
#: reported, since its plan would then depend on the machine).
LOCKSTEP_REPAIR_BUDGET_S = 60.0
#: Lockstep: mission seconds between two heartbeat team news.
LOCKSTEP_TEAM_PERIOD_S = 600.0
#: Lockstep: least mission time between two coverage messages caused by reports alone (a plan
#: carries its own). Building one costs tens of milliseconds on the step's critical path, and
#: most reports (a heartbeat) change only its ``t_s``; from the mission's end on every change
#: is published, so the last coverage message is the final one.
LOCKSTEP_COVERAGE_PERIOD_S = 21600.0
LOCKSTEP_SOLVE_CAP_WALL_S = 300.0


def lockstep_solver_params(iterations: int) -> Any:
    """The re-optimisation's parameters in lockstep: the routing solver's iterated local search
    stopped by ``iterations`` (OR-Tools rounds off: they stop by time), the repair by its own
    candidate counts."""
    from planner.solvers.params import SolverParams

    return SolverParams.from_dict({"routing": {"ortools_fraction": 0.0,
                                               "ils_iterations": int(iterations)},
                                   "repair": {"time_budget_s": LOCKSTEP_REPAIR_BUDGET_S}},
                                  source="lockstep")


def worker_loop(instance: Instance, requests: Any, results: Any, objective: Any = None) -> None:
    """The re-optimisation process's loop (``services.onboard.reoptimise_worker`` starts it):
    one request at a time, results back, until a None request."""
    from dataclasses import replace

    import planner.solvers  # noqa: F401 - loaded now, while the scheduler starts, not at a solve
    import planner.solvers.routing  # noqa: F401
    from planner.objective import OPTWIND

    objective = objective or OPTWIND
    if objective.name == "model":
        from planner.recon.kernels import warm_up

        warm_up()  # numba's start-up before the first request, not inside its budget
    while True:
        job = requests.get()
        if job is None:
            return
        caps, state, warm, forbidden, budget_s, solver, iterations, match = job
        inst = instance
        if any(getattr(instance, k) != v for k, v in caps.items()):
            inst = replace(instance, **caps)
        judge = objective
        if match is not None and objective.name == "model" and match != objective.params.match:
            judge = objective.with_match(match)  # moved by a tune_match command
        t0 = time.perf_counter()
        try:
            params = None
            if iterations is not None:
                # counted, not timed: the same plan on a fast or a loaded CPU. The repair that
                # reoptimise starts with is capped in wall time, so the warm start is repaired
                # to its end first (a second repair of it inserts nothing and needs no time)
                params = lockstep_solver_params(iterations)
                warm = repair(inst, warm, state, forbidden=forbidden,
                              params=params.of("repair"), objective=judge)
            plan = reoptimise(inst, state, warm, time_limit_s=budget_s, solver=solver,
                              forbidden=forbidden, params=params, objective=judge)
            results.put((plan, time.perf_counter() - t0, plan.info.get("solver_error")))
        except Exception as exc:  # a planning bug must not kill the service
            results.put((None, time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"))


class _Reoptimiser:
    """A spawned worker process with at most one job in flight; a newer request replaces a
    waiting one (only the latest state is worth solving for)."""

    def __init__(self, instance: Instance, objective: Any = None) -> None:
        import multiprocessing as mp
        import os

        # spawn, not fork: this process has Zenoh and SQLite threads that a fork would copy
        ctx = mp.get_context("spawn")
        self._requests = ctx.Queue()
        self._results = ctx.Queue()
        import pickle

        from services.onboard.reoptimise_worker import worker_entry

        # the instance and objective go pickled, so the worker is tied to this process before
        # it loads them
        self._proc = ctx.Process(target=worker_entry, name="skylight-reoptimise", daemon=True,
                                 args=(pickle.dumps((instance, objective)), self._requests,
                                       self._results, os.getpid()))
        self._proc.start()
        self._closed = False
        self._busy = False
        self._waiting: tuple | None = None

    def request(self, job: tuple) -> None:
        if self._busy:
            self._waiting = job
        else:
            self._requests.put(job)
            self._busy = True

    def results(self, block_s: float = 0.0) -> list[tuple]:
        out: list[tuple] = []
        while True:
            try:
                out.append(self._results.get(timeout=block_s) if block_s > 0 and not out
                           else self._results.get_nowait())
            except queue.Empty:
                break
            self._busy = False
        if out and self._waiting is not None:
            self._requests.put(self._waiting)
            self._busy, self._waiting = True, None
        if not self._proc.is_alive() and self._busy:
            out.append((None, 0.0, f"re-optimisation process died (exit {self._proc.exitcode})"))
            self._busy = False
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._proc.is_alive():
            self._proc.terminate()  # a solve in progress is abandoned, not awaited
        self._proc.join(5)
        self._requests.close()
        self._results.close()


def _wait_for_release(stop: threading.Event, say: Callable[[str], None]) -> float:
    """Block until a line or the end of standard input (or ``stop``); the wall seconds held."""
    import sys

    t0 = time.perf_counter()
    released = threading.Event()

    def read() -> None:
        sys.stdin.readline()
        released.set()

    threading.Thread(target=read, name="skylight-release", daemon=True).start()
    say("ready to join; held until released on standard input")
    while not (released.is_set() or stop.is_set()):
        released.wait(0.1)
    return time.perf_counter() - t0


def main(settings: SchedulerSettings, *, stop: threading.Event | None = None,
         on_log: Callable[[str], None] | None = None) -> int:
    """Run the scheduler until SIGINT/SIGTERM (or ``stop`` is set). Returns 0.

    Raises
    ------
    UserError
        The journal belongs to another scenario, the instance cannot be loaded, or Zenoh
        cannot open (a client with no router).
    """
    import zenoh

    say = on_log or (lambda _msg: None)
    say(settings.bus.security_note())
    settings = team_of_scenario(settings)
    t_load = time.perf_counter()
    inst, identity = load_instance_for(settings)
    load_s = time.perf_counter() - t_load
    from services.pipeline.objectives import objective_name_for

    settings = replace(settings, objective=objective_name_for(settings.objective, inst,
                                                              team=bool(settings.team)))
    say(f"objective {settings.objective}")
    if settings.clock == "wall":  # refused past the mission's span, warned before it
        from services.onboard.clock import check_wall_clock_span

        note = check_wall_clock_span(inst.mission_start_utc,
                                     inst.n_divisions * inst.division_length_s)
        if note:
            say(note)
    try:
        journal = Journal(settings.journal, scenario=inst.name, instance_hash=identity,
                          rover=settings.rover, new=settings.new_journal)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    lockstep = settings.clock == "lockstep"
    clock: SimClock | WallClock = SimClock() if settings.clock in ("sim", "lockstep") \
        else WallClock(inst.mission_start_utc)
    skew = settings.max_clock_skew_s
    skew_bound = _rate_skew_bound(clock) if skew is None and isinstance(clock, SimClock) \
        and not lockstep else None
    if skew is None and lockstep:
        skew = SIM_SKEW_FLOOR_S  # lockstep: every process is at the step's time exactly
    if skew is None or not math.isfinite(skew):
        skew = float("inf")
    from services.pipeline.objectives import objective as objective_of

    core = SchedulerCore(inst, journal, CoreSettings(
        rover=settings.rover, ground=settings.ground, sender=f"scheduler-{settings.rover}",
        max_payload_bytes=settings.max_payload_bytes, max_clock_skew_s=skew,
        team=settings.team, keep_out_m=settings.keep_out_m,
        objective=objective_of(settings.objective, settings.recon_params),
        repair_budget_s=LOCKSTEP_REPAIR_BUDGET_S if lockstep else CoreSettings.repair_budget_s),
        clock.now_s,
        observe_t=_follow_rover(clock), skew_bound_s=skew_bound)
    t0 = time.perf_counter()
    core.objective.warm(inst)  # its tables now, not inside the first plan's budget
    load_s += time.perf_counter() - t0
    t0 = time.perf_counter()
    replayed = core.recover()
    recover_s = time.perf_counter() - t0
    say(f"journal {settings.journal}: {replayed} accepted messages replayed in "
        f"{recover_s:.3f} s")
    stop = stop or threading.Event()
    restore = install_stop_handlers(stop)
    # started before the bus, so its imports (the solvers, OR-Tools) overlap the bus's set-up
    reoptimiser = _Reoptimiser(core.base_instance, core.objective)
    try:
        held_s = _wait_for_release(stop, say) if settings.join_on_stdin else 0.0
        try:
            session_cm = zenoh.open(settings.bus.to_config())
        except zenoh.ZError as exc:
            raise UserError(f"cannot open Zenoh ({settings.bus.mode}, connect "
                            f"{list(settings.bus.effective_connect)}): {exc}") from None
        with session_cm as session:
            _refuse_if_live(session, RoverKeys(settings.rover))
            svc = _Service(settings, session, core, say, reoptimiser)
            svc.startup.update(load_s=load_s, recover_s=recover_s,
                               bus_s=time.perf_counter() - t0 - recover_s - held_s)
            svc.core_clock = clock
            keys = svc.keys
            if lockstep:
                from services.onboard.lockstep import Participant

                svc.part = Participant(
                    session, me=core.settings.sender, done_key=keys.scheduler_done,
                    listens=(keys.state, keys.image,
                             *(RoverKeys(q).team for q in core.team.mates)),
                    clock_sender=settings.clock_sender, say=say,
                    max_message_bytes=settings.bus.max_message_bytes)
                if settings.team_period_s is None:
                    svc.team_period_s = LOCKSTEP_TEAM_PERIOD_S
            subs = [session.declare_subscriber(k, svc.enqueue)
                    for k in (keys.state, keys.image, keys.cmd,
                              *(() if lockstep else (keys.clock,)))]
            queryables = [session.declare_queryable(keys.plan_latest, svc.on_plan_query),
                          session.declare_queryable(keys.status, svc.on_status_query),
                          session.declare_queryable(keys.journaled, svc.on_journaled_query)]
            if core.team.mates:
                import zenoh

                from services.onboard.faults import TeamLink, load_faults

                svc.team_link = TeamLink(load_faults(settings.faults, svc.mission_end_s)[1])
                svc.team_pub = session.declare_publisher(
                    keys.team, encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK)
                queryables.append(session.declare_queryable(keys.team_latest,
                                                            svc.on_team_query))
                for mate in core.team.mates:
                    subs.append(session.declare_subscriber(RoverKeys(mate).team, svc.enqueue))
                    subs.append(session.liveliness().declare_subscriber(
                        RoverKeys(mate).liveliness, svc.on_mate_liveliness(mate), history=True))
            token = session.liveliness().declare_token(keys.liveliness)
            say(f"scheduler for {settings.rover} up: {inst.name}, {inst.n_nodes} nodes")
            try:
                if lockstep:
                    svc.run_lockstep(stop)
                else:
                    svc.run(stop)
            finally:
                reoptimiser.close()
                if svc.part is not None:
                    svc.part.close()
            token.undeclare()
            for q in queryables:
                q.undeclare()
            for s in subs:
                s.undeclare()
    finally:
        reoptimiser.close()  # again if the bus never opened: the worker must not outlive us
        restore()
        journal.close()
    say("scheduler stopped")
    return 0


#: Wall seconds a scheduler waits for another's liveliness token to go before refusing: the
#: token of one just killed lingers until its router sees the link drop (at once for a closed
#: socket, up to the Zenoh lease for a host that vanished).
LIVELINESS_GRACE_S = 3.0


def _refuse_if_live(session: Any, keys: RoverKeys, timeout_s: float = 1.0,
                    grace_s: float = LIVELINESS_GRACE_S) -> None:
    """Refuse to start while another scheduler's liveliness token for this rover is alive:
    two would publish versions 1, 1, 2, 2 under one sender id (one scheduler per rover id:
    docs/architecture.md, "The processes")."""
    deadline = time.monotonic() + grace_s
    while True:
        alive = any(reply.ok is not None for reply in
                    session.liveliness().get(keys.liveliness, timeout=timeout_s))
        if not alive:
            return
        if time.monotonic() >= deadline:
            raise UserError(f"a scheduler for rover {keys.rover} is already running (its "
                            f"liveliness token {keys.liveliness} is alive); one scheduler per "
                            "rover: stop that one first, or give another --rover")
        time.sleep(0.25)


def _rate_skew_bound(clock: SimClock) -> Callable[[], float]:
    """The sim-mode skew bound of :func:`sim_skew_bound_s`, following the clock's rate."""
    return lambda: sim_skew_bound_s(clock.rate)


def _follow_rover(clock: SimClock | WallClock) -> Callable[[float], None] | None:
    """A simulated clock that has had no ``Clock`` message follows the rover's reported time."""
    if not isinstance(clock, SimClock):
        return None

    def observe(t_s: float) -> None:
        if clock.updates == 0:
            clock.observe(t_s)
    return observe
