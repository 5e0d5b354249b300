"""Team scoring through the one judge: the routes' union in the team's node space.

The OPTWIND score is a set function of the views a mission collects (``planner.scoring``), so
a team's score is :func:`planner.scoring.score_route` of every rover's nodes, mapped into the
team's node space (``TeamInstance.node_map``), with every rover's accepted views counted. A
patch's first view and its stereo partner may therefore come from different rovers, and one
rover with the others' routes empty scores exactly as it does alone.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.plan import Plan
from planner.scoring import RouteScorer, Score, score_route
from planner.state import MissionState
from planner.team.instance import TeamInstance


def _nodes(route: Plan | Sequence[int]) -> list[int]:
    return route.nodes if isinstance(route, Plan) else [int(n) for n in route]


def team_nodes(team: TeamInstance, routes: Sequence[Plan | Sequence[int]]) -> np.ndarray:
    """Every rover's route nodes as team node indices, (sum of lengths,) int."""
    if len(routes) != team.n_rovers:
        raise ValueError(f"{len(routes)} routes for a team of {team.n_rovers} rovers")
    parts = [team.to_team(r, _nodes(route)) for r, route in enumerate(routes)]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def team_state(team: TeamInstance,
               states: Sequence[MissionState | None] | None) -> MissionState | None:
    """One state in the team's node space holding every rover's accepted views and visited
    nodes (what scoring reads of a state); ``None`` when no rover has a state."""
    if states is None or all(s is None for s in states):
        return None
    if len(states) != team.n_rovers:
        raise ValueError(f"{len(states)} mission states for a team of {team.n_rovers} rovers")
    z = team.instance.n_ratings
    patch = [np.asarray(s.views_patch, dtype=np.int64) for s in states if s is not None]
    ratings = [np.asarray(s.views_ratings_deg, dtype=np.int32).reshape(s.views_patch.size, z)
               for s in states if s is not None]
    visited: set[int] = set()
    for r, s in enumerate(states):
        if s is not None and s.visited_nodes:
            visited.update(team.to_team(r, sorted(s.visited_nodes)).tolist())
    return MissionState(views_patch=np.concatenate(patch), views_ratings_deg=np.vstack(ratings),
                        visited_nodes=frozenset(visited))


def score_team(team: TeamInstance, routes: Sequence[Plan | Sequence[int]],
               states: Sequence[MissionState | None] | None = None) -> Score:
    """The team's :class:`~planner.scoring.Score`: :func:`~planner.scoring.score_route` of the
    union of the routes (plans or rover node lists) in the team's node space."""
    return score_route(team.instance, team_nodes(team, routes).tolist(), team_state(team, states))


def rover_alone_scores(team: TeamInstance, routes: Sequence[Plan | Sequence[int]]) -> list[Score]:
    """What each rover's route would score on its own (its share of the team, counted alone)."""
    return [score_route(team.instance, team.to_team(r, _nodes(route)).tolist())
            for r, route in enumerate(routes)]


def team_scorer(team: TeamInstance, routes: Sequence[Plan | Sequence[int]] = (),
                states: Sequence[MissionState | None] | None = None) -> RouteScorer:
    """An incremental scorer of the team's node space with ``routes`` counted (for searches)."""
    scorer = RouteScorer(team.instance, team_state(team, states))
    if routes:
        scorer.add_many(team_nodes(team, routes))
    return scorer
