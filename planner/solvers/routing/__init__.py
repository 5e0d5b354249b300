"""The routing solver: OR-Tools routing plus an iterated local search, for OPTWIND and OPTW.

- :mod:`~planner.solvers.routing.solver`: :class:`RoutingSolver`, the orchestration of the
  stages within one time limit (start routes, OR-Tools rounds, ILS) and the final check.
- :mod:`~planner.solvers.routing.ortools_model`: one re-priced OR-Tools round.
- :mod:`~planner.solvers.routing.ils`: the iterated local search and its moves.
- :mod:`~planner.solvers.routing.values`: the trackers of a route's value (a Protocol).
- :mod:`~planner.solvers.routing.params`: :class:`RoutingParams`.

The time line of every route is :mod:`planner.feasibility`'s.
"""

from planner.solvers.routing.params import RoutingParams
from planner.solvers.routing.solver import RoutingSolver

__all__ = ["RoutingParams", "RoutingSolver"]
