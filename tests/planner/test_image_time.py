"""Tests of planner.image_time: the sampling grid, credited views' times, and the judge."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from planner.image_time import (
    NIGHT,
    SHADOW,
    SUN_BEHIND,
    CreditedViews,
    ImageTimeParams,
    credited_views,
    judge_plan,
    judge_views,
    sample_times_s,
    samples_per_division,
    sun_sweep_deg,
)
from planner.lighting import incidence_of_pairs
from planner.plan import Plan, Visit
from planner.scoring import score_plan
from planner.solvers import get_solver, solve_checked
from planner.sun import AnalyticSun
from schemas.scenario import load_scenario
from services.pipeline.prepare import light_scene, prepare

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def prepared(tmp_path, rule: str, name: str = "tiny.toml"):
    """A built-in scenario prepared with ``[sun] lighting_rule = rule``."""
    path = SCENARIOS / name
    s = load_scenario(path)
    s = s.model_copy(update={"sun": s.sun.model_copy(update={"lighting_rule": rule})})
    return prepare(path, cache_dir=tmp_path, scenario=s)


@pytest.mark.parametrize("kw, match", [
    ({"rule": "noon"}, "rule"),
    ({"sun_step_deg": 0.0}, "sun_step_deg"),
    ({"sun_step_deg": float("nan")}, "sun_step_deg"),
    ({"max_samples": 1}, "max_samples"),
    ({"keep_share": 0.0}, "keep_share"),
    ({"keep_share": 1.5}, "keep_share"),
])
def test_params_refuse_bad_values(kw, match):
    """Each bad parameter is refused with a message naming it."""
    with pytest.raises(ValueError, match=match):
        ImageTimeParams(**kw)


def test_sweep_of_an_equatorial_sun_is_its_hour_angle():
    """At latitude 0 and declination 0 the sun moves on a great circle: 360 deg per day."""
    sun = AnalyticSun(latitude_deg=0.0, day_length_s=86400.0)
    assert_allclose(sun_sweep_deg(sun, 4, 3600.0), 15.0, rtol=1e-9)


@pytest.mark.parametrize("sweep, step, cap, want", [
    (0.0, 1.0, 64, 2), (15.0, 1.0, 64, 16), (14.2, 1.0, 64, 16), (28.3, 2.0, 64, 16),
    (500.0, 1.0, 64, 64), (500.0, 1.0, 9, 8)])
def test_samples_per_division_is_even_and_capped(sweep, step, cap, want):
    """S covers the sweep at the step, is even (the centre is a sample) and at most the cap."""
    got = samples_per_division(np.array([1.0, sweep]), ImageTimeParams(sun_step_deg=step,
                                                                       max_samples=cap))
    assert got == want


def test_sample_times_end_on_the_window_products():
    """Sample 0 and S of division t are exactly t*T and (t+1)*T; the centre is sample S/2."""
    t_len = 7398.333333333333
    tau = sample_times_s(36, t_len, 28)
    assert tau.shape == (36, 29)
    assert_array_equal(tau[:, 0], np.arange(36) * t_len)
    assert_array_equal(tau[:, -1], (np.arange(36) + 1) * t_len)
    assert_allclose(tau[:, 14], (np.arange(36) + 0.5) * t_len)
    assert (np.diff(tau, axis=1) > 0).all()


def test_credited_views_are_timed_image_by_image(tmp_path):
    """Image j of a visit starts at start + j * service / n_images; every view of a visited
    node is credited once, at its image's time."""
    prep = prepared(tmp_path, "centre")
    inst = prep.instance
    n = int(np.argmax(np.diff(inst.node_image_ptr)))  # the node with the most images
    start = float(inst.node_open_s[n]) + 10.0
    plan = Plan(visits=(Visit(n, start, start, start + float(inst.node_service_s[n])),))
    cv = credited_views(inst, plan)
    vs, ims = inst.views_of(n), inst.images_of(n)
    assert_array_equal(cv.view, np.arange(vs.start, vs.stop))
    each = inst.node_service_s[n] / (ims.stop - ims.start)
    assert_allclose(cv.t_s, start + (inst.view_image[vs] - ims.start) * each)
    assert (cv.node == n).all() and (cv.visit == 0).all()


def test_judge_agrees_with_the_lighting_rule_and_finds_night(tmp_path):
    """At a view's own time the judge's lit state is planner.lighting's; at night every view
    is invalid for the reason 'night'."""
    prep = prepared(tmp_path, "centre")
    inst, scene = prep.instance, light_scene(prep)
    views = np.arange(inst.n_views)
    node = np.repeat(np.arange(inst.n_nodes), np.diff(inst.node_view_ptr))
    t = inst.node_open_s[node] + 0.3 * (inst.node_close_s[node] - inst.node_open_s[node])
    j = judge_views(inst, scene, CreditedViews(views, node * 0, node, inst.view_image[views], t))
    patch = inst.view_patch
    want = incidence_of_pairs(scene.mesh, scene.patch_centre_m[patch], scene.patch_normal[patch],
                              scene.sun.directions_in_site(t))
    assert_array_equal(np.isfinite(j.incidence_deg), np.isfinite(want))
    assert_array_equal(j.reason == SHADOW, ~np.isfinite(want) & (j.reason != NIGHT)
                       & (j.reason != SUN_BEHIND))
    midnight = scene.sun.noon_t_s + scene.sun.day_length_s / 2  # analytic sun: noon + half a day
    j = judge_views(inst, scene, CreditedViews(views, node * 0, node, inst.view_image[views],
                                               np.full(views.size, midnight)))
    assert (j.reason == NIGHT).all() and j.value_at_image_time == 0.0


def test_centre_rule_credits_views_in_shadow_and_clipped_none(tmp_path):
    """On tiny (56 h lunar divisions) a plan on the centre rule credits views that are unlit or
    outside the thresholds when taken; on the clipped rule every credited view is valid, and
    the judge's planned value is the scorer's."""
    out = {}
    for rule in ("centre", "clipped"):
        prep = prepared(tmp_path, rule)
        plan, score = solve_checked(get_solver("greedy"), prep.instance, time_limit_s=5, seed=0)
        j = judge_plan(prep.instance, plan, light_scene(prep))
        assert j.value_planned == pytest.approx(score_plan(prep.instance, plan).total)
        assert j.value_at_image_time <= j.value_planned + 1e-9
        out[rule] = j
    assert out["centre"].share_valid < 0.95
    assert out["centre"].value_at_image_time < out["centre"].value_planned
    assert out["clipped"].share_valid == 1.0
    assert out["clipped"].value_at_image_time == pytest.approx(out["clipped"].value_planned)
    s = out["centre"].summary()
    assert s["credited_views"] == out["centre"].n_views
    assert s["reasons"]["valid"] == out["centre"].n_valid
    assert sum(s["reasons"].values()) == s["credited_views"]
