"""A mission's wire messages -> a recording: tracks, images, coverage, plans and alerts.

:class:`MissionLogger` takes the validated ``schemas`` models of one or more rovers, in
arrival order, and logs them through :mod:`ground.scene`. What it adds on top of the scene:

- **time you can trust**: a rover's ``t_s`` runs ahead of the mission clock after a clock
  jump; such stamps are clipped to the clock (and to the mission's end) and counted as one
  alert, so nothing lands after the end of the mission;
- **routes along the traverse graph**: the driven trail joins the sites the rover reported
  being at by their traverse paths, and a rover between sites is drawn on that path;
- **tracks**: rover mode, link (up / silent: more than 2.5 of the heartbeats its ``RoverState``
  states missed, or a gap ten times the usual one when it states none), scheduler (alive /
  lost, from its liveliness token) and the fault script's windows, as states on the timeline;
- **alerts**: faults, rejected messages and image rejections grouped and counted
  (:class:`ground.alerts.AlertBoard`); the event log gets the first of each group only;
- **plan changes**: each new plan version is compared with the previous one (visits added,
  dropped, moved), in the event log and as marked sites in 3-D.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ground import paths
from ground.alerts import AlertBoard
from ground.geometry import FaultWindow, SceneGeometry
from ground.scene import (
    ACCEPTED_COLOR,
    MAP_SCALE,
    RAY_COLOR,
    REJECTED_COLOR,
    ROUTE_COLOR,
    TRAIL_COLOR,
    camera_axes,
    coverage_states,
    frustum_m,
    line_radius_m,
    log_coverage,
    log_coverage_mesh,
    log_fault_windows,
    log_pairs,
    log_plan,
    log_prepared,
    log_value_names,
    map_xy,
    point_radius_m,
    route_xyz,
    set_mission_time,
)
from ground.sink import TelemetrySink
from schemas.messages import Clock, Coverage, Event, ImageReport, RoverState
from schemas.plan import Plan, PlannedVisit


@dataclass(frozen=True)
class SchedulerLiveliness:
    """The scheduler's liveliness token appeared (``alive``) or went away (a kill, a crash)."""

    alive: bool


Message = RoverState | ImageReport | Coverage | Event | Plan | Clock | SchedulerLiveliness

#: Colours of the rover-mode, link and scheduler states.
MODE_COLORS = {"driving": (80, 160, 255), "imaging": (60, 220, 110), "idle": (150, 150, 150),
               "sleeping": (90, 90, 160), "stuck": (235, 50, 50)}
LINK_COLORS = {"up": (60, 200, 110), "silent": (235, 90, 60)}
SCHEDULER_COLORS = {"alive": (60, 200, 110), "lost": (235, 50, 50)}

#: Heartbeats a rover that states its heartbeat may miss before its link counts as silent.
SILENT_HEARTBEATS = 2.5

#: Event kinds that are alerts (grouped and counted) rather than plain log lines.
ALERT_KINDS = {"rejected": "WARN", "fault": "ERROR", "warning": "WARN", "stale": "DEBUG",
               "duplicate": "DEBUG"}


@dataclass
class _RoverTrack:
    trail_xyz: list[np.ndarray] = field(default_factory=list)
    last_site: int | None = None
    images_accepted: int = 0
    images_rejected: int = 0
    images_taken: list[tuple[np.ndarray, np.ndarray, bool]] = field(default_factory=list)
    plan_version: int | None = None
    plan_visits: tuple[PlannedVisit, ...] = ()
    t_s: float = 0.0
    mode: str | None = None
    link: str | None = None
    last_arrival_s: float | None = None
    gaps_s: deque[float] = field(default_factory=lambda: deque(maxlen=32))
    clipped: int = 0
    heartbeat_s: float | None = None  # the rover's promise: a state at least this often
    state: np.ndarray | None = None
    board: AlertBoard = field(default_factory=AlertBoard)
    objective: str = "optwind"  # what the value series are by, as the legend names them


