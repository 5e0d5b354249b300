"""Tests of planner.team.toptw and its kernels: the compiled schedule and move tests agree with
planner.feasibility.schedule, every move keeps the routes feasible and never loses value where
it claims a gain, and the compiled team ILS reaches the team optimum on small TOPTW cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.feasibility import residual_of, schedule
from planner.optw import read_optw
from planner.solvers.routing import RoutingParams
from planner.team import RoverLimits, check_team, score_team, solve_team_checked, team_of, toptw
from planner.team import toptw_kernel as kernel
from planner.team.routing import TeamRoutingSolver, _build

PROPERTY = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


def _write_optw(path: Path, seed: int, n: int, t_max: float = 200.0) -> Path:
    """A random OPTW file (KU Leuven format): ``n`` customers around a depot, random windows
    (some tight), service times and scores; distances truncated to one decimal."""
    rng = np.random.default_rng(seed)
    lines = [f"0 1 {n} 1", "0 0", f"0 50.0 50.0 0 0 0 {t_max:.0f}"]
    for i in range(1, n + 1):
        x, y = rng.uniform(0, 100, 2)
        o = float(rng.uniform(0, t_max * 0.7))
        c = min(t_max, o + float(rng.choice([5.0, 20.0, 60.0, t_max])))
        lines.append(f"{i} {x:.1f} {y:.1f} {rng.integers(0, 10)} {rng.integers(1, 30)} "
                     f"{o:.0f} {c:.0f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _team(tmp_path: Path, seed: int, n: int, routes: int, t_max: float = 200.0):
    inst = read_optw(_write_optw(tmp_path / f"r{seed}_{n}.txt", seed, n, t_max))
    limits = [RoverLimits(f"v{i}", inst.start_site, inst.speed_m_per_s) for i in range(routes)]
    return inst, team_of(inst, limits, None)


class _Solution:
    """The kernels' arrays of one solution (local candidates of one residual)."""

    def __init__(self, res, prize, routes):
        self.d = toptw.kernel_data(res, prize)
        k, cap = len(routes), res.m
        self.rt = np.zeros((k, cap), dtype=np.int64)
        self.ln = np.zeros(k, dtype=np.int64)
        self.where = np.full(res.m, -1, dtype=np.int64)
        for r, route in enumerate(routes):
            self.rt[r, :len(route)] = route
            self.ln[r] = len(route)
            self.where[route] = r
        self.arrays = [np.zeros((k, cap + 2)) for _ in range(4)]  # dep, wait, start, mshift
        self.feasible = [kernel._refresh(r, self.rt, self.ln, *self.arrays, self.d)
                         for r in range(k)]

    def routes(self):
        return [self.rt[r, :self.ln[r]].tolist() for r in range(len(self.ln))]

    def args(self):
        return (self.rt, self.ln, self.where, *self.arrays, self.d)


def _random_routes(res, rng, k):
    """``k`` disjoint random routes (feasible or not) of up to 8 candidates each."""
    perm = rng.permutation(res.m).tolist()
    out = []
    for _ in range(k):
        size = int(rng.integers(0, 9))
        out.append(perm[:size])
        perm = perm[size:]
    return out


def _feasible_routes(res, rng, k):
    """``k`` disjoint feasible routes, built by appending random candidates that still fit."""
    out, used = [], set()
    for _ in range(k):
        route: list[int] = []
        for j in rng.permutation(res.m).tolist():
            if j in used or len(route) >= 10:
                continue
            if schedule(res.inst, [int(res.cand[x]) for x in route + [j]]) is not None:
                route.append(j)
                used.add(j)
        out.append(route)
    return out


