"""The single-route routing solver's compiled path: a plain OPTW runs the compiled ILS
(``planner.team.toptw`` with one route), anything else the Python ILS; the compiled routes
pass the checker, reach published optima, and a rebuilt start is feasible."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from helpers import OPTW

from planner.feasibility import check_plan, residual_of, schedule
from planner.optw import read_optw
from planner.scoring import score_route
from planner.solvers import solve_checked
from planner.solvers.routing import RoutingParams, RoutingSolver
from planner.solvers.routing.solver import plain_optw
from planner.solvers.routing.values import Valuer
from planner.synthetic import random_instance
from planner.team import toptw
from planner.team import toptw_kernel as kernel

COUNTED = RoutingParams(ortools_solution_limit=20, ils_iterations=2000)
OPTIMA = {r["instance"]: float(r["prize"])
          for r in csv.DictReader((OPTW / "optimal_routes_solomon100.csv").open())}


@pytest.fixture(autouse=True, scope="module")
def _kernels_loaded():
    """The kernels loaded before any solve (as the bench does): a first compilation takes
    tens of seconds and a solve that loads them itself counts that against its limit."""
    toptw.compile_kernels()


def test_a_plain_optw_runs_the_compiled_search_and_nothing_else_does():
    """pr01 (one route, one division, additive prizes) goes to the compiled ILS, unless it is
    turned off; an OPTWIND instance (stereo values, several divisions) keeps the Python ILS."""
    inst = read_optw(OPTW / "cordeau_pr01_10" / "pr01.txt")
    res = residual_of(inst, None)
    assert plain_optw(res, Valuer(res, None))
    plan, _ = solve_checked(RoutingSolver(COUNTED), inst, time_limit_s=30.0)
    assert plan.info["search"] == "compiled" and plan.info["ils_iterations"] == 2000
    off = RoutingSolver(RoutingParams(ortools_solution_limit=20, ils_iterations=20),
                        compiled=False).solve(inst, time_limit_s=30.0)
    assert off.info["search"] == "python"
    wind = random_instance(seed=3, n_sites=6, n_divisions=3, n_patches=12)
    wres = residual_of(wind, None)
    assert not plain_optw(wres, Valuer(wres, None))
    plan, _ = solve_checked(RoutingSolver(RoutingParams(ortools_solution_limit=20,
                                                        ils_iterations=20)), wind,
                            time_limit_s=30.0)
    assert plan.info["search"] == "python"


@pytest.mark.parametrize("name", ["c101", "r101", "rc101", "c105"])
def test_the_compiled_search_reaches_published_optima(name):
    """Counted, the compiled single-route ILS finds the optimum Righini & Salani published;
    the plan passes the checker and the one scoring function agrees with its value."""
    inst = read_optw(OPTW / "solomon_100" / f"{name}.txt")
    plan, score = solve_checked(RoutingSolver(COUNTED), inst, time_limit_s=60.0, seed=0)
    assert plan.info["search"] == "compiled"
    assert check_plan(inst, plan) == []
    assert score.total == pytest.approx(OPTIMA[name])
    assert score_route(inst, plan.nodes).total == pytest.approx(score.total)


def test_the_compiled_search_is_deterministic_with_counts():
    """The same seed and counts give the same route; another seed may give another."""
    inst = read_optw(OPTW / "cordeau_pr01_10" / "pr02.txt")
    params = RoutingParams(ortools_solution_limit=20, ils_iterations=300)
    a = RoutingSolver(params).solve(inst, time_limit_s=60.0, seed=4)
    b = RoutingSolver(params).solve(inst, time_limit_s=60.0, seed=4)
    assert a.nodes == b.nodes


@pytest.mark.parametrize("seed", range(6))
def test_a_rebuilt_start_is_feasible_and_holds_at_most_its_count(seed):
    """seed_random on empty routes puts at most ``count`` nodes, each once, and every route
    it leaves is one ``schedule`` accepts."""
    inst = read_optw(OPTW / "solomon_100" / f"{['c101', 'r102', 'rc103'][seed % 3]}.txt")
    res = residual_of(inst, None)
    val = Valuer(res, None)
    d = toptw.kernel_data(res, val.prize)
    k, cap = 1 + seed % 2, res.m
    rt = np.zeros((k, cap), dtype=np.int64)
    ln = np.zeros(k, dtype=np.int64)
    where = np.full(res.m, -1, dtype=np.int64)
    arrays = [np.empty((k, cap + 2)) for _ in range(4)]
    for r in range(k):
        kernel._refresh(r, rt, ln, *arrays, d)
    kernel.seed_rng(seed)
    kernel.seed_random(rt, ln, where, *arrays, d, 8)
    nodes = [int(j) for r in range(k) for j in rt[r, :ln[r]]]
    assert 0 < len(nodes) <= 8 and len(set(nodes)) == len(nodes)
    assert all(where[j] >= 0 for j in nodes) and (where >= 0).sum() == len(nodes)
    for r in range(k):
        route = [int(res.cand[j]) for j in rt[r, :ln[r]]]
        assert schedule(inst, route) is not None


def test_a_short_solve_in_a_process_without_the_kernels_keeps_to_python(monkeypatch):
    """Loading the kernels costs about a second (numba's import and cache), tens of seconds
    when numba compiles them: a solve with less than KERNEL_LOAD_S left and the kernels not
    loaded runs the Python ILS instead, so its time limit holds; with them loaded it runs
    compiled whatever the limit."""
    import sys
    import time

    from planner.solvers.routing import solver as routing_solver

    toptw.compile_kernels()
    assert routing_solver._kernels_ready(time.monotonic() + 0.5)
    monkeypatch.delitem(sys.modules, "planner.team.toptw_kernel")
    assert not routing_solver._kernels_ready(time.monotonic() + 0.5)
    inst = read_optw(OPTW / "solomon_100_first50" / "50_r101.txt")
    plan = RoutingSolver().solve(inst, time_limit_s=0.5)
    assert plan.info["search"] == "python"
