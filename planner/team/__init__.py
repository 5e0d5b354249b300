"""A team of rovers: one node space, one score, every route under its own rover's rules.

- :mod:`planner.team.instance`: :class:`TeamInstance` (the team's node space, each rover's own
  instance and node map, the keep-out distance) and how to build one.
- :mod:`planner.team.scoring`: the team's score by the one scoring function.
- :mod:`planner.team.keepout`: the keep-out rule.
- :mod:`planner.team.check`: the team checker (every route by the one feasibility engine, then
  the keep-out rule).
- :mod:`planner.team.mates`: one rover's plan given its team-mates' commitments.
- :mod:`planner.team.solve`: the team solver protocol, the registry, ``solve_team_checked``.
- :mod:`planner.team.greedy`, :mod:`planner.team.routing`, :mod:`planner.team.exact`: the
  team solvers (routing and exact import OR-Tools, so they load lazily).
- :mod:`planner.team.toptw` (with :mod:`planner.team.toptw_kernel`): team routing's ILS of a
  plain TOPTW, compiled by numba; :mod:`planner.team.route_pool`: the routes it has seen and
  the best team of them (set packing).
"""

from planner.team.check import check_team
from planner.team.instance import (
    RoverLimits,
    TeamInstance,
    concat_instances,
    limits_of,
    rover_instance,
    team_of,
    team_with_cameras,
)
from planner.team.keepout import conflicts, forbidden_nodes, occupancy
from planner.team.mates import Mates, mates_of, plan_rover, route_views, state_with_mates
from planner.team.scoring import (
    rover_alone_scores,
    score_team,
    team_nodes,
    team_scorer,
    team_state,
)
from planner.team.solve import (
    TEAM_SOLVER_NAMES,
    SequentialSolver,
    TeamSolver,
    get_team_solver,
    solve_team_checked,
)

__all__ = ["TEAM_SOLVER_NAMES", "Mates", "RoverLimits", "SequentialSolver", "TeamInstance",
           "TeamSolver", "check_team", "concat_instances", "conflicts", "forbidden_nodes",
           "get_team_solver", "limits_of", "mates_of", "occupancy", "plan_rover",
           "rover_alone_scores", "rover_instance", "route_views", "score_team",
           "solve_team_checked", "state_with_mates", "team_nodes", "team_of", "team_scorer",
           "team_state", "team_with_cameras"]