class MissionLogger:
    """Feeds wire messages of one or more rovers into a sink.

    Parameters
    ----------
    sink : TelemetrySink
    geom : SceneGeometry
        The prepared scenario the mission flies (site names map to positions through it).
    log_scene : bool
        Log :func:`ground.scene.log_prepared` first (off when the caller already did).
    faults : sequence of FaultWindow
        The fault script's windows, drawn as tracks for every rover.

    Notes
    -----
    :meth:`handle` takes the message kind (``state``, ``image``, ``coverage``, ``event``,
    ``plan``, ``clock``, ``liveliness``; others are counted and ignored) and its model. It is
    not thread-safe: the ground station calls it from one thread.
    """

    def __init__(self, sink: TelemetrySink, geom: SceneGeometry, *, log_scene: bool = True,
                 faults: Sequence[FaultWindow] = ()) -> None:
        self.sink, self.geom = sink, geom
        self.faults = tuple(faults)
        self._site = geom.site_index()
        self._rovers: dict[str, _RoverTrack] = {}
        self.t_s = 0.0
        self.clock_s: float | None = None
        self._clock_steps: deque[float] = deque(maxlen=64)  # recent steps of the clock
        self.counts: dict[str, int] = {}
        self.duplicates = 0
        self._seen: dict[tuple[str, str], set[int]] = {}
        self._alerts_dirty: set[str] = set()
        self._pairs: dict[int, tuple[str, ...]] = {}  # a team's pairs as last logged
        if log_scene:
            log_prepared(sink, geom)

    # ----- rovers and time ------------------------------------------------------------------
    def _rover(self, rover: str) -> _RoverTrack:
        track = self._rovers.get(rover)
        if track is None:
            track = self._rovers[rover] = _RoverTrack(
                board=AlertBoard(quiet_s=self.geom.division_length_s))
            log_coverage_mesh(self.sink, self.geom, rover)
            log_fault_windows(self.sink, self.geom, rover, self.faults)
            for name, colors in (("mode", MODE_COLORS), ("link", LINK_COLORS),
                                 ("scheduler", SCHEDULER_COLORS)):
                self.sink.log_state_style(paths.track(rover, name), list(colors),
                                          np.array(list(colors.values()), np.uint8))
            set_mission_time(self.sink, self.geom, 0.0)
            self.sink.log_document(paths.alerts(rover), track.board.markdown(f"alerts {rover}"))
        return track

    def add_rover(self, rover: str) -> None:
        """Start a rover's entities (coverage mesh, tracks) before any of its messages."""
        self._rover(rover)

    def _time(self, rover: str, track: _RoverTrack, t_s: float | None) -> float:
        """A message's mission time, clipped to the mission clock and the mission's end."""
        if t_s is None:
            return self.t_s
        t = max(float(t_s), 0.0)
        limit = self.geom.mission_length_s
        # the scheduler and the rover may lead the ground's last clock message by a tick or
        # two, and a tick is long when the mission runs thousands of times faster than life
        step = float(np.median(self._clock_steps)) if self._clock_steps else 0.0
        slack = max(60.0, self.geom.division_length_s / 100, 3.0 * step)
        if self.clock_s is not None:
            limit = min(limit, self.clock_s + slack)
        if t > limit:
            track.clipped += 1
            self._alert(rover, track, "clock", f"{rover} stamps ahead of the mission clock "
                        f"by {t - (self.clock_s or limit):.0f} s: drawn at the clock's time",
                        "WARN", at_s=limit)
            t = limit
        return t

    def _stamp(self, track: _RoverTrack, t_s: float, plan_version: int | None) -> None:
        # "now" is the mission clock when there is one, else the latest stamp seen
        if self.clock_s is None:
            self.t_s = max(self.t_s, t_s)
        track.t_s = t_s
        if plan_version is not None:
            track.plan_version = int(plan_version)
        set_mission_time(self.sink, self.geom, t_s, plan_version=track.plan_version)

    def _alert(self, rover: str, track: _RoverTrack, kind: str, text: str, level: str,
               at_s: float | None = None) -> None:
        t = self.t_s if at_s is None else at_s
        line = track.board.add(t, kind, text, level)
        set_mission_time(self.sink, self.geom, t, plan_version=track.plan_version)
        if line is not None:
            self.sink.log_text(paths.events(rover), f"[{kind}] {line}", level=level)
        self.sink.log_document(paths.alerts(rover), track.board.markdown(f"alerts {rover}"))

    def _arrived(self, rover: str, track: _RoverTrack) -> None:
        """Link track: a message from the rover arrived at the current mission time."""
        now = self.t_s
        last = track.last_arrival_s
        if last is not None and now > last:
            gap = now - last
            usual = float(np.median(track.gaps_s)) if track.gaps_s else gap
            if track.heartbeat_s is not None:
                # a rover that says how often it reports is silent once it has missed more
                # than two of its heartbeats (one lost frame is re-sent and comes late)
                usual = track.heartbeat_s
                silent = gap > max(SILENT_HEARTBEATS * usual, 60.0)
            else:  # a rover that does not: against its usual gap between reports
                silent = len(track.gaps_s) >= 4 and gap > max(10 * usual, 60.0)
            if silent:
                set_mission_time(self.sink, self.geom, last + usual)
                self.sink.log_state(paths.track(rover, "link"), "silent")
                track.link = "silent"
                self._alert(rover, track, "link", f"{rover}: nothing heard for {gap:.0f} s",
                            "WARN", at_s=now)
            else:
                track.gaps_s.append(gap)
        track.last_arrival_s = now if last is None else max(last, now)
        if track.link != "up":
            set_mission_time(self.sink, self.geom, now, plan_version=track.plan_version)
            self.sink.log_state(paths.track(rover, "link"), "up")
            track.link = "up"

    # ----- dispatch -------------------------------------------------------------------------
    def handle(self, rover: str, kind: str, msg: Message) -> None:
        """Log one message of ``kind`` from ``rover``'s keys.

        A message whose ``(sender, seq)`` was seen before on the same kind is a duplicate
        (a re-sent report, or the late joiner's plan arriving live too): counted, not logged.
        """
        if not isinstance(msg, SchedulerLiveliness):
            seen = self._seen.setdefault((kind, msg.sender), set())
            if msg.seq in seen:
                self.duplicates += 1
                return
            seen.add(msg.seq)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if isinstance(msg, Clock):
            t = float(msg.t_s)
            if self.clock_s is not None and t > self.clock_s:
                self._clock_steps.append(t - self.clock_s)
            self.clock_s = self.t_s = max(t, self.clock_s or 0.0)
        elif isinstance(msg, RoverState):
            self._on_state(rover, msg)
        elif isinstance(msg, ImageReport):
            self._on_image(rover, msg)
        elif isinstance(msg, Coverage):
            self._on_coverage(rover, msg)
        elif isinstance(msg, Event):
            self._on_event(rover, msg)
        elif isinstance(msg, Plan):
            self._on_plan(rover, msg)
        elif isinstance(msg, SchedulerLiveliness):
            self._on_liveliness(rover, msg)

    # ----- per kind -------------------------------------------------------------------------
    def _on_state(self, rover: str, msg: RoverState) -> None:
        track = self._rover(rover)
        t = self._time(rover, track, msg.t_s)
        self._stamp(track, t, msg.plan_version)
        if msg.heartbeat_s is not None:
            track.heartbeat_s = float(msg.heartbeat_s)
        self._arrived(rover, track)
        set_mission_time(self.sink, self.geom, t, plan_version=track.plan_version)
        g = self.geom
        if msg.mode != track.mode:
            self.sink.log_state(paths.track(rover, "mode"), msg.mode)
            track.mode = msg.mode
        site = self._site.get(msg.site) if msg.site is not None else None
        if msg.site is not None and site is None:
            self._alert(rover, track, "warning", f"state at unknown site {msg.site!r}", "WARN")
            return
        if site is not None:
            xyz = g.site_xyz_m[site]
            if track.last_site is None:
                track.trail_xyz = [xyz + [0.0, 0.0, 0.3]]
            elif site != track.last_site:
                leg = route_xyz(g, [track.last_site, site], 0.3)
                track.trail_xyz.extend(leg[1:])
                trail = np.array(track.trail_xyz)
                self.sink.log_lines(paths.trail(rover), [trail], colors=TRAIL_COLOR,
                                    radii_m=line_radius_m(g))
                self.sink.log_lines(paths.map_trail(rover), [map_xy(trail)], colors=TRAIL_COLOR,
                                    radii_m=MAP_SCALE * line_radius_m(g))
            track.last_site = site
        elif msg.position_m is not None:
            xyz = self._on_path(track, np.asarray(msg.position_m, dtype=float))
        else:  # pragma: no cover - the schema requires site or position
            return
        label = [f"{rover} {msg.mode}"]
        self.sink.log_points(paths.position(rover), xyz[None, :], colors=TRAIL_COLOR,
                             radii_m=point_radius_m(g), labels=label)
        self.sink.log_points(paths.map_position(rover), map_xy(xyz), colors=TRAIL_COLOR,
                             radii_m=MAP_SCALE * point_radius_m(g), labels=label)
        self.sink.log_scalar(paths.distance(rover), float(msg.odometer_m))
        if msg.stored_B is not None:  # a scenario with a data budget: what waits for a window
            self.sink.log_scalar(paths.storage(rover), float(msg.stored_B) / 1e6)

    def _on_path(self, track: _RoverTrack, pos: np.ndarray) -> np.ndarray:
        """A between-sites position, put on the traverse path of the leg it lies on.

        The rover reports where it is along the straight line from its last site to the
        next one; the fraction of the way it has come is kept and placed on the path.
        """
        g = self.geom
        if track.last_site is None or g.traverse_predecessor is None:
            return pos
        a = g.site_xyz_m[track.last_site, :2]
        d = g.site_xyz_m[:, :2] - a  # chords to every site
        length2 = np.einsum("ij,ij->i", d, d)
        length2[track.last_site] = np.inf
        f = np.clip(((pos[:2] - a) @ d.T) / length2, 0.0, 1.0)
        off = np.linalg.norm(a + f[:, None] * d - pos[:2], axis=1)
        off[track.last_site] = np.inf
        to = int(np.argmin(off))
        if not np.isfinite(off[to]) or off[to] > 0.05 * g.rim_radius_m + 1.0:
            return pos
        poly = route_xyz(g, [track.last_site, to], 0.0)
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        if seg.sum() <= 0:
            return pos
        s = f[to] * seg.sum()
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        i = int(np.clip(np.searchsorted(cum, s) - 1, 0, len(seg) - 1))
        w = (s - cum[i]) / seg[i] if seg[i] > 0 else 0.0
        return poly[i] + w * (poly[i + 1] - poly[i])

    def _on_image(self, rover: str, msg: ImageReport) -> None:
        track = self._rover(rover)
        t = self._time(rover, track, msg.t_s)
        self._stamp(track, t, None)
        self._arrived(rover, track)
        set_mission_time(self.sink, self.geom, t, plan_version=track.plan_version)
        g = self.geom
        good = [r.patch for r in msg.patches if r.accepted and 0 <= r.patch < g.n_patches]
        bad = [r for r in msg.patches if not r.accepted]
        site = self._site.get(msg.site)
        if good:
            track.images_accepted += 1
        else:
            track.images_rejected += 1
        if site is not None:
            eye = g.eye_m(site)
            axes = camera_axes(msg.pan_deg, msg.tilt_deg)
            self.sink.log_camera(paths.camera(rover), eye, axes,
                                 fov_h_deg=g.camera_fov_deg[0], fov_v_deg=g.camera_fov_deg[1],
                                 frustum_m=frustum_m(g))
            self.sink.log_lines(paths.rays(rover),
                                [np.array([eye, g.patch_centre_m[k]]) for k in good],
                                colors=RAY_COLOR, radii_m=line_radius_m(g) / 3)
            # every image taken, as a short arrow along its view: rejected ones in red
            track.images_taken.append((eye, axes[:, 2] * frustum_m(g), bool(good)))
            eyes = np.array([e for e, _, _ in track.images_taken])
            views = np.array([v for _, v, _ in track.images_taken])
            colors = np.array([ACCEPTED_COLOR if ok else REJECTED_COLOR
                               for _, _, ok in track.images_taken])
            self.sink.log_arrows(paths.taken(rover), eyes, views, colors=colors)
        if bad:
            reasons = sorted({str(r.reason) for r in bad})
            what = "image rejected" if not good else "patches rejected"
            self._alert(rover, track, "image",
                        f"{what} ({', '.join(reasons)}): {len(bad)} of {len(msg.patches)} "
                        f"patches", "WARN" if not good else "INFO", at_s=t)
        self.sink.log_scalar(paths.image_count(rover, "accepted"), track.images_accepted)
        self.sink.log_scalar(paths.image_count(rover, "rejected"), track.images_rejected)

    def _on_coverage(self, rover: str, msg: Coverage) -> None:
        track = self._rover(rover)
        t = self._time(rover, track, msg.t_s)
        self._stamp(track, t, msg.plan_version)
        state = coverage_states(self.geom.n_patches, [e.patch for e in msg.patches],
                                [e.views for e in msg.patches], [e.score for e in msg.patches],
                                self.geom.score_single)
        changed = track.state is None or not np.array_equal(track.state, state)
        track.state = state
        if msg.objective != track.objective:  # the legend says which figure is plotted
            track.objective = msg.objective
            log_value_names(self.sink, rover, msg.objective)
        log_coverage(self.sink, self.geom, rover, state, model_value_pct=msg.model_value_pct,
                     projected_value_pct=msg.model_value_if_plan_completes_pct,
                     pictures=changed)
        pairs = {e.patch: tuple(e.pair) for e in msg.patches if e.pair}
        if pairs and pairs != self._pairs:  # every scheduler of a team knows the team's pairs
            self._pairs = pairs
            log_pairs(self.sink, self.geom, pairs, list(self._rovers))

    def _on_event(self, rover: str, msg: Event) -> None:
        track = self._rover(rover)
        set_mission_time(self.sink, self.geom, self.t_s, plan_version=track.plan_version)
        if msg.kind in ALERT_KINDS:
            self._alert(rover, track, msg.kind, msg.text, ALERT_KINDS[msg.kind])
        else:
            level = "WARN" if msg.kind == "recovered" else "INFO"
            self.sink.log_text(paths.events(rover), f"[{msg.kind}] {msg.text}", level=level)
        if msg.kind == "recovered":
            self.sink.log_state(paths.track(rover, "scheduler"), "alive")
        latency = msg.refs.get("latency_s")
        if msg.kind == "replan" and isinstance(latency, int | float):
            self.sink.log_scalar(paths.latency(rover), float(latency))

    def _on_liveliness(self, rover: str, msg: SchedulerLiveliness) -> None:
        track = self._rover(rover)
        set_mission_time(self.sink, self.geom, self.t_s, plan_version=track.plan_version)
        self.sink.log_state(paths.track(rover, "scheduler"), "alive" if msg.alive else "lost")
        if not msg.alive:
            self._alert(rover, track, "fault", f"scheduler of {rover} lost (its liveliness "
                        "token went away: killed, crashed or cut off)", "ERROR")

    def _on_plan(self, rover: str, msg: Plan) -> None:
        track = self._rover(rover)
        unknown = sorted({v.site for v in msg.visits if v.site not in self._site})
        if unknown:
            self._alert(rover, track, "warning", f"plan v{msg.version} names unknown sites "
                        f"{', '.join(unknown)}; drawn without them", "WARN")
        visits = tuple(v for v in msg.visits if v.site in self._site)
        made_at = min(msg.made_at_s, self.geom.mission_length_s)
        from_site = track.last_site
        log_plan(self.sink, self.geom, rover, msg.version, [self._site[v.site] for v in visits],
                 [v.start_s for v in visits], from_site=from_site, made_at_s=made_at)
        if track.plan_version is not None and track.plan_visits:
            self._log_plan_changes(rover, track, visits, made_at, msg.version)
        track.plan_version = msg.version
        track.plan_visits = visits

    def _log_plan_changes(self, rover: str, track: _RoverTrack,
                          visits: tuple[PlannedVisit, ...], made_at_s: float,
                          version: int) -> None:
        """What the new plan changed against the rest of the old one."""
        old = [v for v in track.plan_visits if v.depart_s > made_at_s]
        change = plan_changes(old, list(visits), self.geom.division_length_s)
        g = self.geom
        text = (f"plan v{version} vs v{track.plan_version}: +{len(change.added)} "
                f"-{len(change.dropped)} visits, {len(change.moved)} moved")
        detail = []
        for label, names in (("added", change.added), ("dropped", change.dropped),
                             ("moved", change.moved)):
            if names:
                detail.append(f"{label} {', '.join(names[:8])}"
                              + (f" and {len(names) - 8} more" if len(names) > 8 else ""))
        self.sink.log_text(paths.events(rover), text + (": " + "; ".join(detail)
                                                        if detail else ""), level="INFO")
        xyz, colors, labels = [], [], []
        for names, color, what in ((change.added, ACCEPTED_COLOR, "added"),
                                   (change.dropped, REJECTED_COLOR, "dropped"),
                                   (change.moved, ROUTE_COLOR, "moved")):
            for name in names:
                xyz.append(g.site_xyz_m[self._site[name]] + [0.0, 0.0, 1.0])
                colors.append(color)
                labels.append(f"{name} {what} in v{version}")
        self.sink.log_points(paths.plan_changes(rover), np.array(xyz).reshape(-1, 3),
                             colors=np.array(colors, np.uint8).reshape(-1, 3),
                             radii_m=1.5 * point_radius_m(g), labels=labels, show_labels=False)

    # ----- summary ----------------------------------------------------------------------
    def images(self, rover: str) -> tuple[int, int]:
        """(accepted, rejected) images seen so far for ``rover``."""
        track = self._rovers.get(rover)
        return (track.images_accepted, track.images_rejected) if track else (0, 0)

    def alert_board(self, rover: str) -> AlertBoard | None:
        track = self._rovers.get(rover)
        return track.board if track else None


