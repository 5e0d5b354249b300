"""The mission audit: what one run of the mission runner did, from what it left behind.

:func:`audit_run` reads the rover's log (``services.onboard.rover_outbox``'s typed readers), the
scheduler's journal (``services.onboard.journal``'s) and the plans and coverage seen on the wire,
decodes every payload through its ``schemas`` model, and tallies a :class:`RunResult`: the
model value over time (from the views the rover had accepted by each division end, scored by
``planner.scoring``), the distance, images taken / accepted / rejected, lost reports (rover
log against the journal), plan versions and how many fail ``planner.feasibility.check_plan``
(each against the planning state the scheduler journaled with it), replans and their latency
percentiles, and each fault injected with the evidence that it took effect (for
``clock_jump``: whether the scheduler's clock-skew check caught it, from the journal's clipped
report times; for ``downlink_lost``: the window capacity it took and the images that did not
get home). With a data budget (``services.missions.data_audit``) only images that arrived home
count, from their arrival on, and ``RunResult.data`` says what the lost windows cost.

:class:`MissionResult` is the whole report (JSON-able through :meth:`MissionResult.to_dict`):
the run under faults, the offline plan (:func:`offline_plan`, the same solver planned once up
front), and optionally the fault-free run. The runner that produces the files is
``services.missions.mission``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.problem import Instance
from planner.scoring import Score
from schemas.messages import Coverage, ImageReport, MessageError, RoverState, decode
from services.missions.data_audit import data_audit
from services.missions.flown_limits import hard_limit_breaches
from services.onboard.faults import ResolvedFault
from services.onboard.journal import MessageRow, PlanRow, read_messages, read_plans
from services.onboard.mission_state import build_mission_state, reported_node_image
from services.onboard.rover_outbox import ReportRow, read_meta, read_reports, read_stats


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
    hard_limit_breaches: list[str] = field(default_factory=list)
    clock: str = "lockstep"
    startup_s: dict[str, float] = field(default_factory=dict)  # the scheduler's, wall s
    # the data budget (services.missions.data_audit): storage, arrivals, value lost to the
    # downlink; None without one. With one, value_total counts only images that arrived
    data: dict | None = None
    # what the mission's objective predicts, when it is not OPTWIND (the model objective:
    # the achievable wall % the predictor expects reconstructed from the images kept), in
    # total and by division end; None under OPTWIND, whose figures are the ones above
    objective: str = "optwind"
    predicted_pct: float | None = None
    predicted_over_time: list[tuple[float, float]] | None = None

    @property
    def ok(self) -> bool:
        """Finished, nothing accepted lost, every plan valid, no hard limit passed."""
        return self.finished and self.accepted_images_lost == 0 \
            and self.plans_failing_check == 0 and not self.hard_limit_breaches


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


#: Report fields measured in wall time (or from it): the only ones in which two lockstep runs of
#: one mission (same scenario, fault script and seeds) may differ, on any machine at any load.
WALL_FIELDS = frozenset({"wall_s", "rate", "replan_latency_s", "startup_s", "solve_time_s",
                         "notes", "plan_check_problems"})


def without_wall_fields(report: Any) -> Any:
    """``report`` (a :meth:`MissionResult.to_dict`, or any part of one) without
    :data:`WALL_FIELDS` at any depth: what two lockstep runs of one mission must agree on."""
    if isinstance(report, dict):
        return {k: without_wall_fields(v) for k, v in report.items() if k not in WALL_FIELDS}
    if isinstance(report, list):
        return [without_wall_fields(x) for x in report]
    return report


@dataclass
class RunRecord:
    """What the runner itself knows of a run when it ends; the audit reads the rest from the
    rover log and the journal.

    Attributes
    ----------
    wire_plans, wire_coverage : list of bytes
        Every payload seen on ``skylight/<rover>/plan`` and ``coverage``, in arrival order.
    exit_codes : dict
        ``scheduler`` and ``rover`` exit codes, one per process that ended.
    notes : list of str
        The runner's own notes (the audit appends its own).
    """

    label: str
    faults_path: Path | None
    faults: list[ResolvedFault]
    wall_s: float
    rate: float
    finished: bool
    rover_log: Path
    journal: Path
    rover: str
    wire_plans: list[bytes] = field(default_factory=list)
    wire_coverage: list[bytes] = field(default_factory=list)
    restarts: int = 0
    exit_codes: dict[str, list[int]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    clock: str = "lockstep"
    startup_events: list[bytes] = field(default_factory=list)  # the scheduler's, on the wire


def startup_times(events: list[bytes]) -> dict[str, float]:
    """The scheduler's start-up times (wall s: loading, journal, bus, first plan, first
    re-optimisation) from its ``startup`` events; the last start (a restart) wins."""
    out: dict[str, float] = {}
    for payload in events:
        try:
            ev = decode("event", payload)
        except (MessageError, ValueError):
            continue
        out = {k: float(v) for k, v in ev.refs.items()
               if k != "what" and isinstance(v, int | float) and not isinstance(v, bool)}
    return out


# ----- offline plan ------------------------------------------------------------------------


def offline_plan(inst: Instance, solver: str, time_limit_s: float, seed: int,
                 params: Any = None, objective: Any = None) -> dict:
    """Plan once up front (for ``objective``, default OPTWIND); its value, distance, images
    and, by OPTWIND's judge as every mission figure, value by each division end; under another
    objective also what that one predicts (``predicted_pct``, ``predicted_over_time``).
    ``params`` (``planner.solvers.params.SolverParams``): the solver's, e.g. a counted budget
    so that the plan does not depend on the machine."""
    from planner.feasibility import route_distance_m
    from planner.scoring import score_route
    from planner.solvers import get_solver, solve_checked

    plan, score = solve_checked(get_solver(solver, params), inst, time_limit_s=time_limit_s,
                                seed=seed, objective=objective)
    score = score_route(inst, plan.nodes)
    ends = division_ends_s(inst)
    done_by = [[v.node for v in plan.visits if v.depart_s <= t + 1e-6] for t in ends]
    over_time = [(t, score_route(inst, nodes).model_value_pct)
                 for t, nodes in zip(ends, done_by, strict=True)]
    n_images = sum(inst.images_of(v.node).stop - inst.images_of(v.node).start for v in plan.visits)
    out = {"solver": plan.solver, "solve_time_s": plan.solve_time_s, "visits": len(plan.visits),
           "value_total": score.total, "model_value_pct": score.model_value_pct,
           "distance_m": route_distance_m(inst, plan.nodes), "images": int(n_images),
           "value_over_time": over_time}
    if objective is not None and objective.name != "optwind":
        out["objective"] = objective.name
        out["predicted_pct"] = float(objective.score(inst, plan.nodes).model_value_pct)
        out["predicted_over_time"] = [(t, float(objective.score(inst, nodes).model_value_pct))
                                      for t, nodes in zip(ends, done_by, strict=True)]
    return out


def division_ends_s(inst: Instance) -> list[float]:
    return [float((k + 1) * inst.division_length_s) for k in range(inst.n_divisions)]


# ----- the rover log, decoded --------------------------------------------------------------


@dataclass(frozen=True)
class RoverLog:
    """A rover log read once: every report with its payload decoded through ``schemas``.

    Attributes
    ----------
    reports : list of (ReportRow, RoverState or ImageReport)
        In seq order; ``row.t_s`` is the true time, ``msg.t_s`` what the rover believed.
    undecodable : list of str
        Reports whose payload is not a valid message (none, unless the rover has a bug).
    """

    reports: list[tuple[ReportRow, RoverState | ImageReport]]
    undecodable: list[str] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path) -> RoverLog:
        reports, bad = [], []
        for row in read_reports(path):
            try:
                reports.append((row, decode(row.kind, row.payload)))
            except (MessageError, ValueError) as exc:
                bad.append(f"rover log {path} seq {row.seq}: {exc}")
        return cls(reports, bad)

    def images(self) -> list[tuple[ReportRow, ImageReport]]:
        return [(r, m) for r, m in self.reports if isinstance(m, ImageReport)]

    def states(self) -> list[tuple[ReportRow, RoverState]]:
        return [(r, m) for r, m in self.reports if isinstance(m, RoverState)]


def accepted_views(rover_log: Path | RoverLog, rating_names: tuple[str, ...],
                   until_s: float = float("inf")) -> tuple[np.ndarray, np.ndarray]:
    """(patch, ratings) of every accepted patch view in the rover's log taken by ``until_s``."""
    log = rover_log if isinstance(rover_log, RoverLog) else RoverLog.read(rover_log)
    t, patch, ratings = _timed_views(log, rating_names)
    keep = t <= until_s
    return patch[keep], ratings[keep]


