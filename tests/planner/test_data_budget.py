"""The data budget in the rules and the judge: the checker, the scorer, every solver, the fit."""

from __future__ import annotations

import helpers
import numpy as np
import pytest

from planner.downlink import downlink_of
from planner.feasibility import Tail, check_plan, schedule, schedule_ignoring_data
from planner.plan import Plan
from planner.scoring import score_route
from planner.solvers import SOLVER_NAMES, solve_checked
from planner.state import MissionState

TINY_DATA = helpers.ROOT / "scenarios" / "data" / "tiny_data.toml"


@pytest.fixture(scope="module")
def data_instance(tmp_path_factory):
    """``scenarios/data/tiny_data.toml``: tiny with 1 MB images, 4 MB storage, 3 windows."""
    from services.pipeline.prepare import prepare

    return prepare(TINY_DATA, cache_dir=tmp_path_factory.mktemp("tiny-data-cache")).instance


def _greedy_overflow(inst):
    """A route that images more than the storage holds before the first window."""
    route = []
    for n in np.argsort(inst.node_open_s, kind="stable"):
        if schedule_ignoring_data(inst, [*route, int(n)]) is not None:
            route.append(int(n))
            timed = schedule_ignoring_data(inst, route)
            if downlink_of(inst, timed.visits).overflow >= 0:
                return route
    raise AssertionError("tiny_data has no overflowing route: the test scenario changed")


def test_the_budget_is_read_from_the_scenario(data_instance):
    """[data]: 1024 x 768 px x 12 bit / 1.18 per image, 4 MB, three windows of 1000 B/s."""
    inst = data_instance
    assert inst.has_data_budget
    np.testing.assert_allclose(inst.image_size_B, 1024 * 768 * 12 / 8 / 1.18)
    assert inst.storage_B == 4e6
    np.testing.assert_allclose(inst.downlink_rate_B_per_s, 1000.0)
    np.testing.assert_allclose(inst.downlink_end_s - inst.downlink_start_s, 3600.0)
    assert "-data-" in inst.input_hash


def test_checker_refuses_an_overflowing_plan_naming_the_visit_and_bytes(data_instance):
    """An image past the storage is one problem naming its visit, node, time and bytes."""
    route = _greedy_overflow(data_instance)
    plan = schedule_ignoring_data(data_instance, route)
    problems = check_plan(data_instance, plan)
    assert len(problems) == 1
    msg = problems[0]
    assert msg.startswith("data: visit ") and f"node {route[-1]}" in msg
    assert "over storage_B 4000000 B" in msg and " s brings the storage to " in msg
    assert schedule(data_instance, route) is None  # the time line refuses it too
    assert Tail.begin(data_instance, None) is not None
    tail = Tail.begin(data_instance, None)
    for n in route[:-1]:
        tail = tail.append(data_instance, n)
        assert tail is not None
    assert tail.append(data_instance, route[-1]) is None  # and the O(1) tail agrees


def test_a_backlog_in_the_state_counts_against_the_storage(data_instance):
    """A state holding 3.5 MB leaves room for no 1 MB image before a window."""
    first = int(np.argmin(data_instance.node_open_s))
    state = MissionState(site=data_instance.start_site,
                         views_ratings_deg=np.zeros((0, data_instance.n_ratings), np.int32),
                         stored_B=3.5e6)
    assert schedule(data_instance, [first]) is not None
    assert schedule(data_instance, [first], state) is None


def test_scoring_counts_only_images_that_arrive(data_instance):
    """Without the windows after it, a route's value is what its earlier images earn."""
    from dataclasses import replace

    plan, _ = solve_checked("greedy", data_instance, time_limit_s=2)
    full = score_route(data_instance, plan.nodes).total
    assert full > 0
    # every window gone but the first: only what the first window sends counts
    first_only = replace(data_instance, downlink_start_s=data_instance.downlink_start_s[:1],
                         downlink_end_s=data_instance.downlink_end_s[:1],
                         downlink_rate_B_per_s=data_instance.downlink_rate_B_per_s[:1],
                         downlink_via=data_instance.downlink_via[:1])
    dl = downlink_of(first_only, plan.visits)
    assert 0 < dl.arrived.sum() < dl.image.size
    home = set(dl.image[dl.arrived].tolist())
    views = [v for n in plan.nodes for v in range(*data_instance.node_view_ptr[n:n + 2])
             if int(data_instance.view_image[v]) in home]
    state = MissionState(site=data_instance.start_site,
                         views_patch=data_instance.view_patch[views],
                         views_ratings_deg=data_instance.view_ratings_deg[views])
    expected = score_route(first_only, [], state).total
    assert score_route(first_only, plan.nodes).total == pytest.approx(expected)
    assert expected < full
    # no budget: every view counts, as before
    plain = replace(data_instance, image_size_B=np.zeros(0), storage_B=float("inf"),
                    downlink_start_s=np.zeros(0), downlink_end_s=np.zeros(0),
                    downlink_rate_B_per_s=np.zeros(0), downlink_via=np.zeros(0, np.int64))
    assert score_route(plain, plan.nodes).total >= full


