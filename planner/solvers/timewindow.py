"""The source's *timewindow* baseline (docs/formulation.md, steps 1-6), implemented faithfully.

1. The divisions are the coarse time split. Each node (site at a division) gets a value: the
   sum over the patches it sees of their potential value (what the patch can still earn:
   achievable minus what the state's views already give), each weighted by one over the total
   time during which that patch is available (qualifying) from any site.
2. Sites are ordered by that value within each division. Division by division, the top site
   is appended to the trajectory when the route stays feasible (windows, distance caps, end
   site), otherwise the next lower-valued one, and so on: one site per division at most.
3. Insertion by set difference: within each division, candidate sites are tried in order of
   how many of their available patches the trajectory does not see yet (larger first); each is
   inserted at its cheapest feasible position when it adds value.
4. Local search shortens the distance without changing the node set: relocate one node and
   reverse a segment (2-opt) inside a division's block of the route (nodes of one division are
   contiguous, since time orders them), keeping feasibility; first improvement, repeated.
5. Patches lacking the desired views (scoring less than achievable) are found; sites are tried
   in order of how many of those patches they would improve (more first), inserted at the
   cheapest feasible position when they add value.
6. Steps 3-5 repeat until the value changes by less than ``value_threshold`` or after
   ``max_rounds`` rounds (or at the time limit).

Deterministic: ties are broken by node index; ``seed`` is accepted for the protocol and ignored.
A run cut short by ``time_limit_s`` stops wherever the clock caught it, so only runs that end
on their own (the usual case: steps 3-5 converge in a few rounds) repeat exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.feasibility import TOLERANCE, division_of, route_distance_m, schedule, start_of
from planner.objective import OPTWIND, Objective
from planner.plan import Plan
from planner.problem import Instance
from planner.solvers.base import ProgressCallback, Reporter
from planner.state import MissionState


@dataclass(frozen=True)
class TimewindowParams:
    """Stopping rule of step 6."""

    value_threshold: float = 1e-9  # stop when a round improves the value by less than this
    max_rounds: int = 20

    def __post_init__(self) -> None:
        if not self.value_threshold >= 0:
            raise ValueError(f"value_threshold must be >= 0, got {self.value_threshold}")
        if self.max_rounds < 1:
            raise ValueError(f"max_rounds must be >= 1, got {self.max_rounds}")


def node_values(instance: Instance, state: MissionState | None = None,
                objective: Objective = OPTWIND) -> np.ndarray:
    """Step 1: each node's value, (N,): sum over its distinct patches of potential / availability.

    The availability of patch ``k`` is ``division_length_s`` times the number of divisions in
    which some node has a (qualifying) view of ``k``, in seconds. The potential is what the
    objective can still give the patch: its achievable value less what the state holds.
    """
    view_node = np.repeat(np.arange(instance.n_nodes), np.diff(instance.node_view_ptr))
    pairs = np.unique(np.column_stack([view_node, instance.view_patch]), axis=0)  # (node, patch)
    div_patch = np.unique(np.column_stack([instance.node_division[pairs[:, 0]], pairs[:, 1]]),
                          axis=0)
    avail_s = np.bincount(div_patch[:, 1], minlength=instance.n_patches) * instance.division_length_s
    already = objective.scorer(instance, state).score().per_patch
    potential = np.maximum(objective.achievable(instance, state) - already, 0.0)
    weight = np.divide(potential, avail_s, out=np.zeros_like(potential), where=avail_s > 0)
    return np.bincount(pairs[:, 0], weights=weight[pairs[:, 1]], minlength=instance.n_nodes)


class _Search:
    """The trajectory under construction: the route, its scorer, feasibility by schedule()."""

    def __init__(self, instance: Instance, state: MissionState | None, reporter: Reporter,
                 objective: Objective = OPTWIND):
        self.inst, self.state, self.reporter = instance, state, reporter
        self.route: list[int] = []
        self.scorer = objective.scorer(instance, state)
        start = start_of(instance, state)
        self.first_division = division_of(instance, start.t_s)
        self.available = np.ones(instance.n_nodes, dtype=bool)
        self.available[list(start.visited)] = False
        self.available &= instance.node_division >= self.first_division
        self.patches_of = [np.unique(instance.view_patch[instance.views_of(n)])
                           for n in range(instance.n_nodes)]

    def feasible(self, route: list[int]) -> bool:
        return schedule(self.inst, route, self.state) is not None

    def distance(self, route: list[int]) -> float:
        return route_distance_m(self.inst, route, self.state)

    def positions(self, node: int) -> range:
        """Insertion positions that keep divisions in order (a node's division block)."""
        div = self.inst.node_division
        d = div[node]
        lo = sum(1 for n in self.route if div[n] < d)
        hi = sum(1 for n in self.route if div[n] <= d)
        return range(lo, hi + 1)

    def insert_cheapest(self, node: int) -> bool:
        """Insert ``node`` at its feasible position of least added distance, if it adds value."""
        if not self.available[node] or node in self.scorer or self.scorer.gain(node) <= 0:
            return False
        best, best_d = None, np.inf
        for i in self.positions(node):
            trial = self.route[:i] + [node] + self.route[i:]
            if self.feasible(trial):
                d = self.distance(trial)
                if d < best_d - TOLERANCE:
                    best, best_d = trial, d
        if best is None:
            return False
        self.route = best
        self.scorer.add(node)
        self.reporter.report(self.scorer.total)
        return True

    # ----- step 2 --------------------------------------------------------------------
    def initial_trajectory(self, values: np.ndarray) -> None:
        div = self.inst.node_division
        for d in range(self.first_division, self.inst.n_divisions):
            nodes = np.flatnonzero((div == d) & self.available & (values > 0))
            for n in nodes[np.lexsort((nodes, -values[nodes]))]:
                if self.reporter.out_of_time:
                    return
                if self.feasible([*self.route, int(n)]):
                    self.route.append(int(n))
                    self.scorer.add(int(n))
                    self.reporter.report(self.scorer.total)
                    break

    # ----- step 3 --------------------------------------------------------------------
    def insert_by_set_difference(self) -> None:
        div = self.inst.node_division
        for d in range(self.first_division, self.inst.n_divisions):
            seen = (np.unique(np.concatenate([self.patches_of[n] for n in self.route]))
                    if self.route else np.zeros(0, dtype=np.int64))
            nodes = [int(n) for n in np.flatnonzero((div == d) & self.available)
                     if int(n) not in self.scorer]
            diff = [np.setdiff1d(self.patches_of[n], seen).size for n in nodes]
            for _, n in sorted(zip(diff, nodes, strict=True), key=lambda p: (-p[0], p[1])):
                if self.reporter.out_of_time:
                    return
                self.insert_cheapest(n)

    # ----- step 4 --------------------------------------------------------------------
    def shorten(self) -> None:
        div = self.inst.node_division
        best_d = self.distance(self.route)
        improved = True
        while improved and not self.reporter.out_of_time:
            improved = False
            n = len(self.route)
            for i in range(n):
                if self.reporter.out_of_time:
                    return
                for j in range(n):
                    if i == j or div[self.route[i]] != div[self.route[min(j, n - 1)]]:
                        continue
                    # relocate route[i] to position j
                    trial = self.route[:i] + self.route[i + 1:]
                    trial.insert(j, self.route[i])
                    if self._accept(trial, best_d):
                        best_d, improved = self.distance(self.route), True
                        break
                    # 2-opt: reverse route[i..j]
                    if i < j:
                        trial = self.route[:i] + self.route[i:j + 1][::-1] + self.route[j + 1:]
                        if self._accept(trial, best_d):
                            best_d, improved = self.distance(self.route), True
                            break
                if improved:
                    break

    def _accept(self, trial: list[int], best_d: float) -> bool:
        if trial != self.route and self.distance(trial) < best_d - TOLERANCE and self.feasible(trial):
            self.route = trial
            return True
        return False

    # ----- step 5 --------------------------------------------------------------------
    def insert_for_lacking(self) -> None:
        nodes = [int(n) for n in np.flatnonzero(self.available) if int(n) not in self.scorer]
        counts = [self.scorer.improved_patches(n).size for n in nodes]
        for c, n in sorted(zip(counts, nodes, strict=True), key=lambda p: (-p[0], p[1])):
            if c == 0 or self.reporter.out_of_time:
                return
            self.insert_cheapest(n)


def timewindow_route(instance: Instance, state: MissionState | None = None,
                     reporter: Reporter | None = None,
                     params: TimewindowParams | None = None,
                     objective: Objective = OPTWIND) -> tuple[list[int], int]:
    """The timewindow route and the number of rounds of steps 3-5 it ran."""
    params = params or TimewindowParams()
    reporter = reporter or Reporter(None, float("inf"))
    search = _Search(instance, state, reporter, objective)
    search.initial_trajectory(node_values(instance, state, objective))  # steps 1-2
    rounds = 0
    while rounds < params.max_rounds and not reporter.out_of_time:  # step 6
        before = search.scorer.total
        search.insert_by_set_difference()  # step 3
        search.shorten()  # step 4
        search.insert_for_lacking()  # step 5
        rounds += 1
        if search.scorer.total - before < params.value_threshold:
            break
    search.shorten()  # leave the final route as short as step 4 makes it
    return search.route, rounds


class TimewindowSolver:
    """The timewindow baseline as a :class:`planner.solvers.Solver`."""

    name = "timewindow"

    def __init__(self, params: TimewindowParams | None = None) -> None:
        self.params = params or TimewindowParams()

    def solve(self, instance: Instance, *, state: MissionState | None = None,
              time_limit_s: float = 10.0, seed: int = 0,
              on_progress: ProgressCallback | None = None,
              warm_start: Plan | Sequence[int] | None = None,
              objective: Objective | None = None) -> Plan:
        """The rule's route; ``warm_start`` is accepted for the protocol and ignored (the
        rule constructs its route from the state alone)."""
        reporter = Reporter(on_progress, time_limit_s)
        route, rounds = timewindow_route(instance, state, reporter, self.params,
                                         objective or OPTWIND)
        plan = schedule(instance, route, state)
        if plan is None:  # every change was checked by schedule(); this is a bug
            raise RuntimeError("timewindow built an infeasible route")
        reporter.report(max(reporter.best_value, 0.0), "done")
        return Plan(visits=plan.visits, solver=self.name, solve_time_s=reporter.elapsed_s,
                    info={"rounds": rounds})


def solve(instance: Instance, **kw) -> Plan:
    """``TimewindowSolver().solve(instance, **kw)``."""
    return TimewindowSolver().solve(instance, **kw)
