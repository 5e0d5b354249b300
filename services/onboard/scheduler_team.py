"""What one rover's scheduler knows of its team-mates: their accepted views and commitments.

A team mission flies one scheduler per rover (no single point whose loss stops the others:
docs/guide/teams.md). Each plans its own rover's route *given its team-mates' commitments*, in
a fixed priority order (the order of the scenario's ``[[rovers]]``): rover ``k`` counts as done what
rovers ``0..k-1`` have planned, keeps out of their way (the keep-out rule), and ignores the
plans of the rovers after it, which yield to it. Plans therefore settle in one pass down the
order, with no negotiation round and no leader: a lost rover only takes its own commitments
with it, and the next one in the order plans for what it left.

Facts and commitments are kept apart:

- **views** (:class:`MateViews`): every view a team-mate's scheduler accepted, by its index in
  that rover's append-only sequence (``schemas.messages.TeamNews``). Facts are kept for good,
  from mates in contact or not: an accepted image of a lost rover still counts (and pairs with
  one of ours: a stereo pair across rovers scores like any other, ``planner.scoring``).
- **commitments** (:class:`MatePlan`): a mate's current plan (visits with sites and times, the
  views it expects). They count only while the mate is *in contact* (its liveliness token
  alive and no partition between us) and only for mates before us in the order; a mate out of
  contact may be gone, and we then plan for its remaining value where we can reach it.

This module is pure bookkeeping (no Zenoh): :class:`TeamKnowledge` checks a decoded
``TeamNews`` against the instance, applies it, and builds the planning arrays; the scheduler
core (``services.onboard.scheduler_state``) journals the news first, as every input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.feasibility import division_of
from planner.problem import Instance
from planner.scoring import pair_matrix
from planner.team import forbidden_nodes, limits_of, team_of
from schemas import messages as m
from services.onboard.bus import parse_key

ViewKey = tuple[str, str, int]  # (rover, image_id, patch)


def first_pairs(inst: Instance, views: dict[ViewKey, tuple[float, tuple[float, ...]]]
                ) -> dict[int, tuple[ViewKey, ViewKey]]:
    """Patch -> the first two views (by time) that form a stereo pair (eq. 11, the scorer's
    ``pair_matrix``): the pair the model owes its stereo to, and whose images those are."""
    by_patch: dict[int, list[tuple[float, ViewKey, tuple[float, ...]]]] = {}
    for key, (t_s, ratings) in views.items():
        by_patch.setdefault(key[2], []).append((t_s, key, ratings))
    out = {}
    for patch, items in by_patch.items():
        if len(items) < 2:
            continue
        items.sort(key=lambda x: (x[0], x[1]))
        ok = pair_matrix(inst, np.array([x[2] for x in items]), np.array([x[2] for x in items]))
        ok = np.triu(ok, 1)
        if not ok.any():
            continue
        # the pair completed first: the smallest later index j, then its earliest partner i
        j = int(np.flatnonzero(ok.any(axis=0))[0])
        i = int(np.flatnonzero(ok[:, j])[0])
        out[patch] = (items[i][1], items[j][1])
    return out



@dataclass
class MateViews:
    """A team-mate's accepted views, by index in its sequence."""

    by_index: dict[int, tuple[int, tuple[int, ...], str, float, str]] = field(default_factory=dict)
    total: int = 0  # the length of its sequence, as it last said

    def missing(self) -> bool:
        """Whether views it has accepted are not all here (a gap: ask for a catch-up)."""
        return len(self.by_index) < self.total


@dataclass(frozen=True)
class MatePlan:
    """A team-mate's current plan as commitments."""

    version: int
    visits: tuple[tuple[int, float, float, int], ...]  # (site index, arrive_s, depart_s, division)
    planned_patch: np.ndarray  # (P,) int64
    planned_ratings: np.ndarray  # (P, Z) int32


def _cells(plan: MatePlan) -> list[tuple[int, int]]:
    """A mate's plan as the (division, site) cells it commits to, in order."""
    return [(d, site) for site, _arrive, _depart, d in plan.visits]


