"""Wire messages between the rover, the onboard scheduler, the mission runner and the ground.

Every message is a JSON object of one of the models below; each carries the common header
(:class:`Header`): ``schema_version``, ``sender``, ``seq`` (strictly increasing per sender, so
receivers drop duplicates and stale messages) and ``stamp_utc``. Models are strict
(``extra='forbid'``, no type coercion beyond what JSON needs). :func:`decode` is the one entry
point for bytes off the wire: every failure becomes a :class:`MessageError` that names the
field and the reason.

Key expressions (``<rover>`` is the rover id) and their payloads are in :data:`KEY_KINDS`:
``state`` RoverState, ``image`` ImageReport, ``cmd`` Command (ground -> scheduler);
``plan`` Plan, ``coverage`` Coverage, ``event`` Event, ``ack`` Ack (scheduler -> all);
queryables ``plan/latest`` (Plan), ``status`` (Status) and ``journaled`` (JournalCheck: the
rover asks which of its acknowledged reports the journal holds); ``skylight/clock`` Clock.
Team missions add ``team`` TeamNews (scheduler -> its team-mates: accepted views and
commitments) and the queryable ``team/latest`` (TeamNews from the first view: catch-up).
A lockstep mission adds ``done/rover`` and ``done/scheduler`` StepDone (each participant ->
the mission runner: the barrier of ``services.onboard.lockstep``).

Units and frames: times ``t_s`` are seconds since mission start; positions are site-frame
(east-north-up) metres; angles are degrees (``pan_deg`` azimuth clockwise from north,
``tilt_deg`` elevation, negative = down).
"""

from __future__ import annotations

import json
import math
import re
import time
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import (
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

#: Bumped on any incompatible change to a wire model; receivers refuse other versions.
SCHEMA_VERSION = 1

#: Default largest payload :func:`decode` accepts, bytes. A full plan of a multi-day mission is
#: well under this; anything bigger is a bug or an attack, refused before parsing.
MAX_PAYLOAD_BYTES = 1_000_000

#: Deepest JSON nesting :func:`decode` parses (the deepest wire model, a plan's
#: ``visits.images.ratings_deg``, is 6 deep); checked on the raw bytes before ``json.loads``,
#: whose recursion a payload nested 200,000 deep would otherwise exhaust.
MAX_JSON_DEPTH = 16

# ----- the ranges of every field (a value outside is refused with the field named) --------
#: Largest sequence number or version: 2^53 - 1, exact in every JSON reader and in SQLite.
#: Seqs start at the wall clock in microseconds (1.8e15 in 2027, 2^53 in 2255).
MAX_SEQ = 2**53 - 1
#: How far a seq may run ahead of the receiver's wall clock in microseconds (one day): a
#: ``services.onboard.bus.SeqCounter`` never runs ahead unless it issues more than a million numbers
#: a second for a day, so a seq beyond this is forged and refused (one forged seq of 2^63 - 1
#: would otherwise make every real message look stale, for ever).
SEQ_AHEAD_US = 86_400 * 10**6
#: Latest mission time of any message, seconds (about 317 years).
MAX_T_S = 1e10
#: Largest shift of the match rule's intercept a command may ask (a factor of e^5, about 150,
#: on the expected inliers: beyond it the rule, not its offset, is wrong).
MAX_MATCH_SHIFT = 5.0
#: Largest clock rate, mission seconds per wall second (the mission runner uses up to ~2e5).
MAX_CLOCK_RATE = 1e7
#: Angles (ratings, headings, pan) lie in [-360, 360] degrees; a tilt in [-90, 90].
MAX_ANGLE_DEG = 360.0
#: Positions and distances, metres (a pit is a few hundred metres; a traverse a few km).
MAX_DISTANCE_M = 1e7
#: Largest patch index, count of patches in one message, of list items, of map entries.
MAX_INDEX = 10_000_000
MAX_ITEMS = 100_000
MAX_KEYS = 1_000
#: Longest name (site, image id, rating name, scenario, solver) and text.
MAX_NAME = 128
MAX_TEXT = 2000

SenderId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
MissionTime = Annotated[float, Field(ge=0.0, le=MAX_T_S, allow_inf_nan=False)]
Count = Annotated[int, Field(ge=0, le=MAX_SEQ)]
KeyName = Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[A-Za-z0-9_.\-/]+$")]
Angle = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, allow_inf_nan=False)]
Tilt = Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M, allow_inf_nan=False)]
Distance = Annotated[float, Field(ge=0.0, le=MAX_DISTANCE_M, allow_inf_nan=False)]
Seq = Annotated[int, Field(ge=0, le=MAX_SEQ)]
PatchIndex = Annotated[int, Field(ge=0, le=MAX_INDEX)]


