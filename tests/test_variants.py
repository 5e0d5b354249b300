"""The small scenario variants: each prepares, exact proves its optimum, heuristics stay below."""

from pathlib import Path

import pytest

from planner.solvers import solve_checked
from services.prepare import prepare

VARIANTS = sorted((Path(__file__).resolve().parents[1] / "scenarios" / "variants").glob("*.toml"))


@pytest.mark.parametrize("path", VARIANTS, ids=[p.stem for p in VARIANTS])
def test_variant_is_solved_exactly_and_heuristics_do_not_exceed_it(path, tmp_path):
    """The exact optimum is proven; greedy and timewindow plans pass the checker (inside
    solve_checked) and score no more than it; routing reaches it."""
    inst = prepare(path, cache_dir=tmp_path).instance
    best, best_score = solve_checked("exact", inst, time_limit_s=30.0)
    assert best.info["optimal"], best.info
    assert 0 < best_score.total <= inst.max_value
    for name in ("greedy", "timewindow"):
        _, score = solve_checked(name, inst, time_limit_s=5.0)
        assert score.total <= best_score.total + 1e-9
    # routing in its counted (deterministic) mode reaches the proven optimum: exact proves it
    # on a conservatively rounded time line, so routing may tie it or beat it, never fall short
    from planner.solvers.routing import RoutingParams, RoutingSolver

    counted = RoutingSolver(RoutingParams(ortools_solution_limit=30, ils_iterations=200))
    _, routed = solve_checked(counted, inst, time_limit_s=30.0)
    assert routed.total >= best_score.total - 1e-9


def test_there_are_at_least_three_variants():
    """issue 3 asks for routing vs exact on tiny and at least three small variants."""
    assert len(VARIANTS) >= 3
