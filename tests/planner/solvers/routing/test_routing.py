"""The OR-Tools + ILS routing solver: checked plans, determinism, state, optimality on tiny cases."""


import numpy as np
import pytest
from helpers import OPTW, SCENARIOS, brute_force

from planner.feasibility import check_plan
from planner.optw import read_optw
from planner.scoring import score_route
from planner.solvers import get_solver, solve_checked
from planner.solvers.routing import RoutingParams, RoutingSolver
from planner.state import MissionState
from planner.synthetic import random_instance

#: Stops every stage by counts, so results do not depend on machine load.
COUNTED = RoutingParams(ortools_solution_limit=30, ils_iterations=40)


def _hard(seed: int, **kw):
    """A random instance where not everything fits: slow rover, capped distances."""
    args = dict(n_sites=5, n_divisions=3, n_patches=10, speed_m_per_s=0.03,
                max_total_distance_m=160.0, max_distance_per_division_m=90.0)
    args.update(kw)
    return random_instance(seed, **args)


def test_registry_finds_the_routing_solver():
    """get_solver('routing') gives this class."""
    assert isinstance(get_solver("routing"), RoutingSolver)


@pytest.mark.parametrize("seed", range(6))
def test_random_instances_give_checked_plans(seed):
    """Plans on random capped instances pass the checker and report the scorer's value."""
    inst = _hard(seed)
    plan, score = solve_checked(RoutingSolver(COUNTED), inst, time_limit_s=2.0, seed=seed)
    assert check_plan(inst, plan) == []
    assert score.total == pytest.approx(score_route(inst, plan.nodes).total)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_reaches_the_brute_force_optimum_on_tiny_instances(seed):
    """On tiny instances the solver finds the best value that any feasible route has."""
    inst = _hard(seed, n_sites=4, n_divisions=2, n_patches=8)
    plan = RoutingSolver(COUNTED).solve(inst, time_limit_s=2.0, seed=0)
    assert score_route(inst, plan.nodes).total == pytest.approx(brute_force(inst)[0])


def test_same_seed_same_plan():
    """Under count limits the plan is a function of the instance and the seed."""
    inst = _hard(4, n_sites=7, n_patches=14)
    a = RoutingSolver(COUNTED).solve(inst, time_limit_s=5.0, seed=3)
    b = RoutingSolver(COUNTED).solve(inst, time_limit_s=5.0, seed=3)
    assert a.nodes == b.nodes


def test_respects_the_state():
    """From a state: start site and time, visited nodes excluded, travelled distance counts."""
    inst = _hard(5, max_total_distance_m=200.0)
    first = RoutingSolver(COUNTED).solve(inst, time_limit_s=2.0)
    assert first.visits
    done = first.visits[0]
    state = MissionState(t_s=done.depart_s, site=int(inst.node_site[done.node]),
                         distance_travelled_m=150.0,
                         views_patch=inst.view_patch[inst.views_of(done.node)],
                         views_ratings_deg=inst.view_ratings_deg[inst.views_of(done.node)],
                         visited_nodes=frozenset({done.node}))
    plan, _ = solve_checked(RoutingSolver(COUNTED), inst, state=state, time_limit_s=2.0)
    assert done.node not in plan.nodes
    assert all(v.start_s >= state.t_s for v in plan.visits)
    from planner.feasibility import route_distance_m

    assert route_distance_m(inst, plan.nodes, state) <= 50.0 + 1e-6
    assert score_route(inst, plan.nodes, state).total == pytest.approx(
        brute_force(inst, state)[0])