def utc_now() -> datetime:
    """The current time, timezone-aware UTC (for ``stamp_utc``)."""
    return datetime.now(UTC)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Header(_Strict):
    """Fields every message carries.

    Attributes
    ----------
    schema_version : int
        Must equal :data:`SCHEMA_VERSION`.
    sender : str
        Id of the sending process (rover id, ``scheduler-<rover>``, ground id, ``mission``).
    seq : int
        Strictly increasing per sender, across restarts of the sender (use
        ``services.onboard.bus.SeqCounter``): a receiver treats ``seq`` it has seen as a duplicate and
        a lower one as stale.
    stamp_utc : datetime
        When the message was made (ISO-8601 with a timezone on the wire).
    """

    schema_version: int = SCHEMA_VERSION
    sender: SenderId
    seq: Seq
    stamp_utc: AwareDatetime = Field(default_factory=utc_now)

    @field_validator("schema_version")
    @classmethod
    def _known_version(cls, v: int) -> int:
        if v != SCHEMA_VERSION:
            raise ValueError(f"schema_version {v} is not supported, expected {SCHEMA_VERSION}")
        return v


# ----- rover -> scheduler ------------------------------------------------------------------

RoverMode = Literal["driving", "imaging", "idle", "sleeping", "stuck"]
HoldReason = Literal["distance_budget", "division_cap", "stale_plan"]


class RoverState(Header):
    """The rover's situation, published periodically and on every change of mode.

    Attributes
    ----------
    t_s : float
        Mission time of the state, seconds since mission start.
    site : str or None
        Name of the candidate site the rover is at (None while between sites).
    position_m : (3,) float or None
        Site-frame ENU position, metres. At least one of ``site`` and ``position_m`` is given.
    heading_deg : float
        Heading, degrees clockwise from north.
    odometer_m : float
        Total distance driven since mission start, metres.
    mode : str
        One of driving, imaging, idle, sleeping, stuck.
    battery_soc : float
        Battery state of charge, 0..1.
    plan_version : int or None
        Version of the plan the rover is executing (None before it has one).
    held : str or None
        Why the rover last refused to start a leg its plan asked for: ``distance_budget`` (the
        leg would take the odometer past the total drive budget), ``division_cap`` (past the
        division's distance cap) or ``stale_plan`` (no word from its scheduler for longer than
        its bound); None once it has started a leg since (or never refused one).
    stored_B : float or None
        Bytes of images in the rover's storage, not yet sent home (a scenario with a data
        budget); None without one.
    heartbeat_s : float or None
        The longest the rover lets pass between two states, mission seconds: what the ground
        measures a silent link against (a rover that reports often while imaging and once a
        heartbeat while it waits is not silent when it waits). None: the rover does not say.
    """

    t_s: MissionTime
    site: Name | None = None
    position_m: tuple[Coordinate, Coordinate, Coordinate] | None = None
    heading_deg: Angle = 0.0
    odometer_m: Distance = 0.0
    mode: RoverMode
    battery_soc: float = Field(ge=0.0, le=1.0)
    plan_version: Seq | None = None
    held: HoldReason | None = None
    stored_B: float | None = Field(default=None, ge=0.0, le=1e15)
    heartbeat_s: float | None = Field(default=None, gt=0.0, le=MAX_T_S, allow_inf_nan=False)

    @model_validator(mode="after")
    def _somewhere(self) -> RoverState:
        if self.site is None and self.position_m is None:
            raise ValueError("a RoverState needs site or position_m (or both)")
        return self


#: ``storage_full``: the rover's storage had no room for the image (a data budget), so it was
#: discarded as taken.
RejectReason = Literal["blur", "exposure", "occlusion", "other", "storage_full"]


