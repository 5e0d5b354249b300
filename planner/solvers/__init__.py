"""Solvers behind one protocol (:class:`Solver`): ``get_solver(name)`` imports lazily, so that
importing the package does not load OR-Tools."""

from __future__ import annotations

import importlib

from planner.solvers.base import InvalidPlanError, Progress, ProgressCallback, Solver, solve_checked
from planner.solvers.params import SolverParams

#: name -> (module, class); each class has ``name`` and ``solve`` and takes its parameter
#: dataclass (or nothing, for the defaults).
_REGISTRY = {
    "greedy": ("planner.solvers.greedy", "GreedySolver"),
    "timewindow": ("planner.solvers.timewindow", "TimewindowSolver"),
    "routing": ("planner.solvers.routing", "RoutingSolver"),
    "exact": ("planner.solvers.exact", "ExactSolver"),
}

#: Every solver name ``get_solver`` accepts, fastest first.
SOLVER_NAMES = tuple(_REGISTRY)


def get_solver(name: str, params: SolverParams | None = None) -> Solver:
    """A new solver instance by name, with its table of ``params`` (defaults without);
    ``ValueError`` names the known ones."""
    try:
        module_name, class_name = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown solver {name!r}; expected one of "
                         f"{', '.join(SOLVER_NAMES)}") from None
    module = importlib.import_module(module_name)
    cls = getattr(module, class_name)
    return cls() if params is None else cls(params.of(name))


__all__ = ["SOLVER_NAMES", "InvalidPlanError", "Progress", "ProgressCallback", "Solver",
           "SolverParams", "get_solver", "solve_checked"]
