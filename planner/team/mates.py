"""One rover's view of its team-mates, and planning one rover's route given their commitments.

Each rover plans for itself (onboard, or the ground for it) given what its team-mates have
committed: the views they have accepted, the views their committed routes will take, and where
their routes put them (for the keep-out rule). That is a single-rover problem on the rover's own
instance with a mission state that holds

- the rover's own accepted views and visited nodes (its own state), plus
- the team-mates' views as if accepted (``MissionState.views_*``): the scorer then counts a
  pair of one own view and one team-mate's view, and gives nothing for a patch they already
  covered, so every single-rover solver plans the rover's *marginal* value to the team;
- the nodes the keep-out rule denies it, as visited (``MissionState.visited_nodes``): no solver
  visits them and the checker refuses a plan that does.

:func:`plan_rover` runs any single-rover solver on that state, checked and re-scored as ever.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planner.plan import Plan
from planner.scoring import Score
from planner.state import MissionState
from planner.team.instance import TeamInstance, rover_states
from planner.team.keepout import Occupancy, forbidden_nodes, occupancy


@dataclass(frozen=True, eq=False)
class Mates:
    """What one rover knows of its team-mates' commitments.

    Attributes
    ----------
    views_patch : (W,) int
        Patch of each view the team-mates took or will take.
    views_ratings_deg : (W, Z) int
        Its ratings, in the team instance's ``rating_names`` order.
    occupied : (M, 2) int
        (division, site) cells the team-mates are in (``planner.team.keepout.occupancy``).
    """

    views_patch: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    views_ratings_deg: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int32))
    occupied: Occupancy = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))

    def __post_init__(self) -> None:
        if self.views_patch.shape[0] != self.views_ratings_deg.shape[0]:
            raise ValueError("Mates.views_patch and views_ratings_deg differ in length")
        if self.occupied.ndim != 2 or self.occupied.shape[1] != 2:
            raise ValueError(f"Mates.occupied must be (M, 2) (division, site) rows, got shape "
                             f"{self.occupied.shape}")


def _rows(ratings: np.ndarray, n: int, z: int) -> np.ndarray:
    """``ratings`` as (n, z) int32 (an empty state's ratings may come as (0, 0))."""
    return np.asarray(ratings, dtype=np.int32).reshape(n, z)


def route_views(team: TeamInstance, rover: int, nodes: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The views rover ``rover``'s route would take: patch (W,), ratings (W, Z)."""
    inst = team.rovers[rover]
    idx = [np.arange(inst.node_view_ptr[n], inst.node_view_ptr[n + 1]) for n in nodes]
    v = np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64)
    return (inst.view_patch[v].astype(np.int64),
            inst.view_ratings_deg[v].astype(np.int32).reshape(v.size, inst.n_ratings))


def mates_of(team: TeamInstance, rover: int, routes: Sequence[Sequence[int] | Plan | None],
             states: Sequence[MissionState | None] | None = None) -> Mates:
    """Rover ``rover``'s team-mates' commitments from their routes and states.

    ``routes[q]`` is team-mate ``q``'s committed route (its own node indices, a plan, or
    ``None``: nothing committed); ``states[q]`` its state, whose accepted views count and whose
    position holds its cell. Rover ``rover``'s own entries are ignored.
    """
    z = team.instance.n_ratings
    states = rover_states(team, states)
    patch, ratings, occ = [], [], []
    for q in range(team.n_rovers):
        if q == rover:
            continue
        route = routes[q]
        nodes = [] if route is None else (route.nodes if isinstance(route, Plan)
                                          else [int(n) for n in route])
        p, r = route_views(team, q, nodes)
        patch.append(p)
        ratings.append(r)
        s = states[q]
        if s is not None and s.views_patch.size:
            patch.append(np.asarray(s.views_patch, dtype=np.int64))
            ratings.append(_rows(s.views_ratings_deg, s.views_patch.size, z))
        occ.append(occupancy(team, q, nodes, s))
    return Mates(
        views_patch=np.concatenate(patch) if patch else np.zeros(0, dtype=np.int64),
        views_ratings_deg=np.vstack(ratings) if ratings else np.zeros((0, z), dtype=np.int32),
        occupied=np.vstack(occ) if occ else np.zeros((0, 2), dtype=np.int64))


def state_with_mates(team: TeamInstance, rover: int, state: MissionState | None,
                     mates: Mates) -> MissionState:
    """Rover ``rover``'s planning state: its own ``state`` (or its start) with the team-mates'
    views counted as accepted and the keep-out cells' nodes marked visited."""
    inst = team.rovers[rover]
    own = state if state is not None else MissionState(
        site=inst.start_site, views_ratings_deg=np.zeros((0, inst.n_ratings), dtype=np.int32))
    z = inst.n_ratings
    views_patch = np.concatenate([np.asarray(own.views_patch, dtype=np.int64),
                                  np.asarray(mates.views_patch, dtype=np.int64)])
    views_ratings = np.vstack([_rows(own.views_ratings_deg, own.views_patch.size, z),
                               _rows(mates.views_ratings_deg, mates.views_patch.size, z)])
    denied = forbidden_nodes(team, rover, mates.occupied)
    return replace(own, views_patch=views_patch, views_ratings_deg=views_ratings,
                   visited_nodes=frozenset(own.visited_nodes) | frozenset(denied.tolist()))


def plan_rover(team: TeamInstance, rover: int, solver: object, *,
               state: MissionState | None = None, mates: Mates | None = None,
               time_limit_s: float = 10.0, seed: int = 0,
               warm_start: Plan | Sequence[int] | None = None) -> tuple[Plan, Score]:
    """Rover ``rover``'s plan given its team-mates' commitments, by any single-rover solver
    (an object or a name), checked and scored by :func:`planner.solvers.solve_checked` on the
    rover's own instance. The score is the rover's value *with* the team-mates' views counted.
    """
    from planner.solvers import solve_checked

    full = state_with_mates(team, rover, state, mates or Mates(
        views_ratings_deg=np.zeros((0, team.instance.n_ratings), dtype=np.int32)))
    if warm_start is not None:  # a warm start may hold a node the keep-out now denies
        nodes = warm_start.nodes if isinstance(warm_start, Plan) else list(warm_start)
        warm_start = [n for n in nodes if n not in full.visited_nodes]
    return solve_checked(solver, team.rovers[rover], state=full, time_limit_s=time_limit_s,  # type: ignore[arg-type]
                         seed=seed, warm_start=warm_start)
