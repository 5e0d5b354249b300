"""A simulated rover: executes the latest plan, takes the images, reports what happened.

Two layers:

- :class:`RoverSimulator`, the rover itself in mission time, no I/O: it drives the plan's legs
  at the instance's speed (seeded per-leg noise, and slower under a ``rover_slow`` fault),
  never leaving before the plan's departure (the previous visit's ``depart_s``; for a plan's
  first visit, its ``arrive_s`` less the drive), waits for windows, images each node's
  images, sleeps through night divisions and stands still while ``rover_stuck``. ``advance(t_s)`` runs it up to mission time ``t_s`` and returns
  the reports (:class:`Report`) it produced on the way.
- :func:`main`, the service: follows the mission clock (``skylight/clock``), receives plans and
  acks over Zenoh, puts every report in the durable outbox (``services.onboard.rover_outbox``) and sends
  it through the faulty link (``services.onboard.faults``) until the scheduler acknowledges it.

Trust, with or without TLS (on an open bus anyone can claim to be the scheduler): plans and
acks count only from ``scheduler-<rover>``; a plan whose version jumps more than
:data:`MAX_PLAN_VERSION_STEP` past the one held (and the first plan) is taken only as the
scheduler's ``plan/latest`` queryable confirms it; an ack counts only for the seqs the
scheduler's ``journaled`` queryable says its journal holds. Where the queryables give no
answer, or answers that disagree, the rover keeps its plan and keeps re-sending: the safe side.

Quality model (explicit and seeded). For each patch an image was meant to cover, the achieved
ratings are the planned ones plus Gaussian noise (``rating_noise_deg``), rounded to whole
degrees as the instance's ratings are. The patch is rejected when an achieved rating leaves the
instance's absolute thresholds (reason ``exposure`` for the illumination angle, ``occlusion``
for a view angle), else at random with ``random_reject_rate`` (reason drawn from blur, exposure,
occlusion), and always during a ``reject_burst`` fault. The random draws of image ``j`` of node
``n`` come from ``default_rng([seed, n, j])``, so a re-run gives the same verdicts whatever the
timing. With a camera (``--render``: :mod:`services.onboard.rover_camera`) the verdicts come from the
pixels of the image rendered at its real time instead; its sensor noise is seeded from the
same generator.

Storage (a scenario with a data budget, :mod:`planner.downlink`): the rover keeps a downlink
queue fed by each image as its slot ends and emptied during the windows the mission really has
(the instance's, less what ``downlink_lost`` faults take away). An image that would overflow the
storage is discarded at once: every patch is reported rejected with reason ``storage_full``, so
the storage never holds more than ``storage_B``. Every state report carries ``stored_B``. With a
camera (``--render``) an image weighs what its rendered PNG does (measured), not the
scenario's size: the plan's bytes are an estimate, the storage holds real ones.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from planner.downlink import BYTES_TOLERANCE, Queue
from planner.feasibility import division_of
from planner.plan import Visit
from planner.problem import Instance
from services.onboard.bus import BusSettings
from services.onboard.faults import (
    FaultyLink,
    ResolvedFault,
    RoverFaults,
    flown_link,
    malformed_payloads,
)
from services.onboard.signals import install_stop_handlers

RANDOM_REASONS = ("blur", "exposure", "occlusion")
#: The largest step of plan version the rover takes without asking the scheduler's
#: ``plan/latest`` (the scheduler publishes every version; a link that loses a few is far
#: below this, a forged plan of version 10^6 far above).
MAX_PLAN_VERSION_STEP = 64
#: Wall seconds the rover waits for the scheduler's queryables to confirm a plan or an ack.
CONFIRM_TIMEOUT_WALL_S = 2.0
#: A plan with no word from the scheduler for this many division lengths is stale: the rover
#: starts no new leg on it (a scheduler down or out of contact that long has lost the mission's
#: thread; the rover keeps what it has and waits).
STALE_PLAN_DIVISIONS = 2.0
_TOL_S = 1e-6


@dataclass(frozen=True)
class QualityModel:
    """How images come out.

    Attributes
    ----------
    rating_noise_deg : float
        Standard deviation of achieved minus planned rating, degrees (per rating, per patch).
    random_reject_rate : float
        Chance, 0..1, that a patch that meets every threshold is still rejected.
    """

    rating_noise_deg: float = 2.0
    random_reject_rate: float = 0.05

    def __post_init__(self) -> None:
        if not (self.rating_noise_deg >= 0 and math.isfinite(self.rating_noise_deg)):
            raise ValueError(f"rating_noise_deg must be >= 0, got {self.rating_noise_deg}")
        if not 0 <= self.random_reject_rate <= 1:
            raise ValueError(f"random_reject_rate must be in 0..1, got {self.random_reject_rate}")


@dataclass(frozen=True)
class DriveModel:
    """How driving goes.

    Attributes
    ----------
    speed_noise_frac : float
        Standard deviation of the per-leg speed multiplier around 1 (clipped to 0.5..1.5).
    state_period_s : float
        Mission seconds between heartbeat ``RoverState`` reports (reports on every change of
        mode come on top).
    """

    speed_noise_frac: float = 0.05
    state_period_s: float = 3600.0

    def __post_init__(self) -> None:
        if not 0 <= self.speed_noise_frac < 0.5:
            raise ValueError(f"speed_noise_frac must be in [0, 0.5), got {self.speed_noise_frac}")
        if not self.state_period_s > 0:
            raise ValueError(f"state_period_s must be > 0, got {self.state_period_s}")


@dataclass(frozen=True)
class RoverLimits:
    """The rover's own limits, kept whatever plan it holds (the instance's drive budget and
    division cap are kept too).

    Attributes
    ----------
    stale_plan_s : float
        Mission seconds without a plan or an ack from its scheduler after which the rover
        starts no new leg (it stays at its site, imaging what is there, until word comes).
    """

    stale_plan_s: float = math.inf

    def __post_init__(self) -> None:
        if not self.stale_plan_s > 0:
            raise ValueError(f"stale_plan_s must be > 0 mission seconds, got {self.stale_plan_s}")


@dataclass(frozen=True)
class Report:
    """Something the rover reports: ``kind`` ``state`` or ``image``, the message fields
    without the header (``schemas.messages.RoverState`` / ``ImageReport``)."""

    kind: str
    t_s: float
    fields: dict
    n_patches: int = 0
    n_accepted: int = 0


@dataclass
class _Leg:
    to_site: int
    length_m: float
    done_m: float
    noise: float


@dataclass
class _Imaging:
    node: int
    image: int  # global image index being taken
    ends_s: float


class RoverSimulator:
    """The rover in mission time. See the module docstring for the models.

    Parameters
    ----------
    instance : Instance
    faults : sequence of ResolvedFault
        The rover-side faults (others are ignored here).
    seed : int
    quality, drive : QualityModel, DriveModel
    """

    def __init__(self, instance: Instance, faults: list[ResolvedFault] | None = None, *,
                 seed: int = 0, quality: QualityModel | None = None,
                 drive: DriveModel | None = None, camera: Any = None,
                 limits: RoverLimits | None = None):
        self.inst = instance
        self.limits = limits or RoverLimits()
        # a services.onboard.rover_camera.RoverCamera renders each image and judges it by its pixels;
        # None keeps the seeded random quality model
        self.camera = camera
        self.faults = RoverFaults(faults or [])
        self.seed = seed
        self.quality = quality or QualityModel()
        self.drive = drive or DriveModel()
        self.t_s = 0.0
        self.site = int(instance.start_site)
        self.odometer_m = 0.0
        self.battery_soc = 1.0
        self.mode = "idle"
        self.plan: tuple[Visit, ...] = ()
        self.plan_version: int | None = None
        self.done_nodes: set[int] = set()
        self.missed_nodes: set[int] = set()
        self._leg: _Leg | None = None
        self._imaging: _Imaging | None = None
        self._next_heartbeat_s = 0.0
        self._boundaries = sorted({b for f in (faults or []) for b in (f.start_s, f.end_s)})
        self._heading_deg = 0.0
        self.images_taken = 0
        # the rover's own hard limits (a flight executive's, whatever plan it holds)
        self._odo_at_division: dict[int, float] = {}
        self.last_word_s = 0.0  # mission time of the last plan or ack from its scheduler
        self.held: str | None = None  # the last refusal, reported with the next state
        self.holds: dict[str, int] = {}  # refusals by reason, for the log
        self._wait_until_s = 0.0  # when _choose next has something to do (next_event_s)
        # the data budget: the link as flown (faults applied) and the storage's queue
        self.link = flown_link(instance, faults or [])
        self.queue = Queue(0.0, 0.0) if self.link is not None else None
        self.storage_peak_B = 0.0
        self.images_discarded = 0

    # ----- commands --------------------------------------------------------------------
    def set_plan(self, visits: tuple[Visit, ...] | list[Visit], version: int) -> bool:
        """Adopt a plan if it is newer than the current one; returns whether it was adopted.

        The leg or image in progress is finished first (the commit window): the new plan
        takes over from the next choice of where to go.
        """
        if self.plan_version is not None and version <= self.plan_version:
            return False
        self.plan, self.plan_version = tuple(visits), int(version)
        self._wait_until_s = self.t_s  # a new plan: choose again now
        return True

    def heard_scheduler(self, t_s: float) -> None:
        """A plan or an ack from the rover's scheduler arrived at mission time ``t_s``."""
        if t_s > self.last_word_s:
            self.last_word_s = t_s
            self._wait_until_s = min(self._wait_until_s, t_s)

    def _refuse(self, reason: str, out: list[Report]) -> None:
        self.held = reason
        self.holds[reason] = self.holds.get(reason, 0) + 1
        self._set_mode("idle" if self._sun_up(self.t_s) else "sleeping", out)
        out.append(self._state_report())
        self._next_heartbeat_s = self.t_s + self.drive.state_period_s

    def leg_refusal(self, from_site: int, to_site: int) -> str | None:
        """Why a leg from ``from_site`` to ``to_site`` started now must not be driven (a
        :data:`schemas.messages.HoldReason`), or None: past the total drive budget or the
        current division's cap, or a plan stale beyond the bound."""
        inst, lim = self.inst, self.limits
        leg_m = float(inst.distance_m[from_site, to_site])
        tol = 1e-6 * max(1.0, leg_m)
        if self.odometer_m + leg_m > float(inst.max_total_distance_m) + tol:
            return "distance_budget"
        cap = float(inst.max_distance_per_division_m)
        if math.isfinite(cap):
            div = division_of(inst, self.t_s)
            in_div = self.odometer_m - self._odo_at_division.get(div, self.odometer_m)
            if in_div + leg_m > cap + tol:
                return "division_cap"
        if self.t_s - self.last_word_s > lim.stale_plan_s:
            return "stale_plan"
        return None

    def next_event_s(self) -> float:
        """The earliest mission time at which the rover does something on its own (ends a
        leg or an image, leaves, a window opens, a heartbeat, a fault begins or ends); a
        lockstep runner need not step before it (messages aside)."""
        t = self.t_s
        cands = [self._next_heartbeat_s, self._next_boundary(t)]
        stuck_until = self.faults.stuck_until_s(t)
        if stuck_until is not None:
            cands.append(stuck_until)
        elif self._imaging is not None:
            cands.append(self._imaging.ends_s)
        elif self._leg is not None:
            leg = self._leg
            speed = self.inst.speed_m_per_s * leg.noise * self.faults.speed_factor(t)
            cands.append(t + (leg.length_m - leg.done_m) / speed)
        else:
            cands.append(self._wait_until_s)
            if self.plan:  # a plan that is going stale stops the rover at its bound
                cands.append(self.last_word_s + self.limits.stale_plan_s + _TOL_S)
        return max(t, min(cands))

    # ----- snapshot (survives a restart of the rover process) --------------------------
    def snapshot(self) -> dict:
        return {"t_s": self.t_s, "site": self.site, "odometer_m": self.odometer_m,
                "battery_soc": self.battery_soc, "done": sorted(self.done_nodes),
                "missed": sorted(self.missed_nodes), "images_taken": self.images_taken,
                "queue": None if self.queue is None else [self.queue.t_s, self.queue.backlog_B]}

    def restore(self, snap: dict) -> None:
        """Resume from :meth:`snapshot` (a leg or image in progress is lost: it restarts)."""
        self.t_s, self.site = float(snap["t_s"]), int(snap["site"])
        self.odometer_m, self.battery_soc = float(snap["odometer_m"]), float(snap["battery_soc"])
        self.done_nodes, self.missed_nodes = set(snap["done"]), set(snap["missed"])
        self.images_taken = int(snap["images_taken"])
        if self.queue is not None and snap.get("queue") is not None:  # the storage survives
            self.queue = Queue(float(snap["queue"][0]), float(snap["queue"][1]))
        self._next_heartbeat_s = self.t_s
        self.faults.mark_malformed_sent_before(self.t_s)

    # ----- the simulation --------------------------------------------------------------
    def advance(self, t_now_s: float) -> list[Report]:
        """Run the rover up to mission time ``t_now_s``; the reports made on the way."""
        out: list[Report] = []
        guard = 0
        while self.t_s < t_now_s - _TOL_S:
            guard += 1
            if guard > 1_000_000:
                raise RuntimeError("rover simulator made no progress (bug)")
            if self.t_s >= self._next_heartbeat_s:
                out.append(self._state_report())
                self._next_heartbeat_s = self.t_s + self.drive.state_period_s
            horizon = min(t_now_s, self._next_heartbeat_s, self._next_boundary(self.t_s))
            stuck_until = self.faults.stuck_until_s(self.t_s)
            if stuck_until is not None:
                self._set_mode("stuck", out)
                self._pass_time(min(horizon, stuck_until))
                continue
            if self._imaging is not None:
                self._step_imaging(horizon, out)
            elif self._leg is not None:
                self._step_leg(horizon, out)
            else:
                self._choose(horizon, out)
        # what is due exactly now is done now, not at the next call: a departure or a window
        # opening at t_now_s, a heartbeat
        if self._leg is None and self._imaging is None and \
                self.faults.stuck_until_s(self.t_s) is None:
            self._choose(self.t_s, out)
        if self.t_s >= self._next_heartbeat_s - _TOL_S:
            out.append(self._state_report())
            self._next_heartbeat_s = self.t_s + self.drive.state_period_s
        return out

    def _next_boundary(self, t_s: float) -> float:
        for b in self._boundaries:
            if b > t_s + _TOL_S:
                return b
        return math.inf

    def _pass_time(self, until_s: float) -> None:
        self._odo_at_division.setdefault(division_of(self.inst, self.t_s), self.odometer_m)
        dt = max(0.0, until_s - self.t_s)
        if self._sun_up(self.t_s):
            self.battery_soc = min(1.0, self.battery_soc + 0.02 * dt / 3600.0)
        else:
            self.battery_soc = max(0.05, self.battery_soc - 0.004 * dt / 3600.0)
        self.t_s = max(self.t_s, until_s)

    def _sun_up(self, t_s: float) -> bool:
        return bool(self.inst.division_sun_up[division_of(self.inst, t_s)])

    def _set_mode(self, mode: str, out: list[Report]) -> None:
        if mode != self.mode:
            self.mode = mode
            out.append(self._state_report())
            self._next_heartbeat_s = self.t_s + self.drive.state_period_s

    def _position(self) -> tuple[float, float, float]:
        here = self.inst.site_xyz_m[self.site]
        if self._leg is None or self._leg.length_m <= 0:
            return tuple(float(v) for v in here)  # type: ignore[return-value]
        there = self.inst.site_xyz_m[self._leg.to_site]
        f = min(1.0, self._leg.done_m / self._leg.length_m)
        return tuple(float(v) for v in here + f * (there - here))  # type: ignore[return-value]

    def _state_report(self) -> Report:
        at_site = self._leg is None
        return Report("state", self.t_s, {
            "t_s": self.t_s,
            "site": self.inst.site_names[self.site] if at_site else None,
            "position_m": self._position(),
            "heading_deg": self._heading_deg,
            "odometer_m": self.odometer_m,
            "mode": self.mode,
            "battery_soc": round(self.battery_soc, 4),
            "plan_version": self.plan_version,
            "held": self.held,
            "heartbeat_s": self.drive.state_period_s,
            **({} if self.queue is None else {"stored_B": round(self.stored_B(), 3)}),
        })

    def stored_B(self) -> float:
        """Bytes in storage now (0 without a data budget)."""
        if self.queue is None or self.link is None:
            return 0.0
        return self.queue.at(self.link, self.t_s).backlog_B

    def _choose(self, horizon_s: float, out: list[Report]) -> None:
        """No leg or image in progress: pick the plan's next visit and start on it."""
        inst = self.inst
        for i, v in enumerate(self.plan):
            n = v.node
            if n in self.done_nodes or n in self.missed_nodes:
                continue
            site = int(inst.node_site[n])
            travel_s = inst.travel_time_s(self.site, site) if site != self.site else 0.0
            if self.t_s + travel_s > inst.node_close_s[n] + _TOL_S:
                self.missed_nodes.add(n)  # cannot make its window any more
                continue
            if site != self.site:
                # the plan's departure: a leg charged to a division that has not begun waits
                # at its origin (planner.feasibility.rules), so leaving early would drive it
                # in the previous division
                leave_s = self.plan[i - 1].depart_s if i else v.arrive_s - travel_s
                if self.t_s < leave_s - _TOL_S:
                    self._set_mode("idle" if self._sun_up(self.t_s) else "sleeping", out)
                    self._wait_until_s = leave_s
                    self._pass_time(min(horizon_s, leave_s))
                    return
                self._odo_at_division.setdefault(division_of(inst, self.t_s), self.odometer_m)
                refused = self.leg_refusal(self.site, site)
                if refused is not None:
                    # a flight executive's hard limit: hold here, whatever the plan says; a
                    # stale plan waits for word from the scheduler, a budget skips the visit
                    if refused != "stale_plan":
                        self.missed_nodes.add(n)
                        self._refuse(refused, out)
                        continue
                    if self.held != refused:
                        self._refuse(refused, out)
                    self._wait_until_s = math.inf
                    self._pass_time(horizon_s)
                    return
                self.held = None
                a, b = inst.site_xyz_m[self.site], inst.site_xyz_m[site]
                self._heading_deg = float(np.degrees(np.arctan2(b[0] - a[0], b[1] - a[1])) % 360)
                rng = np.random.default_rng([self.seed, 1, n, len(self.done_nodes)])
                noise = float(np.clip(rng.normal(1.0, self.drive.speed_noise_frac), 0.5, 1.5))
                self._leg = _Leg(site, float(inst.distance_m[self.site, site]), 0.0, noise)
                self._set_mode("driving", out)
                return
            if self.t_s < inst.node_open_s[n] - _TOL_S:
                self._set_mode("idle" if self._sun_up(self.t_s) else "sleeping", out)
                self._wait_until_s = float(inst.node_open_s[n])
                self._pass_time(min(horizon_s, float(inst.node_open_s[n])))
                return
            sl = inst.images_of(n)
            if sl.stop == sl.start:  # a node with no image: nothing to take
                self.done_nodes.add(n)
                continue
            self._imaging = _Imaging(n, sl.start, self.t_s + self._image_time_s(n))
            self._set_mode("imaging", out)
            return
        self._set_mode("idle" if self._sun_up(self.t_s) else "sleeping", out)
        self._wait_until_s = math.inf  # nothing left to do until a new plan
        self._pass_time(horizon_s)

    def _image_time_s(self, node: int) -> float:
        sl = self.inst.images_of(node)
        return float(self.inst.node_service_s[node]) / max(1, sl.stop - sl.start)

    def _step_leg(self, horizon_s: float, out: list[Report]) -> None:
        leg = self._leg
        assert leg is not None
        speed = self.inst.speed_m_per_s * leg.noise * self.faults.speed_factor(self.t_s)
        remaining_m = leg.length_m - leg.done_m
        arrive_s = self.t_s + remaining_m / speed
        if arrive_s <= horizon_s + _TOL_S:
            self.odometer_m += remaining_m
            self.battery_soc = max(0.05, self.battery_soc - 5e-4 * remaining_m)
            self._pass_time(arrive_s)
            self.site, self._leg = leg.to_site, None
            self._set_mode("idle", out)
        else:
            d = (horizon_s - self.t_s) * speed
            leg.done_m += d
            self.odometer_m += d
            self.battery_soc = max(0.05, self.battery_soc - 5e-4 * d)
            self._pass_time(horizon_s)

    def _step_imaging(self, horizon_s: float, out: list[Report]) -> None:
        im = self._imaging
        assert im is not None
        if im.ends_s > horizon_s + _TOL_S:
            self._pass_time(horizon_s)
            return
        self._pass_time(im.ends_s)
        report = self._image_report(im.node, im.image)
        if not self._store(im.image, self._image_size_B(im.image)):
            report = _discarded(report)
        out.append(report)
        self.images_taken += 1
        sl = self.inst.images_of(im.node)
        if im.image + 1 < sl.stop:
            self._imaging = _Imaging(im.node, im.image + 1, self.t_s + self._image_time_s(im.node))
        else:
            self._imaging = None
            self.done_nodes.add(im.node)
            self._set_mode("idle", out)

    def _image_size_B(self, image: int) -> float:
        """What ``image`` weighs in storage: as rendered (PNG) with a camera, else the
        scenario's size (0 without a data budget)."""
        measured = (self.camera.measured.get("last_image_B") if self.camera is not None
                    else None)
        if measured:
            return float(measured)
        return float(self.inst.image_size_B[image]) if self.inst.has_data_budget else 0.0

    def _store(self, image: int, size_B: float) -> bool:
        """Put ``image`` (``size_B`` bytes) in storage now; False (and nothing stored) if it
        would overflow."""
        if self.queue is None or self.link is None:
            return True
        after = self.queue.add(self.link, self.t_s, size_B)
        if after.backlog_B > float(self.inst.storage_B) + BYTES_TOLERANCE:
            self.queue = self.queue.at(self.link, self.t_s)
            self.images_discarded += 1
            return False
        self.queue = after
        self.storage_peak_B = max(self.storage_peak_B, after.backlog_B)
        return True

    def _image_report(self, node: int, image: int) -> Report:
        inst, q = self.inst, self.quality
        vs = inst.views_of(node)
        views = np.flatnonzero(inst.view_image[vs] == image) + vs.start
        rng = np.random.default_rng([self.seed, node, image - inst.images_of(node).start])
        forced = self.faults.forced_rejection(self.t_s)
        patches, n_ok = [], 0
        if self.camera is not None:  # rendered: the verdicts come from the pixels
            patches = self.camera.patch_results(
                inst, views, image, self.t_s - self._image_time_s(node), forced,
                image_seed=int(rng.integers(2**31)))
            n_ok = sum(p["accepted"] for p in patches)
            views = views[:0]
        for v in views:
            planned = inst.view_ratings_deg[v].astype(float)
            actual = np.rint(planned + rng.normal(0.0, q.rating_noise_deg, planned.shape))
            reject_draw, reason_draw = rng.random(), rng.integers(len(RANDOM_REASONS))
            out_of = [name for z, name in enumerate(inst.rating_names)
                      if not inst.abs_min_deg[z] - _TOL_S <= actual[z] <= inst.abs_max_deg[z] + _TOL_S]
            if forced is not None:
                reason = forced
            elif out_of:
                # bad light shows as exposure; a view angle off means the patch is hidden
                reason = "exposure" if "incidence_deg" in out_of else "occlusion"
            elif reject_draw < q.random_reject_rate:
                reason = RANDOM_REASONS[int(reason_draw)]
            else:
                reason = None
            n_ok += reason is None
            patches.append({"patch": int(inst.view_patch[v]), "accepted": reason is None,
                            "reason": reason,
                            "ratings_deg": {name: float(actual[z])
                                            for z, name in enumerate(inst.rating_names)}})
        local = image - inst.images_of(node).start
        # stamped with when the exposure started: an image that ends exactly on a division
        # boundary still belongs to its node's division
        taken_s = self.t_s - self._image_time_s(node)
        return Report("image", taken_s, {
            "image_id": f"n{node}-i{local}",
            "t_s": taken_s,
            "site": inst.site_names[int(inst.node_site[node])],
            "pan_deg": float(inst.image_pan_deg[image]),
            "tilt_deg": float(inst.image_tilt_deg[image]),
            "patches": patches,
        }, n_patches=len(patches), n_accepted=n_ok)


