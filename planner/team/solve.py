"""Team solvers behind one protocol, and the one way team plans leave a solver: checked.

A team solver has a ``name`` and a ``solve`` method returning one plan per rover (each over
that rover's own instance). :func:`solve_team_checked` runs one, verifies the plans with the
team checker (:func:`planner.team.check.check_team`: every route by its rover's rules, the
keep-out rule) and re-scores them with the one scoring function (:func:`score_team`).
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Protocol, runtime_checkable

from planner.plan import Plan
from planner.scoring import Score
from planner.solvers.base import InvalidPlanError, ProgressCallback, Reporter, stamped
from planner.state import MissionState
from planner.team.check import check_team
from planner.team.instance import TeamInstance, rover_states
from planner.team.mates import mates_of, plan_rover
from planner.team.scoring import rover_alone_scores, score_team


@runtime_checkable
class TeamSolver(Protocol):
    """Plans every rover's route of a team from their mission states."""

    name: str

    def solve(self, team: TeamInstance, *, states: Sequence[MissionState | None] | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Sequence[Plan | Sequence[int]] | None = None) -> tuple[Plan, ...]:
        """One feasible plan per rover (possibly empty), within ``time_limit_s`` of wall time."""
        ...


class SequentialSolver:
    """Each rover in turn plans for itself given the routes of the rovers before it
    (:func:`planner.team.mates.plan_rover`), with a single-rover solver; each gets an equal
    share of the time. What a team gets when every rover plans alone on its team-mates' news.
    """

    def __init__(self, single: str = "routing") -> None:
        self.single = single
        self.name = f"sequential-{single}"

    def solve(self, team: TeamInstance, *, states: Sequence[MissionState | None] | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Sequence[Plan | Sequence[int]] | None = None) -> tuple[Plan, ...]:
        reporter = Reporter(on_progress, time_limit_s)
        states = rover_states(team, states)
        routes: list[Plan | None] = [None] * team.n_rovers
        for r in range(team.n_rovers):
            share = max(reporter.remaining_s / (team.n_rovers - r), 1e-3)
            plan, _ = plan_rover(team, r, self.single, state=states[r],
                                 mates=mates_of(team, r, routes, states), time_limit_s=share,
                                 seed=seed, warm_start=None if warm_start is None
                                 else warm_start[r])
            routes[r] = plan
            reporter.report(score_team(team, [p or [] for p in routes], states).total)
        return tuple(replace(p, solver=self.name) for p in routes if p is not None)


#: name -> (module, class) of the team solvers; ``sequential`` takes a single-rover solver.
_REGISTRY = {
    "greedy": ("planner.team.greedy", "TeamGreedySolver"),
    "routing": ("planner.team.routing", "TeamRoutingSolver"),
    "exact": ("planner.team.exact", "TeamExactSolver"),
}

#: Every team solver name :func:`get_team_solver` accepts.
TEAM_SOLVER_NAMES = (*_REGISTRY, "sequential")


def get_team_solver(name: str, params: object | None = None) -> TeamSolver:
    """A team solver by name (``sequential`` or ``sequential-<single solver>`` plans rover by
    rover); ``ValueError`` names the known ones. ``params`` is a
    ``planner.solvers.SolverParams`` (its ``[routing]`` or ``[exact]`` table is used; team
    greedy has no knobs) or ``None`` for the team solvers' own defaults (team routing gives
    OR-Tools a tenth of the time, ``RoutingParams()`` a fifth)."""
    if name == "sequential" or name.startswith("sequential-"):
        return SequentialSolver(name.partition("-")[2] or "routing")
    try:
        module_name, class_name = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown team solver {name!r}; expected one of "
                         f"{', '.join(TEAM_SOLVER_NAMES)}") from None
    cls = getattr(importlib.import_module(module_name), class_name)
    if params is None:
        return cls()
    return cls(params.of(name)) if name != "greedy" else cls()  # type: ignore[attr-defined]


def solve_team_checked(solver: TeamSolver | str, team: TeamInstance, *,
                       states: Sequence[MissionState | None] | None = None,
                       time_limit_s: float = 10.0, seed: int = 0,
                       on_progress: ProgressCallback | None = None,
                       warm_start: Sequence[Plan | Sequence[int]] | None = None
                       ) -> tuple[tuple[Plan, ...], Score]:
    """Run a team solver, check its plans with the team checker and re-score them.

    Returns
    -------
    (plans, Score)
        One plan per rover (``solver``, ``solve_time_s`` filled in, ``info["score"]`` the
        rover's own route scored alone, ``info["team_score"]`` the team's summary) and the
        team's score.

    Raises
    ------
    InvalidPlanError
        A plan breaks a rule; the message lists every violation.
    """
    if isinstance(solver, str):
        solver = get_team_solver(solver)
    t0 = time.perf_counter()
    extra = {} if warm_start is None else {"warm_start": warm_start}
    plans = solver.solve(team, states=states, time_limit_s=time_limit_s, seed=seed,
                         on_progress=on_progress, **extra)
    elapsed = time.perf_counter() - t0
    problems = check_team(team, plans, states)
    if problems:
        raise InvalidPlanError(f"team solver {solver.name!r} returned invalid plans for "
                               f"{team.instance.name!r}: " + "; ".join(problems))
    score = score_team(team, plans, states)
    alone = rover_alone_scores(team, plans)
    return tuple(stamped(plan, solver.name, elapsed, score=own.summary(),
                         team_score=score.summary())
                 for plan, own in zip(plans, alone, strict=True)), score
