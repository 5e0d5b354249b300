"""The tiny scenario and its small variants: each prepares, exact proves its optimum, routing
reaches that optimum, and the baselines stay at or below it."""

import pytest
from helpers import SCENARIOS, TINY

from planner.feasibility import check_plan
from planner.scoring import score_route
from planner.solvers import solve_checked
from planner.solvers.routing import RoutingParams, RoutingSolver
from services.pipeline.prepare import prepare

VARIANTS = sorted((SCENARIOS / "variants").glob("*.toml"))
#: Every stage stopped by counts, so the result does not depend on machine load.
COUNTED = RoutingParams(ortools_solution_limit=30, ils_iterations=200)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """Each scenario's instance and exact's proven optimum, computed once per scenario."""
    cache = tmp_path_factory.mktemp("variants-cache")
    out = {}

    def get(path):
        if path not in out:
            inst = prepare(path, cache_dir=cache).instance
            plan, score = solve_checked("exact", inst, time_limit_s=30.0)
            assert plan.info["optimal"], plan.info
            assert 0 < score.total <= inst.max_value
            out[path] = inst, score.total
        return out[path]

    return get


SCENARIO_FILES = [TINY, *VARIANTS]
IDS = [p.stem for p in SCENARIO_FILES]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("path", SCENARIO_FILES, ids=IDS)
def test_routing_reaches_the_proven_optimum(solved, path, seed):
    """Routing's checked plan is worth at least exact's proven optimum (to 1e-6): exact proves it
    on a conservatively rounded time line, so routing may tie it or, rarely, beat it."""
    inst, optimum = solved(path)
    plan, score = solve_checked(RoutingSolver(COUNTED), inst, time_limit_s=10.0, seed=seed)
    assert check_plan(inst, plan) == []
    assert score.total == pytest.approx(score_route(inst, plan.nodes).total)
    assert score.total >= optimum - 1e-6


@pytest.mark.parametrize("name", ["greedy", "timewindow"])
@pytest.mark.parametrize("path", SCENARIO_FILES, ids=IDS)
def test_baselines_do_not_exceed_the_optimum(solved, path, name):
    """Greedy and timewindow plans pass the checker (inside solve_checked) and score no more
    than the proven optimum."""
    inst, optimum = solved(path)
    _, score = solve_checked(name, inst, time_limit_s=5.0)
    assert 0 < score.total <= optimum + 1e-9


def test_there_are_at_least_three_variants():
    """issue 3 asks for routing vs exact on tiny and at least three small variants."""
    assert len(VARIANTS) >= 3
