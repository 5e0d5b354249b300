"""Team greedy: the single-rover greedy rule, the rovers advancing together in time.

The rule (``planner.solvers.greedy`` for one rover), for a team: the rover that is ready
earliest (ties: the lower index) takes its next node by the single-rover rule: among its
reachable nodes (not on its route, not visited before, of its current division or later,
appending keeps its route feasible under its own rules) that the keep-out rule leaves it (no
cell near where a team-mate already is in that division, :mod:`planner.team.keepout`) and that
add value to the *team* (the gain of one team scorer, so a view pairing with a team-mate's view
counts), the one with the largest ``gain / (travel_s + wait_s + service_s)``; ties the earlier
start, then the lower node index. A rover with no such node is done; the search stops when
every rover is done or at the time limit. No randomness.

Advancing the earliest-ready rover keeps the rovers' commitments in time order, as they would
be made during a mission, instead of letting the first rover take the whole pit before the
second one moves.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.feasibility import TOLERANCE, departure_bounds_s, schedule, start_of
from planner.plan import Plan
from planner.solvers.base import ProgressCallback, Reporter
from planner.state import MissionState
from planner.team.instance import TeamInstance, rover_states
from planner.team.keepout import blocked, occupancy
from planner.team.scoring import team_scorer


class _Walker:
    """One rover's greedy walk: where it is, what it drove, what it may still visit."""

    def __init__(self, team: TeamInstance, r: int, state: MissionState | None) -> None:
        inst = team.rovers[r]
        self.r, self.inst, self.state = r, inst, state
        self.start = start_of(inst, state)
        self.allowed = np.ones(inst.n_nodes, dtype=bool)
        self.allowed[list(self.start.visited)] = False
        self.route: list[int] = []
        self.at, self.t_s = self.start.site, self.start.t_s
        occ = occupancy(team, r, [], state)
        self.division = int(occ[0, 0])
        self.total_budget_m = self.start.total_budget_m(inst)
        self.div_budget_m = np.array([self.start.division_budget_m(inst, k)
                                      for k in range(inst.n_divisions)])
        self.node_begin_s = departure_bounds_s(inst, inst.node_division)
        self.driven_m = 0.0
        self.driven_div_m = np.zeros(inst.n_divisions)
        self.done = False

    def candidates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nodes passing the vectorised necessary conditions, their begin time and leg."""
        inst = self.inst
        leg_m = inst.distance_m[self.at, inst.node_site]
        leave_s = np.where(leg_m > TOLERANCE, np.maximum(self.t_s, self.node_begin_s), self.t_s)
        with np.errstate(invalid="ignore"):
            begin_s = np.maximum(leave_s + leg_m / inst.speed_m_per_s, inst.node_open_s)
        ok = (self.allowed & (inst.node_division >= self.division)
              & (begin_s <= inst.node_close_s + TOLERANCE)
              & (self.driven_m + leg_m <= self.total_budget_m + TOLERANCE)
              & (self.driven_div_m[inst.node_division] + leg_m
                 <= self.div_budget_m[inst.node_division] + TOLERANCE))
        return np.flatnonzero(ok), begin_s, leg_m

    def append(self, n: int, begin_s: float, leg_m: float) -> None:
        inst = self.inst
        self.route.append(n)
        self.allowed[n] = False
        self.driven_m += leg_m
        self.driven_div_m[inst.node_division[n]] += leg_m
        self.t_s = float(begin_s + inst.node_service_s[n])
        self.at, self.division = int(inst.node_site[n]), int(inst.node_division[n])


def team_greedy_routes(team: TeamInstance,
                       states: Sequence[MissionState | None] | None = None,
                       reporter: Reporter | None = None) -> list[list[int]]:
    """The team greedy routes (each rover's own node indices); see the module docstring."""
    states = rover_states(team, states)
    scorer = team_scorer(team, (), states)
    walkers = [_Walker(team, r, states[r]) for r in range(team.n_rovers)]
    # cells each rover is kept out of: near where a team-mate is (starts first)
    keep_out = [blocked(team, np.vstack([occupancy(team, q, [], states[q])
                                         for q in range(team.n_rovers) if q != r]))
                if team.n_rovers > 1 else np.zeros((team.instance.n_divisions,
                                                    team.instance.n_sites), dtype=bool)
                for r in range(team.n_rovers)]
    while reporter is None or not reporter.out_of_time:
        live = [w for w in walkers if not w.done]
        if not live:
            break
        w = min(live, key=lambda x: (x.t_s, x.r))
        inst = w.inst
        cand, begin_s, leg_m = w.candidates()
        cand = cand[~keep_out[w.r][inst.node_division[cand], inst.node_site[cand]]]
        gain = scorer.gains(team.node_map[w.r][cand])
        keep = gain > 0
        cand, gain = cand[keep], gain[keep]
        if cand.size == 0:
            w.done = True
            continue
        cost_s = np.maximum(begin_s[cand] + inst.node_service_s[cand] - w.t_s, 1e-9)
        order = np.lexsort((cand, begin_s[cand], -(gain / cost_s)))
        chosen = -1
        for i in order:
            n = int(cand[i])
            if schedule(inst, [*w.route, n], w.state) is not None:
                chosen = n
                break
            w.allowed[n] = False  # infeasible now, so for ever: the route only grows
        if chosen < 0:
            w.done = True
            continue
        d, s = int(inst.node_division[chosen]), int(inst.node_site[chosen])
        w.append(chosen, float(begin_s[chosen]), float(leg_m[chosen]))
        scorer.add(int(team.node_map[w.r][chosen]))
        for q in range(team.n_rovers):
            if q != w.r and team.close_sites is not None:
                keep_out[q][d] |= team.close_sites[s]
        if reporter is not None:
            reporter.report(scorer.total)
    return [w.route for w in walkers]


class TeamGreedySolver:
    """The team greedy rule as a :class:`planner.team.solve.TeamSolver`."""

    name = "greedy"

    def solve(self, team: TeamInstance, *, states: Sequence[MissionState | None] | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Sequence[Plan | Sequence[int]] | None = None) -> tuple[Plan, ...]:
        """The rule's routes; ``seed`` and ``warm_start`` are accepted for the protocol and
        ignored (the rule is deterministic and builds from the states alone)."""
        reporter = Reporter(on_progress, time_limit_s)
        routes = team_greedy_routes(team, states, reporter)
        states = rover_states(team, states)
        plans = []
        for r, route in enumerate(routes):
            plan = schedule(team.rovers[r], route, states[r])
            if plan is None:  # every append was checked by schedule(); this is a bug
                raise RuntimeError("team greedy built an infeasible route")
            plans.append(Plan(visits=plan.visits, solver=self.name,
                              solve_time_s=reporter.elapsed_s))
        reporter.report(max(reporter.best_value, 0.0), "done")
        return tuple(plans)