def _discarded(report: Report) -> Report:
    """``report`` for an image the storage had no room for: every patch rejected as
    ``storage_full`` (the image is gone; its ratings are kept, for the record)."""
    patches = [{**p, "accepted": False, "reason": "storage_full"}
               for p in report.fields["patches"]]
    return Report(report.kind, report.t_s, {**report.fields, "patches": patches},
                  n_patches=report.n_patches, n_accepted=0)


# ----- the service -------------------------------------------------------------------------


@dataclass(frozen=True)
class RoverSimSettings:
    """Settings of the rover simulator service.

    Attributes
    ----------
    scenario : Path or None
        Scenario file; the instance comes from ``services.pipeline.prepare.prepare`` (cached).
    instance_path : Path or None
        An instance ``.npz`` instead of a scenario (tests, synthetic instances).
    rover : str
        Rover id: sender of its reports and the ``<rover>`` of its key expressions.
    outbox : Path
        The rover's own SQLite log (store and forward).
    bus : BusSettings
    faults : Path or None
        TOML fault script; the rover applies its own and the link faults.
    seed : int
    quality, drive : QualityModel, DriveModel
    clock : str
        ``lockstep``: take part in the mission runner's stepped clock
        (``services.onboard.lockstep``: mission time moves only when this rover has done
        everything due); ``sim``: follow a free-running ``skylight/clock``; ``wall``: mission
        time is ``rate`` times the wall seconds since this process started.
    rate : float
        Mission seconds per wall second for ``clock="wall"``.
    window : int
        Reports unacknowledged on the wire at once (``services.onboard.rover_outbox``).
    resend_after_wall_s : float
        Re-send an unacknowledged report after this many wall seconds (``sim``, ``wall``).
    resend_after_s : float
        Lockstep: re-send after this many mission seconds (an ack takes two hops; a longer
        wait costs nothing while the link works, and spares the clock a step per report).
    stale_plan_s : float or None
        Mission seconds without a plan or an ack from its scheduler after which the rover
        starts no new leg (None: :data:`STALE_PLAN_DIVISIONS` division lengths).
    tick_wall_s : float
        Wall seconds between simulation steps.
    clock_sender : str
        The only sender whose ``skylight/clock`` messages are followed.
    render : bool
        Render each image from the scenario's true pit and judge it by its pixels
        (``services.onboard.rover_camera``) instead of the random quality model.
    render_scale : float
        Rendered size relative to the scenario's camera resolution (0..1].
    render_scenario : Path or None
        With ``instance_path``: the scenario of that instance, whose truth and camera are
        rendered (its prepared instance must be the same, by content hash).
    """

    scenario: Path | None = None
    instance_path: Path | None = None
    rover: str = "r1"
    outbox: Path = Path("rover-r1.sqlite")
    bus: BusSettings | None = None  # None: loopback peer (services.onboard.bus defaults)
    faults: Path | None = None
    seed: int = 0
    quality: QualityModel = field(default_factory=QualityModel)
    drive: DriveModel | None = None
    clock: str = "sim"
    rate: float = 1.0
    window: int = 16
    resend_after_wall_s: float = 0.25
    resend_after_s: float = 600.0
    stale_plan_s: float | None = None
    tick_wall_s: float = 0.01
    clock_sender: str = "mission"
    render: bool = False
    render_scale: float = 1.0
    render_scenario: Path | None = None

    def __post_init__(self) -> None:
        if (self.scenario is None) == (self.instance_path is None):
            raise ValueError("give exactly one of scenario and instance_path")
        if self.render and self.scenario is None and self.render_scenario is None:
            raise ValueError("render needs a scenario (its true pit and camera): the scenario "
                             "itself or, with an instance, render_scenario")
        if self.clock not in ("lockstep", "sim", "wall"):
            raise ValueError(f"clock must be 'lockstep', 'sim' or 'wall', got {self.clock!r}")
        if not self.resend_after_s > 0 or (self.stale_plan_s is not None
                                           and not self.stale_plan_s > 0):
            raise ValueError("resend_after_s and stale_plan_s must be > 0 mission seconds")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")
        if not self.resend_after_wall_s > 0 or not self.tick_wall_s > 0:
            raise ValueError("resend_after_wall_s and tick_wall_s must be > 0")


