"""Feasibility: the one set of rules every time line obeys, and the engines that apply them.

- :mod:`planner.feasibility.rules`: the tolerance, divisions, the departure rule, the cap
  rule, the start of a route (one of each).
- :mod:`planner.feasibility.reference`: :func:`schedule` (the earliest-start time line of a
  route) and :func:`check_plan` (every violation of a plan, recomputed from its times): the
  judge every plan passes before it leaves a solver.
- :mod:`planner.feasibility.fast`: the vectorised time line and insertion test of the
  routing search, property-tested against :func:`schedule`.
"""

from planner.feasibility.fast import Residual, Tail, Timeline, insertions, residual_of, timeline
from planner.feasibility.reference import (
    check_plan,
    is_feasible,
    route_distance_m,
    schedule,
    schedule_ignoring_data,
    why_infeasible,
)
from planner.feasibility.rules import (
    TOLERANCE,
    Start,
    budget_m,
    departure_bound_s,
    departure_bounds_s,
    departure_rule_binds,
    departure_s,
    departures_s,
    division_of,
    division_start_s,
    start_of,
    within,
)

__all__ = ["TOLERANCE", "Residual", "Start", "Tail", "Timeline", "budget_m", "check_plan",
           "departure_bound_s", "departure_bounds_s", "departure_rule_binds",
           "departure_s", "departures_s", "division_of", "division_start_s", "insertions",
           "is_feasible", "residual_of", "route_distance_m", "schedule", "schedule_ignoring_data",
           "start_of", "timeline", "why_infeasible",
           "within"]