@PROPERTY
@given(seed=st.integers(0, 10_000), n=st.integers(3, 25))
def test_forward_matches_schedule(tmp_path, seed, n):
    """The kernel's schedule of a random route is feasible exactly when ``schedule`` accepts
    it, with the same starts of service, end time and MaxShift semantics (a start may move
    later by MaxShift and the route stays feasible)."""
    inst, _ = _team(tmp_path, seed, n, 1)
    res = residual_of(inst, None)
    rng = np.random.default_rng(seed)
    for route in _random_routes(res, rng, 3):
        sol = _Solution(res, np.ones(res.m), [route])
        plan = schedule(inst, [int(res.cand[j]) for j in route])
        assert sol.feasible[0] == (plan is not None)
        if plan is not None:
            _, wait, start, mshift = sol.arrays
            np.testing.assert_allclose(start[0, 1:len(route) + 1],
                                       [v.start_s for v in plan.visits], atol=1e-9)
            assert np.all(mshift[0, 1:len(route) + 2] >= -1e-6)


@PROPERTY
@given(seed=st.integers(0, 10_000), n=st.integers(4, 25))
def test_insert_and_swap_tests_match_the_full_schedule(tmp_path, seed, n):
    """``insert_ok`` (an unvisited node into a gap) and ``_swap_ok`` (a node in place of a
    visit) accept a change exactly when ``schedule`` accepts the changed route."""
    inst, _ = _team(tmp_path, seed, n, 1)
    res = residual_of(inst, None)
    rng = np.random.default_rng(seed)
    route = _feasible_routes(res, rng, 1)[0]
    sol = _Solution(res, np.ones(res.m), [route])
    dep, wait, start, mshift = (a[0] for a in sol.arrays)
    site, open_s, close_s, svc, _, travel, s0, _, end, _ = sol.d
    sites = [s0] + [int(site[j]) for j in route] + [end]
    for j in range(res.m):
        if j in route:
            continue
        for p in range(len(route) + 1):
            ok, _ = kernel.insert_ok(j, sites[p], sites[p + 1], dep[p], wait[p + 1],
                                     mshift[p + 1], site, open_s, close_s, svc, travel)
            new = route[:p] + [j] + route[p:]
            assert ok == (schedule(inst, [int(res.cand[x]) for x in new]) is not None)
        for i in range(len(route)):
            ok = kernel._swap_ok(j, sites[i], sites[i + 2], dep[i], start[i + 2] - wait[i + 2],
                                 wait[i + 2], mshift[i + 2], sol.d)
            new = route[:i] + [j] + route[i + 1:]
            assert ok == (schedule(inst, [int(res.cand[x]) for x in new]) is not None)


def _check(inst, res, routes):
    nodes = [j for r in routes for j in r]
    assert len(nodes) == len(set(nodes))
    for r in routes:
        assert schedule(inst, [int(res.cand[j]) for j in r]) is not None


@PROPERTY
@given(seed=st.integers(0, 10_000), n=st.integers(6, 30), k=st.integers(1, 3))
def test_moves_keep_routes_feasible_and_claim_only_real_gains(tmp_path, seed, n, k):
    """Insertion, replace and the travel-saving moves leave feasible, disjoint routes; the
    gains insertion and replace report are the change in prize; a travel-saving move keeps
    the visited set and shortens the total travel; the shake leaves feasible routes."""
    inst, _ = _team(tmp_path, seed, n, k)
    res = residual_of(inst, None)
    rng = np.random.default_rng(seed)
    prize = inst.score_single[res.cand].astype(float)
    sol = _Solution(res, prize, _feasible_routes(res, rng, k))
    kernel.seed_rng(seed)

    def value():
        return float(prize[[j for r in sol.routes() for j in r]].sum())

    def travel():
        site, _, _, _, _, tr, s0, _, end, _ = sol.d
        return sum(kernel.route_travel(np.array(r, dtype=np.int64), len(r), site, tr, s0, end)
                   for r in sol.routes())

    v0 = value()
    assert kernel.insert_all(*sol.args(), 2.0, 0.5) == pytest.approx(value() - v0)
    _check(inst, res, sol.routes())
    scratch = np.zeros((4, res.m + 2))
    tmp = np.zeros(res.m + 2, dtype=np.int64)
    order = np.argsort(-prize, kind="mergesort")
    for _ in range(5):
        v0 = value()
        gain = kernel.replace_one(*sol.args(), order, tmp, *scratch)
        assert gain >= 0 and value() == pytest.approx(v0 + gain)
        _check(inst, res, sol.routes())
        before, t0 = sorted(j for r in sol.routes() for j in r), travel()
        if kernel.save_travel(*sol.args(), tmp, tmp.copy(), *scratch):
            assert sorted(j for r in sol.routes() for j in r) == before
            assert travel() < t0
        _check(inst, res, sol.routes())
        kernel.shake(*sol.args(), int(rng.integers(1, 4)), int(rng.integers(0, 5)),
                     int(rng.integers(-1, k)))
        _check(inst, res, sol.routes())
        assert np.all(sol.where[sol.where >= 0] < k)
        kernel.insert_all(*sol.args(), 1.0, 0.0)
        kernel._clear_refused(sol.where)