def plan_visits(payload: bytes, inst: Instance,
                sender: str | None = None) -> tuple[int, tuple[Visit, ...]]:
    """(version, planner visits) of a wire plan (``schemas.plan.Plan`` via ``services.pipeline.plan_io``);
    ``ValueError`` naming the field when it is not a plan of this instance or, with
    ``sender``, not from that sender (the rover follows only its own scheduler)."""
    from schemas.messages import decode
    from services.pipeline.errors import UserError
    from services.pipeline.plan_io import plan_from_wire

    msg = decode("plan", payload)
    if sender is not None and msg.sender != sender:
        raise ValueError(f"plan from {msg.sender!r}, not {sender!r}")
    try:
        return msg.version, plan_from_wire(inst, msg, source="plan message").visits
    except UserError as exc:
        raise ValueError(str(exc)) from None


def _camera_of(settings: RoverSimSettings, inst: Instance, say: Callable[[str], None]) -> Any:
    """The ``services.onboard.rover_camera.RoverCamera`` of a rendering rover."""
    from services.onboard.rover_camera import PixelQualityParams, RoverCamera
    from services.pipeline.prepare import prepare

    scenario = settings.render_scenario or settings.scenario
    assert scenario is not None
    say("rendering images from the true pit (building it on first use)")
    prep = prepare(scenario)
    if prep.instance.input_hash != inst.input_hash:
        raise ValueError(f"{scenario}: its instance ({prep.instance.input_hash}) is not the one "
                         f"the rover flies ({inst.input_hash}); render the scenario the "
                         "instance was prepared from")
    return RoverCamera.from_prepared(
        prep, params=PixelQualityParams(render_scale=settings.render_scale), seed=settings.seed)


