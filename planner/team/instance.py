"""The team instance: one OPTWIND node space shared by every rover, and each rover's own limits.

A team of rovers images one pit: a patch's views count whoever took them, so the team is scored
in one node space (``TeamInstance.instance``, the scoring space), while each rover drives its
own route under its own rules (start site, speed, distance caps, camera). Each rover therefore
has a proper :class:`~planner.problem.Instance` of its own (``TeamInstance.rovers[r]``) that every
single-rover tool (the solvers, ``planner.feasibility``, ``planner.scoring``, the scheduler)
takes unchanged, plus the map of its nodes into the team's node space
(``TeamInstance.node_map[r]``).

- Rovers with the scenario's camera share the team's nodes: their instance is the team instance
  with their own start site, speed and caps (:func:`rover_instance`; the arrays are shared, not
  copied), and their node map is the identity.
- A rover with a camera of its own sees other views and takes other images from the same
  (division, site): its nodes form their own block of the team's node space
  (:func:`concat_instances`), and its instance is that block alone.

Every rover's nodes lie in the team's sites and divisions, and every node's views are the team
node's views, so the team's score is the single-rover score of the union of the routes mapped
into the team's node space (``planner.team.scoring``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.assemble import best_from_views
from planner.problem import Instance, content_hash
from planner.state import MissionState


@dataclass(frozen=True)
class RoverLimits:
    """One rover's own rules: where it starts and how far and fast it drives.

    Attributes
    ----------
    rover_id : str
        Letters, digits, ``_``, ``-`` (it names Zenoh keys and files).
    start_site : int
        Site index where it is at the mission start.
    speed_m_per_s : float
        Driving speed, > 0.
    max_total_distance_m, max_distance_per_division_m : float
        Distance caps (``inf`` = no cap), > 0.
    """

    rover_id: str
    start_site: int
    speed_m_per_s: float
    max_total_distance_m: float = math.inf
    max_distance_per_division_m: float = math.inf

    def __post_init__(self) -> None:
        if not self.rover_id or not all(c.isalnum() or c in "_-" for c in self.rover_id):
            raise ValueError(f"RoverLimits.rover_id must be letters, digits, '_' or '-', got "
                             f"{self.rover_id!r}")
        if not self.speed_m_per_s > 0 or not math.isfinite(self.speed_m_per_s):
            raise ValueError(f"RoverLimits.speed_m_per_s must be a finite number > 0, got "
                             f"{self.speed_m_per_s} (rover {self.rover_id!r})")
        for name in ("max_total_distance_m", "max_distance_per_division_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RoverLimits.{name} must be > 0 (inf = no cap), got "
                                 f"{getattr(self, name)} (rover {self.rover_id!r})")


def limits_of(instance: Instance, rover_id: str = "rover") -> RoverLimits:
    """The limits an instance already holds, as :class:`RoverLimits`."""
    return RoverLimits(rover_id, instance.start_site, instance.speed_m_per_s,
                       instance.max_total_distance_m, instance.max_distance_per_division_m)


def rover_instance(instance: Instance, limits: RoverLimits) -> Instance:
    """``instance`` with one rover's start site, speed and caps (arrays shared, not copied).

    Its ``input_hash`` is the instance's and the limits' hash (a plan made for one rover is
    refused for another); ``meta["rover"]`` names the rover.
    """
    if not 0 <= limits.start_site < instance.n_sites:
        raise ValueError(f"rover {limits.rover_id!r}: start_site {limits.start_site} is not a site "
                         f"index (0..{instance.n_sites - 1})")
    key = content_hash(instance.input_hash, limits.rover_id, limits.start_site,
                       limits.speed_m_per_s, limits.max_total_distance_m,
                       limits.max_distance_per_division_m)
    return replace(instance, start_site=limits.start_site, speed_m_per_s=limits.speed_m_per_s,
                   max_total_distance_m=limits.max_total_distance_m,
                   max_distance_per_division_m=limits.max_distance_per_division_m,
                   input_hash=key, meta={**instance.meta, "rover": limits.rover_id})


def _horizontal_close(site_xyz_m: np.ndarray, keep_out_m: float) -> np.ndarray:
    """(L, L) bool: sites closer than ``keep_out_m`` horizontally, and every site to itself."""
    xy = np.asarray(site_xyz_m, dtype=float)[:, :2]
    d = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(axis=-1))
    return (d < keep_out_m) | np.eye(xy.shape[0], dtype=bool)


@dataclass(frozen=True, eq=False)
class TeamInstance:
    """A team of rovers on one pit. See the module docstring.

    Attributes
    ----------
    instance : Instance
        The team's node space: every node some rover can visit, with its views. Scores of the
        team are taken here; its own start site and limits are the first rover's and unused.
    rover_ids : tuple of str
    rovers : tuple of Instance
        Each rover's own instance (its nodes, start site, speed, caps).
    node_map : tuple of (N_r,) int arrays
        Rover ``r``'s node ``i`` is team node ``node_map[r][i]`` (same division, site, views).
    keep_out_m : float or None
        No two rovers at sites closer than this (horizontal metres, site frame) in one time
        division; one site is always too close (``planner.team.keepout``). ``None``: no
        keep-out rule at all (vehicles of a benchmark sharing a depot; never a scenario's).
    close_sites : (L, L) bool or None
        Which sites are too close to each other (derived from ``keep_out_m``).
    """

    instance: Instance
    rover_ids: tuple[str, ...]
    rovers: tuple[Instance, ...]
    node_map: tuple[np.ndarray, ...]
    keep_out_m: float | None
    close_sites: np.ndarray | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        problems = validate_team(self)
        if problems:
            raise ValueError(f"invalid team instance {self.instance.name!r}: "
                             + "; ".join(problems))
        if self.keep_out_m is None:
            object.__setattr__(self, "close_sites", None)
            return
        close = _horizontal_close(self.instance.site_xyz_m, self.keep_out_m)
        object.__setattr__(self, "close_sites", close)
        starts = [r.start_site for r in self.rovers]
        for a in range(len(starts)):
            for b in range(a + 1, len(starts)):
                if close[starts[a], starts[b]]:
                    raise ValueError(
                        f"invalid team instance {self.instance.name!r}: rovers "
                        f"{self.rover_ids[a]!r} and {self.rover_ids[b]!r} start at sites "
                        f"{self.instance.site_names[starts[a]]!r} and "
                        f"{self.instance.site_names[starts[b]]!r}, closer than the keep-out "
                        f"distance {self.keep_out_m} m")

    @property
    def n_rovers(self) -> int:
        return len(self.rovers)

    def rover_index(self, rover_id: str) -> int:
        """The index of ``rover_id``; ``KeyError`` names the team's ids."""
        try:
            return self.rover_ids.index(rover_id)
        except ValueError:
            raise KeyError(f"no rover {rover_id!r} in the team (rovers: "
                           f"{', '.join(self.rover_ids)})") from None

    def to_team(self, rover: int, nodes: Sequence[int] | np.ndarray) -> np.ndarray:
        """Rover ``rover``'s node indices as team node indices."""
        return self.node_map[rover][np.asarray(list(nodes) if not isinstance(nodes, np.ndarray)
                                               else nodes, dtype=np.int64)]

    def subteam(self, rovers: Sequence[int]) -> TeamInstance:
        """The team of some of its rovers (e.g. the first one, two, three), same node space."""
        idx = list(rovers)
        return TeamInstance(self.instance, tuple(self.rover_ids[i] for i in idx),
                            tuple(self.rovers[i] for i in idx),
                            tuple(self.node_map[i] for i in idx), self.keep_out_m)


def rover_states(team: TeamInstance,
                 states: Sequence[MissionState | None] | None) -> list[MissionState | None]:
    """One mission state per rover: ``states`` as a list, or ``None`` for each rover (a fresh
    start) when no states are given."""
    if states is None:
        return [None] * team.n_rovers
    return list(states)


def validate_team(team: TeamInstance) -> list[str]:
    """Every structural invariant of a team instance, as problems (empty = valid)."""
    p: list[str] = []
    base = team.instance
    r_count = len(team.rovers)
    if r_count == 0:
        p.append("a team needs at least one rover")
    if len(team.rover_ids) != r_count or len(team.node_map) != r_count:
        p.append(f"{len(team.rover_ids)} rover ids and {len(team.node_map)} node maps for "
                 f"{r_count} rovers")
        return p
    dup = sorted({i for i in team.rover_ids if team.rover_ids.count(i) > 1})
    if dup:
        p.append(f"duplicate rover ids {dup}")
    if team.keep_out_m is not None and not (team.keep_out_m >= 0
                                            and math.isfinite(team.keep_out_m)):
        p.append(f"keep_out_m must be a finite number >= 0, got {team.keep_out_m}")
    for rid, inst, nmap in zip(team.rover_ids, team.rovers, team.node_map, strict=True):
        who = f"rover {rid!r}"
        for name in ("n_divisions", "division_length_s", "n_patches", "rating_names",
                     "site_names", "mission_start_utc"):
            if getattr(inst, name) != getattr(base, name):
                p.append(f"{who}: {name} differs from the team instance's")
        if nmap.shape != (inst.n_nodes,):
            p.append(f"{who}: node_map has shape {nmap.shape}, expected ({inst.n_nodes},)")
            continue
        if nmap.size and (nmap.min() < 0 or nmap.max() >= base.n_nodes):
            p.append(f"{who}: node_map points outside the team's nodes 0..{base.n_nodes - 1}")
            continue
        if np.unique(nmap).size != nmap.size:
            p.append(f"{who}: node_map maps two nodes to one team node")
        if not (np.array_equal(base.node_division[nmap], inst.node_division)
                and np.array_equal(base.node_site[nmap], inst.node_site)):
            p.append(f"{who}: node_map does not keep each node's division and site")
        if not np.array_equal(np.diff(base.node_view_ptr)[nmap], np.diff(inst.node_view_ptr)):
            p.append(f"{who}: node_map does not keep each node's views")
    return p


def team_of(instance: Instance, limits: Sequence[RoverLimits],
            keep_out_m: float | None) -> TeamInstance:
    """A team whose rovers all have ``instance``'s camera: one shared node space."""
    rovers = tuple(rover_instance(instance, lim) for lim in limits)
    ident = np.arange(instance.n_nodes, dtype=np.int64)
    return TeamInstance(instance, tuple(lim.rover_id for lim in limits), rovers,
                        tuple(ident for _ in rovers),
                        None if keep_out_m is None else float(keep_out_m))


def concat_instances(blocks: Sequence[Instance]) -> tuple[Instance, np.ndarray]:
    """One node space holding the nodes of every block (instances of one pit, sites, divisions
    and patches that differ only in their cameras), block after block.

    ``best_score`` is recomputed over the union of the views (a pair may now combine views of
    two blocks). Returns the instance and each block's first node, (len(blocks),) int.
    """
    first = blocks[0]
    for b in blocks[1:]:
        for name in ("n_divisions", "division_length_s", "n_patches", "rating_names",
                     "site_names", "mission_start_utc"):
            if getattr(b, name) != getattr(first, name):
                raise ValueError(f"concat_instances: {name} differs between blocks")
    if len(blocks) == 1:
        return first, np.zeros(1, dtype=np.int64)
    offsets = np.cumsum([0] + [b.n_nodes for b in blocks[:-1]]).astype(np.int64)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(b, name) for b in blocks])

    def ptr(name: str, total: str) -> np.ndarray:
        out, base = [np.zeros(1, dtype=np.int64)], 0
        for b in blocks:
            out.append(getattr(b, name)[1:] + base)
            base += int(getattr(b, total).shape[0])
        return np.concatenate(out)

    image_base = np.cumsum([0] + [b.n_images for b in blocks[:-1]])
    view_image = np.concatenate([b.view_image + off for b, off in zip(blocks, image_base,
                                                                     strict=True)])
    view_patch, ratings = cat("view_patch"), cat("view_ratings_deg")
    has_view, has_pair = best_from_views(first.n_patches, view_patch.astype(np.int64), ratings,
                                         first.rel_min_deg, first.rel_max_deg)
    best = first.score_single * has_view + first.score_stereo * has_pair
    # the view geometry (planner.recon) per node and per image, when the blocks carry it; the
    # sites and patches are the blocks' common ones
    geometry: dict[str, Any] = {}
    if all(b.image_foot_ptr.size for b in blocks):
        geometry = {"node_sun_in_site": cat("node_sun_in_site"),
                    "image_foot_ptr": ptr("image_foot_ptr", "image_foot_patch"),
                    "image_foot_patch": cat("image_foot_patch")}
    else:  # not every block has it: the merged instance has none (all of it empty)
        geometry = {"site_camera_m": np.zeros((0, 3)), "patch_centre_m": np.zeros((0, 3)),
                    "patch_normal": np.zeros((0, 3)), "patch_area_m2": np.zeros(0),
                    "node_sun_in_site": np.zeros((0, 3)),
                    "image_foot_ptr": np.zeros(0, dtype=np.int64),
                    "image_foot_patch": np.zeros(0, dtype=np.int64)}
    merged = replace(
        first, node_division=cat("node_division"), node_site=cat("node_site"),
        node_open_s=cat("node_open_s"), node_close_s=cat("node_close_s"),
        node_service_s=cat("node_service_s"),
        node_image_ptr=ptr("node_image_ptr", "image_pan_deg"),
        image_pan_deg=cat("image_pan_deg"), image_tilt_deg=cat("image_tilt_deg"),
        node_view_ptr=ptr("node_view_ptr", "view_patch"), view_patch=view_patch,
        view_ratings_deg=ratings, view_image=view_image, best_score=best,
        input_hash=content_hash(*(b.input_hash for b in blocks)),
        meta={**first.meta, "camera_blocks": len(blocks)}, **geometry)
    return merged, offsets


def team_with_cameras(blocks: Sequence[Instance], rover_block: Sequence[int],
                      limits: Sequence[RoverLimits], keep_out_m: float) -> TeamInstance:
    """A team whose rovers may carry different cameras: ``blocks[g]`` is the pit's instance
    with camera ``g``, rover ``r`` carries camera ``rover_block[r]``."""
    if len(rover_block) != len(limits):
        raise ValueError(f"{len(rover_block)} camera choices for {len(limits)} rovers")
    used = sorted(set(rover_block))
    if len(used) == 1:
        return team_of(blocks[used[0]], limits, keep_out_m)
    merged, offsets = concat_instances([blocks[g] for g in used])
    pos = {g: i for i, g in enumerate(used)}
    rovers, maps = [], []
    for g, lim in zip(rover_block, limits, strict=True):
        rovers.append(rover_instance(blocks[g], lim))
        maps.append(offsets[pos[g]] + np.arange(blocks[g].n_nodes, dtype=np.int64))
    return TeamInstance(merged, tuple(lim.rover_id for lim in limits), tuple(rovers),
                        tuple(maps), float(keep_out_m))
