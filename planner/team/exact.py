"""The exact team solver: one CP-SAT model of every route together, the oracle of tiny teams.

Each rover's route is the single-rover model's route part (``planner.solvers.exact.add_route``:
circuit, time line, departure rule, caps) on its own instance. A team node is visited when
some rover visits it (``X_n <= sum of the rovers' x``); the objective is the single-rover
objective (``planner.solvers.exact.add_objective``: first views, stereo pairs, the states'
accepted views) over the ``X`` literals in the team's node space, so a pair may combine two
rovers' views. The keep-out rule: for two rovers and two of their nodes in one division at
close sites, at most one is visited; a rover's nodes next to a team-mate's start cell are
left unvisited. Optimality is proven for the conservatively rounded time line, as for one
rover; the plans are re-timed by ``planner.feasibility.schedule`` and checked by the team
checker.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from ortools.sat.python import cp_model

from planner.feasibility import schedule
from planner.plan import Plan
from planner.solvers.base import InvalidPlanError, ProgressCallback, Reporter
from planner.solvers.exact import (
    SCORE_UNITS_PER_POINT,
    ExactParams,
    SolutionReporter,
    add_objective,
    add_route,
)
from planner.state import MissionState
from planner.team.check import check_team
from planner.team.greedy import team_greedy_routes
from planner.team.instance import TeamInstance, rover_states
from planner.team.keepout import occupancy
from planner.team.scoring import score_team, team_state


class TeamExactSolver:
    """CP-SAT over every route of a team; ``info`` of the first plan carries ``optimal``,
    ``upper_bound`` (points) and ``status``."""

    name = "exact"

    def __init__(self, params: ExactParams | None = None) -> None:
        self.params = params or ExactParams()

    def solve(self, team: TeamInstance, *, states: Sequence[MissionState | None] | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Sequence[Plan | Sequence[int]] | None = None) -> tuple[Plan, ...]:
        """The optimum (or the best found in time, never worse than team greedy, its hint);
        ``warm_start`` is accepted for the protocol and ignored."""
        reporter = Reporter(on_progress, time_limit_s)
        states = rover_states(team, states)
        md = cp_model.CpModel()
        routes = [add_route(md, team.rovers[r], states[r], self.params, tag=f"r{r}_")
                  for r in range(team.n_rovers)]
        # team node literals: X_n <= sum of the rovers' visits of n
        visits: dict[int, list] = {}
        for r, rv in enumerate(routes):
            for i, n in enumerate(team.to_team(r, rv.nodes).tolist()):
                visits.setdefault(int(n), []).append(rv.x[i])
        pool = np.array(sorted(visits), dtype=np.int64)
        big_x = []
        for n in pool.tolist():
            lits = visits[n]
            if len(lits) == 1:
                big_x.append(lits[0])
            else:
                v = md.new_bool_var(f"X{n}")
                md.add(v <= sum(lits))
                big_x.append(v)
        self._keep_out(md, team, routes, states)
        terms, constant, _ = add_objective(md, team.instance, team_state(team, states), pool,
                                           big_x, self.params)
        hint = team_greedy_routes(team, states)
        for r, rv in enumerate(routes):
            chosen = set(hint[r])
            index = {int(n): i + 1 for i, n in enumerate(rv.nodes)}
            seq = [0] + [index[n] for n in hint[r] if n in index] + [0]
            used = set(zip(seq[:-1], seq[1:], strict=True))
            for i, n in enumerate(rv.nodes):
                md.add_hint(rv.x[i], int(n) in chosen)
            for key, lit in rv.arcs.items():
                md.add_hint(lit, key in used)
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = max(reporter.remaining_s, 0.01)
        solver.parameters.num_workers = self.params.num_workers
        solver.parameters.random_seed = int(seed)
        status = solver.solve(md, SolutionReporter(reporter, constant))
        if status == cp_model.MODEL_INVALID:
            raise RuntimeError(f"team exact: invalid CP-SAT model: {md.validate()}")
        found = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
        if found:
            out = []
            for rv in routes:
                nxt = {i: j for (i, j), lit in rv.arcs.items() if solver.boolean_value(lit)}
                route, at = [], nxt.get(0, 0)
                while at != 0:
                    route.append(int(rv.nodes[at - 1]))
                    at = nxt[at]
                out.append(route)
            if score_team(team, hint, states).total > score_team(team, out, states).total:
                out = hint  # stopped before matching its hint: keep the better routes
        else:
            out = hint
        bound = None
        if np.isfinite(solver.best_objective_bound):
            slack = sum(max(0.0, true - w / SCORE_UNITS_PER_POINT) for w, true, _ in terms)
            bound = constant + solver.best_objective_bound / SCORE_UNITS_PER_POINT + slack
        optimal = status == cp_model.OPTIMAL
        value = score_team(team, out, states).total
        reporter.report(value, "optimal" if optimal else solver.status_name(status).lower())
        info = {"optimal": optimal, "status": solver.status_name(status),
                "upper_bound": None if bound is None else float(max(bound, value))}
        plans = []
        for r, route in enumerate(out):
            plan = schedule(team.rovers[r], route, states[r])
            if plan is None:  # tick rounding is conservative, so this is a modelling bug
                raise RuntimeError(f"team exact: rover {team.rover_ids[r]!r}'s route {route} "
                                   "is infeasible in real arithmetic")
            plans.append(Plan(visits=plan.visits, solver=self.name,
                              solve_time_s=reporter.elapsed_s, info=info if r == 0 else {}))
        problems = check_team(team, plans, states)
        if problems:
            raise InvalidPlanError("team exact returned invalid plans: " + "; ".join(problems))
        return tuple(plans)

    @staticmethod
    def _keep_out(md: cp_model.CpModel, team: TeamInstance, routes: list,
                  states: list[MissionState | None]) -> None:
        """At most one of two rovers' nodes in one division at close sites; no node next to a
        team-mate's start cell."""
        close = team.close_sites
        if close is None:
            return
        div = [team.rovers[r].node_division[rv.nodes] for r, rv in enumerate(routes)]
        site = [team.rovers[r].node_site[rv.nodes] for r, rv in enumerate(routes)]
        for a in range(team.n_rovers):
            d0, s0 = occupancy(team, a, [], states[a])[0].tolist()
            for b in range(team.n_rovers):
                if b == a:
                    continue
                for j in np.flatnonzero((div[b] == d0) & close[s0, site[b]]).tolist():
                    md.add(routes[b].x[j] == 0)
                if b < a:
                    continue
                for i in range(len(routes[a].x)):
                    hit = np.flatnonzero((div[b] == div[a][i]) & close[site[a][i], site[b]])
                    for j in hit.tolist():
                        md.add(routes[a].x[i] + routes[b].x[j] <= 1)