def main(settings: RoverSimSettings, *, on_event: Callable[[str], None] | None = None,
         stop: threading.Event | None = None) -> int:
    """Run the rover simulator until SIGINT/SIGTERM (or ``stop`` is set). Returns 0."""
    import zenoh

    from schemas.messages import ImageReport, JournalCheck, RoverState, decode, wall_us
    from services.onboard.bus import RoverKeys, fits_link, query_all, query_json
    from services.onboard.clock import SimClock, clock_refusal
    from services.onboard.faults import for_rover, load_faults
    from services.onboard.rover_outbox import NewReport, RoverOutbox
    from services.pipeline.team import load_mission_instance

    say = on_event or (lambda _msg: None)
    inst = load_mission_instance(settings.scenario, settings.instance_path, rover=settings.rover)
    mission_length_s = inst.n_divisions * inst.division_length_s
    script, faults = load_faults(settings.faults, mission_length_s)
    faults = for_rover(faults, settings.rover)  # a team script aims some faults at one rover
    seed = settings.seed
    drive = settings.drive or DriveModel(state_period_s=inst.division_length_s / 24)
    # a rendering rover builds its true pit before its log exists: a mission runner starts
    # the clock only once the rover's log is there
    camera = _camera_of(settings, inst, say) if settings.render else None
    stale_s = settings.stale_plan_s if settings.stale_plan_s is not None \
        else STALE_PLAN_DIVISIONS * inst.division_length_s
    sim = RoverSimulator(inst, faults, seed=seed, quality=settings.quality, drive=drive,
                         camera=camera, limits=RoverLimits(stale_plan_s=stale_s))
    up = FaultyLink(faults, seed=(script.seed, seed, 1))    # rover -> scheduler
    down = FaultyLink(faults, seed=(script.seed, seed, 2))  # scheduler -> rover
    keys = RoverKeys(settings.rover)
    stop = stop or threading.Event()
    install_stop_handlers(stop)

    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=10_000)
    clock = SimClock()
    wall0 = [time.monotonic()]  # wall clock mode: when mission time was 0 (moved on a resume)

    def enqueue(kind: str) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            try:
                inbox.put_nowait((kind, sample.payload.to_bytes()))
            except queue.Full:
                pass  # an unacknowledged Ack or plan is sent again; never block Zenoh
        return cb

    scheduler_id = f"scheduler-{settings.rover}"  # the only sender of plans and acks obeyed

    def on_clock(sample: Any) -> None:
        try:
            msg = decode("clock", sample.payload.to_bytes())
        except ValueError as exc:
            say(f"ignored a bad clock message: {exc}")
            return
        refused = clock_refusal(clock, msg.t_s, msg.rate, mission_length_s)
        if msg.sender != settings.clock_sender or refused:
            say(f"ignored a clock message from {msg.sender}: "
                + (f"{refused[0]}: {refused[1]}" if refused else "not the mission runner"))
            return
        clock.set(msg.t_s, msg.rate)

    def now_s() -> float | None:
        if settings.clock == "wall":
            return settings.rate * (time.monotonic() - wall0[0])
        # no mission time until the runner's first Clock message: the rover waits for it
        return clock.now_s() if clock.updates else None

    bus = settings.bus or BusSettings()
    say(bus.security_note())
    with RoverOutbox(settings.outbox, settings.rover, window=settings.window) as outbox, \
            zenoh.open(bus.to_config()) as session:
        snap = outbox.get_meta("sim_snapshot")
        if snap:
            sim.restore(json.loads(snap))
            # a wall-clock rover resumes its mission time where it stopped, not from zero
            wall0[0] = time.monotonic() - sim.t_s / settings.rate
            say(f"resumed from the rover log at t={sim.t_s:.0f}s")
        outbox.reset_send_times()  # whatever was unacknowledged goes out again at once
        pubs = {k: session.declare_publisher(k, encoding=zenoh.Encoding.APPLICATION_JSON,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
                for k in (keys.state, keys.image)}
        part = None
        if settings.clock == "lockstep":
            from services.onboard.lockstep import Participant

            part = Participant(session, me=settings.rover, done_key=keys.rover_done,
                               listens=(keys.plan, keys.ack), clock_sender=settings.clock_sender,
                               say=say, max_message_bytes=bus.max_message_bytes)

            def via_barrier(kind: str, key: str) -> Callable[[Any], None]:
                def cb(sample: Any) -> None:
                    payload = sample.payload.to_bytes()
                    part.offer(key, (kind, payload), len(payload))
                return cb

            subs = [session.declare_subscriber(keys.plan, via_barrier("plan", keys.plan)),
                    session.declare_subscriber(keys.ack, via_barrier("ack", keys.ack))]
        else:
            subs = [session.declare_subscriber(keys.plan, enqueue("plan")),
                    session.declare_subscriber(keys.ack, enqueue("ack")),
                    session.declare_subscriber(keys.clock, on_clock)]
        models = {"state": RoverState, "image": ImageReport}
        last_good: dict[str, dict] = {}

        def stamp(t_s: float) -> datetime:
            return datetime.now(UTC) + timedelta(seconds=sim.faults.clock_offset_s(t_s))

        last_ack_wall = [0.0 if settings.clock == "lockstep" else time.monotonic()]
        stale_plans = [0]

        refused = {"plan_jumps": 0, "acks_unconfirmed": 0}

        def confirmed_plan(offered: int) -> tuple[int, tuple[Visit, ...]]:
            """The plan the scheduler's ``plan/latest`` holds, when every answer agrees: a
            first plan, or one far ahead of the held one, is taken only from there."""
            answers = set(query_all(session, keys.plan_latest, timeout_s=CONFIRM_TIMEOUT_WALL_S))
            if len(answers) != 1:
                refused["plan_jumps"] += 1
                raise ValueError(f"plan version {offered} (holding v{sim.plan_version}) not "
                                 f"confirmed: {len(answers)} different answers on "
                                 f"{keys.plan_latest}")
            version, visits = plan_visits(answers.pop(), inst, sender=scheduler_id)
            if version < offered:
                refused["plan_jumps"] += 1
                say(f"plan version {offered} not confirmed: {keys.plan_latest} holds "
                    f"v{version}")
            return version, visits

        def confirmed_seqs(seqs: list[int]) -> list[int]:
            """Those of ``seqs`` still unacknowledged that the scheduler's ``journaled``
            queryable says its journal holds (all answers must agree)."""
            open_ = outbox.unacked_among(seqs)
            if not open_:
                return []
            ask = JournalCheck(sender=settings.rover, seq=wall_us(),
                               seqs={settings.rover: open_}).model_dump_json().encode()
            answers: set[tuple[int, ...] | None] = set()
            for raw in query_all(session, keys.journaled, ask, CONFIRM_TIMEOUT_WALL_S):
                try:
                    got = decode("journaled", raw)
                except ValueError:
                    answers.add(None)
                    continue
                answers.add(tuple(got.seqs.get(settings.rover, []))
                            if got.sender == scheduler_id else None)
            held = answers.pop() if len(answers) == 1 else None
            ok = sorted(set(open_) & set(held or ()))
            if len(ok) < len(open_):
                refused["acks_unconfirmed"] += len(open_) - len(ok)
                say(f"an ack of {len(open_)} reports: {len(open_) - len(ok)} not confirmed by "
                    f"{keys.journaled}; kept for re-sending")
            return ok

        def deliver(kind: str, payload: bytes, t: float) -> None:
            try:
                if kind == "plan":
                    version, visits = plan_visits(payload, inst, sender=scheduler_id)
                    held = sim.plan_version
                    if held is None or version > held + MAX_PLAN_VERSION_STEP:
                        version, visits = confirmed_plan(version)
                    sim.heard_scheduler(t)
                    if sim.set_plan(visits, version):
                        say(f"plan version {version}: {len(visits)} visits")
                    else:  # an older plan than the newest seen (reordered, re-sent): dropped
                        stale_plans[0] += 1
                        say(f"dropped plan version {version}: not newer than "
                            f"v{sim.plan_version}")
                else:
                    ack = decode("ack", payload)
                    if ack.sender != scheduler_id:  # a forged Ack would delete unjournaled reports
                        raise ValueError(f"ack from {ack.sender!r}, not {scheduler_id!r}")
                    # taken as final only for what the journal holds: asked of the scheduler
                    acked = confirmed_seqs(ack.seqs.get(settings.rover, []))
                    if not acked:
                        return
                    outbox.ack(acked)
                    sim.heard_scheduler(t)
                    now_wall = t if settings.clock == "lockstep" else time.monotonic()
                    after = settings.resend_after_s if settings.clock == "lockstep" \
                        else settings.resend_after_wall_s
                    if now_wall - last_ack_wall[0] > after * 4:
                        # the scheduler is back after a silence (restart, blackout): send
                        # everything still unacknowledged now, not when each back-off ends
                        outbox.reset_send_times(retried_only=True)
                    last_ack_wall[0] = now_wall
            except Exception as exc:  # noqa: BLE001 - no message may stop the rover
                say(f"ignored a bad {kind} message: {type(exc).__name__}: {exc}")

        lockstep = settings.clock == "lockstep"
        # resends and the silence that resets them: mission seconds in lockstep (the same on
        # any machine), wall seconds otherwise
        resend_after = settings.resend_after_s if lockstep else settings.resend_after_wall_s
        sent_on = part.count_sent if part is not None else (lambda _k, _n=1: None)

        def put(key: str, payload: bytes) -> None:
            pubs[key].put(payload)
            if fits_link(payload, bus.max_message_bytes):  # an oversize one never arrives
                sent_on(key)

        def work(t: float, items: list[tuple[str, bytes]], send_now: float) -> None:
            """Everything due up to mission time ``t``: deliveries, driving, reports, sends."""
            for item in items:
                for k, p in down.offer(t, item):
                    deliver(k, p, t)
            for k, p in down.pump(t):
                deliver(k, p, t)
            reports = sim.advance(t)
            batch = []
            for r in reports:
                key = keys.state if r.kind == "state" else keys.image
                model = models[r.kind]
                # a clock jump moves the rover's idea of time: its stamps and the t_s it
                # reports; the log keeps the true t_s (its own column) for the tallies
                offset_s = sim.faults.clock_offset_s(r.t_s)
                fields_ = {**r.fields, "t_s": max(0.0, r.t_s + offset_s)}
                def build(seq: int, fields_: dict = fields_, r: Report = r,
                          model: Any = model) -> bytes:
                    return model(sender=settings.rover, seq=seq, stamp_utc=stamp(r.t_s),
                                 **fields_).model_dump_json().encode()

                batch.append(NewReport(r.kind, key, r.t_s, build, r.fields.get("image_id"),
                                       r.n_patches, r.n_accepted))
                last_good[r.kind] = r.fields
            if batch:  # the reports and the state they lead to, in one transaction
                outbox.add_batch(batch, {"sim_snapshot": json.dumps(sim.snapshot())})
            for f in sim.faults.malformed_due(t):
                for variant in f.params["variants"]:
                    for kind in ("state", "image"):
                        good = {"schema_version": 1, "sender": settings.rover, "seq": 0,
                                "stamp_utc": stamp(t).isoformat(),
                                **json.loads(json.dumps(last_good.get(kind, {"t_s": t})))}
                        bad = malformed_payloads(variant, good, huge_bytes=f.params["huge_bytes"])
                        for _ in range(f.params["count"]):
                            for key, p in up.offer(t, (keys.state if kind == "state" else keys.image, bad)):
                                put(key, p)
                say(f"sent malformed payloads {f.params['variants']} at t={t:.0f}s")
            due = outbox.due(send_now, resend_after)
            for rep in due:
                for key, p in up.offer(t, (rep.key, rep.payload)):
                    put(key, p)
            outbox.mark_sent([rep.seq for rep in due], send_now)
            for key, p in up.pump(t):
                put(key, p)

        if lockstep:
            assert part is not None
            part.ready()
            while not stop.is_set():
                tick = part.next_tick(stop)
                if tick is None:
                    break
                # past the end the runner steps on only to drain the log: the rover stays put
                t = min(tick.t_s, mission_length_s)
                work(t, part.take(tick, stop), tick.t_s)
                part.done(tick, min(sim.next_event_s(), up.next_release_s(),
                                    down.next_release_s(), outbox.next_due(resend_after)))
            part.close()
        last_query = -math.inf
        while not lockstep and not stop.is_set():
            if sim.plan_version is None and time.monotonic() - last_query > 1.0:
                # a late joiner (or a rover restarted mid-mission) asks for the current plan
                last_query = time.monotonic()
                for payload in query_json(session, keys.plan_latest, timeout_s=0.5):
                    inbox.put(("plan", payload))
            now = now_s()
            if now is None:
                stop.wait(settings.tick_wall_s)
                continue
            items = []
            while True:
                try:
                    items.append(inbox.get_nowait())
                except queue.Empty:
                    break
            work(now, items, time.monotonic())
            stop.wait(settings.tick_wall_s)
        del subs
        outbox.set_meta("sim_snapshot", json.dumps(sim.snapshot()))
        outbox.set_meta("link_counts", json.dumps({"up": up.counts, "down": down.counts}))
        outbox.set_meta("holds", json.dumps({**sim.holds, "stale_plans_dropped": stale_plans[0],
                                             **{k: v for k, v in refused.items() if v}}))
    return 0
