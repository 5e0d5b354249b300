"""The source's *timewindow* baseline (docs/formulation.md, steps 1-6), implemented faithfully,
with one addition to step 2 (a chain by value beside the forward rule, kept when worth more).

1. The divisions are the coarse time split. Each node (site at a division) gets a value: the
   sum over the patches it sees of their potential value (what the patch can still earn:
   achievable minus what the state's views already give), each weighted by one over the total
   time during which that patch is available (qualifying) from any site.
2. Sites are ordered by that value within each division. Division by division, the top site
   is appended to the trajectory when the route stays feasible (windows, distance caps, end
   site), otherwise the next lower-valued one, and so on: one site per division at most.
   Beside that forward rule, :func:`best_chain` finds a chain of one node per division of
   the largest total value that the time line allows, and step 2 keeps whichever of the two
   trajectories the objective values more (the source's on a tie). Where every division's
   top node can be reached from wherever the rover is, the two are the same chain; they
   differ where the limits couple the divisions. Under the departure rule
   (:mod:`planner.feasibility.rules`) they do: a driving leg leaves once its division has
   begun, so a node whose window opens its division (37 % of the nodes on the Martian
   skylight, whose clipped windows sit at division edges, most 66-400 s long) is reachable
   only from a visit at the same site, and the per-division cap (80 m there) stops long
   moves. The forward rule takes the best node of each division in turn without looking
   ahead and strands the rover away from the sites that pay at the next dawn (mars_skylight:
   79.8 % of the achievable value with the forward rule alone, 91.3 % with the chain;
   docs/results/timewindow.md).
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

from planner.feasibility import (
    TOLERANCE,
    Start,
    departure_bounds_s,
    departures_s,
    division_of,
    route_distance_m,
    schedule,
    start_of,
)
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


def best_chain(instance: Instance, values: np.ndarray, start: Start, candidates: np.ndarray,
               reporter: Reporter | None = None) -> list[int]:
    """Step 2's chain by value: of the routes of at most one node per division (from
    ``candidates``, a (N,) mask, with ``values > 0``), one with the largest sum of ``values``,
    the shortest among equals; its nodes in visiting order.

    A longest path over the divisions in order (dynamic programming). Each site keeps the best
    chain so far that ends there (value, distance, when its imaging ends); a node extends the
    best of them that reaches it in time by the departure rule
    (:func:`~planner.feasibility.departures_s`), within its division's distance budget and, by
    that chain's distance, the total one. Where the departure rule binds, a visit's start
    depends on the chain only through the site it comes from (a driving leg cannot leave
    before the division begins, and every earlier division's imaging ends by then), so one
    chain per site is enough and the windows and per-division caps are exact; the total cap
    and the return to an end site are not (each site keeps only its best chain), nor the
    windows where the rule does not bind, which is why the caller replays the chain through
    :func:`~planner.feasibility.schedule`. O(sites x nodes). ``reporter`` out of time: the
    best chain of the divisions done.
    """
    div, site = instance.node_division, instance.node_site
    begin_s = departure_bounds_s(instance, div)
    total_budget_m = start.total_budget_m(instance)
    n_sites = instance.n_sites
    # the best chain ending at each site: its last node (-1: the start itself, -2: none yet)
    at_node = np.full(n_sites, -2)
    at_value = np.full(n_sites, -np.inf)
    at_dist_m = np.full(n_sites, np.inf)
    at_end_s = np.full(n_sites, np.inf)
    at_node[start.site], at_value[start.site] = -1, 0.0
    at_dist_m[start.site], at_end_s[start.site] = 0.0, start.t_s
    prev = np.full(instance.n_nodes, -2)  # the node before each chained node (-1: the start)
    chained = candidates & (values > 0) & (div >= start.division)
    for d in range(start.division, instance.n_divisions):
        if reporter is not None and reporter.out_of_time:
            break
        nodes = np.flatnonzero(chained & (div == d))
        src = np.flatnonzero(at_node > -2)
        if nodes.size == 0 or src.size == 0:
            continue
        leg_m = instance.distance_m[np.ix_(src, site[nodes])]  # (sources, nodes)
        with np.errstate(invalid="ignore"):  # an unreachable site's leg is inf
            arrive_s = (departures_s(at_end_s[src, None], leg_m, begin_s[nodes][None, :])
                        + leg_m / instance.speed_m_per_s)
        start_s = np.maximum(arrive_s, instance.node_open_s[nodes])
        ok = ((start_s <= instance.node_close_s[nodes] + TOLERANCE)
              & (leg_m <= start.division_budget_m(instance, d) + TOLERANCE)
              & (at_dist_m[src, None] + leg_m <= total_budget_m + TOLERANCE))
        value = np.where(ok, at_value[src, None], -np.inf)
        best = value.max(axis=0)
        dist_m = np.where(ok & (value >= best - TOLERANCE), at_dist_m[src, None] + leg_m, np.inf)
        j = np.argmin(dist_m, axis=0)  # the shortest of the best; the lowest site on a tie
        cols = np.arange(nodes.size)
        reached = np.isfinite(best)
        new_value = best + values[nodes]
        new_dist_m = dist_m[j, cols]
        new_end_s = start_s[j, cols] + instance.node_service_s[nodes]
        prev[nodes[reached]] = at_node[src[j[reached]]]  # before this division's updates
        for c in np.flatnonzero(reached):  # one node per site in a division: no clashes
            n, s = int(nodes[c]), int(site[nodes[c]])
            better = new_value[c] > at_value[s] + TOLERANCE
            if better or (new_value[c] >= at_value[s] - TOLERANCE and new_dist_m[c] < at_dist_m[s]):
                at_node[s], at_value[s] = n, new_value[c]
                at_dist_m[s], at_end_s[s] = new_dist_m[c], new_end_s[c]
    ends = np.flatnonzero(at_node > -2)
    top = ends[at_value[ends] >= at_value[ends].max() - TOLERANCE]
    n = int(at_node[top[np.argmin(at_dist_m[top])]])
    chain: list[int] = []
    while n >= 0:
        chain.append(n)
        n = int(prev[n])
    return chain[::-1]


class _Search:
    """The trajectory under construction: the route, its scorer, feasibility by schedule()."""

    def __init__(self, instance: Instance, state: MissionState | None, reporter: Reporter,
                 objective: Objective = OPTWIND):
        self.inst, self.state, self.reporter = instance, state, reporter
        self.route: list[int] = []
        self.scorer = objective.scorer(instance, state)
        self.start = start = start_of(instance, state)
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
        """The forward rule's trajectory or :func:`best_chain`'s, whichever the objective
        values more (the forward rule's on a tie). By the objective, not by the sum of
        ``values``: that sum counts a patch again at every node that sees it, and where the
        total distance binds the chain can buy such repeats with the whole budget (the scale
        ladder's r2_10m: more by ``values`` than the forward trajectory, 283 against 345 by
        the objective)."""
        route = self.forward_trajectory(values)
        chain = self.appended(best_chain(self.inst, values, self.start, self.available,
                                         self.reporter))
        if self.worth(chain) > self.worth(route) + TOLERANCE:
            route = chain
        self.route = route
        self.scorer.add_many(route)
        if route:
            self.reporter.report(self.scorer.total)

    def worth(self, route: list[int]) -> float:
        """The objective's total with ``route`` added to what the search holds now."""
        scorer = self.scorer.copy()
        scorer.add_many(route)
        return float(scorer.total)

    def forward_trajectory(self, values: np.ndarray) -> list[int]:
        """The source's rule: division by division, the top node that keeps the route
        feasible when appended."""
        div = self.inst.node_division
        route: list[int] = []
        for d in range(self.first_division, self.inst.n_divisions):
            nodes = np.flatnonzero((div == d) & self.available & (values > 0))
            for n in nodes[np.lexsort((nodes, -values[nodes]))]:
                if self.reporter.out_of_time:
                    return route
                if self.feasible([*route, int(n)]):
                    route.append(int(n))
                    break
        return route

    def appended(self, nodes: list[int]) -> list[int]:
        """``nodes`` appended in order, each kept when the route stays feasible (the chain's
        total cap and end site are checked here, by the one time line)."""
        route: list[int] = []
        for n in nodes:
            if self.feasible([*route, n]):
                route.append(n)
        return route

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