@dataclass(frozen=True)
class PlanChanges:
    """Site names of the visits a plan added, dropped and moved against the one before."""

    added: list[str]
    dropped: list[str]
    moved: list[str]


def plan_changes(old: Sequence[PlannedVisit], new: Sequence[PlannedVisit],
                 division_length_s: float) -> PlanChanges:
    """Compare two plans' visits by site: a site in both whose division changed, or whose
    imaging start moved by more than a tenth of a division, is *moved*."""
    old_by = {v.site: v for v in old}
    new_by = {v.site: v for v in new}
    added = [v.site for v in new if v.site not in old_by]
    dropped = [v.site for v in old if v.site not in new_by]
    moved = [s for s, v in new_by.items() if s in old_by and (
        v.division != old_by[s].division
        or abs(v.start_s - old_by[s].start_s) > division_length_s / 10)]
    return PlanChanges(added, dropped, moved)


def log_mission_messages(sink: TelemetrySink, geom: SceneGeometry,
                         messages: Iterable[tuple[str, str, Message]], *,
                         log_scene: bool = True,
                         faults: Sequence[FaultWindow] = ()) -> MissionLogger:
    """Log a recorded mission: ``(rover, kind, message)`` triples in arrival order."""
    logger = MissionLogger(sink, geom, log_scene=log_scene, faults=faults)
    for rover, kind, msg in messages:
        logger.handle(rover, kind, msg)
    return logger