def _timed_views(log: RoverLog, rating_names: tuple[str, ...],
                 arrive_s: dict[int, float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, patch, ratings) of every accepted patch view, in log order; ``t_s`` is the true
    time of its report, or with ``arrive_s`` (a data budget: index into ``log.images()`` ->
    when that image arrived home) its arrival, and only the views of images that arrived."""
    times, patches, ratings = [], [], []
    for k, (row, rep) in enumerate(log.images()):
        if arrive_s is not None and k not in arrive_s:
            continue
        for p in rep.patches:
            if p.accepted:
                times.append(row.t_s if arrive_s is None else arrive_s[k])
                patches.append(p.patch)
                ratings.append([p.ratings_deg[n] for n in rating_names])
    return (np.array(times, dtype=float), np.array(patches, dtype=np.int64),
            np.array(ratings, dtype=float).reshape(-1, len(rating_names)))


def _timed_images(inst: Instance, log: RoverLog, arrive_s: dict[int, float] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, image) of every instance image the rover kept (at least one patch accepted),
    in log order, as the scheduler counts them
    (``services.onboard.mission_state.reported_node_image``); times and arrivals as
    :func:`_timed_views`. Reports of no node or no instance image (an image the plan did not
    hold) are left out."""
    site_index = {n: i for i, n in enumerate(inst.site_names)}
    times, images = [], []
    for k, (row, rep) in enumerate(log.images()):
        if (arrive_s is not None and k not in arrive_s) or rep.site not in site_index \
                or not any(p.accepted for p in rep.patches):
            continue
        _, image = reported_node_image(inst, site_index[rep.site], row.t_s, rep.pan_deg,
                                       rep.tilt_deg)
        if image >= 0:
            times.append(row.t_s if arrive_s is None else arrive_s[k])
            images.append(image)
    return np.array(times, dtype=float), np.array(images, dtype=np.int64)


def predicted_of_views(inst: Instance, objective: Any, patch: np.ndarray, ratings: np.ndarray,
                       images: np.ndarray) -> float:
    """What ``objective`` predicts (its ``model_value_pct``) of the accepted views and kept
    images, with no further visit: the model objective's achievable wall % reconstructed."""
    state = build_mission_state(inst.n_ratings, site=inst.start_site, views_patch=patch,
                                views_ratings_deg=ratings, images_taken=images)
    return float(objective.score(inst, [], state).model_value_pct)


def value_of_views(inst: Instance, patch: np.ndarray, ratings: np.ndarray) -> Score:
    """``planner.scoring`` score of a set of accepted views (no further visits).

    ``patch`` (W,) and ``ratings`` (W, Z) degrees, in ``inst.rating_names`` order.
    """
    from planner.scoring import score_route

    state = build_mission_state(inst.n_ratings, site=inst.start_site, views_patch=patch,
                                views_ratings_deg=ratings)
    return score_route(inst, [], state)


@dataclass(frozen=True)
class RoverEnd:
    """What the simulator left in its log's meta table when it stopped.

    Attributes
    ----------
    odometer_m : float
        Distance driven over the whole run (``sim_snapshot``; 0 if the rover never saved one).
    link_counts : dict
        ``{"up": {...}, "down": {...}}``: the fault link's counters per direction
        (``services.onboard.faults.FaultyLink.counts``); empty if the rover never saved them.
    link_counts_text : str or None
        The same as stored, for the report's note.
    holds : dict
        Legs the rover refused to start, by reason, and stale plans it dropped (``holds``).
    """

    odometer_m: float = 0.0
    link_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    link_counts_text: str | None = None
    holds: dict[str, int] = field(default_factory=dict)

    @classmethod
    def read(cls, path: Path) -> RoverEnd:
        """From the rover log at ``path``; ``ValueError`` naming it if an entry is malformed."""
        meta = read_meta(path)
        try:
            snap = json.loads(meta["sim_snapshot"]) if "sim_snapshot" in meta else {}
            text = meta.get("link_counts")
            counts = json.loads(text) if text is not None else {}
            link = {str(d): {str(k): int(v) for k, v in c.items()} for d, c in counts.items()}
            holds = {str(k): int(v) for k, v in json.loads(meta.get("holds") or "{}").items()
                     if int(v)}
            return cls(float(snap.get("odometer_m", 0.0)), link, text, holds)
        except (ValueError, TypeError, AttributeError) as exc:
            raise ValueError(f"rover log {path}: malformed simulator meta ({exc})") from None


def odometer_by_seq(log: RoverLog) -> dict[int, float]:
    """The rover's odometer in each of its state reports, by report seq."""
    return {row.seq: float(st.odometer_m) for row, st in log.states()}


# ----- the journal -------------------------------------------------------------------------


@dataclass(frozen=True)
class JournalRecord:
    """The scheduler journal's messages and plans (``services.onboard.journal``'s typed readers).

    ``clipped`` holds ``(kind, rover_t_s, believed_t_s)`` of the accepted reports whose rover
    time the scheduler did not believe (more than its skew bound ahead of its clock: it
    journals the clock's time instead).
    """

    messages: list[MessageRow]
    plans: list[PlanRow]
    clipped: list[tuple[str, float, float]]

    @classmethod
    def read(cls, path: Path) -> JournalRecord:
        """The journal at ``path``; an empty record if the file does not exist."""
        if not Path(path).exists():
            return cls([], [], [])
        messages = read_messages(path)
        clipped = []
        for msg in messages:
            if msg.status != "accepted" or msg.kind not in ("state", "image") or msg.t_s is None:
                continue
            try:
                rover_t = float(decode(msg.kind, msg.payload).t_s)
            except (MessageError, ValueError):
                continue  # accepted, so valid when it came; a later schema may differ
            if rover_t > float(msg.t_s) + 1e-6:
                clipped.append((msg.kind, rover_t, float(msg.t_s)))
        return cls(messages, read_plans(path), clipped)

    def status_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for msg in self.messages:
            out[msg.status] = out.get(msg.status, 0) + 1
        return out


# ----- plan checks -------------------------------------------------------------------------


def check_journal_plans(inst: Instance, plans: Sequence[PlanRow],
                        odometer_by_seq: dict[int, float]) -> list[str]:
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
    """
    from planner.feasibility import check_plan
    from planner.plan import Plan, Visit
    from services.onboard.journal import state_from_json

    problems = []
    for row in plans:
        version, based_on = row.version, row.based_on_state_seq
        vs = tuple(Visit(int(n), float(a), float(s), float(d)) for n, a, s, d in row.visits)
        if row.state is None:
            if not vs:
                continue
            first = vs[0]
            state = build_mission_state(
                inst.n_ratings, t_s=first.arrive_s, site=int(inst.node_site[first.node]),
                distance_travelled_m=odometer_by_seq.get(based_on, 0.0)
                if based_on is not None else 0.0)
            for p in check_plan(inst, Plan(vs), state):
                problems.append(f"plan version {version}: {p} (no journaled state: checked "
                                "from its first visit only)")
            continue
        try:
            state = state_from_json(row.state, inst.n_ratings)
        except ValueError as exc:
            problems.append(f"plan version {version}: {exc}")
            continue
        committed = int(row.committed)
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


def check_wire_plans(inst: Instance, payloads: Sequence[bytes],
                     odometer_by_seq: dict[int, float],
                     journaled: Sequence[PlanRow] | None = None) -> list[str]:
    """The same check on every plan seen on ``skylight/<rover>/plan`` (decoded through
    ``services.pipeline.plan_io``, so a plan that does not belong to the instance is a problem too).

    A published version is checked against the planning state journaled with that version
    (``journaled``: the journal's plan rows), and must be the route journaled; a version the
    journal does not hold is checked from its first visit only, and says so.
    """
    from services.pipeline.errors import UserError
    from services.pipeline.plan_io import plan_from_wire

    by_version = {row.version: row for row in journaled or []}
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
        if row is not None and not _same_route(row.visits, visits):
            problems.append(f"plan version {msg.version}: the published route is not the "
                            "journaled one")
        rows.append(PlanRow(version=msg.version, t_s=0.0, method="", reason="", latency_s=0.0,
                            visits=visits, based_on_state_seq=msg.based_on_state_seq,
                            state=row.state if row is not None else None,
                            committed=row.committed if row is not None else 0))
    return problems + check_journal_plans(inst, rows, odometer_by_seq)


def _same_route(a: list, b: list, tol_s: float = 1e-6) -> bool:
    return len(a) == len(b) and all(
        int(x[0]) == int(y[0]) and all(abs(float(p) - float(q)) <= tol_s
                                       for p, q in zip(x[1:], y[1:], strict=True))
        for x, y in zip(a, b, strict=True))


# ----- lost reports and fault evidence ------------------------------------------------------


def lost_accepted_images(rover_reports: Sequence[ReportRow], journal: Sequence[MessageRow],
                         rover: str) -> tuple[list[int], set[int]]:
    """Seqs of image reports with an accepted patch in the rover's log that the scheduler's
    journal does not hold as accepted (the lost ones), and the accepted image seqs it holds."""
    in_journal = {int(m.seq) for m in journal if m.kind == "image" and m.sender == rover
                  and m.status == "accepted" and m.seq is not None}
    rover_accepted = [r.seq for r in rover_reports if r.kind == "image" and r.n_accepted > 0]
    return [s for s in rover_accepted if s not in in_journal], in_journal


#: The link counter that shows each link fault at work.
_LINK_COUNTER = {"drop": "dropped", "duplicate": "duplicated", "reorder": "reordered",
                 "delay": "delayed", "blackout": "blacked_out"}


def fault_effects(faults: Sequence[ResolvedFault], log: RoverLog, journal: JournalRecord,
                  link_counts: dict[str, dict[str, int]], restarts: int) -> list[dict[str, int]]:
    """Evidence that each fault did something, from the rover log, the journal and the link.

    Link faults share their counters (one link per direction), so two faults of the same kind
    report the same totals.
    """
    statuses = journal.status_counts()
    up, down = link_counts.get("up", {}), link_counts.get("down", {})
    out = []
    for f in faults:
        end_s = max(f.end_s, f.start_s + 1e-9)
        inside = [(r, m) for r, m in log.reports if f.start_s <= r.t_s < end_s]
        e: dict[str, int]
        if f.kind in _LINK_COUNTER:
            c = _LINK_COUNTER[f.kind]
            e = {f"up_{c}": up.get(c, 0), f"down_{c}": down.get(c, 0)}
            if f.kind == "duplicate":
                e["journal_duplicates"] = statuses.get("duplicate", 0)
        elif f.kind == "malformed":
            e = {"journal_rejected": statuses.get("rejected", 0)}
        elif f.kind == "scheduler_kill":
            # the outage as it was: from the kill to the restarted scheduler's first plan
            # (plans of the killed one are all made before the kill)
            after = sorted((p for p in journal.plans if p.t_s > f.start_s + 1e-6),
                           key=lambda p: p.version)
            e = {"restarts": restarts, "plans_after_restart": len(after),
                 "window_asked_s": int(round(f.end_s - f.start_s)),
                 "outage_s": int(round(after[0].t_s - f.start_s)) if after else -1,
                 "first_plan_visits": len(after[0].visits) if after else 0}
        elif f.kind in ("rover_stuck", "rover_slow"):
            mode, name = ("stuck", "stuck_states") if f.kind == "rover_stuck" \
                else ("driving", "driving_states")
            e = {name: sum(1 for _r, m in inside if isinstance(m, RoverState) and m.mode == mode)}
        elif f.kind == "reject_burst":
            e = {"patches_rejected": sum(1 for _r, m in inside if isinstance(m, ImageReport)
                                         for q in m.patches if q.reason == f.params["reason"])}
        elif f.kind == "clock_jump":
            # shifted: what the rover stamped wrong; caught: what the scheduler's clock check
            # clipped (journaled at its clock's time), counted from the jump on
            caught = [rt - bt for _k, rt, bt in journal.clipped if bt >= f.start_s]
            e = {"reports_shifted": sum(1 for r, m in log.reports if r.t_s >= f.start_s
                                        and abs(m.t_s - r.t_s) > 1.0),
                 "reports_caught_clock_skew": len(caught),
                 "max_skew_caught_s": int(round(max(caught, default=0.0)))}
        else:
            e = {}
        out.append(e)
    return out


def _expected_pct_before(plans: Sequence[PlanRow], t_s: float) -> float | None:
    """The model value (%) the last plan published by ``t_s`` expected if it completed (its
    journaled ``Coverage``), or ``None`` if there is no such plan or coverage."""
    before = [p for p in plans if p.t_s <= t_s + 1e-6 and p.coverage]
    if not before:
        return None
    last = max(before, key=lambda p: p.version)
    try:
        cov: Coverage = decode("coverage", last.coverage)  # type: ignore[arg-type]
    except MessageError:
        return None
    return float(cov.model_value_if_plan_completes_pct)


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, dtype=float)
    return {"n": float(a.size), "p50": float(np.percentile(a, 50)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


# ----- the tally ---------------------------------------------------------------------------


def audit_run(inst: Instance, rec: RunRecord, objective: Any = None) -> RunResult:
    """The :class:`RunResult` of one run, from its files and what the runner saw; under an
    ``objective`` other than OPTWIND (a ``planner.objective`` object) also what it predicts
    of the views and images the ground has, by each division end."""
    notes = rec.notes
    stats = read_stats(rec.rover_log)
    log = RoverLog.read(rec.rover_log)
    notes.extend(log.undecodable[:5])
    j = JournalRecord.read(rec.journal)
    lost, accepted_in_journal = lost_accepted_images([r for r, _m in log.reports],
                                                     j.messages, rec.rover)
    data = data_audit(inst, log.images(), rec.faults)
    # the ground has an image once it arrived (a data budget): its views count from then on
    arrive_s = None if data is None else data.pop("arrive_s")
    view_t, view_patch, view_ratings = _timed_views(log, inst.rating_names, arrive_s)
    score = value_of_views(inst, view_patch, view_ratings)
    ends = division_ends_s(inst)
    over_time = [(t, value_of_views(inst, view_patch[view_t <= t], view_ratings[view_t <= t])
                  .model_value_pct) for t in ends]
    predicted, predicted_over_time = None, None
    if objective is not None and objective.name != "optwind":
        image_t, images = _timed_images(inst, log, arrive_s)
        predicted_over_time = [
            (t, predicted_of_views(inst, objective, view_patch[view_t <= t],
                                   view_ratings[view_t <= t], images[image_t <= t]))
            for t in ends]
        predicted = predicted_of_views(inst, objective, view_patch, view_ratings, images)
    odometer = odometer_by_seq(log)
    problems = check_journal_plans(inst, j.plans, odometer)
    problems += [f"{p} (as published)"
                 for p in check_wire_plans(inst, rec.wire_plans, odometer, j.plans)]
    failing = {p.split(":")[0] for p in problems}
    if rec.wire_coverage:
        try:
            last: Coverage = decode("coverage", rec.wire_coverage[-1])
            notes.append(f"scheduler's last Coverage: model value {last.model_value_pct:.1f} % "
                         f"(plan v{last.plan_version}, "
                         f"{last.model_value_if_plan_completes_pct:.1f} % if it completes)")
        except MessageError as exc:
            notes.append(f"scheduler's last Coverage is not valid: {exc}")
    # in the order the report prints them; kinds with no plan are dropped below
    latency: dict[str, list[float]] = {"start": [], "repair": [], "reoptimise": [], "all": []}
    for plan in j.plans:
        # the first plan is made at start with its own, larger budget and answers no event:
        # counted apart, so the repair percentiles are those of repairs
        latency.setdefault("start" if plan.reason == "start" else plan.method, []).append(
            plan.latency_s)
        latency["all"].append(plan.latency_s)
    end = RoverEnd.read(rec.rover_log)
    if end.link_counts:
        notes.append(f"link counters: {end.link_counts_text}")
    effects: list[dict[str, Any]] = list(fault_effects(rec.faults, log, j, end.link_counts,
                                                      rec.restarts))
    breaches = hard_limit_breaches(inst, log.reports, end.odometer_m)
    if data is not None:
        if data["overflowed"]:
            breaches.append(f"storage: {data['peak_storage_B']:.0f} B stored at the peak, over "
                            f"storage_B {data['storage_B']:.0f} B")
        for i, f in enumerate(rec.faults):
            if f.kind == "downlink_lost":
                effects[i] = {"capacity_lost_B": int(round(data["capacity_lost_B"])),
                              "images_not_home": (data["images_arrived_as_planned"]
                                                  - data["images_arrived"])}
                expected = _expected_pct_before(j.plans, f.start_s)
                if expected is not None:
                    # what the plan in force when the window was lost expected, less what the
                    # mission got home: the images the loss stranded and those it forced out
                    # of later plans (and any other shortfall after it: with no other fault,
                    # --compare-fault-free isolates the window's share)
                    effects[i]["expected_pct_at_loss"] = round(expected, 3)
                    effects[i]["value_forced_out_pct"] = round(
                        max(expected - score.model_value_pct, 0.0), 3)
    holds = end.holds
    if holds:
        notes.append("the rover held: " + ", ".join(f"{k} {v}" for k, v in sorted(holds.items())))
    fault_rows = [{"kind": f.kind, "start_s": f.start_s, "end_s": f.end_s,
                   "survived": bool(rec.finished and not lost and not problems
                                    and not breaches),
                   # a fault that hit nothing (a reject burst while no image was taken) was
                   # survived trivially: say so rather than count it as exercised
                   "took_effect": any(v > 0 for v in effects[i].values()),
                   # a fault the scheduler should notice by itself: did it?
                   "caught": effects[i].get("reports_caught_clock_skew", 0) > 0
                   if f.kind == "clock_jump" else None,
                   "effect": effects[i], "what": f.describe()} for i, f in enumerate(rec.faults)]
    return RunResult(
        label=rec.label, faults_script=str(rec.faults_path) if rec.faults_path else None,
        wall_s=rec.wall_s, rate=rec.rate, finished=rec.finished, value_total=score.total,
        model_value_pct=score.model_value_pct, value_over_time=over_time,
        distance_m=end.odometer_m, images_taken=stats["images"],
        images_with_accepted=stats["images_with_accepted"],
        patch_views_accepted=stats["patch_views_accepted"],
        patch_views_rejected=stats["patch_views_rejected"], reports_sent=stats["reports"],
        resends=stats["resends"], unacked_at_end=stats["unacked"],
        accepted_images_lost=len(lost), journal_image_reports=len(accepted_in_journal),
        plans_published=len(rec.wire_plans), plans_failing_check=len(failing),
        plan_check_problems=problems[:20], replans=max(0, len(j.plans) - 1),
        replan_latency_s={m: _percentiles(v) for m, v in latency.items() if v},
        scheduler_restarts=rec.restarts,
        faults=fault_rows, exit_codes=rec.exit_codes, notes=notes,
        hard_limit_breaches=breaches[:50], clock=rec.clock,
        startup_s=startup_times(rec.startup_events), data=data,
        objective="optwind" if objective is None else objective.name,
        predicted_pct=predicted, predicted_over_time=predicted_over_time)