class PatchResult(_Strict):
    """The quality verdict of one patch in one image.

    Attributes
    ----------
    patch : int
        Patch index in the instance.
    accepted : bool
        Whether the image of this patch is good enough to count as a view.
    reason : str or None
        Why it was rejected (blur, exposure, occlusion, other); None when accepted.
    ratings_deg : dict[str, float]
        Achieved ratings by the instance's ``rating_names`` (e.g. ``view_h_deg``,
        ``incidence_deg``), degrees.
    """

    patch: PatchIndex
    accepted: bool
    reason: RejectReason | None = None
    ratings_deg: dict[Name, Angle] = Field(default_factory=dict, max_length=64)

    @model_validator(mode="after")
    def _reason_iff_rejected(self) -> PatchResult:
        if not self.accepted and self.reason is None:
            raise ValueError("a rejected patch needs a reason (blur, exposure, occlusion, other)")
        if self.accepted and self.reason is not None:
            raise ValueError("an accepted patch must not carry a rejection reason")
        return self


class ImageReport(Header):
    """One image taken, with the per-patch quality verdict (image-quality feedback).

    Attributes
    ----------
    image_id : str
        Unique id of the image on the rover (a re-sent report keeps its id and seq).
    t_s : float
        Mission time the image was taken.
    site : str
        Site name the image was taken from.
    pan_deg, tilt_deg : float
        Camera pointing, degrees.
    patches : list of PatchResult
        Every patch the image was meant to cover.
    """

    image_id: Name
    t_s: MissionTime
    site: Name
    pan_deg: Angle
    tilt_deg: Tilt
    patches: list[PatchResult] = Field(max_length=10_000)


# ----- ground -> scheduler -----------------------------------------------------------------


class Constraints(_Strict):
    """Constraint changes a ground operator may make; None leaves a value as it is.

    Attributes
    ----------
    max_total_distance_m : float or None
        New cap on the whole traverse, metres.
    max_distance_per_division_m : float or None
        New cap per time division, metres.
    exclude_sites : list of str
        Sites the rover must no longer visit (hazard found, say).
    """

    max_total_distance_m: Distance | None = None
    max_distance_per_division_m: Distance | None = None
    exclude_sites: list[Name] = Field(default_factory=list, max_length=MAX_ITEMS)


class Command(Header):
    """An operator command. Only the configured ground sender is obeyed.

    Attributes
    ----------
    action : str
        pause (stop publishing new plans), resume, replan (re-optimise now),
        set_constraints (apply ``constraints`` and re-plan), tune_match (move the model
        objective's match rule by ``match_shift`` and re-plan).
    constraints : Constraints or None
        Required for set_constraints, forbidden otherwise.
    match_shift : float or None
        Required for tune_match, forbidden otherwise: the shift of the match rule's intercept
        (``ln`` of the factor on the expected inliers) from the scheduler's parameter file,
        as ``skylight calibrate --adapt`` measures it from the images already down. Not
        cumulative: each tune_match replaces the last; 0 restores the file's rule.
    match_view_angle_scale_deg : float or None
        tune_match only, optional: the match rule's view-angle scale, degrees (``skylight
        calibrate --adapt --adapt-view-angle``); None keeps the file's.
    """

    action: Literal["pause", "resume", "replan", "set_constraints", "tune_match"]
    constraints: Constraints | None = None
    match_shift: float | None = Field(default=None, ge=-MAX_MATCH_SHIFT, le=MAX_MATCH_SHIFT,
                                      allow_inf_nan=False)
    match_view_angle_scale_deg: float | None = Field(default=None, ge=1.0, le=360.0,
                                                     allow_inf_nan=False)

    @model_validator(mode="after")
    def _constraints_iff_set(self) -> Command:
        if self.action == "set_constraints" and self.constraints is None:
            raise ValueError("action set_constraints needs constraints")
        if self.action != "set_constraints" and self.constraints is not None:
            raise ValueError(f"action {self.action} takes no constraints")
        if self.action == "tune_match" and self.match_shift is None:
            raise ValueError("action tune_match needs match_shift")
        if self.action != "tune_match" and (self.match_shift is not None or
                                            self.match_view_angle_scale_deg is not None):
            raise ValueError(f"action {self.action} takes no match_shift")
        return self


# ----- scheduler -> all --------------------------------------------------------------------