@pytest.mark.parametrize("solver", SOLVER_NAMES)
def test_every_solver_returns_a_checked_plan_under_a_tight_budget(data_instance, solver):
    """Each solver's plan passes the checker, never overflows, and every visit sends home."""
    plan, score = solve_checked(solver, data_instance, time_limit_s=2)
    assert check_plan(data_instance, plan) == []
    dl = downlink_of(data_instance, plan.visits)
    assert dl.overflow == -1 and dl.peak_B <= data_instance.storage_B + 1e-6
    assert set(dl.visit[dl.arrived].tolist()) == set(range(len(plan.visits)))
    assert score.total == pytest.approx(score_route(data_instance, plan.nodes).total)
    assert score.total > 0


def test_the_fit_drops_the_overflow_and_keeps_the_plan_valid(data_instance):
    """fit_plan turns an overflowing route into a checked one no worse than its kept part."""
    from planner.data_fit import fit_plan

    route = _greedy_overflow(data_instance)
    fitted = fit_plan(data_instance, Plan(schedule_ignoring_data(data_instance, route).visits))
    assert check_plan(data_instance, fitted) == []
    assert set(fitted.info["data_fit"]["dropped"]) <= set(route)
    assert score_route(data_instance, fitted.nodes).total > 0


def test_without_a_budget_nothing_changes(tiny_instance):
    """tiny.toml has no [data]: no budget, and the solvers' plans are not fitted."""
    assert not tiny_instance.has_data_budget
    plan, _ = solve_checked("timewindow", tiny_instance, time_limit_s=2)
    assert "data_fit" not in plan.info


def test_the_onboard_repair_plans_only_what_gets_home(data_instance):
    """The scheduler's repair from a state with a backlog: valid, and every visit arrives."""
    from planner.replan import repair

    plan, _ = solve_checked("routing", data_instance, time_limit_s=1)
    state = MissionState(site=data_instance.start_site,
                         views_ratings_deg=np.zeros((0, data_instance.n_ratings), np.int32),
                         stored_B=2.5e6)
    fixed = repair(data_instance, plan, state)
    assert check_plan(data_instance, fixed, state) == []
    dl = downlink_of(data_instance, fixed.visits, backlog_B=2.5e6)
    assert set(dl.visit[dl.arrived].tolist()) == set(range(len(fixed.visits)))


def test_a_committed_visit_adds_its_images_to_the_storage(data_instance, tiny_instance):
    """advance_past: the committed visit's images are in the storage after it (less what a
    window sends meanwhile); without a budget stored_B stays as it was."""
    from planner.plan import Visit
    from planner.replan import advance_past

    first = int(np.argmin(data_instance.node_open_s))
    t0 = float(data_instance.node_open_s[first])
    visit = Visit(first, t0, t0, t0 + float(data_instance.node_service_s[first]))
    state = MissionState(site=data_instance.start_site,
                         views_ratings_deg=np.zeros((0, data_instance.n_ratings), np.int32))
    after = advance_past(data_instance, state, visit)
    n_img = int(np.diff(data_instance.node_image_ptr)[first])
    assert visit.depart_s < data_instance.downlink_start_s[0]
    assert after.stored_B == pytest.approx(n_img * data_instance.image_size_B[0])
    plain = advance_past(tiny_instance, MissionState(
        site=tiny_instance.start_site, stored_B=5.0,
        views_ratings_deg=np.zeros((0, tiny_instance.n_ratings), np.int32)), visit)
    assert plain.stored_B == 5.0
