"""Exhaustive search over routes for any monotone objective: the exact solver's second mode.

CP-SAT (:mod:`planner.solvers.exact`) models the OPTWIND objective linearly; the model
objective (:mod:`planner.recon`: connected components, a nonlinear probability per patch)
has no such model. On small instances the optimum of any objective of
:mod:`planner.objective` is found instead by depth-first search over feasible routes:

- a route grows by appending a node its time line accepts (:class:`planner.feasibility.Tail`:
  the windows, the caps and the departure rule; a route is recorded only when
  :func:`planner.feasibility.schedule` accepts it too, which adds the return to an end site);
- two partial routes with the same visited set ending at the same site, the second neither
  earlier nor shorter, reach nothing the first cannot: the second is pruned;
- the objective's value before any image cost is monotone, so the value of a route with every
  node whose window is still open added, its added images free, bounds every extension: a
  branch whose bound does not beat the best route is pruned. (Not only the nodes the route can
  take next: a node out of a distance cap's reach from here can be in reach from a site on the
  way.)

The search proves optimality when it ends within the time limit (``optimal`` in the plan's
info); a size guard refuses instances with more candidate nodes than
``ExactParams.max_enumerated_nodes``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from planner.feasibility import TOLERANCE, Tail, schedule, start_of
from planner.objective import Objective
from planner.problem import Instance
from planner.solvers.base import Reporter
from planner.state import MissionState


@dataclass
class _Search:
    instance: Instance
    state: MissionState | None
    objective: Objective
    reporter: Reporter
    cand: list[int]
    best: list[int] = field(default_factory=list)
    best_value: float = 0.0
    seen: dict = field(default_factory=dict)
    complete: bool = True
    visited_routes: int = 0


def enumerate_best(instance: Instance, state: MissionState | None, objective: Objective,
                   reporter: Reporter, max_nodes: int, hint: list[int] | None = None
                   ) -> tuple[list[int], bool, int]:
    """The best route by ``objective`` (see the module docstring).

    Returns (route, proven optimal, routes visited). ``hint`` (a feasible route) starts the
    incumbent. Raises ``ValueError`` when more than ``max_nodes`` nodes are candidates.
    """
    start = start_of(instance, state)
    cand = _still_open(instance, (n for n in range(instance.n_nodes) if n not in start.visited),
                       Tail.begin(instance, state).ready_s)
    if len(cand) > max_nodes:
        raise ValueError(f"instance too large for the exact solver under the "
                         f"{objective.name} objective: {len(cand)} candidate nodes (limit "
                         f"{max_nodes}); use the 'routing' solver for instances of this size")
    s = _Search(instance, state, objective, reporter, cand)
    if hint and schedule(instance, hint, state) is not None:
        s.best = list(hint)
        s.best_value = float(objective.score(instance, hint, state).total)
    scorer = objective.scorer(instance, state)
    _dfs(s, [], Tail.begin(instance, state), scorer)
    return s.best, s.complete, s.visited_routes


def _still_open(instance: Instance, nodes: Iterable[int], ready_s: float) -> list[int]:
    """The ``nodes`` a route ready at ``ready_s`` could still visit: those whose window has not
    closed. Not only those it can take next: a node out of a distance cap's reach from here
    can be in reach from a site on the way, so the candidates and every bound take them all."""
    return [n for n in nodes if instance.node_close_s[n] + TOLERANCE >= ready_s]


def _dfs(s: _Search, route: list[int], tail: Tail, scorer) -> None:
    if s.reporter.out_of_time:
        s.complete = False
        return
    s.visited_routes += 1
    value = float(scorer.total)
    if value > s.best_value + 1e-9 and schedule(s.instance, route, s.state) is not None:
        s.best, s.best_value = list(route), value
        s.reporter.report(value)
    nexts = [(n, t) for n in s.cand if n not in scorer
             for t in (tail.append(s.instance, n),) if t is not None]
    if not nexts:
        return
    bound = scorer.copy()
    bound.add_many(_still_open(s.instance, (n for n in s.cand if n not in scorer), tail.ready_s))
    # images cost value (the model objective): the extension's own images are not charged
    top = float(getattr(bound, "gross_total", bound.total)) - (
        float(getattr(scorer, "gross_total", scorer.total)) - float(scorer.total))
    if top <= s.best_value + 1e-9:
        return
    for n, t in nexts:
        key = (frozenset(route) | {n}, t.site)
        front = s.seen.setdefault(key, [])
        per = dict(t.driven_div)
        if any(r <= t.ready_s + 1e-9 and d <= t.driven_m + 1e-9
               and all(v <= per.get(k, 0.0) + 1e-9 for k, v in pd.items())
               for r, d, pd in front):
            continue
        front.append((t.ready_s, t.driven_m, per))
        scorer.add(n)
        route.append(n)
        _dfs(s, route, t, scorer)
        route.pop()
        scorer.remove(n)
        if not s.complete:
            return