class PatchCoverage(_Strict):
    """What one patch has so far.

    Attributes
    ----------
    patch : int
        Patch index.
    views : int
        Accepted views so far.
    best_ratings_deg : dict[str, float]
        Ratings of the best accepted view (empty when none), degrees.
    score : float
        Score earned so far (0, single view, single + stereo; 0 / 0.5 / 1 by default).
    pair : list of str
        A team mission: the two images whose views first made the patch's stereo pair, as
        ``<rover>/<image_id>`` (one image from each of two rovers, or two of one); empty when
        the patch has no pair or the mission has one rover.
    """

    patch: PatchIndex
    views: Count
    best_ratings_deg: dict[Name, Angle] = Field(default_factory=dict, max_length=64)
    score: Annotated[float, Field(ge=0.0, le=1e6, allow_inf_nan=False)]
    pair: list[Annotated[str, Field(min_length=3, max_length=2 * MAX_NAME + 1)]] = Field(
        default_factory=list, max_length=2)


class Coverage(Header):
    """The per-patch state and the model value, now and if the current plan completes.

    Attributes
    ----------
    t_s : float
        Mission time of the newest report this coverage includes.
    plan_version : int
        Version of the plan the ``if_plan_completes`` figure is for.
    patches : list of PatchCoverage
        Patches with at least one view attempt or a positive best score.
    model_value_pct : float
        What is accepted so far, by ``objective``: ``100 * value / max_possible`` under
        ``optwind`` (eqs. 8-12); the predicted model's share of the achievable wall under
        ``model``.
    model_value_if_plan_completes_pct : float
        The same, if the rest of the current plan is carried out as planned.
    objective : {"optwind", "model"}
        The scheduler's objective, which the two figures are by (a sender of before this
        field sent OPTWIND's).
    """

    t_s: MissionTime
    plan_version: Seq
    patches: list[PatchCoverage] = Field(max_length=MAX_INDEX)
    model_value_pct: float = Field(ge=0.0, le=100.0)
    model_value_if_plan_completes_pct: float = Field(ge=0.0, le=100.0)
    objective: Literal["optwind", "model"] = "optwind"


EventKind = Literal[
    "replan",        # a new plan was published; refs: version, reason, latency_s, method
    "rejected",      # a message failed validation or was refused; refs: key, field, reason
    "duplicate",     # a message was seen before (same sender and seq)
    "stale",         # a message older than what was applied; refs: sender, seq
    "fault",         # a fault seen: rover stuck, late, off plan; refs: what
    "command",       # a command was obeyed; refs: action
    "recovered",     # the scheduler restarted from its journal; refs: rows, duration_s
    "info",
    "warning",
]

RefValue = str | int | float | bool | None


class Event(Header):
    """Something that happened, for operators and logs.

    Attributes
    ----------
    kind : str
        See :data:`EventKind`.
    text : str
        One line for a human.
    refs : dict
        Machine-readable details (latency_s, field, reason, sender, seq, version...).
    """

    kind: EventKind
    text: str = Field(max_length=MAX_TEXT)
    refs: dict[Annotated[str, Field(max_length=64)], RefValue] = Field(default_factory=dict,
                                                                        max_length=64)

    @field_validator("refs")
    @classmethod
    def _bounded_refs(cls, v: dict) -> dict:
        for k, x in v.items():
            if isinstance(x, str) and len(x) > MAX_TEXT:
                raise ValueError(f"refs.{k}: a text of {len(x)} characters, at most {MAX_TEXT}")
            if isinstance(x, int) and not isinstance(x, bool) and abs(x) > MAX_SEQ:
                raise ValueError(f"refs.{k}: {x} is beyond +-{MAX_SEQ}")
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"refs.{k}: {x} is not a finite number")
        return v


class Counters(_Strict):
    """The scheduler's message counters since its journal was created."""

    accepted: Count = 0
    rejected: Count = 0
    duplicates: Count = 0
    stale: Count = 0
    replans: Count = 0
    journal_rows: Count = 0
    dropped: Count = 0  # queue full or journal unwritable: not journaled, not acknowledged
    clock_skewed: Count = 0  # reports ahead of the clock, time clipped


