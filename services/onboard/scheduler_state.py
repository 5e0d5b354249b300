"""The onboard scheduler's state machine, without Zenoh: messages in, journal, plans out.

:class:`SchedulerCore` is what ``services.onboard.scheduler`` wraps. It is driven by three calls:

- :meth:`SchedulerCore.journal_batch` takes a batch of raw ``(key, payload)`` messages:
  decodes each (a failure is *rejected* with the field and reason), refuses commands from
  anyone but the ground id, classifies duplicates and stale messages, journals the whole batch
  in one committed transaction and returns the Ack of exactly those seqs (an Ack means
  *journaled*: the end-to-end guarantee of docs/architecture.md) with the events about the
  messages themselves.
  :meth:`SchedulerCore.apply_journaled` then applies the accepted ones and says whether
  something calls for a re-plan. The service runs the two on different threads, so no repair
  ever delays an Ack; :meth:`SchedulerCore.ingest` is both in one call.
- :meth:`SchedulerCore.replan` builds the mission state, fixes the commit window (the visit in
  progress is kept as is), repairs the plan (``planner.replan.repair``), checks it with
  ``planner.feasibility.check_plan``, journals it as a new version (with the planning state
  it was checked against, so anyone can re-check it) and returns it.
- :meth:`SchedulerCore.offer` considers a re-optimised plan made in the background: it is
  published only if it is valid for the state *now* and worth more than the current plan.

Message rules (docs/architecture.md, "Message rules"):

- A (sender, seq) is applied once; a later copy is a duplicate (journaled, acknowledged,
  ignored). An image report whose ``image_id`` was already applied is a duplicate too.
- ``state`` and ``cmd`` messages older (lower seq) than the newest applied from that sender
  are *stale*: an old position must not overwrite a newer one. Image reports are facts, not
  snapshots: a re-sent old report is applied whatever its seq (that is what store-and-forward
  after a blackout produces).
- A rover time ``t_s`` more than the skew bound *ahead* of the clock is not believed (a fault
  event names the skew): the clock's time is used to place the report in a division, and
  that believed time is what the journal keeps (so a replay places it the same way); the
  report itself still counts (an image taken is a fact). Times behind the clock are normal:
  store-and-forward delivers old reports after a blackout. The bound is
  ``CoreSettings.max_clock_skew_s`` or, when given, the ``skew_bound_s`` callable (the
  service's sim mode makes it follow the clock's rate).

State is rebuilt at start by replaying the journal's accepted messages in order
(:meth:`SchedulerCore.recover`), so a SIGKILL loses nothing that was acknowledged.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.feasibility import (
    TOLERANCE,
    check_plan,
    division_of,
    schedule,
    schedule_ignoring_data,
)
from planner.objective import ModelObjective
from planner.plan import Plan, Visit
from planner.problem import Instance
from planner.replan import RepairParams, advance_past, planning_state, repair
from planner.scoring import score_route
from planner.state import MissionState
from schemas import messages as m
from services.onboard.bus import parse_key
from services.onboard.journal import Journal, MessageRow, PlanRow, state_to_json
from services.onboard.mission_state import build_mission_state, reported_node_image
from services.onboard.scheduler_team import TeamKnowledge, first_pairs, news_fields


@dataclass(frozen=True)
class CoreSettings:
    """What the core needs to know besides the instance.

    Attributes
    ----------
    rover : str
        Rover id (also the expected sender of state and image reports).
    ground : str
        The only sender whose commands are obeyed.
    sender : str
        This scheduler's sender id.
    max_payload_bytes : int
        Larger payloads are rejected unparsed.
    max_clock_skew_s : float
        A report's ``t_s`` further than this ahead of the clock is not believed (seconds).
    repair_budget_s : float
        Wall-time budget of one repair.
    team : tuple of str
        A team mission: every rover of the team in priority order, this one included
        (``services.onboard.scheduler_team``); empty = a single rover.
    keep_out_m : float
        The team's keep-out distance between rovers, metres.
    objective : planner.objective.Objective or None
        What repairs and the choice of plans maximise (None: OPTWIND).
    """

    rover: str = "r1"
    ground: str = "ground"
    sender: str = "scheduler-r1"
    max_payload_bytes: int = m.MAX_PAYLOAD_BYTES
    max_clock_skew_s: float = float("inf")
    repair_budget_s: float = 0.1
    team: tuple[str, ...] = ()
    keep_out_m: float = 0.0
    objective: Any = None

    def __post_init__(self) -> None:
        if self.max_payload_bytes <= 0:
            raise ValueError(f"max_payload_bytes must be > 0, got {self.max_payload_bytes}")
        if not self.max_clock_skew_s > 0:
            raise ValueError(f"max_clock_skew_s must be > 0 s, got {self.max_clock_skew_s}")
        if not self.repair_budget_s > 0:
            raise ValueError(f"repair_budget_s must be > 0 s, got {self.repair_budget_s}")


@dataclass
class Outputs:
    """What one :meth:`SchedulerCore.ingest` asks the service to publish or do."""

    ack_seqs: dict[str, list[int]] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)  # Event fields (kind, text, refs)
    replan_reasons: list[str] = field(default_factory=list)
    reoptimise: bool = False  # a command asked for a full re-optimisation
    rows: int = 0

    def merge(self, other: Outputs) -> Outputs:
        """Both outputs as one (``other`` after this)."""
        acks = {s: list(q) for s, q in self.ack_seqs.items()}
        for s, q in other.ack_seqs.items():
            acks.setdefault(s, []).extend(q)
        return Outputs(ack_seqs=acks, events=self.events + other.events,
                       replan_reasons=self.replan_reasons + other.replan_reasons,
                       reoptimise=self.reoptimise or other.reoptimise,
                       rows=self.rows + other.rows)


@dataclass(frozen=True)
class Journaled:
    """A batch as journaled by :meth:`SchedulerCore.journal_batch`, waiting to be applied."""

    rows: list[MessageRow]  # as stored (ids filled in)
    messages: list[Any]  # the decoded message of each row (None if rejected)


@dataclass(frozen=True)
class PublishedPlan:
    """A plan version as the core holds it."""

    version: int
    plan: Plan  # full remaining plan: the committed visit (if any) first
    state: MissionState  # the state the rest was planned from (after the committed visit)
    committed: Visit | None
    based_on_state_seq: int | None
    method: str
    reason: str
    latency_s: float
    t_s: float
    forbidden: frozenset[int] = frozenset()  # nodes excluded by the ground when it was made
    views_through_row: int | None = None  # journal row of the last message in ``state``


def _received_us(received_utc: str) -> int | None:
    """A journal row's arrival time in wall-clock microseconds (None if unreadable)."""
    from datetime import datetime

    try:
        return int(datetime.fromisoformat(received_utc).timestamp() * 1e6)
    except (TypeError, ValueError):
        return None


