"""Tests of planner.bound: a valid upper bound, at least exact's optimum, tighter where it can."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.bound import upper_bound
from planner.scoring import score_route
from planner.solvers import get_solver
from planner.synthetic import random_instance

ROOT = Path(__file__).resolve().parents[2]
TINY = [ROOT / "scenarios" / "tiny.toml", *sorted((ROOT / "scenarios" / "variants").glob("*.toml"))]


@pytest.mark.parametrize("path", TINY, ids=lambda p: p.stem)
def test_bound_is_at_least_exacts_optimum(path, tmp_path):
    """On the tiny scenario and its variants the bound is >= exact's proven optimum and
    <= the achievable maximum."""
    from services.pipeline.prepare import prepare

    inst = prepare(path, cache_dir=tmp_path).instance
    plan = get_solver("exact").solve(inst, time_limit_s=60.0)
    assert plan.info["optimal"]
    best = score_route(inst, plan.nodes).total
    b = upper_bound(inst, time_limit_s=10.0)
    assert best <= b.value + 1e-9 <= inst.max_value + 1e-9
    assert b.gap_pct(best) >= 0.0


@pytest.mark.parametrize("seed", range(6))
def test_bound_holds_with_a_binding_distance_cap(seed):
    """Random instances whose total cap binds: exact's optimum never exceeds the bound, and
    the bound is below the achievable maximum when some sites are out of reach."""
    inst = random_instance(seed, n_sites=5, n_divisions=2, n_patches=6, view_prob=0.6,
                           max_total_distance_m=60.0)
    plan = get_solver("exact").solve(inst, time_limit_s=30.0)
    b = upper_bound(inst, time_limit_s=5.0)
    assert score_route(inst, plan.nodes).total <= b.value + 1e-9
    assert b.value <= inst.max_value + 1e-9


def test_unreachable_sites_lower_the_bound():
    """With a cap too short to leave the start, only the start site's views count."""
    inst = random_instance(1, n_sites=5, n_divisions=2, n_patches=6, view_prob=0.6,
                           max_total_distance_m=1e-3)
    at_start = np.flatnonzero(inst.node_site == inst.start_site)
    b = upper_bound(inst, time_limit_s=2.0)
    assert b.value <= score_route(inst, at_start).total + 1e-9
    assert b.parts["reachable"] <= inst.max_value


def test_no_cp_sat_gives_the_reachable_bound():
    """time_limit_s=0 skips the site model and returns the reachable relaxation."""
    inst = replace(random_instance(2, n_sites=4, n_patches=5), max_total_distance_m=50.0)
    b = upper_bound(inst, time_limit_s=0.0)
    assert "sites" not in b.parts and b.value == min(b.parts["reachable"], inst.max_value)


def test_plan_reports_the_bound_and_the_gap(tmp_path, capsys):
    """`skylight plan --objective optwind` prints the bound beside the plan, never below the
    plan's value (the bound relaxes eqs. 8-12: the model objective's plans have none)."""
    import json

    from services.commands.cli import main

    code = main(["plan", str(TINY[0]), "--solver", "greedy", "--time-limit", "2", "--json",
                 "--objective", "optwind", "--bound-time-limit", "2",
                 "--cache-dir", str(tmp_path)])
    s = json.loads(capsys.readouterr().out)
    assert code == 0
    assert s["value"] <= s["upper_bound"] + 1e-9 <= s["max_value"] + 1e-9
    assert s["gap_to_bound_pct"] == pytest.approx(
        100 * (s["upper_bound"] - s["value"]) / s["upper_bound"])
    assert main(["plan", str(TINY[0]), "--bound-time-limit", "-1",
                 "--cache-dir", str(tmp_path)]) == 2


def test_an_instance_without_pairs_is_bounded_by_its_singles():
    """No view can pair (thresholds impossible): the bound counts single views only."""
    inst = random_instance(4, n_sites=4, n_patches=5, max_total_distance_m=80.0)
    inst = replace(inst, rel_min_deg=inst.rel_max_deg + 1.0)
    b = upper_bound(inst, time_limit_s=2.0)
    assert b.value <= float(inst.score_single.sum()) + 1e-9


@pytest.mark.parametrize("seed", range(8))
def test_bound_holds_where_one_site_pairs_with_itself(seed):
    """Incidence alone may make a pair (no view-angle minimum): views of one site in two
    divisions pair, so the site model must let one site earn a pair; exact stays below."""
    inst = random_instance(seed, n_sites=4, n_divisions=3, n_patches=5, view_prob=0.7,
                           max_total_distance_m=50.0)
    inst = replace(inst, rel_min_deg=np.array([0.0, 5.0]), rel_max_deg=np.array([40.0, 60.0]))
    plan = get_solver("exact").solve(inst, time_limit_s=30.0)
    assert score_route(inst, plan.nodes).total <= upper_bound(inst, time_limit_s=5.0).value + 1e-9