class Status(Header):
    """Scheduler health, served by the ``status`` queryable.

    Attributes
    ----------
    rover : str
        Rover id this scheduler plans for.
    health : str
        ok, paused, degraded (queue backing up or replans failing), starting.
    t_s : float
        Mission time the scheduler believes it is.
    plan_version : int
        Current plan version (0 = none yet).
    queue_depth : int
        Messages waiting for the handler.
    counters : Counters
    """

    rover: SenderId
    health: Literal["ok", "paused", "degraded", "starting"]
    t_s: MissionTime
    plan_version: Seq
    queue_depth: Count
    counters: Counters


class Ack(Header):
    """End-to-end acknowledgment of what the scheduler has journaled (durably, committed).

    Attributes
    ----------
    highest_seq : dict[str, int]
        Highest seq journaled per sender, ever (monotone; survives scheduler restarts).
    seqs : dict[str, list[int]]
        Exactly the seqs journaled per sender since the previous Ack (a selective ack).

    A sender keeps each report until its seq appears in some Ack's ``seqs`` and re-sends the
    rest (after a restart or a blackout). ``highest_seq`` alone is NOT enough to forget a
    report: when re-sent old reports arrive after newer messages, the highest seq covers
    reports that were never journaled. A re-sent report that was journaled before comes back
    as a duplicate, which is journaled and acknowledged again, so a lost Ack costs one
    re-send. Rejected, duplicate and stale messages are journaled too, so they are
    acknowledged (re-sending them would not help).
    """

    highest_seq: dict[SenderId, Seq] = Field(max_length=MAX_KEYS)
    seqs: dict[SenderId, Annotated[list[Seq], Field(max_length=MAX_ITEMS)]] = Field(
        default_factory=dict, max_length=MAX_KEYS)


class JournalCheck(Header):
    """A question to the scheduler's ``journaled`` queryable and its answer: which of these
    seqs its journal holds, per sender.

    The rover asks before it takes an :class:`Ack` as final (an ack alone can be forged on an
    open bus, and a forged one would make the rover stop re-sending reports that were never
    journaled); the scheduler answers with the subset it holds, nothing else.
    """

    seqs: dict[SenderId, Annotated[list[Seq], Field(max_length=MAX_ITEMS)]] = Field(
        max_length=MAX_KEYS)


# ----- scheduler -> team-mates -------------------------------------------------------------

#: Most views (accepted or planned) one TeamNews carries; a whole reference mission of one
#: rover is a few thousand, and a catch-up answer carries them all.
MAX_TEAM_VIEWS = 50_000
#: Most rating names (the instance's ``rating_names``: a few).
MAX_RATINGS = 16


class TeamView(_Strict):
    """One accepted patch view of a team-mate's image.

    Attributes
    ----------
    image_id : str
        The image's id on its rover (``TeamNews.rover``).
    t_s : float
        Mission time the image was taken.
    site : str
        Site it was taken from.
    patch : int
        Patch index.
    ratings_deg : list of float
        Achieved ratings in ``TeamNews.rating_names`` order, degrees.
    """

    image_id: Name
    t_s: MissionTime
    site: Name
    patch: PatchIndex
    ratings_deg: list[Angle] = Field(max_length=MAX_RATINGS)


class PlannedView(_Strict):
    """A view a team-mate's current plan expects to take (a commitment, not a fact).

    Attributes
    ----------
    patch : int
    ratings_deg : list of float
        Planned ratings in ``TeamNews.rating_names`` order, degrees.
    """

    patch: PatchIndex
    ratings_deg: list[Angle] = Field(max_length=MAX_RATINGS)


class TeamVisit(_Strict):
    """A visit of a team-mate's current plan: where it will be and when (the keep-out rule).

    Attributes
    ----------
    site : str
    division : int
        The time division of the visit (the keep-out rule holds per division).
    arrive_s, depart_s : float
        Mission times it arrives at and leaves ``site``.
    """

    site: Name
    division: Count
    arrive_s: MissionTime
    depart_s: MissionTime

    @model_validator(mode="after")
    def _ordered(self) -> TeamVisit:
        if self.depart_s < self.arrive_s:
            raise ValueError(f"depart_s {self.depart_s} is before arrive_s {self.arrive_s}")
        return self