#: The kinds a scheduler takes as input (``team``: its team-mates' news, in a team mission).
INPUT_KINDS = ("state", "image", "cmd", "team")


def _kind_of(key: str, rover: str) -> str | None:
    """The payload kind of ``key`` when it is this rover's key or the clock's, else None."""
    parsed = parse_key(key)
    if parsed is None or parsed[0] not in ("", rover):
        return None
    return parsed[1]


class SchedulerCore:
    """The scheduler's state. Not thread-safe: the service calls it from one thread.

    Parameters
    ----------
    instance : Instance
    journal : Journal
    settings : CoreSettings
    now_s : callable
        Mission time now (the service's clock).
    observe_t : callable, optional
        Told every believed rover ``t_s`` (a simulated clock with no ``Clock`` messages
        follows the rover's time this way).
    skew_bound_s : callable, optional
        The clock-skew bound now (seconds); default ``settings.max_clock_skew_s``.

    Threads: :meth:`journal_batch` may run on one thread (it owns the duplicate bookkeeping)
    while another calls everything else; nothing else is thread-safe.
    """

    def __init__(self, instance: Instance, journal: Journal, settings: CoreSettings,
                 now_s: Callable[[], float],
                 observe_t: Callable[[float], None] | None = None,
                 skew_bound_s: Callable[[], float] | None = None) -> None:
        self.observe_t = observe_t or (lambda _t: None)
        self.skew_bound_s = skew_bound_s or (lambda: settings.max_clock_skew_s)
        self.base_instance = instance
        self.instance = instance
        self.journal = journal
        self.settings = settings
        from planner.objective import OPTWIND

        self.objective: Any = settings.objective or OPTWIND
        self._file_objective = self.objective  # what tune_match shifts from
        self.now_s = now_s
        self._site_index = {n: i for i, n in enumerate(instance.site_names)}
        self._rating_index = {n: i for i, n in enumerate(instance.rating_names)}
        self._rating_names = frozenset(instance.rating_names)
        self.forbidden: frozenset[int] = frozenset()
        # team-mates' views and commitments (empty knowledge in a single-rover mission)
        self.team = TeamKnowledge(instance, settings.rover, settings.team, settings.keep_out_m)
        self._team_seen: dict[str, tuple[set[int], int]] = {}  # ingest thread: indices, version
        self._state_views: tuple[tuple, np.ndarray, np.ndarray] | None = None
        self._pairs: tuple[tuple, dict] | None = None
        self.paused = False
        # facts
        self.last_state: m.RoverState | None = None
        self.last_state_seq: int | None = None
        self.last_state_t_s: float | None = None  # its believed time (clipped if skewed)
        self.last_applied_row: int | None = None  # journal id of the last message applied
        self.clock_skewed = 0  # reports whose time was clipped to the clock since start
        self._newest_seq: dict[tuple[str, str], int] = {}  # (sender, kind) -> newest applied
        self._accepted: set[tuple[str, int]] = set()
        self._image_ids: set[str] = set()
        self.views_patch: list[int] = []
        self.views_ratings: list[list[int]] = []
        self.views_meta: list[tuple[str, float, str]] = []  # (image_id, t_s, site) of each
        # the views as arrays, rebuilt only when views were added (the lists only grow), and
        # each patch's best view so far: a re-plan must not cost O(views) in Python
        self._views_arrays: tuple[int, np.ndarray, np.ndarray] | None = None
        self._best_view: dict[int, list[int]] = {}
        self.visited: set[int] = set()
        # instance images taken with at least one accepted patch, in order (the model
        # objective's view graph; an image whose every patch was rejected is not among them)
        self.images_taken: list[int] = []
        self._odo_at_division: dict[int, float] = {}
        self.counters = {"accepted": 0, "rejected": 0, "duplicates": 0, "stale": 0,
                         "replans": 0, "journal_rows": 0, "dropped": 0}
        self.current: PublishedPlan | None = None
        self.facts_version = 0  # bumped whenever the planning state changes
        self.last_plan_score: Any = None  # planner.scoring.Score of the current plan, if known
        self._last_division = -1
        self._previous: PublishedPlan | None = None
        self._greedy_key: tuple | None = None
        self.recovery_events: list[dict] = []  # Event fields: rows quarantined at recovery

    # ----- recovery ----------------------------------------------------------------------
    def recover(self) -> int:
        """Rebuild the state from the journal; returns the number of messages replayed.

        Every accepted row is checked again as it was at arrival (decoded, its seq against the
        wall clock of its arrival, its meaning against the instance). A row that fails (it was
        accepted by an older, looser scheduler, or the file was edited) is *quarantined*:
        marked rejected in the journal with the reason, reported in :attr:`recovery_events`,
        and skipped, so one bad row cannot stop every restart.
        """
        n = 0
        quarantined: list[tuple[int, str]] = []
        for row in self.journal.messages("accepted"):
            kind = row.kind
            try:
                if kind not in INPUT_KINDS:
                    raise m.MessageError(kind, "<key>", f"{row.key} is not an input")
                msg = m.decode(kind, row.payload,
                               max_bytes=max(len(row.payload), self.settings.max_payload_bytes),
                               now_us=_received_us(row.received_utc))
                self._check_meaning(kind, msg, row.key)
            except m.MessageError as exc:
                assert row.id is not None  # rows read back from the journal have ids
                quarantined.append((row.id, f"{exc.field}: {exc.reason}"))
                self.recovery_events.append({
                    "kind": "warning", "text": f"journal row {row.id} ({row.key}, sender "
                    f"{row.sender}, seq {row.seq}) quarantined at recovery: {exc}",
                    "refs": {"what": "quarantined", "row": row.id, "key": row.key,
                             "field": exc.field, "reason": exc.reason[:200]}})
                continue
            self._mark_seen(kind, msg, row)
            failed = Outputs()
            if not self._apply_guarded(kind, msg, row, failed, replaying=True):
                assert row.id is not None
                why = failed.events[-1]["text"]
                quarantined.append((row.id, f"<apply>: {why}"))
                self.recovery_events.append({
                    "kind": "warning", "text": f"journal row {row.id} quarantined at "
                    f"recovery: {why}", "refs": {"what": "quarantined", "row": row.id,
                                                "key": row.key, "field": "<apply>"}})
                continue
            n += 1
        if quarantined:
            self.journal.quarantine(quarantined)
        counts = self.journal.counts()
        self.counters.update(accepted=counts["accepted"], rejected=counts["rejected"],
                             duplicates=counts["duplicate"], stale=counts["stale"],
                             journal_rows=self.journal.n_messages())
        self.counters["replans"] = max(0, self.journal.n_plans() - 1)
        latest = self.journal.latest_plan()
        if latest is not None:
            visits = tuple(Visit(int(a), float(b), float(c), float(d))
                           for a, b, c, d in latest.visits)
            plan = Plan(visits=visits, solver=latest.method)
            state = self.mission_state()
            if any(not 0 <= v.node < self.instance.n_nodes for v in visits):
                self.recovery_events.append({
                    "kind": "warning", "text": f"journaled plan v{latest.version} names nodes "
                    "outside the instance; not resumed, a new plan is made",
                    "refs": {"what": "quarantined", "version": latest.version}})
                plan = Plan(visits=())
            self.current = PublishedPlan(
                version=latest.version, plan=plan,
                state=state, committed=None, forbidden=self.forbidden,
                views_through_row=self.last_applied_row,
                based_on_state_seq=latest.based_on_state_seq, method=latest.method,
                reason=latest.reason, latency_s=latest.latency_s, t_s=latest.t_s)
        self._last_division = division_of(self.instance, self.now_s())
        return n

    # ----- messages ----------------------------------------------------------------------
    def ingest(self, batch: Sequence[tuple[str, bytes]]) -> Outputs:
        """Journal then apply a batch of raw messages in one call (see the module docstring)."""
        out, journaled = self.journal_batch(batch)
        return out.merge(self.apply_journaled(journaled))

    def journal_batch(self, batch: Sequence[tuple]) -> tuple[Outputs, Journaled]:
        """Classify and journal a batch (one committed transaction); nothing is applied yet.

        Items are ``(key, payload)`` or ``(key, payload, received_t_s)``: the mission time at
        which the message arrived (default: now), which the clock-skew check compares with.

        Returns the Ack seqs (every journaled message with a sender and seq, whatever its
        fate), the events about the messages (rejections, clock skew) and the batch to hand to
        :meth:`apply_journaled`.
        """
        out = Outputs()
        rows: list[MessageRow] = []
        decoded: list[Any] = []
        batch_seen: set[tuple[str, int]] = set()
        batch_images: set[str] = set()
        for item in batch:
            key, payload = item[0], item[1]
            received_t_s = item[2] if len(item) > 2 else None
            row, msg = self._classify(key, payload, batch_seen, batch_images, received_t_s)
            rows.append(row)
            decoded.append(msg)
        stored = self.journal.record(rows)  # committed: from here on the effects may happen
        out.rows = len(stored)
        self.counters["journal_rows"] += len(stored)
        skewed: list[tuple[str, Any, float]] = []
        for row, msg in zip(stored, decoded, strict=True):
            # team news is not acknowledged: its senders do not store and forward (a gap is
            # filled by a catch-up query instead)
            if row.sender is not None and row.seq is not None and row.kind != "team":
                out.ack_seqs.setdefault(row.sender, []).append(int(row.seq))
            if row.status == "accepted":
                self.counters["accepted"] += 1
                self._mark_seen(row.kind, msg, row)
                if row.t_s is not None and row.t_s != msg.t_s:
                    skewed.append((row.kind, msg, float(row.t_s)))
            elif row.status == "rejected":
                self.counters["rejected"] += 1
                field_, _, reason = (row.reason or "").partition(": ")
                out.events.append({"kind": "rejected", "text": f"rejected {row.key}: {row.reason}",
                                   "refs": {"key": row.key, "field": field_, "reason": reason,
                                            "sender": row.sender, "seq": row.seq}})
            elif row.status == "duplicate":
                self.counters["duplicates"] += 1
            else:
                self.counters["stale"] += 1
        if skewed:
            # one event per batch (after a jump every report is ahead: one each would flood)
            kind, msg, clock_t = max(skewed, key=lambda x: x[1].t_s - x[2])
            skew = msg.t_s - clock_t
            self.clock_skewed += len(skewed)  # since start; Status.counters.clock_skewed
            out.events.append({
                "kind": "fault", "text": f"clock skew: {kind} seq {msg.seq}: rover time "
                f"{msg.t_s:.0f} s is {skew:+.0f} s ahead of the clock (bound "
                f"{self.skew_bound_s():.0f} s); using the clock's"
                + (f" ({len(skewed)} reports in this batch)" if len(skewed) > 1 else ""),
                "refs": {"what": "clock_skew", "skew_s": skew, "rover_t_s": msg.t_s,
                         "clock_t_s": clock_t, "reports": len(skewed)}})
        return out, Journaled(rows=stored, messages=decoded)

    def apply_journaled(self, journaled: Journaled) -> Outputs:
        """Apply the accepted messages of a journaled batch, in order; what they call for."""
        out = Outputs()
        for row, msg in zip(journaled.rows, journaled.messages, strict=True):
            if row.status == "accepted":
                self._apply_guarded(row.kind, msg, row, out, replaying=False)
        return out

    def _classify(self, key: str, payload: bytes, batch_seen: set, batch_images: set,
                  received_t_s: float | None = None) -> tuple[MessageRow, Any]:
        kind = _kind_of(key, self.settings.rover)
        if kind == "team":  # our own news is no input of ours; our team-mates' is
            kind = None
        if kind is None and self.team.rover_of_key(key) is not None:
            kind = "team"
        if kind not in INPUT_KINDS:
            sender, seq = m.header_of(payload)
            return MessageRow(kind=kind or "unknown", status="rejected", key=key,
                              payload=payload, sender=sender, seq=seq,
                              reason=f"<key>: {key} is not an input of this scheduler"), None
        try:
            msg = m.decode(kind, payload, max_bytes=self.settings.max_payload_bytes)
            self._check_meaning(kind, msg, key)
        except m.MessageError as exc:
            # best effort, so that a sender learns its bad message was seen (it is acked)
            sender, seq = m.header_of(payload) if len(payload) <= \
                self.settings.max_payload_bytes else (None, None)
            return MessageRow(kind=kind, status="rejected", reason=f"{exc.field}: {exc.reason}",
                              key=key, payload=payload, sender=sender, seq=seq), None
        sender, seq = msg.sender, msg.seq
        t_s = getattr(msg, "t_s", None)
        if t_s is not None:
            # the clock when the message arrived, not when its turn came: at a simulation's
            # rate a few ms in the queue are many mission seconds that would hide a skew
            now = self.now_s() if received_t_s is None else received_t_s
            if t_s - now > self.skew_bound_s():
                t_s = now  # from the future: a clock fault; journaled as believed
        image_id = getattr(msg, "image_id", None)

        def row(status: str, reason: str | None = None) -> MessageRow:
            return MessageRow(key=key, kind=kind, status=status, payload=payload, sender=sender,
                              seq=seq, reason=reason, t_s=t_s, image_id=image_id)

        if (sender, seq) in self._accepted or (sender, seq) in batch_seen:
            return row("duplicate", "same sender and seq applied"), msg
        if kind == "team":
            known, version = self._team_seen.get(msg.rover, (set(), 0))
            if msg.plan_version <= version and msg.total_views <= len(known) and all(
                    i in known for i in range(msg.first_view, msg.first_view + len(msg.views))):
                # a heartbeat or a repeated catch-up: journaled, nothing to apply
                return row("duplicate", "team news with nothing new"), msg
            batch_seen.add((sender, seq))
            self._team_seen[msg.rover] = (
                known | set(range(msg.first_view, msg.first_view + len(msg.views))),
                max(version, msg.plan_version) if msg.has_plan else version)
            return row("accepted"), msg
        if image_id is not None and (image_id in self._image_ids or image_id in batch_images):
            return row("duplicate", f"image_id {image_id} already applied"), msg
        newest = self._newest_seq.get((sender, kind))
        if kind in ("state", "cmd") and newest is not None and seq < newest:
            return row("stale", f"seq {seq} is older than applied {kind} seq {newest}"), msg
        batch_seen.add((sender, seq))
        if image_id is not None:
            batch_images.add(image_id)
        return row("accepted"), msg

    def _check_meaning(self, kind: str, msg, key: str = "") -> None:
        """What the schema cannot know: senders, site names, patch indices, rating names."""
        if kind == "team":
            self.team.check(key, msg)
            return
        if kind == "cmd":
            if msg.sender != self.settings.ground:
                raise m.MessageError(kind, "sender", f"{msg.sender!r} is not the ground id "
                                                     f"{self.settings.ground!r}; command refused")
            if msg.action == "tune_match" and not isinstance(self._file_objective,
                                                             ModelObjective):
                raise m.MessageError(kind, "action", "tune_match moves the model objective's "
                                     "match rule; this scheduler plans for "
                                     f"{self._file_objective.name}")
            if msg.constraints is not None:
                for i, s in enumerate(msg.constraints.exclude_sites):
                    if s not in self._site_index:
                        raise m.MessageError(kind, f"constraints.exclude_sites.{i}",
                                             f"unknown site {s!r}")
            return
        if msg.sender != self.settings.rover:
            raise m.MessageError(kind, "sender", f"{msg.sender!r} is not rover "
                                                 f"{self.settings.rover!r}")
        if kind == "state":
            if msg.site is not None and msg.site not in self._site_index:
                raise m.MessageError(kind, "site", f"unknown site {msg.site!r}")
            return
        if msg.site not in self._site_index:
            raise m.MessageError(kind, "site", f"unknown site {msg.site!r}")
        names = self._rating_names
        for i, p in enumerate(msg.patches):
            if p.patch >= self.instance.n_patches:
                raise m.MessageError(kind, f"patches.{i}.patch",
                                     f"{p.patch} is not a patch index 0..{self.instance.n_patches - 1}")
            if p.accepted and p.ratings_deg.keys() != names:
                raise m.MessageError(kind, f"patches.{i}.ratings_deg",
                                     f"expected ratings {sorted(names)}, got {sorted(p.ratings_deg)}")

    def _mark_seen(self, kind: str, msg, row: MessageRow) -> None:
        self._accepted.add((msg.sender, msg.seq))
        if kind == "team":  # at recovery: what the journal already holds is not news again
            known, version = self._team_seen.get(msg.rover, (set(), 0))
            self._team_seen[msg.rover] = (
                known | set(range(msg.first_view, msg.first_view + len(msg.views))),
                max(version, msg.plan_version) if msg.has_plan else version)
        key = (msg.sender, kind)
        self._newest_seq[key] = max(self._newest_seq.get(key, msg.seq), msg.seq)
        if kind == "image":
            self._image_ids.add(msg.image_id)

    def _apply_guarded(self, kind: str, msg, row: MessageRow, out: Outputs, *,
                       replaying: bool) -> bool:
        """Apply, but never let one message take the scheduler down: it is journaled already,
        so a crash here would crash every restart again on replay (a poison message; recovery
        quarantines it). Returns whether it was applied."""
        try:
            self._apply(kind, msg, row.t_s, out, replaying=replaying)
            self.last_applied_row = row.id
            return True
        except Exception as exc:
            out.events.append({"kind": "warning", "text": f"{kind} seq {msg.seq} from "
                               f"{msg.sender} journaled but not applied: "
                               f"{type(exc).__name__}: {exc}",
                               "refs": {"what": "apply_failed", "row": row.id}})
            return False

    def _apply(self, kind: str, msg, t_s: float | None, out: Outputs, *,
               replaying: bool) -> None:
        if t_s is None:
            t_s = getattr(msg, "t_s", 0.0)
        if kind in ("state", "image") and not replaying:
            self.observe_t(t_s)
        if kind == "state":
            self._apply_state(msg, t_s, out, replaying)
        elif kind == "image":
            self._apply_image(msg, t_s, out, replaying)
        elif kind == "cmd":
            self._apply_command(msg, out, replaying)
        elif kind == "team":
            before = self.team.version
            reasons = self.team.apply(msg)
            if self.team.version != before:
                self.facts_version += 1
            if not replaying:
                out.replan_reasons.extend(reasons)

    def _apply_state(self, msg: m.RoverState, t_s: float, out: Outputs, replaying: bool) -> None:
        prev = self.last_state
        div = division_of(self.instance, t_s)
        self._odo_at_division.setdefault(div, msg.odometer_m)
        self.last_state, self.last_state_seq, self.last_state_t_s = msg, msg.seq, t_s
        if replaying:
            return
        if msg.mode == "stuck" and (prev is None or prev.mode != "stuck"):
            out.events.append({"kind": "fault", "text": "rover reports it is stuck",
                               "refs": {"what": "stuck", "site": msg.site}})
            out.replan_reasons.append("rover stuck")
        elif prev is not None and prev.mode == "stuck" and msg.mode != "stuck":
            out.replan_reasons.append("rover free again")
        if self.current is None:
            return
        reason = self._deviation(msg)
        if reason:
            out.events.append({"kind": "fault", "text": reason, "refs": {"what": reason}})
            out.replan_reasons.append(reason)

    def _deviation(self, msg: m.RoverState) -> str | None:
        """Why the rover is no longer on the current plan (None if it is)."""
        cur = self.current
        if cur is None or msg.mode in ("sleeping", "stuck"):
            return None
        now = self.now_s()
        if msg.site is not None and msg.mode in ("imaging", "idle"):
            site = self._site_index[msg.site]
            sites = {int(self.instance.node_site[v.node]) for v in cur.plan.visits
                     if v.arrive_s - TOLERANCE <= now <= v.depart_s + self.instance.division_length_s}
            prev = [v for v in cur.plan.visits if v.depart_s <= now]
            nxt = [v for v in cur.plan.visits if v.depart_s > now][:1]
            sites |= {int(self.instance.node_site[v.node]) for v in prev[-1:] + nxt}
            if cur.state is not None:
                sites.add(cur.state.site)
            if cur.plan.visits and site not in sites:
                return f"rover at {msg.site}, where the plan did not put it"
        committed, after = self._commit(self.mission_state())
        rest = [v.node for v in cur.plan.visits
                if v.node not in after.visited_nodes and v.depart_s > now]
        if rest and schedule(self.instance, rest, planning_state(after, self.plan_forbidden())) is None:
            if (self.instance.has_data_budget and schedule_ignoring_data(
                    self.instance, rest, planning_state(after, self.plan_forbidden())) is not None):
                # fewer bytes went down than planned (a window lost, or a slower one): the
                # rest of the plan no longer fits the storage
                return (f"downlink behind the plan: {after.stored_B:.0f} B still in storage, "
                        "the rest of the plan would overflow it")
            return "rover late beyond the plan's slack"
        return None

    def _apply_image(self, msg: m.ImageReport, t_s: float, out: Outputs, replaying: bool) -> None:
        node, image = reported_node_image(self.instance, self._site_index[msg.site], t_s,
                                          msg.pan_deg, msg.tilt_deg)
        if node >= 0:
            self.visited.add(node)
            if image >= 0 and any(p.accepted for p in msg.patches):
                self.images_taken.append(image)
        rejected = []
        for p in msg.patches:
            if p.accepted:
                r = [int(round(p.ratings_deg[n])) for n in self.instance.rating_names]
                self.views_patch.append(p.patch)
                self.views_ratings.append(r)
                self.views_meta.append((msg.image_id, float(t_s), msg.site))
                # "best" = the view nearest the ideal (every rating 0 deg: head-on, sun
                # overhead); the first of equals stays
                best = self._best_view.get(p.patch)
                if best is None or sum(abs(x) for x in r) < sum(abs(x) for x in best):
                    self._best_view[p.patch] = r
            else:
                rejected.append(p)
        self.facts_version += 1
        if rejected and not replaying:
            out.replan_reasons.append(
                f"image {msg.image_id}: {len(rejected)} patch(es) rejected "
                f"({', '.join(sorted({p.reason or 'other' for p in rejected}))})")

    def _apply_command(self, msg: m.Command, out: Outputs, replaying: bool) -> None:
        if msg.action == "pause":
            self.paused = True
        elif msg.action == "resume":
            self.paused = False
            out.replan_reasons.append("resumed by ground")
        elif msg.action == "replan":
            out.replan_reasons.append("replan commanded by ground")
            out.reoptimise = True
        elif msg.action == "tune_match":
            assert msg.match_shift is not None  # the schema requires it with tune_match
            # _check_meaning refused it unless the file's objective is the model one
            assert isinstance(self._file_objective, ModelObjective)
            shift, scale = float(msg.match_shift), msg.match_view_angle_scale_deg
            file_match = self._file_objective.params.match
            self.objective = self._file_objective.with_match(replace(
                file_match, intercept=file_match.intercept + shift,
                view_angle_scale_deg=(file_match.view_angle_scale_deg if scale is None
                                      else float(scale))))
            self.facts_version += 1
            out.replan_reasons.append(
                f"match rule tuned by ground ({shift:+.2f}"
                + (f", view-angle scale {scale:g} deg)" if scale is not None else ")"))
            out.reoptimise = True
        else:
            c = msg.constraints
            assert c is not None  # the schema requires constraints with set_constraints
            changes: dict[str, Any] = {}
            if c.max_total_distance_m is not None:
                changes["max_total_distance_m"] = c.max_total_distance_m
            if c.max_distance_per_division_m is not None:
                changes["max_distance_per_division_m"] = c.max_distance_per_division_m
            if changes:
                self.instance = replace(self.instance, **changes)
            if c.exclude_sites:
                banned = {self._site_index[s] for s in c.exclude_sites}
                self.forbidden = self.forbidden | frozenset(
                    int(n) for n in np.flatnonzero(np.isin(self.instance.node_site, list(banned))))
            self.facts_version += 1
            out.replan_reasons.append("constraints set by ground")
            out.reoptimise = True
        if not replaying:
            out.events.append({"kind": "command", "text": f"command {msg.action} from "
                               f"{msg.sender}", "refs": {"action": msg.action, "seq": msg.seq}})

    # ----- planning ----------------------------------------------------------------------
    def match_params(self) -> Any:
        """The model objective's match rule now (tune_match moves it), for a re-optimisation
        process that holds the file's; None under OPTWIND."""
        if not isinstance(self.objective, ModelObjective):
            return None
        return self.objective.params.match

    def plan_forbidden(self) -> frozenset[int]:
        """Nodes no plan may visit: the ground's exclusions and, in a team, the keep-out of
        the committed team-mates' stays (``services.onboard.scheduler_team``)."""
        if not self.team.mates:
            return self.forbidden
        return self.forbidden | self.team.keep_out_nodes()

    def mission_state(self, *, commitments: bool = True) -> MissionState:
        """What has been done, as the planner's :class:`MissionState` at the clock's time.

        In a team, the views include the team-mates' accepted views and, with
        ``commitments`` (planning), the views the committed team-mates' plans expect."""
        inst = self.instance
        now = self.now_s()
        st = self.last_state
        if st is None:
            site, odo = inst.start_site, 0.0
        else:
            odo = st.odometer_m
            if st.site is not None:
                site = self._site_index[st.site]
            elif st.position_m is not None:
                d = np.linalg.norm(inst.site_xyz_m - np.asarray(st.position_m), axis=1)
                site = int(np.argmin(d))
            else:
                site = inst.start_site
        div = division_of(inst, now)
        in_div = max(0.0, odo - self._odo_at_division.get(div, odo))
        views_patch, views_ratings = self._views(commitments)
        return build_mission_state(
            inst.n_ratings, t_s=now, site=site, distance_travelled_m=odo,
            distance_in_division_m=in_div, views_patch=views_patch,
            views_ratings_deg=views_ratings, visited_nodes=self.visited,
            images_taken=self.images_taken, stored_B=self._stored_B(now))

    def _stored_B(self, now_s: float) -> float:
        """The rover's storage now: its last reported ``stored_B``, less what the planned
        windows could send since (0 without a data budget or a report of it). A window that
        was lost or sent less shows in the next report, which the plan then starts from."""
        st = self.last_state
        if not self.instance.has_data_budget or st is None or st.stored_B is None:
            return 0.0
        from planner.downlink import Queue, link_of

        t_s = self.last_state_t_s if self.last_state_t_s is not None else st.t_s
        return Queue(float(t_s), float(st.stored_B)).at(link_of(self.instance), now_s).backlog_B

    def _views(self, commitments: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The accepted views as ``(W,)`` patch and ``(W, Z)`` ratings arrays (cached; the
        arrays are shared, never written): this rover's, then its team-mates'."""
        own_p, own_r = self._own_views()
        if not self.team.mates:
            return own_p, own_r
        key = (len(own_p), self.team.version, commitments)
        if self._state_views is None or self._state_views[0] != key:
            tp, tr = self.team.planning_arrays() if commitments else \
                self.team.view_arrays(commitments=False)
            patch, ratings = np.concatenate([own_p, tp]), np.concatenate([own_r, tr])
            patch.flags.writeable = False
            ratings.flags.writeable = False
            self._state_views = (key, patch, ratings)
        return self._state_views[1], self._state_views[2]

    def _own_views(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.views_patch)
        if self._views_arrays is None or self._views_arrays[0] != n:
            patch = np.asarray(self.views_patch, dtype=np.int64)
            ratings = np.asarray(self.views_ratings, dtype=np.int32).reshape(
                -1, self.instance.n_ratings)
            patch.flags.writeable = False
            ratings.flags.writeable = False
            self._views_arrays = (n, patch, ratings)
        return self._views_arrays[1], self._views_arrays[2]

    def _commit(self, state: MissionState) -> tuple[Visit | None, MissionState]:
        """The visit the rover is doing or driving to (kept as is), and the state after it."""
        cur, st = self.current, self.last_state
        if cur is None or st is None or st.mode not in ("driving", "imaging"):
            return None, state
        for v in cur.plan.visits:
            if v.depart_s <= state.t_s or v.node in state.visited_nodes:
                continue
            site = int(self.instance.node_site[v.node])
            if st.mode == "imaging" and (st.site is None or self._site_index[st.site] != site):
                return None, state
            if st.mode == "driving" and self.team.mates and v.node in self.team.yield_nodes():
                return None, state  # a team-mate before us goes there then: we give way
            try:
                after = advance_past(self.instance, state, v)
            except ValueError:
                return None, state
            if st.mode == "driving" and schedule(self.instance, [v.node], state) is None:
                return None, state  # it cannot make it any more: not worth keeping
            return v, after
        return None, state

    def replan(self, reason: str, budget_s: float | None = None) -> PublishedPlan | None:
        """Repair the current plan for the state now; return the new version.

        ``budget_s`` overrides the repair's wall-time budget (the very first plan, built from
        nothing, gets more). Returns None while paused. Raises ``RuntimeError`` if the
        repaired plan fails the checker (it never does unless repair has a bug; the old plan
        then stays).
        """
        if self.paused:
            return None
        t0 = time.perf_counter()
        state = self.mission_state()
        committed, after = self._commit(state)
        base = self.current.plan if self.current is not None else Plan(visits=())
        if not any(v.depart_s > after.t_s for v in base.visits):
            # nothing left to repair (the first plan, or a plan run out): start from the
            # greedy route, which is never empty when a feasible non-empty plan exists; repair
            # only inserts its top candidates and can come back empty (the first plan on
            # mars_arsia did, every time), or spend its budget warming up in a fresh process
            base = self._greedy_seed(after) or base
        fixed = repair(self.instance, base, after, forbidden=self.plan_forbidden(),
                       params=RepairParams(time_budget_s=budget_s or self.settings.repair_budget_s),
                       objective=self.objective)
        return self._publish(fixed, after, committed, "repair", reason, t0)

    def _greedy_seed(self, after: MissionState) -> Plan | None:
        """The greedy plan from ``after`` (``planner.solvers.greedy``), timed; None if empty.

        Cached per planning situation (division, facts, forbidden nodes): at the end of a
        mission, when nothing is left, it is not recomputed at every re-plan."""
        key = (division_of(self.instance, after.t_s), self.facts_version, after.site,
               self.plan_forbidden(), after.visited_nodes)
        if self._greedy_key == key:
            return None
        self._greedy_key = key
        from planner.solvers.greedy import greedy_route

        pstate = planning_state(after, self.plan_forbidden())
        try:
            route = greedy_route(self.instance, pstate, objective=self.objective)
        except Exception:  # noqa: BLE001 - a seed is an optimisation; repair still runs
            return None
        timed = schedule(self.instance, route, pstate) if route else None
        if timed is None or not timed.visits:
            return None
        self._greedy_key = None  # a non-empty seed may be worth recomputing next time
        return Plan(visits=timed.visits, solver="greedy")

    def _publish(self, rest: Plan, after: MissionState, committed: Visit | None, method: str,
                 reason: str, t0: float) -> PublishedPlan:
        problems = check_plan(self.instance, rest, planning_state(after, self.plan_forbidden()))
        if problems:
            raise RuntimeError(f"{method} plan fails the checker: " + "; ".join(problems[:3]))
        visits = ((committed,) if committed is not None else ()) + tuple(rest.visits)
        version = (self.current.version if self.current is not None else 0) + 1
        latency = time.perf_counter() - t0
        pub = PublishedPlan(version=version, plan=Plan(visits=visits, solver=method,
                                                       info=rest.info),
                            state=after, committed=committed, forbidden=self.plan_forbidden(),
                            views_through_row=self.last_applied_row,
                            based_on_state_seq=self.last_state_seq, method=method,
                            reason=reason, latency_s=latency, t_s=self.now_s())
        self._previous, self.current = self.current, pub
        self.counters["replans"] += 1 if version > 1 else 0
        return pub

    def withdraw(self, pub: PublishedPlan) -> None:
        """Undo :meth:`replan`/:meth:`offer` of ``pub`` when it could not be journaled (so it
        was never published): the plan before it is current again."""
        if self.current is pub:
            self.current = self._previous
            self.counters["replans"] -= 1 if pub.version > 1 else 0

    def journal_plan(self, pub: PublishedPlan, wire: bytes | None, coverage: bytes | None) -> None:
        """Record a published version (called by the service with its wire forms)."""
        self.journal.record_plan(PlanRow(
            version=pub.version, t_s=pub.t_s, method=pub.method, reason=pub.reason,
            latency_s=pub.latency_s, based_on_state_seq=pub.based_on_state_seq,
            visits=[[int(v.node), float(v.arrive_s), float(v.start_s), float(v.depart_s)]
                    for v in pub.plan.visits], wire=wire, coverage=coverage,
            state=state_to_json(pub.state, forbidden=pub.forbidden,
                                views_through_row=pub.views_through_row),
            committed=1 if pub.committed is not None else 0))

    def reoptimise_inputs(self) -> tuple[Instance, MissionState, Plan, frozenset[int]]:
        """A snapshot for a background re-optimisation: instance, state after the commit
        window, the current remaining plan (warm start) and the forbidden nodes."""
        state = self.mission_state()
        _, after = self._commit(state)
        warm = self.current.plan if self.current is not None else Plan(visits=())
        return self.instance, after, warm, self.plan_forbidden()

    def offer(self, candidate: Plan, elapsed_s: float) -> PublishedPlan | None:
        """Publish a background plan if still valid now and better than the current one."""
        if self.paused or self.current is None:
            return None
        t0 = time.perf_counter() - elapsed_s
        state = self.mission_state()
        committed, after = self._commit(state)
        pstate = planning_state(after, self.plan_forbidden())
        # re-timed from the state now: the candidate was planned from an older snapshot
        timed = schedule(self.instance, [v.node for v in candidate.visits
                                         if v.node not in after.visited_nodes], pstate)
        if timed is None:
            return None  # overtaken by events; the next re-optimisation starts from now
        rest = Plan(visits=timed.visits, solver=candidate.solver, info=candidate.info)
        cur_rest = [v.node for v in self.current.plan.visits
                    if v.node not in after.visited_nodes and v.depart_s > after.t_s]
        cur_timed = schedule(self.instance, cur_rest, pstate)
        judge = self.objective
        cur_value = judge.score(self.instance, cur_timed.nodes, pstate).total \
            if cur_timed is not None else -math.inf
        if judge.score(self.instance, rest.nodes, pstate).total <= cur_value + 1e-9:
            return None
        return self._publish(rest, after, committed, "reoptimise", "background re-optimisation",
                             t0)

    def on_tick(self) -> str | None:
        """A re-plan reason when the clock crossed into a new time division, else None."""
        div = division_of(self.instance, self.now_s())
        if div != self._last_division:
            old, self._last_division = self._last_division, div
            if old >= 0:
                return f"division {div} begins"
        return None

    # ----- reports -----------------------------------------------------------------------
    def coverage_fields(self) -> dict:
        """The fields of a ``Coverage`` message for the current facts and plan."""
        inst = self.instance
        state = self.mission_state(commitments=False)  # facts (a team's: every rover's)
        now_score = score_route(inst, [], state)
        planned = [v.node for v in self.current.plan.visits] if self.current else []
        plan_score = self.objective.score(inst, planned, state)
        # kept for the wire plan's score summary (the same judge, not computed twice)
        self.last_plan_score = plan_score
        counts = np.bincount(state.views_patch, minlength=inst.n_patches)
        best = self._best_view
        pairs = self.team_pairs()
        patches = []
        for k in map(int, np.flatnonzero((counts > 0) | (inst.best_score > 0))):
            pair = pairs.get(k)
            patches.append(m.PatchCoverage(
                patch=k, views=int(counts[k]),
                best_ratings_deg={n: float(x) for n, x in
                                  zip(inst.rating_names, best.get(k, []), strict=False)},
                score=float(now_score.per_patch[k]),
                pair=[f"{a[0]}/{a[1]}" for a in pair] if pair is not None else []))
        t_s = self.last_state_t_s if self.last_state_t_s is not None else state.t_s
        return {"t_s": max(0.0, float(t_s)),
                "plan_version": self.current.version if self.current else 0,
                "patches": patches,
                "model_value_pct": min(100.0, float(
                    now_score.model_value_pct if self.objective.name == "optwind"
                    else self.objective.score(inst, [], state).model_value_pct)),
                "model_value_if_plan_completes_pct": min(100.0, float(plan_score.model_value_pct)),
                "objective": self.objective.name}

    def team_pairs(self) -> dict[int, tuple]:
        """A team mission: patch -> the two views (``(rover, image_id, patch)``) that first
        made its stereo pair, from this rover's views and its team-mates' (cached per facts);
        empty for a single rover."""
        if not self.team.mates:
            return {}
        key = (len(self.views_patch), self.team.version)
        if self._pairs is None or self._pairs[0] != key:
            views = self.team.owned_views()
            me = self.settings.rover
            for i, (iid, ts, _site) in enumerate(self.views_meta):
                views[(me, iid, int(self.views_patch[i]))] = (
                    ts, tuple(float(x) for x in self.views_ratings[i]))
            self._pairs = (key, first_pairs(self.instance, views))
        return self._pairs[1]

    def news_fields(self, first_view: int = 0, *, with_plan: bool = True) -> dict:
        """The fields of this rover's ``TeamNews``: its accepted views from ``first_view`` on
        and (``with_plan``) its current plan's visits still to come, with the views they
        expect."""
        inst = self.instance
        now = self.now_s()
        n = len(self.views_patch)
        first_view = min(max(0, first_view), n)
        views = [(self.views_patch[i], self.views_ratings[i], *self.views_meta[i])
                 for i in range(first_view, n)]
        visits: list[tuple[int, float, float, int]] = []
        planned: list[tuple[int, list[float]]] = []
        cur = self.current
        if cur is not None and with_plan:
            for v in cur.plan.visits:
                if v.depart_s <= now or v.node in self.visited:
                    continue
                visits.append((int(inst.node_site[v.node]), v.arrive_s, v.depart_s,
                               int(inst.node_division[v.node])))
                vs = inst.views_of(v.node)
                planned.extend(zip(inst.view_patch[vs].tolist(),
                                   inst.view_ratings_deg[vs].tolist(), strict=True))
        site = self.mission_state(commitments=False).site if self.last_state is not None \
            else None
        return news_fields(inst, self.settings.rover, now, site, views, first_view, n,
                           cur.version if cur is not None else 0, visits, planned,
                           has_plan=with_plan)

    def status_fields(self, queue_depth: int, *, backlog: bool = False) -> dict:
        """The fields of a ``Status`` message (``backlog``: the input queue is backing up)."""
        health = "paused" if self.paused else ("starting" if self.current is None else
                                                "degraded" if backlog else "ok")
        return {"rover": self.settings.rover, "health": health, "t_s": max(0.0, self.now_s()),
                "plan_version": self.current.version if self.current else 0,
                "queue_depth": queue_depth,
                "counters": m.Counters(**self.counters, clock_skewed=self.clock_skewed)}
