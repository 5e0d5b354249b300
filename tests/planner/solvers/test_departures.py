"""Every built-in scenario's plan, from every solver, drives each leg inside the division it is
charged to, and no division's driving as timed exceeds its cap (an oracle independent of the
checker: driving intervals cut at the division boundaries)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.feasibility import check_plan
from planner.solvers import SOLVER_NAMES, get_solver
from services.pipeline.prepare import prepare

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
TINY = sorted([SCENARIOS / "tiny.toml", *(SCENARIOS / "variants").glob("*.toml")])
LARGE = sorted(p for p in SCENARIOS.glob("*.toml") if p.name != "tiny.toml")
#: per solver: short, the property holds for whatever plan a solver returns
LIMIT_S = {"greedy": 5.0, "timewindow": 5.0, "routing": 1.0, "exact": 5.0}


def driving_by_division_m(instance, plan, tol=1e-6) -> np.ndarray:
    """(K,) metres driven inside each division as timed: each leg driven at constant speed
    from its departure (the previous visit's ``depart_s``; the first leg: ``arrive_s`` minus
    its travel time), cut at the division boundaries ``k * T``."""
    out = np.zeros(instance.n_divisions)
    at, leave = instance.start_site, None
    length = instance.division_length_s
    for v in plan.visits:
        site = int(instance.node_site[v.node])
        leg = float(instance.distance_m[at, site])
        if leg > tol:
            travel = leg / instance.speed_m_per_s
            t0 = v.arrive_s - travel if leave is None else leave
            t1 = t0 + travel
            for k in range(instance.n_divisions):
                lo = k * length
                hi = (k + 1) * length if k < instance.n_divisions - 1 else np.inf
                overlap = max(0.0, min(t1, hi) - max(t0, lo))
                out[k] += leg * overlap / travel
        at, leave = site, v.depart_s
    return out


def _check(path: Path, name: str, cache) -> None:
    inst = prepare(path, cache_dir=cache).instance
    try:
        plan = get_solver(name).solve(inst, time_limit_s=LIMIT_S[name])
    except ValueError as exc:  # exact refuses large instances
        assert name == "exact" and "too large" in str(exc)
        return
    assert check_plan(inst, plan) == []
    timed = driving_by_division_m(inst, plan)
    assert np.all(timed <= inst.max_distance_per_division_m + 1e-6), timed
    charged = np.zeros(inst.n_divisions)
    at = inst.start_site
    for v in plan.visits:
        site = int(inst.node_site[v.node])
        charged[inst.node_division[v.node]] += inst.distance_m[at, site]
        at = site
    np.testing.assert_allclose(timed, charged, atol=1e-6)  # each leg inside its division


def test_oracle_sees_a_leg_driven_in_the_previous_division():
    """The oracle splits a leg that leaves before its division begins (the old schedule)."""
    from planner.plan import Plan, Visit
    from planner.synthetic import random_instance

    inst = random_instance(0, speed_m_per_s=1.0)  # a leg far shorter than a division
    n = int(np.flatnonzero((inst.node_division == 1)
                           & (inst.node_site != inst.start_site))[0])
    leg = float(inst.distance_m[inst.start_site, inst.node_site[n]])
    assert leg > 0
    t = inst.division_length_s  # arrives exactly when division 1 begins: driven in division 0
    early = Plan(visits=(Visit(n, t, t, t + inst.node_service_s[n]),))
    np.testing.assert_allclose(driving_by_division_m(inst, early)[:2], [leg, 0.0])


@pytest.mark.parametrize("name", SOLVER_NAMES)
@pytest.mark.parametrize("path", TINY, ids=lambda p: p.stem)
def test_tiny_scenarios_drive_each_leg_in_its_division(path, name, tmp_path_factory):
    """tiny and its variants, every solver."""
    _check(path, name, tmp_path_factory.getbasetemp() / "cache")


@pytest.mark.slow
@pytest.mark.parametrize("name", SOLVER_NAMES)
@pytest.mark.parametrize("path", LARGE, ids=lambda p: p.stem)
def test_large_scenarios_drive_each_leg_in_its_division(path, name, tmp_path_factory):
    """The other built-in scenarios, every solver (slow: each is prepared once)."""
    _check(path, name, tmp_path_factory.getbasetemp() / "cache")