class TeamNews(Header):
    """What one rover's scheduler tells its team-mates: views accepted, and its commitments.

    A rover's accepted views form one append-only sequence (index 0, 1, ...); a message carries
    the slice ``views = seq[first_view:first_view + len(views)]`` and the sequence's length
    ``total_views``, so a receiver applies slices idempotently and sees a gap (it then asks the
    sender's ``team/latest`` queryable for everything from view 0). ``plan_version`` with
    ``visits`` and ``planned`` is the sender's current plan, which replaces any older one.

    Attributes
    ----------
    rover : str
        The rover whose news this is; the sender must be ``scheduler-<rover>``.
    t_s : float
        Mission time of the news.
    site : str or None
        Where the rover is at ``t_s`` (or will be when its current leg ends); None = unknown.
    rating_names : list of str
        The order of every ``ratings_deg`` list (the instance's ``rating_names``).
    first_view : int
        Index of ``views[0]`` in the rover's sequence of accepted views.
    total_views : int
        Length of that sequence now (``>= first_view + len(views)``).
    views : list of TeamView
    plan_version : int
        The sender's current plan version (0 = none yet).
    has_plan : bool
        Whether ``visits`` and ``planned`` are that plan's (False: a light heartbeat, sent
        while the plan is one the team has heard; a receiver that lacks it asks
        ``team/latest``).
    visits : list of TeamVisit
        Its plan's visits still to come (the one in progress first).
    planned : list of PlannedView
        The views those visits expect.
    """

    rover: SenderId
    t_s: MissionTime
    site: Name | None = None
    rating_names: list[Name] = Field(min_length=1, max_length=MAX_RATINGS)
    first_view: Count
    total_views: Count
    views: list[TeamView] = Field(default_factory=list, max_length=MAX_TEAM_VIEWS)
    plan_version: Seq = 0
    has_plan: bool = True
    visits: list[TeamVisit] = Field(default_factory=list, max_length=MAX_ITEMS)
    planned: list[PlannedView] = Field(default_factory=list, max_length=MAX_TEAM_VIEWS)

    @model_validator(mode="after")
    def _consistent(self) -> TeamNews:
        if self.sender != f"scheduler-{self.rover}":
            raise ValueError(f"team news of rover {self.rover!r} must come from "
                             f"scheduler-{self.rover}, not {self.sender!r}")
        if not self.has_plan and (self.visits or self.planned):
            raise ValueError("a heartbeat without its plan (has_plan false) carries no visits "
                             "or planned views")
        if self.first_view + len(self.views) > self.total_views:
            raise ValueError(f"views {self.first_view}..{self.first_view + len(self.views) - 1}"
                             f" run past total_views {self.total_views}")
        n = len(self.rating_names)
        counts = [("views", i, len(v.ratings_deg)) for i, v in enumerate(self.views)] + \
            [("planned", i, len(p.ratings_deg)) for i, p in enumerate(self.planned)]
        for what, i, k in counts:
            if k != n:
                raise ValueError(f"{what}.{i}.ratings_deg has {k} ratings, rating_names {n}")
        return self


# ----- mission runner -> all ---------------------------------------------------------------


class Clock(Header):
    """Simulated mission time, for missions run faster than real time.

    Attributes
    ----------
    t_s : float
        Mission time now, seconds since mission start.
    rate : float
        Simulated seconds per wall second (0 = paused; always 0 in lockstep).
    step : int or None
        Lockstep: the step number; the time stands at ``t_s`` until the next step, which the
        runner publishes only once every participant has sent its ``StepDone`` of this one.
        None: a free-running clock (time runs on at ``rate``).
    expect : dict[str, dict[str, int]]
        Lockstep: per participant (sender id), per key expression it listens to, how many
        messages it must have taken in when it does this step's work: exactly those sent
        before this step, whatever the order the bus delivered them in.
    """

    t_s: MissionTime
    rate: float = Field(ge=0.0, le=MAX_CLOCK_RATE, allow_inf_nan=False)
    step: int | None = Field(default=None, ge=0, le=MAX_SEQ)
    expect: dict[SenderId, dict[KeyName, Count]] = Field(default_factory=dict,
                                                        max_length=MAX_KEYS)