class TeamKnowledge:
    """The team as one scheduler sees it (see the module docstring).

    Parameters
    ----------
    instance : Instance
        This rover's instance (sites, patches and rating names are the team's).
    rover : str
        This rover's id.
    team : sequence of str
        Every rover of the team in priority order, this one included; empty or one rover =
        a single-rover mission (no team).
    keep_out_m : float
        Two rovers may not be within this distance of each other at one time (0: only not at
        the same site).
    """

    def __init__(self, instance: Instance, rover: str, team: Sequence[str] = (),
                 keep_out_m: float = 0.0) -> None:
        team = tuple(team)
        if team and rover not in team:
            raise ValueError(f"rover {rover!r} is not in its team {list(team)}")
        if len(set(team)) != len(team):
            raise ValueError(f"team {list(team)} names a rover twice")
        if keep_out_m < 0:
            raise ValueError(f"keep_out_m must be >= 0 m, got {keep_out_m}")
        self.instance, self.rover, self.team, self.keep_out_m = instance, rover, team, keep_out_m
        self.mates = tuple(r for r in team if r != rover)
        self.before = tuple(team[:team.index(rover)]) if team else ()
        self._site_index = {n: i for i, n in enumerate(instance.site_names)}
        # the keep-out rule is planner.team.keepout's (one rule for planners, checker and us):
        # a team of this rover alone holds the instance's close-site table
        self._team1 = team_of(instance, [limits_of(instance, "self")], keep_out_m) \
            if self.mates else None
        self.cells: dict[str, tuple[int, int]] = {}  # mate -> (division, site) it last said
        self.views: dict[str, MateViews] = {r: MateViews() for r in self.mates}
        self.plans: dict[str, MatePlan] = {}
        self.contact: dict[str, bool] = {r: False for r in self.mates}
        self.lost_contact_s: dict[str, float] = {}  # mate -> mission time contact was lost
        self.plan_gap: set[str] = set()  # mates whose newer plan we heard of but lack
        self.version = 0  # bumped whenever what planning sees changes
        self._arrays: tuple[int, np.ndarray, np.ndarray] | None = None
        self._forbidden: tuple[int, frozenset[int], frozenset[int]] | None = None

    # ----- news in --------------------------------------------------------------------
    def rover_of_key(self, key: str) -> str | None:
        """The team-mate whose team key ``key`` is (``skylight/<q>/team`` or ``.../team/latest``)."""
        parsed = parse_key(key)
        if parsed is None or parsed[1] != "team" or parsed[0] not in self.mates:
            return None
        return parsed[0]

    def check(self, key: str, msg: m.TeamNews) -> None:
        """What the schema cannot know: the key's rover, the team, sites, patches, ratings.

        Raises ``schemas.messages.MessageError`` naming the field."""
        mate = self.rover_of_key(key)
        if mate is None or msg.rover != mate:
            raise m.MessageError("team", "rover", f"{msg.rover!r} on {key} is not the team-mate "
                                 f"that key belongs to (team {list(self.team)})")
        names = list(self.instance.rating_names)
        if msg.rating_names != names:
            raise m.MessageError("team", "rating_names",
                                 f"expected {names}, got {msg.rating_names}")
        n_patches = self.instance.n_patches
        for i, v in enumerate(msg.views):
            if v.site not in self._site_index:
                raise m.MessageError("team", f"views.{i}.site", f"unknown site {v.site!r}")
            if v.patch >= n_patches:
                raise m.MessageError("team", f"views.{i}.patch", f"{v.patch} is not a patch "
                                     f"index 0..{n_patches - 1}")
        for i, p in enumerate(msg.planned):
            if p.patch >= n_patches:
                raise m.MessageError("team", f"planned.{i}.patch", f"{p.patch} is not a patch "
                                     f"index 0..{n_patches - 1}")
        for i, vis in enumerate(msg.visits):
            if vis.site not in self._site_index:
                raise m.MessageError("team", f"visits.{i}.site", f"unknown site {vis.site!r}")
            if vis.division >= self.instance.n_divisions:
                raise m.MessageError("team", f"visits.{i}.division", f"{vis.division} is not a "
                                     f"division 0..{self.instance.n_divisions - 1}")
        if msg.site is not None and msg.site not in self._site_index:
            raise m.MessageError("team", "site", f"unknown site {msg.site!r}")

    def apply(self, msg: m.TeamNews) -> list[str]:
        """Apply checked news; returns the re-plan reasons it calls for (none when replaying
        matters not: the caller drops them)."""
        mv = self.views[msg.rover]
        new = 0
        for i, v in enumerate(msg.views, start=msg.first_view):
            if i not in mv.by_index:
                mv.by_index[i] = (int(v.patch), tuple(int(round(x)) for x in v.ratings_deg),
                                  v.image_id, float(v.t_s), v.site)
                new += 1
        mv.total = max(mv.total, msg.total_views)
        reasons = []
        if msg.site is not None:
            cell = (division_of(self.instance, msg.t_s), self._site_index[msg.site])
            if self.cells.get(msg.rover) != cell:
                self.cells[msg.rover] = cell
                self.version += 1
        if new:
            self.version += 1
            reasons.append(f"team-mate {msg.rover}: {new} new view(s)")
        old = self.plans.get(msg.rover)
        if not msg.has_plan:  # a heartbeat: a newer plan than ours is one we missed
            if msg.plan_version > (old.version if old else 0):
                self.plan_gap.add(msg.rover)
        elif msg.plan_version > (old.version if old else 0):
            self.plan_gap.discard(msg.rover)
            z = self.instance.n_ratings
            self.plans[msg.rover] = MatePlan(
                version=msg.plan_version,
                visits=tuple((self._site_index[v.site], float(v.arrive_s), float(v.depart_s),
                              int(v.division)) for v in msg.visits),
                planned_patch=np.asarray([p.patch for p in msg.planned], dtype=np.int64),
                planned_ratings=np.rint(np.asarray([p.ratings_deg for p in msg.planned],
                                                   dtype=float)).astype(np.int32).reshape(-1, z))
            new_plan = self.plans[msg.rover]
            # a new version that commits to the same stays and views changes nothing here:
            # re-planning on it would answer a re-timing with a re-timing, for ever
            same = old is not None and _cells(old) == _cells(new_plan) and \
                np.array_equal(old.planned_patch, new_plan.planned_patch) and \
                np.array_equal(old.planned_ratings, new_plan.planned_ratings)
            if same or not self.contact.get(msg.rover):
                pass
            elif msg.rover in self.before:
                self.version += 1
                reasons.append(f"team-mate {msg.rover}: plan v{msg.plan_version}")
            elif old is None or _cells(old)[:1] != _cells(new_plan)[:1]:
                # a mate after us: only where it goes next keeps us out
                self.version += 1
                reasons.append(f"team-mate {msg.rover}: next visit")
        return reasons

    def set_contact(self, mate: str, alive: bool, t_s: float = 0.0) -> str | None:
        """Record whether ``mate`` is in contact (at mission time ``t_s``); a re-plan reason
        when that changed."""
        if mate not in self.contact or self.contact[mate] == alive:
            return None
        self.contact[mate] = alive
        self.version += 1  # cells and next visits of every mate in contact count
        if alive:
            self.lost_contact_s.pop(mate, None)
        else:
            self.lost_contact_s[mate] = float(t_s)
        return f"team-mate {mate} {'back in contact' if alive else 'out of contact'}"

    # ----- what planning sees ---------------------------------------------------------
    def committed(self) -> list[str]:
        """The mates whose commitments count now: before us in the order and in contact."""
        return [r for r in self.before if self.contact.get(r) and r in self.plans]

    def view_arrays(self, *, commitments: bool) -> tuple[np.ndarray, np.ndarray]:
        """Mates' accepted views (and, with ``commitments``, the views the committed mates'
        plans expect) as ``(W,)`` patch and ``(W, Z)`` ratings arrays."""
        z = self.instance.n_ratings
        patch: list[int] = []
        ratings: list[tuple[int, ...]] = []
        for r in self.mates:
            for _i, (p, rat, *_rest) in sorted(self.views[r].by_index.items()):
                patch.append(p)
                ratings.append(rat)
        facts_p = np.asarray(patch, dtype=np.int64)
        facts_r = np.asarray(ratings, dtype=np.int32).reshape(-1, z)
        if not commitments:
            return facts_p, facts_r
        plans = [self.plans[r] for r in self.committed()]
        return (np.concatenate([facts_p, *(p.planned_patch for p in plans)]),
                np.concatenate([facts_r, *(p.planned_ratings for p in plans)]).reshape(-1, z))

    def planning_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`view_arrays` with commitments, cached per :attr:`version`."""
        if self._arrays is None or self._arrays[0] != self.version:
            p, r = self.view_arrays(commitments=True)
            p.flags.writeable = False
            r.flags.writeable = False
            self._arrays = (self.version, p, r)
        return self._arrays[1], self._arrays[2]

    def keep_out_nodes(self) -> frozenset[int]:
        """Nodes of this rover's instance it must not plan: in a division where a mate before
        us is at (or plans to be at) a site closer than ``keep_out_m``
        (``planner.team.keepout``: the team checker's rule, cells of division and site). A mate
        after us in the order yields to our plans, but not from where it already is: its
        current cell and the next visit of its plan (the one it may be driving to) keep us
        out too, while it is in contact.

        A mate out of contact may still be flying its last plan (a partition) or be gone (a
        loss): its stays keep us out up to one division after contact was lost, no further
        (its value is ours to take over; its far future is not its any more)."""
        if self._forbidden is not None and self._forbidden[0] == self.version:
            return self._forbidden[1] | self._forbidden[2]
        inst = self.instance
        before: list[tuple[int, int]] = []
        for r in self.before:
            horizon_s = np.inf if self.contact.get(r) else \
                self.lost_contact_s.get(r, 0.0) + float(inst.division_length_s)
            if r in self.cells and (self.contact.get(r) or r in self.lost_contact_s):
                before.append(self.cells[r])
            if r in self.plans:
                before.extend((d, site) for site, arrive_s, _dep, d in self.plans[r].visits
                              if arrive_s <= horizon_s)
        after: list[tuple[int, int]] = []
        for r in self.mates:
            if r in self.before or not self.contact.get(r):
                continue
            if r in self.cells:
                after.append(self.cells[r])
            if r in self.plans and self.plans[r].visits:
                site, _arr, _dep, d = self.plans[r].visits[0]
                after.append((d, site))
        self._forbidden = (self.version, self._cells_nodes(before), self._cells_nodes(after))
        return self._forbidden[1] | self._forbidden[2]

    def yield_nodes(self) -> frozenset[int]:
        """The keep-out nodes of the mates *before* us: even a visit we are already driving
        to gives way to them (they do not yield to ours)."""
        self.keep_out_nodes()
        assert self._forbidden is not None
        return self._forbidden[1]

    def _cells_nodes(self, cells: list[tuple[int, int]]) -> frozenset[int]:
        if not cells or self._team1 is None:
            return frozenset()
        return frozenset(int(n) for n in forbidden_nodes(
            self._team1, 0, np.asarray(cells, dtype=np.int64).reshape(-1, 2)))

    def owned_views(self) -> dict[ViewKey, tuple[float, tuple[float, ...]]]:
        """The mates' accepted views by ``(rover, image_id, patch)``: ``(t_s, ratings)``."""
        return {(r, iid, p): (ts, tuple(float(x) for x in rat))
                for r in self.mates for p, rat, iid, ts, _site in self.views[r].by_index.values()}

    def views_known(self) -> dict[str, int]:
        """Mate -> how many of its views are here (for the report and catch-up)."""
        return {r: len(v.by_index) for r, v in self.views.items()}

    def gaps(self) -> list[str]:
        """Mates whose views are not all here, or whose current plan we lack."""
        return [r for r, v in self.views.items() if v.missing() or r in self.plan_gap]


def news_fields(instance: Instance, rover: str, t_s: float, site: int | None,
                views: Sequence[tuple[int, Sequence[int], str, float, str]], first_view: int,
                total_views: int, plan_version: int,
                visits: Sequence[tuple[int, float, float, int]],
                planned: Sequence[tuple[int, Sequence[float]]], *, has_plan: bool = True) -> dict:
    """The fields of a ``TeamNews`` (without the header) from planner-side values.

    ``views`` are ``(patch, ratings, image_id, t_s, site name)``, ``visits`` ``(site index,
    arrive_s, depart_s, division)``, ``planned`` ``(patch, ratings)``; ``site`` is the site
    index the rover is at (None: unknown)."""
    names = instance.site_names
    return {
        "rover": rover, "t_s": max(0.0, float(t_s)),
        "site": names[site] if site is not None else None,
        "rating_names": list(instance.rating_names),
        "first_view": int(first_view), "total_views": int(total_views),
        "views": [m.TeamView(image_id=iid, t_s=max(0.0, float(ts)), site=site, patch=int(p),
                             ratings_deg=[float(x) for x in rat])
                  for p, rat, iid, ts, site in views],
        "plan_version": int(plan_version), "has_plan": bool(has_plan),
        "visits": [m.TeamVisit(site=names[s], division=int(k), arrive_s=max(0.0, float(a)),
                               depart_s=max(0.0, float(a), float(d))) for s, a, d, k in visits],
        "planned": [m.PlannedView(patch=int(p), ratings_deg=[float(x) for x in rat])
                    for p, rat in planned]}
