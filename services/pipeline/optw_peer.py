"""PyVRP 0.14 as a peer solver on OPTW and TOPTW instances (prize-collecting VRPTW).

The OPTW instance (as read by ``planner.optw``) becomes a PyVRP model: the depot at site 0
with window ``[0, Tmax]``, one optional client per node with its service time, window and a
prize, and one vehicle (or ``vehicles`` of them, for the team OPTW) that must be back by
``Tmax``. Distances and durations are the
benchmark's truncated distances in integer ticks (``planner.scaling``: exact). PyVRP minimises
distance minus prizes, so each prize is the score times ``Tmax + 1`` ticks, more than any
route's length (travel time equals distance and the route ends by ``Tmax``): a unit of score always outweighs distance, which is only a tie-break.

PyVRP's answer is not trusted: the route is re-timed by ``planner.feasibility.schedule`` and
re-scored by ``planner.scoring.score_route`` (:func:`solve_pyvrp` returns ``None`` for the
plan when our evaluator rejects it).

PyVRP is a dev extra (``pip install -e '.[dev]'``), imported only when a model is built:
:func:`require_pyvrp` raises :class:`~services.pipeline.errors.UserError` with the install line when it
is absent, so ``skylight bench optw`` says so in one line (or runs with ``--no-pyvrp``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner.feasibility import schedule
from planner.plan import Plan
from planner.problem import Instance
from planner.scaling import scale_for
from planner.scoring import score_route
from services.pipeline.errors import UserError

#: What to install for the peer column (the dev extra pins the same minor version).
PYVRP_REQUIREMENT = "pyvrp==0.14.*"


@dataclass(frozen=True)
class PyVRPResult:
    """PyVRP's route re-checked by our evaluator."""

    nodes: list[int]  # every route's nodes, one route after the other
    plan: Plan | None  # None: our schedule rejects PyVRP's route (the first, one vehicle)
    score: float  # our score of the route (0 when rejected)
    pyvrp_feasible: bool
    solve_time_s: float
    routes: tuple[tuple[int, ...], ...] = ()  # the nodes of each vehicle's route
    plans: tuple[Plan, ...] | None = None  # each route timed by our schedule (None: rejected)


def require_pyvrp() -> None:
    """Check that PyVRP can be imported.

    Raises
    ------
    UserError
        Naming the package to install and ``--no-pyvrp``, when PyVRP is not installed.
    """
    try:
        import pyvrp  # noqa: F401
    except ImportError:
        raise UserError(f"PyVRP is not installed (pip install '{PYVRP_REQUIREMENT}', or the dev "
                        "extra: pip install -e '.[dev]'); use --no-pyvrp to skip the peer "
                        "column") from None


def build_model(instance: Instance, vehicles: int = 1):
    """The PyVRP ``Model`` of an OPTW ``instance`` (end site = start site, speed 1) with
    ``vehicles`` identical vehicles."""
    require_pyvrp()
    from pyvrp import Model

    if instance.end_site != instance.start_site or instance.n_divisions != 1:
        raise ValueError(f"{instance.name}: the PyVRP peer takes OPTW instances only "
                         "(one division, return to the start site)")
    if np.any(instance.score_stereo > 0):
        raise ValueError(f"{instance.name}: the PyVRP peer cannot score stereo pairs")
    scale = scale_for(instance)
    dist_t = scale.distance_ticks(instance.distance_m / instance.speed_m_per_s, "up")
    t_max = int(scale.time_ticks(instance.end_by_s, "down"))
    # travel time equals distance and the route ends by Tmax, so no route is longer than Tmax
    prize_per_unit = t_max + 1
    m = Model()
    locs = [m.add_location(x=float(x), y=float(y))
            for x, y in instance.site_xyz_m[:, :2]]
    depot = m.add_depot(locs[instance.start_site], tw_early=0, tw_late=t_max)
    for n in range(instance.n_nodes):
        prize = float(instance.score_single[instance.view_patch[instance.views_of(n)]].sum())
        m.add_client(locs[int(instance.node_site[n])],
                     service_duration=int(scale.time_ticks(instance.node_service_s[n], "up")),
                     tw_early=int(scale.time_ticks(instance.node_open_s[n], "up")),
                     tw_late=int(scale.time_ticks(instance.node_close_s[n], "down")),
                     prize=int(round(prize * prize_per_unit)), required=False, name=str(n))
    if vehicles < 1:
        raise ValueError(f"vehicles must be >= 1, got {vehicles}")
    m.add_vehicle_type(num_available=vehicles, start_depot=depot, end_depot=depot, tw_early=0,
                       tw_late=t_max)
    for a, la in enumerate(locs):
        for b, lb in enumerate(locs):
            if a != b:
                d = int(dist_t[a, b])
                m.add_edge(la, lb, distance=d, duration=d)
    return m


def solve_pyvrp(instance: Instance, time_limit_s: float, seed: int = 0,
                vehicles: int = 1) -> PyVRPResult:
    """Run PyVRP for ``time_limit_s`` seconds with ``vehicles`` vehicles and re-check every
    route with our evaluator (``schedule`` each route, the score of all their nodes)."""
    from pyvrp.stop import MaxRuntime

    t0 = time.monotonic()
    model = build_model(instance, vehicles)
    res = model.solve(stop=MaxRuntime(max(time_limit_s - (time.monotonic() - t0), 0.01)),
                      seed=seed, display=False, collect_stats=False)
    elapsed = time.monotonic() - t0
    sol = res.best
    routes: list[tuple[int, ...]] = []
    for route in sol.routes():
        # client index = order added = our node
        routes.append(tuple(int(act.idx) for act in route.schedule() if act.is_client()))
    nodes = [n for r in routes for n in r]
    timed = [schedule(instance, list(r)) for r in routes]
    ok = all(p is not None for p in timed) and len(set(nodes)) == len(nodes)
    plans = tuple(p for p in timed if p is not None) if ok else None
    score = score_route(instance, nodes).total if ok else 0.0
    first = timed[0] if timed else schedule(instance, [])
    return PyVRPResult(nodes=nodes, plan=first if ok else None, score=score,
                       pyvrp_feasible=sol.is_feasible(), solve_time_s=elapsed,
                       routes=tuple(routes), plans=plans)