class StepDone(Header):
    """A lockstep participant's word to the mission runner: done with every piece of work due
    up to ``t_s`` (``step`` of the runner's ``Clock``), or, with ``step = -1``, ready to join.

    Attributes
    ----------
    step : int
        The ``Clock.step`` finished; -1 = joined (subscriptions declared, start-up done).
    t_s : float
        Mission time of that step.
    sent : dict[str, int]
        Messages this process has published per key expression since it started (cumulative:
        a repeated message is harmless).
    listens : list of str
        The key expressions whose messages it takes in step order (the runner tells it in each
        ``Clock.expect`` how many of each it must have taken by then).
    next_due_s : float or None
        The earliest mission time at which it has work of its own due (None: only when a
        message comes); the runner does not step past it.
    """

    step: int = Field(ge=-1, le=MAX_SEQ)
    t_s: MissionTime
    sent: dict[KeyName, Count] = Field(default_factory=dict, max_length=MAX_KEYS)
    listens: list[KeyName] = Field(default_factory=list, max_length=MAX_KEYS)
    next_due_s: MissionTime | None = None


# ----- decoding ----------------------------------------------------------------------------

#: Message kind -> model. ``plan`` is ``schemas.plan.Plan`` (imported on first use).
MODELS: dict[str, type[BaseModel]] = {
    "state": RoverState,
    "image": ImageReport,
    "cmd": Command,
    "coverage": Coverage,
    "event": Event,
    "status": Status,
    "ack": Ack,
    "journaled": JournalCheck,
    "clock": Clock,
    "team": TeamNews,
    "done": StepDone,
}

#: Key expression suffix (after ``skylight/<rover>/``) -> message kind.
KEY_KINDS: dict[str, str] = {
    "state": "state", "image": "image", "cmd": "cmd", "plan": "plan", "plan/latest": "plan",
    "coverage": "coverage", "event": "event", "ack": "ack", "status": "status",
    "journaled": "journaled",
    "team": "team", "team/latest": "team",
    "done/rover": "done", "done/scheduler": "done",
}


def model_for(kind: str) -> type[BaseModel]:
    """The model class of a message kind; ``ValueError`` naming the known kinds otherwise."""
    if kind == "plan" and "plan" not in MODELS:
        from schemas.plan import Plan  # owned by the pipeline; late so this module stands alone

        MODELS["plan"] = Plan
    try:
        return MODELS[kind]
    except KeyError:
        raise ValueError(f"unknown message kind {kind!r}; known: {sorted(MODELS)} + ['plan']") \
            from None


class MessageError(ValueError):
    """A payload that is not a valid message: says which kind, which field and why.

    Attributes
    ----------
    kind : str
        Message kind that was expected.
    field : str
        Dotted path of the offending field (``patches.3.reason``), or ``<payload>`` for the
        payload as a whole.
    reason : str
        What is wrong and what was expected.
    """

    def __init__(self, kind: str, field: str, reason: str) -> None:
        self.kind, self.field, self.reason = kind, field, reason
        super().__init__(f"{kind} message: {field}: {reason}")


# a JSON string (unrolled loop: linear, no backtracking), blanked out before counting brackets
_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKETS = bytes(sorted(set(range(256)) - set(b"[]{}")))
_DEPTH_STEP = {ord("["): 1, ord("{"): 1, ord("]"): -1, ord("}"): -1}


def json_depth_exceeds(raw: bytes, limit: int = MAX_JSON_DEPTH) -> bool:
    """Whether the JSON text ``raw`` nests arrays and objects deeper than ``limit``.

    Computed on the bytes (brackets outside strings), so it runs before any parser recurses;
    linear in the size, and stops at the first bracket past the limit.
    """
    if raw.count(b"[") + raw.count(b"{") <= limit:
        return False  # fewer openers than the limit cannot nest deeper
    depth = 0
    for c in _JSON_STRING.sub(b'""', raw).translate(None, _NOT_BRACKETS):
        depth += _DEPTH_STEP[c]
        if depth > limit:
            return True
    return False