def test_no_room_left_gives_an_empty_checked_plan():
    """A state with the whole distance budget used gives an empty (valid) plan."""
    inst = _hard(0)
    state = MissionState(t_s=10.0, site=0, distance_travelled_m=160.0,
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    plan, _ = solve_checked(RoutingSolver(COUNTED), inst, state=state, time_limit_s=1.0)
    assert all(inst.distance_m[0, inst.node_site[n]] == 0 for n in plan.nodes)


def test_optw_instance_in_a_short_time_limit():
    """A 50-customer OPTW file solved in 1.5 s gives a checked plan that returns to the depot."""
    inst = read_optw(OPTW / "solomon_100_first50" / "50_r101.txt")
    plan, score = solve_checked(RoutingSolver(), inst, time_limit_s=1.5)
    assert score.total > 0
    assert plan.info["additive"] is True


@pytest.mark.timed
def test_time_limit_holds_on_an_optw_instance():
    """A 1.5 s limit on a 50-customer OPTW file is kept, give or take 0.5 s of wind-down."""
    inst = read_optw(OPTW / "solomon_100_first50" / "50_r101.txt")
    plan = RoutingSolver().solve(inst, time_limit_s=1.5)
    assert plan.solve_time_s < 1.5 + 0.5


def test_progress_is_reported():
    """Improvements arrive through the callback, best value non-decreasing."""
    seen = []
    inst = _hard(2)
    RoutingSolver(COUNTED).solve(inst, time_limit_s=1.0, on_progress=seen.append)
    assert seen
    values = [p.best_value for p in seen]
    assert values == sorted(values)


def test_without_ortools_stage():
    """ortools_fraction=0 skips OR-Tools and still gives a checked plan."""
    inst = _hard(3)
    plan, _ = solve_checked(RoutingSolver(RoutingParams(ortools_fraction=0.0, ils_iterations=20)),
                            inst, time_limit_s=1.0)
    assert plan.info["ortools_rounds"] == 0


@pytest.mark.parametrize("kw, message", [
    ({"ortools_fraction": 1.5}, "ortools_fraction"),
    ({"ils_iterations": -1}, "ils_iterations"),
    ({"noise": 1.0}, "noise"),
    ({"ils_restart_after": 0}, "ils_restart_after"),
    ({"replace_tries": -1}, "replace_tries"),
])
def test_bad_params(kw, message):
    """Parameters check themselves and name the field."""
    with pytest.raises(ValueError, match=message):
        RoutingParams(**kw)


def test_bad_time_limit():
    """A non-positive time limit is refused."""
    with pytest.raises(ValueError, match="time_limit_s"):
        RoutingSolver().solve(_hard(0), time_limit_s=0.0)


@pytest.mark.parametrize("seed", range(4))
def test_ortools_model_respects_windows_and_caps(seed):
    """OR-Tools' own routes (time, total and per-division distance dimensions) need no repair."""
    inst = _hard(seed, n_sites=7, n_patches=14)
    params = RoutingParams(ortools_fraction=1.0, ortools_rounds=2, ortools_solution_limit=30)
    plan, _ = solve_checked(RoutingSolver(params), inst, time_limit_s=1.5, seed=seed)
    assert plan.info["ortools_rounds"] >= 1
    assert plan.info["ortools_repaired"] == 0


def test_stops_early_once_every_value_is_collected():
    """When the route holds all the value the candidates have, the solver returns at once."""
    inst = random_instance(3)  # loose: a greedy route already sees everything
    plan = RoutingSolver().solve(inst, time_limit_s=5.0)
    assert score_route(inst, plan.nodes).total == pytest.approx(plan.info["upper_bound"])
    # counted, not timed (a loaded machine must not fail this): the search stopped after a
    # handful of iterations, far inside the 5 s limit, instead of running it out
    assert plan.info["ils_iterations"] < 50


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_matches_the_exact_solver_where_it_proves_optimality(seed):
    """On small instances CP-SAT proves optimal, routing reaches the same value."""
    inst = _hard(seed, n_sites=6, n_divisions=3, n_patches=12)
    exact = get_solver("exact").solve(inst, time_limit_s=10.0)
    if not exact.info.get("optimal"):
        pytest.skip(f"CP-SAT did not prove optimality on seed {seed} in time")
    # counted, and long enough: with departures at division starts seed 13 (search seed 0)
    # needs between 41 and 80 ILS iterations (40 sufficed when legs could be driven in the
    # division before); with the distance priced in the ILS's insertions (dist_weight=2)
    # between 151 and 300 (9.5 at 150, 10.5 at 300)
    params = RoutingParams(ortools_solution_limit=30, ils_iterations=300)
    plan = RoutingSolver(params).solve(inst, time_limit_s=20.0, seed=0)
    # exact is optimal on a conservatively rounded time line, so routing may only tie or beat it
    assert score_route(inst, plan.nodes).total >= score_route(inst, exact.nodes).total - 1e-9


@pytest.mark.parametrize("over", ["total", "division", "both"])
def test_over_cap_state_gives_a_checked_plan(over):
    """A state already past a distance cap (the rover drove more than planned) gives a
    checked plan that drives no further in that scope, as the other solvers do."""
    inst = _hard(4)
    state = MissionState(t_s=100.0, site=1,
                         distance_travelled_m=200.0 if over != "division" else 10.0,
                         distance_in_division_m=120.0 if over != "total" else 0.0,
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    plan, _ = solve_checked(RoutingSolver(COUNTED), inst, state=state, time_limit_s=1.0)
    greedy, _ = solve_checked("greedy", inst, state=state)
    from planner.feasibility import route_distance_m

    if over != "division":
        assert route_distance_m(inst, plan.nodes, state) == 0.0
    assert score_route(inst, plan.nodes, state).total >= score_route(inst, greedy.nodes,
                                                                     state).total - 1e-9


def test_refused_route_is_an_error_naming_the_violation(monkeypatch):
    """A route the checker refuses raises InvalidPlanError naming the rule, never an empty
    plan."""
    from planner.solvers import InvalidPlanError
    from planner.solvers.routing import solver as routing_solver

    inst = _hard(0)
    real = routing_solver.ils

    def broken(res, valuer, start, *args, **kw):  # a bug: a visit twice
        best, it = real(res, valuer, start, *args, **kw)
        if best.nodes:
            best.nodes = best.nodes + best.nodes[:1]
        return best, it

    monkeypatch.setattr(routing_solver, "ils", broken)
    with pytest.raises(InvalidPlanError, match="visited twice"):
        RoutingSolver(COUNTED).solve(inst, time_limit_s=1.0)


def test_warm_start_is_the_ils_starting_route():
    """Warm-started from exact's optimum, a short counted search keeps that value; the same
    search from cold does not reach it on this instance (seed 13: 9.5 against 10.5)."""
    inst = _hard(13, n_sites=6, n_divisions=3, n_patches=12)
    exact = get_solver("exact").solve(inst, time_limit_s=10.0)
    best = score_route(inst, exact.nodes).total
    warm = RoutingSolver(COUNTED).solve(inst, time_limit_s=5.0, warm_start=exact)
    cold = RoutingSolver(COUNTED).solve(inst, time_limit_s=5.0)
    assert score_route(inst, warm.nodes).total >= best - 1e-9
    assert warm.info["warm_kept"] == len(exact.nodes)
    assert score_route(inst, cold.nodes).total < best


@pytest.mark.slow
def test_counted_search_quality_on_the_reference_scenario(tmp_path):
    """A short counted search on lacus_mortis reaches at least 556 of 558 on each of four
    seeds (the insertion ratio's time measure decides this: see planner.feasibility.fast)."""
    from services.pipeline.prepare import prepare

    inst = prepare(SCENARIOS / "lacus_mortis.toml",
                   cache_dir=tmp_path).instance
    params = RoutingParams(ortools_fraction=0.0, ils_iterations=25)
    for seed in range(4):
        plan = RoutingSolver(params).solve(inst, time_limit_s=120.0, seed=seed)
        assert score_route(inst, plan.nodes).total >= 556.0 - 1e-9, seed


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("grid", [False, True])
def test_value_of_all_is_the_one_by_one_bound(seed, grid, monkeypatch):
    """The upper bound (every candidate at once, by ``RouteScorer.add_many``) equals adding
    every candidate to a tracker one by one, bit for bit, with and without the grid, and on
    top of a state holding views (odd seeds)."""
    import planner.scoring as scoring
    from planner.feasibility import residual_of
    from planner.solvers.routing.values import Valuer

    if grid:
        monkeypatch.setattr(scoring, "_ADD_MANY_MIN", 0)
        monkeypatch.setattr(scoring, "_grid_pays", lambda inst, views: True)
    inst = random_instance(seed, n_sites=6, n_divisions=3, n_patches=12, view_prob=0.7)
    state = None
    if seed % 2:
        views = inst.views_of(0)  # node 0's views, as if it had been flown
        state = MissionState(t_s=600.0, site=int(inst.node_site[0]),
                             views_patch=inst.view_patch[views],
                             views_ratings_deg=inst.view_ratings_deg[views],
                             visited_nodes=frozenset({0}))
    res = residual_of(inst, state)
    valuer = Valuer(res, state)
    tracker = valuer.new_tracker()
    for j in range(res.m):
        tracker.add(j)
    assert res.m > 10
    assert valuer.value_of_all() == tracker.total


def test_model_nodes_keep_the_route_and_the_most_valuable():
    """The round's model holds the route, then the others by prize, up to the cap; below
    the cap every candidate stays."""
    from planner.solvers.routing.ortools_model import model_nodes

    prizes = np.array([0.0, 5.0, 1.0, 0.0, 3.0, 2.0])
    assert model_nodes(prizes, [3, 2], 4).tolist() == [1, 2, 3, 4]
    assert model_nodes(prizes, [], 10).tolist() == [0, 1, 2, 3, 4, 5]
    assert model_nodes(prizes, [0, 3], 1).tolist() == [0, 3]  # the route is never cut


@pytest.mark.parametrize("seed", range(3))
def test_a_capped_model_round_needs_no_repair(seed):
    """A round on a few of the candidates (max_nodes) returns a route of them that the time
    line accepts as it is: windows, total and every per-division cap hold."""
    from planner.feasibility import residual_of
    from planner.feasibility.fast import timeline
    from planner.scaling import scale_for
    from planner.solvers.routing.ortools_model import model_nodes, ortools_round

    inst = _hard(seed, n_sites=7, n_divisions=6, n_patches=14, max_distance_per_division_m=40.0)
    res = residual_of(inst, None)
    prizes = np.linspace(1.0, 2.0, res.m)
    got = ortools_round(res, prizes, [], scale_for(inst), 1.0, 30, max_nodes=6)
    assert got is not None
    assert set(got) <= set(model_nodes(prizes, [], 6).tolist())
    assert timeline(res, got).feasible


def test_round_budgets_spread_the_ortools_share_over_the_rounds(monkeypatch):
    """The OR-Tools rounds of one rover and of a team get their time from one rule
    (``round_budgets_s``): the share ``ortools_fraction`` of the limit, spread evenly over the
    rounds still to come, none once 0.05 s or less is left."""
    from types import SimpleNamespace

    from planner.solvers.routing import ortools_model

    now = [100.0]
    monkeypatch.setattr(ortools_model, "time", SimpleNamespace(monotonic=lambda: now[0]))
    p = RoutingParams(ortools_fraction=0.5, ortools_rounds=3)
    budgets = ortools_model.round_budgets_s(p, 100.0, 12.0)  # a share of 6 s
    assert next(budgets) == (1, 2.0)
    now[0] = 101.0  # round 1 took 1 s of its 2: rounds 2 and 3 share the 5 s left
    assert next(budgets) == (2, 2.5)
    now[0] = 105.96  # 0.04 s left: no round 3
    assert list(budgets) == []
    assert list(ortools_model.round_budgets_s(RoutingParams(ortools_rounds=0), 100.0, 12.0)) == []


@pytest.mark.parametrize("seed", range(2))
def test_a_warm_started_round_and_a_team_round_read_their_routes(seed):
    """One solve of a routing model (``solve_routes``) serves one vehicle and a team: a round
    warm-started from a feasible route returns a feasible route of the instance's candidates,
    and a team round one route per rover, each of its own candidates."""
    from planner.feasibility import residual_of
    from planner.feasibility.fast import timeline
    from planner.scaling import scale_for
    from planner.solvers.greedy import greedy_route
    from planner.solvers.routing.ortools_model import ortools_round
    from planner.team import RoverLimits, team_of
    from planner.team.ortools_team import team_ortools_round

    inst = _hard(seed)
    res = residual_of(inst, None)
    local = {int(c): j for j, c in enumerate(res.cand.tolist())}
    warm = [local[n] for n in greedy_route(inst) if n in local]
    prizes = np.linspace(1.0, 2.0, res.m)
    got = ortools_round(res, prizes, warm, scale_for(inst), 1.0, 30)
    assert got is not None and set(got) <= set(range(res.m))
    assert timeline(res, got).feasible

    team = team_of(inst, [RoverLimits(f"r{i}", s, inst.speed_m_per_s)
                          for i, s in enumerate((0, inst.n_sites - 1))], None)
    residuals = [residual_of(team.rovers[r], None) for r in range(team.n_rovers)]
    team_cand = [team.node_map[r][rs.cand] for r, rs in enumerate(residuals)]
    pool = np.unique(np.concatenate(team_cand))
    routes = team_ortools_round(residuals, team_cand, pool, np.ones(pool.size),
                                np.zeros((0, 2), dtype=np.int64),
                                [np.zeros(pool.size, dtype=bool)] * team.n_rovers,
                                [[], []], scale_for(team.rovers[0]), 1.0, 30)
    assert routes is not None and len(routes) == team.n_rovers
    for r, route in enumerate(routes):
        assert set(route) <= set(team_cand[r].tolist())


@pytest.mark.parametrize("seed", range(4))
def test_within_total_drops_only_what_insertions_refuses(seed):
    """The per-site pre-filter keeps every candidate that fits some gap of a route."""
    from planner.feasibility import insertions, residual_of, timeline
    from planner.solvers.routing.ils import within_total

    inst = _hard(seed, n_sites=8, n_patches=16, max_total_distance_m=120.0)
    res = residual_of(inst, None)
    plan = RoutingSolver(COUNTED).solve(inst, time_limit_s=2.0, seed=seed)
    index = {int(g): j for j, g in enumerate(res.cand.tolist())}
    tl = timeline(res, [index[n] for n in plan.nodes])
    js = np.arange(res.m)
    kept = within_total(res, tl, js)
    ok, _ = insertions(res, tl, js)
    assert set(js[ok.any(axis=0)].tolist()) <= set(kept.tolist())
    assert kept.size < js.size  # the budget binds on these instances: the filter does work


@pytest.mark.parametrize("sites,runs", [([], []), ([4], [[0]]), ([1, 2, 3], [[0], [1], [2]]),
                                        ([5, 5, 2, 5, 5, 5], [[0, 1], [2], [3, 4, 5]])])
def test_site_runs_group_consecutive_visits_at_one_site(sites, runs):
    """The shake's unit: consecutive visits at one site form a run; one visit per site (OPTW)
    gives one run per visit, the segment removal of the source."""
    from types import SimpleNamespace

    from planner.solvers.routing.ils import site_runs

    res = SimpleNamespace(lists={"site": sites})
    assert site_runs(res, list(range(len(sites)))) == runs


@pytest.mark.parametrize("seed", range(4))
def test_a_distance_priced_insertion_keeps_routes_feasible(seed):
    """insert_all with dist_weight (the budget priced in the ratio) builds routes the checker
    accepts, on instances whose total distance binds."""
    from planner.feasibility import residual_of, schedule
    from planner.solvers.routing.ils import insert_all, make_route
    from planner.solvers.routing.values import Valuer

    inst = _hard(seed, n_sites=8, n_divisions=4, n_patches=16, max_total_distance_m=100.0)
    res = residual_of(inst, None)
    valuer = Valuer(res, None)
    for weight in (0.5, 2.0):
        route = insert_all(res, make_route(res, valuer, []), np.random.default_rng(seed), 0.5,
                           float("inf"), dist_weight=weight)
        nodes = [int(res.cand[j]) for j in route.nodes]
        plan = schedule(inst, nodes)
        assert nodes and plan is not None and check_plan(inst, plan) == []
        assert route.value == pytest.approx(score_route(inst, nodes).total)


@pytest.mark.parametrize("kw, needle", [({"dist_weight": -1.0}, "dist_weight"),
                                        ({"seed_nodes": -1}, "seed_nodes"),
                                        ({"accept_drop": 1.5}, "accept_drop")])
def test_bad_routing_knobs_are_refused(kw, needle):
    """The knobs are checked when the parameters are made."""
    with pytest.raises(ValueError, match=needle):
        RoutingParams(**kw)


def test_prize_penalties_sum_within_int64_at_any_prize_span():
    """OR-Tools sums the penalties of every dropped node into one int64 objective: with 1500
    nodes of prizes of 1e9 and one of 1e-9, the sum of the penalties stays below 2**63, and where it
    fits, one unit of value outweighs the longest route's ticks."""
    from planner.solvers.routing.ortools_model import MAX_PENALTY_SUM, prize_factor

    m = 1500
    dist_t = np.full((m + 1, m + 1), 10**6, dtype=np.int64)
    prizes = np.full(m, 1e9)
    prizes[0] = 1e-9
    factor = prize_factor(prizes, dist_t, m)
    assert float(np.round(prizes * factor).sum()) <= MAX_PENALTY_SUM < 2**63
    small = np.array([1.0, 2.0, 0.5])
    factor_small = prize_factor(small, dist_t[:4, :4], 3)
    assert 0.5 * factor_small > 10**6 * 4


def test_a_replace_move_tries_at_most_replace_tries_visits(monkeypatch):
    """With ``max_tries`` the replace move looks at that many visits, the least valuable
    first, and gives up; with 0 it looks at every visit. Counted by the route re-timings it
    makes: one per visit it tries."""
    from planner.feasibility import residual_of
    from planner.solvers.routing import ils
    from planner.solvers.routing.values import Valuer

    inst = _hard(6, n_sites=7, n_patches=14)
    res = residual_of(inst, None)
    valuer = Valuer(res, None)
    empty = ils.make_route(res, valuer, [])
    route = ils.local_search(res, empty, None, 0.0, float("inf"), COUNTED)
    assert len(route.nodes) >= 3  # a settled route: no replace improves it
    calls = []
    real = ils.timeline
    monkeypatch.setattr(ils, "timeline", lambda r, nodes: calls.append(1) or real(r, nodes))
    for tries, expected in ((0, len(route.nodes)), (2, 2)):
        calls.clear()
        assert not ils.replace_visit(res, route.copy(), float("inf"), tries)
        assert len(calls) == expected