@pytest.mark.parametrize(("seed", "n", "routes"), [(0, 9, 2), (1, 10, 2), (2, 9, 3)])
def test_compiled_team_routing_equals_exact_on_small_toptw(tmp_path, seed, n, routes):
    """On small random TOPTW cases (tight windows and end time) the compiled team ILS, with
    counted stages, reaches the proven optimum of team exact; its plans pass the team checker
    and are re-scored by the one scoring function."""
    _, team = _team(tmp_path, seed, n, routes, t_max=120.0)
    tm = _build(team, [None] * routes)
    assert toptw.applies(tm.residuals, tm.team_cand, tm.prize, team.close_sites is not None)
    exact, e_score = solve_team_checked("exact", team, time_limit_s=60.0)
    assert exact[0].info["optimal"]
    params = RoutingParams(ortools_solution_limit=20, ortools_fraction=0.0, ils_iterations=300)
    plans, score = solve_team_checked(TeamRoutingSolver(params), team, time_limit_s=60.0)
    assert plans[0].info["compiled"]
    assert score.total == pytest.approx(e_score.total)
    assert check_team(team, plans) == [] and score_team(team, plans).total == score.total


def test_compiled_search_is_deterministic_with_counts(tmp_path):
    """With counted stages the same seed gives the same routes from the compiled ILS."""
    _, team = _team(tmp_path, 4, 30, 3)
    params = RoutingParams(ortools_solution_limit=20, ils_iterations=200)
    a = TeamRoutingSolver(params).solve(team, time_limit_s=60.0, seed=5)
    b = TeamRoutingSolver(params).solve(team, time_limit_s=60.0, seed=5)
    assert [p.nodes for p in a] == [p.nodes for p in b]


def test_applies_only_to_a_plain_toptw(tmp_path):
    """The compiled path takes a shared-depot OPTW team, not one with a keep-out rule, a
    distance cap or rovers that start apart."""
    inst, team = _team(tmp_path, 3, 12, 2)
    tm = _build(team, [None, None])
    assert toptw.applies(tm.residuals, tm.team_cand, tm.prize, False)
    assert not toptw.applies(tm.residuals, tm.team_cand, tm.prize, True)
    assert not toptw.applies(tm.residuals, tm.team_cand, None, False)
    capped = team_of(inst, [RoverLimits(f"v{i}", 0, 1.0, 300.0) for i in range(2)], None)
    tc = _build(capped, [None, None])
    assert not toptw.applies(tc.residuals, tc.team_cand, tc.prize, False)
    apart = team_of(inst, [RoverLimits("a", 0, 1.0), RoverLimits("b", 3, 1.0)], None)
    ta = _build(apart, [None, None])
    assert not toptw.applies(ta.residuals, ta.team_cand, ta.prize, False)


def test_timed_search_from_four_routes_passes_the_checker(tmp_path):
    """A timed compiled search of four routes (the pool packed on the way) gives plans that
    pass the team checker and are re-scored by the one scoring function."""
    _, team = _team(tmp_path, 7, 40, 4)
    params = RoutingParams(ortools_solution_limit=20, ortools_fraction=0.0)
    plans, score = solve_team_checked(TeamRoutingSolver(params), team, time_limit_s=1.0)
    assert plans[0].info["compiled"]
    assert check_team(team, plans) == [] and score_team(team, plans).total == score.total