def load_json(raw: bytes, *, what: str = "payload", max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads`` of bounded nesting: ``ValueError`` naming ``what`` when deeper than
    ``max_depth`` (checked before parsing), not UTF-8 or not JSON."""
    if json_depth_exceeds(raw, max_depth):
        raise ValueError(f"{what}: JSON nested deeper than {max_depth} levels")
    try:
        text = raw.decode("utf-8")  # explicitly: json.loads(bytes) would also guess UTF-16/32
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what}: not UTF-8 text ({exc.reason})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what}: not JSON ({exc.msg} at line {exc.lineno} column "
                         f"{exc.colno})") from None
    except RecursionError:  # belt and braces: the depth check should have caught it
        raise ValueError(f"{what}: JSON nested too deep") from None


def wall_us() -> int:
    """The wall clock in microseconds (what sequence numbers start from)."""
    return int(time.time() * 1e6)


def decode(kind: str, payload: bytes | bytearray | memoryview | str, *,
           max_bytes: int = MAX_PAYLOAD_BYTES, now_us: int | None = None,
           check_seq_ahead: bool = True) -> Any:
    """Parse and validate one wire payload.

    Parameters
    ----------
    kind : str
        Message kind (a key of :data:`MODELS`, or ``plan``).
    payload : bytes
        Raw JSON, UTF-8.
    max_bytes : int
        Largest payload accepted; bigger ones are refused without being parsed.
    now_us : int, optional
        The receiver's wall clock in microseconds (default: now); a ``seq`` more than
        :data:`SEQ_AHEAD_US` beyond it is refused (no sender can have produced it).
    check_seq_ahead : bool
        Refuse seqs far ahead of ``now_us`` (off for plan files read from disk).

    Returns
    -------
    The validated model instance.

    Raises
    ------
    MessageError
        Oversize, nested deeper than :data:`MAX_JSON_DEPTH`, not UTF-8, not JSON, not an
        object, wrong ``schema_version``, a missing, extra or mistyped field, or a value out
        of range (a seq far ahead included); the error names the field.
    """
    model = model_for(kind)
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > max_bytes:
        raise MessageError(kind, "<payload>", f"{len(raw)} bytes exceeds the limit of "
                                              f"{max_bytes} bytes")
    try:
        obj = load_json(raw)
    except ValueError as exc:
        raise MessageError(kind, "<payload>", str(exc).partition(": ")[2]) from None
    if not isinstance(obj, dict):
        raise MessageError(kind, "<payload>", f"expected a JSON object, got {type(obj).__name__}")
    # checked first and on its own: a newer sender's message fails many fields, and the
    # version is the one that explains them all
    if "schema_version" not in obj:
        raise MessageError(kind, "schema_version", f"missing (expected {SCHEMA_VERSION})")
    if obj["schema_version"] != SCHEMA_VERSION or isinstance(obj["schema_version"], bool):
        raise MessageError(kind, "schema_version",
                           f"{str(obj['schema_version'])[:40]!r} is not supported, expected "
                           f"{SCHEMA_VERSION}")
    try:
        msg = model.model_validate_json(raw)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in err["loc"]) or "<payload>"
        more = f" (and {exc.error_count() - 1} more problems)" if exc.error_count() > 1 else ""
        raise MessageError(kind, where, f"{err['msg'][:300]}{more}") from None
    seq = getattr(msg, "seq", 0)
    if check_seq_ahead:
        now = wall_us() if now_us is None else now_us
        if seq > now + SEQ_AHEAD_US:
            raise MessageError(kind, "seq", f"{seq} is more than a day of microseconds "
                               f"ahead of the wall clock ({now}); no sender can have made it")
    return msg


def encode(msg: BaseModel) -> bytes:
    """The JSON bytes of a message (what :func:`decode` reads back)."""
    return msg.model_dump_json().encode()


def header_of(payload: bytes) -> tuple[str | None, int | None]:
    """Best-effort ``(sender, seq)`` of a payload that may be invalid (for journaling rejects)."""
    try:
        obj = load_json(bytes(payload))
    except ValueError:
        return None, None
    if not isinstance(obj, dict):
        return None, None
    sender, seq = obj.get("sender"), obj.get("seq")
    # only a seq in range: one of 2^64 would not even fit in the journal's integer column
    return (sender if isinstance(sender, str) and 0 < len(sender) <= 64 else None,
            seq if isinstance(seq, int) and not isinstance(seq, bool) and 0 <= seq <= MAX_SEQ
            and seq <= wall_us() + SEQ_AHEAD_US else None)


def json_schemas() -> dict[str, dict]:
    """The JSON Schema of every wire model, by kind (``plan`` included when available)."""
    out = {}
    for kind in sorted(set(MODELS) | {"plan"}):
        try:
            out[kind] = model_for(kind).model_json_schema()
        except ImportError:
            continue
    return out
