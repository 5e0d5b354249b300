"""The solver protocol, the progress event, and the one way plans leave a solver: checked.

A solver is anything with a ``name`` and a ``solve`` method of the signature below (a
Protocol, not a base class). :func:`solve_checked` runs one, re-scores its plan with
:mod:`planner.scoring` and verifies it with :func:`planner.feasibility.check_plan`; a plan that
fails the checker raises and is never returned. On an instance with a data budget the plan is
first fitted to it (:mod:`planner.data_fit`), whichever solver made it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

from planner.data_fit import fit_plan
from planner.feasibility import check_plan
from planner.objective import OPTWIND, Objective
from planner.plan import Plan
from planner.problem import Instance
from planner.state import MissionState


@dataclass(frozen=True)
class Progress:
    """What a solver reports through ``on_progress``: a new best or a phase change."""

    elapsed_s: float  # wall time since the solve began
    best_value: float  # the objective's total (planner.objective) of the best plan so far
    message: str = ""


ProgressCallback = Callable[[Progress], None]


@runtime_checkable
class Solver(Protocol):
    """Plans a route for an instance from a mission state."""

    name: str

    def solve(self, instance: Instance, *, state: MissionState | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Plan | Sequence[int] | None = None,
              objective: Objective | None = None) -> Plan:
        """A feasible plan (possibly empty), within ``time_limit_s`` of wall time.

        ``warm_start`` is a route to start from (a plan, or global node ids in order), such
        as the current plan when re-planning; a solver may drop what no longer fits.
        ``objective`` is what to maximise (:mod:`planner.objective`; None: OPTWIND).
        """
        ...


class InvalidPlanError(RuntimeError):
    """A solver returned a plan that fails the checker: a bug in that solver."""


def check_time_limit(time_limit_s: float) -> None:
    """Raise ``ValueError`` unless ``time_limit_s`` is a positive number of seconds."""
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0 seconds, got {time_limit_s}")


class Reporter:
    """Times a solve and forwards improvements to an optional callback (a no-op if None)."""

    def __init__(self, on_progress: ProgressCallback | None, time_limit_s: float) -> None:
        check_time_limit(time_limit_s)
        self._callback = on_progress
        self._t0 = time.perf_counter()
        self.time_limit_s = time_limit_s
        self.best_value = float("-inf")

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self._t0

    @property
    def out_of_time(self) -> bool:
        return self.elapsed_s >= self.time_limit_s

    @property
    def remaining_s(self) -> float:
        return max(0.0, self.time_limit_s - self.elapsed_s)

    def report(self, value: float, message: str = "") -> None:
        """Record ``value``; emit a Progress if it is a new best or a message is given."""
        improved = value > self.best_value
        self.best_value = max(self.best_value, value)
        if self._callback is not None and (improved or message):
            self._callback(Progress(self.elapsed_s, self.best_value, message))


def solve_checked(solver: Solver | str, instance: Instance, *,
                  state: MissionState | None = None, time_limit_s: float = 10.0, seed: int = 0,
                  on_progress: ProgressCallback | None = None,
                  warm_start: Plan | Sequence[int] | None = None,
                  objective: Objective | None = None) -> tuple[Plan, Any]:
    """Run a solver (an object or a name for :func:`planner.solvers.get_solver`), then re-score
    and check its plan. ``warm_start`` and ``objective`` are passed on to the solver when
    given (a solver without them still runs with the defaults).

    Returns
    -------
    (Plan, Score)
        The plan (``solver`` and ``solve_time_s`` filled in, ``info["score"]`` the summary,
        ``info["objective"]`` its name) and its score by the objective's one judge
        (:func:`planner.scoring.score_plan` for OPTWIND, :func:`planner.recon.score.score_model`
        for the model).

    Raises
    ------
    InvalidPlanError
        The plan breaks a rule; the message lists every violation.
    """
    if isinstance(solver, str):
        from planner.solvers import get_solver

        solver = get_solver(solver)
    t0 = time.perf_counter()
    # warm_start and objective only when given, so a solver without them still runs
    extra: dict[str, Any] = {} if warm_start is None else {"warm_start": warm_start}
    if objective is not None:
        extra["objective"] = objective
    plan = solver.solve(instance, state=state, time_limit_s=time_limit_s, seed=seed,
                        on_progress=on_progress, **extra)
    judge = objective if objective is not None else OPTWIND
    if instance.has_data_budget:  # the searches that plan time and distance only
        plan = fit_plan(instance, plan, state, judge)
    elapsed = time.perf_counter() - t0
    problems = check_plan(instance, plan, state)
    if problems:
        raise InvalidPlanError(f"solver {solver.name!r} returned an invalid plan for "
                               f"{instance.name!r}: " + "; ".join(problems))
    score = judge.score(instance, plan.nodes, state)
    return stamped(plan, solver.name, elapsed, score=score.summary(), objective=judge.name), score


def stamped(plan: Plan, solver_name: str, elapsed_s: float, **info: Any) -> Plan:
    """``plan`` as a checked solve hands it out (one rover's, or each of a team's,
    :func:`planner.team.solve_team_checked`): ``info`` added to the solver's own, and the
    solver's name and the solve's wall time ``elapsed_s`` where the solver left them empty (a
    solver that times itself, or plans under another solver's name, keeps its own)."""
    return replace(plan, solver=plan.solver or solver_name,
                   solve_time_s=plan.solve_time_s or elapsed_s, info={**plan.info, **info})
