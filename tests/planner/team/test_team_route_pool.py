"""Tests of planner.team.route_pool and of the compiled team search's use of it: the packing
search equals brute force, the pool holds each node set once, every pooled route is feasible
on its own, and a packed team is what the search returns when it is worth more."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.feasibility import schedule
from planner.optw import read_optw
from planner.solvers.routing import RoutingParams
from planner.team import RoverLimits, check_team, team_of, toptw
from planner.team.route_pool import RoutePool
from planner.team.routing import _build

OPTW = Path(__file__).resolve().parents[3] / "scenarios" / "optw" / "cordeau_pr01_10"


def _brute(routes, prize, k):
    """The most valuable at most ``k`` pairwise disjoint routes, by enumeration."""
    best = 0.0
    for size in range(1, k + 1):
        for combo in itertools.combinations(routes, size):
            nodes = [j for r in combo for j in r]
            if len(nodes) == len(set(nodes)):
                best = max(best, float(prize[nodes].sum()))
    return best


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 14), st.integers(1, 4), st.integers(3, 130))
def test_packing_equals_brute_force(seed, n_routes, k, n_nodes):
    """With enough steps the packing search finds the brute-force optimum, says it searched
    exhaustively, and picks disjoint routes whose prize is the value it reports (node counts
    past 64 and 128 exercise the bitset's words)."""
    rng = np.random.default_rng(seed)
    prize = rng.integers(0, 20, n_nodes).astype(float)
    routes = [rng.choice(n_nodes, size=int(rng.integers(1, min(n_nodes, 6) + 1)),
                         replace=False).tolist() for _ in range(n_routes)]
    pool = RoutePool(prize)
    pool.add(*_rows(routes))
    team, value = pool.best_team(k, 0.0, max_steps=10**9)
    expect = _brute([list(r) for r in {frozenset(r): r for r in routes}.values()], prize, k)
    if expect == 0.0:
        assert team is None and value == 0.0
        return
    assert team is not None and value == pytest.approx(expect)
    nodes = [j for r in team for j in r]
    assert len(nodes) == len(set(nodes)) and len(team) <= k
    assert float(prize[nodes].sum()) == pytest.approx(value)


def _rows(routes):
    width = max((len(r) for r in routes), default=1) or 1
    rows = np.zeros((len(routes), width), dtype=np.int64)
    lengths = np.zeros(len(routes), dtype=np.int64)
    for i, r in enumerate(routes):
        rows[i, :len(r)] = r
        lengths[i] = len(r)
    return rows, lengths


def test_pool_keeps_each_node_set_once_and_only_beats_the_lower_bound():
    """The same nodes in another order are one route; an empty route is not pooled; a team
    no better than ``lower`` is not returned; a step budget of one finds nothing."""
    prize = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    pool = RoutePool(prize)
    assert pool.add(*_rows([[0, 1, 2], [2, 1, 0], [], [3], [4, 3]])) == 3
    assert len(pool) == 3
    assert pool.add(*_rows([[1, 0, 2]])) == 0
    team, value = pool.best_team(2, 0.0)
    assert value == 15.0 and sorted(map(sorted, team)) == [[0, 1, 2], [3, 4]]
    assert pool.best_team(2, 15.0) == (None, 15.0)
    assert pool.best_team(1, 0.0)[1] == 9.0
    assert pool.best_team(2, 0.0, max_steps=1) == ([[4, 3]], 9.0)  # its first step: the top route
    assert RoutePool(prize).best_team(3, 0.0) == (None, 0.0)


def _pr(name: str, routes: int):
    """TOPTW ``name`` of the repository's Cordeau set with ``routes`` vehicles."""
    inst = read_optw(OPTW / f"{name}.txt")
    limits = [RoverLimits(f"v{i}", inst.start_site, inst.speed_m_per_s) for i in range(routes)]
    return team_of(inst, limits, None)


def test_every_pooled_route_is_feasible_on_its_own():
    """The kernel pools the routes of each local optimum: each is a route
    planner.feasibility.schedule accepts for any rover of the team (pr01, 3 routes)."""
    team = _pr("pr01", 3)
    tm = _build(team, [None] * 3)
    search = toptw.ToptwSearch(tm.residuals[0], tm.prize[tm.team_cand[0]], 3,
                               RoutingParams(ils_iterations=300), seed=1)
    search.run([[] for _ in range(3)], toptw.time.monotonic() + 60.0, lambda v: None, 1e18)
    assert len(search.pool) > 10
    res = tm.residuals[0]
    for route in search.pool.routes:
        assert schedule(team.rovers[0], [int(res.cand[j]) for j in route], None) is not None


def test_search_returns_the_packed_team_when_it_is_worth_more(monkeypatch):
    """When the pool holds a better team than the search's best, run returns that team (its
    routes padded to the route count), reports its value, and the plans pass the checker."""
    team = _pr("pr01", 3)
    tm = _build(team, [None] * 3)
    prize = tm.prize[tm.team_cand[0]]
    search = toptw.ToptwSearch(tm.residuals[0], prize, 3, RoutingParams(ils_iterations=50),
                               seed=0)
    best_single = max(range(len(prize)), key=lambda j: prize[j])

    def poor(self, routes, deadline, report, bound):
        # a search that found only its start while the pool holds a better team
        self.pool.add(*_rows([[best_single]]))
        return [[] for _ in range(3)], 0.0, 1

    monkeypatch.setattr(toptw.ToptwSearch, "_search", poor)
    seen = []
    out, _ = search.run([[] for _ in range(3)], toptw.time.monotonic() + 5.0, seen.append,
                        1e18)
    assert out == [[best_single], [], []] and seen == [prize[best_single]]
    assert search.packs == 1


def test_nothing_in_the_pool_beats_what_a_counted_search_returns():
    """After a counted search of pr02 with 4 routes (1,500 iterations, a packing every 500)
    where packing beat the search's best, no team of pooled routes beats the routes it
    returns (an exhaustive packing finds none), those routes are disjoint, and the solver's
    plans from such a search pass the team checker."""
    from planner.team.routing import TeamRoutingSolver

    team = _pr("pr02", 4)
    tm = _build(team, [None] * 4)
    prize = tm.prize[tm.team_cand[0]]
    search = toptw.ToptwSearch(tm.residuals[0], prize, 4, RoutingParams(ils_iterations=1500),
                               seed=1)
    routes, iters = search.run([[] for _ in range(4)], toptw.time.monotonic() + 60.0,
                               lambda v: None, 1e18)
    assert iters == 1500 and search.packs >= 1
    nodes = [j for r in routes for j in r]
    assert len(nodes) == len(set(nodes))
    value = float(prize[nodes].sum())
    assert search.pool.best_team(4, value, max_steps=10**10) == (None, value)
    params = RoutingParams(ortools_solution_limit=10, ortools_fraction=0.0, ils_iterations=1500)
    plans = TeamRoutingSolver(params).solve(team, time_limit_s=60.0, seed=1)
    assert plans[0].info["compiled"] and check_team(team, plans) == []


@pytest.mark.parametrize("flags", [[], ["--no-pack"]])
def test_side_by_side_bench_runs_as_documented(capsys, flags):
    """benchmarks/bench_toptw_pack.py (pack against no pack) prints one checked run per
    line and the mean gap; without packing no packing is taken."""
    import importlib.util

    path = Path(__file__).resolve().parents[3] / "benchmarks" / "bench_toptw_pack.py"
    spec = importlib.util.spec_from_file_location("bench_toptw_pack", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--instances", "pr01", "--routes", "2", "--seeds", "0",
                       "--time-limit", "0.5", *flags]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    run, summary = lines
    assert (run["instance"], run["routes"], run["seed"]) == ("pr01", 2, 0)
    assert 0 < run["score"] <= 502 and run["gap_pct"] >= 0 and run["ils_iterations"] > 0
    assert summary["pack"] == (not flags)
    assert summary["mean_gap_pct_by_routes"] == {"2": run["gap_pct"]}
    if flags:
        assert run["packings_taken"] == 0
