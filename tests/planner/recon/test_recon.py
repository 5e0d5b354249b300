"""The predictor of reconstruction (planner.recon) on small fixtures: its checks, and the
incremental scorer against the from-scratch prediction."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import helpers
import numpy as np
import pytest

from planner.objective import objective_of
from planner.recon.pairs import entries_of_images, entry_pairs, match_log_inliers, pair_features
from planner.recon.params import ReconParams
from planner.recon.predict import images_of_nodes, predict
from planner.recon.score import score_model
from planner.recon.scorer import ModelScorer
from planner.recon.table import view_table
from planner.state import MissionState
from planner.synthetic import wall_instance

PARAMS_FILE = helpers.SCENARIOS / "params" / "reconstructability.toml"


@pytest.fixture(scope="module")
def params() -> ReconParams:
    """The repository's fitted parameters."""
    return ReconParams.from_file(PARAMS_FILE)


def _chain(n: int, step: int, width: int, sun_az: list[float] | None = None):
    """``n`` cameras along a wall, each seeing ``width`` patches, ``step`` patches apart."""
    return wall_instance([(4.0 * step * i + 2.0 * width, -30.0) for i in range(n)],
                         [list(range(step * i, step * i + width)) for i in range(n)],
                         sun_az or [180.0] * n, n_patches=step * (n - 1) + width)


def test_two_images_of_disjoint_wall_never_join(params):
    """Images that share no patch of their footprints have no edge and are two models."""
    inst = wall_instance([(0.0, -30.0), (60.0, -30.0)], [list(range(0, 8)), list(range(14, 22))],
                         [180.0, 180.0])
    pred = predict(inst, [0, 1], params)
    assert pred.edges.shape[0] == 0
    assert pred.component[0] != pred.component[1]
    assert pred.model_sizes == [1, 1]
    assert pred.n_registered == 1


def test_a_chain_of_overlapping_images_joins(params):
    """Each image overlaps the next only: all join one model through the chain."""
    inst = _chain(6, 3, 6)
    pred = predict(inst, range(6), params)
    assert pred.model_sizes == [6]
    assert pred.n_registered == 6
    # the first and last share nothing: they join through the others
    assert not np.any((pred.edges[:, 0] == 0) & (pred.edges[:, 1] == 5))
    assert pred.coverage_pct > 0


def test_a_broken_chain_splits_into_two_models(params):
    """Take out the middle image of the chain and the two halves are separate models."""
    inst = _chain(5, 3, 6)
    pred = predict(inst, [0, 1, 3, 4], params)
    assert pred.model_sizes == [2, 2]


def test_a_pair_under_suns_120_degrees_apart_scores_lower(params):
    """The same two images under one sun match and reconstruct better than under two suns
    whose azimuths differ by 120 degrees."""
    cams, feet = [(10.0, -30.0), (24.0, -30.0)], [list(range(0, 8)), list(range(2, 10))]
    same = wall_instance(cams, feet, [180.0, 180.0])
    apart = wall_instance(cams, feet, [120.0, 240.0])
    z = {}
    for name, inst in (("same", same), ("apart", apart)):
        t = view_table(inst)
        ea, eb = entry_pairs(t, entries_of_images(t, np.array([0, 1])))
        _, _, f = pair_features(t, ea, eb)
        z[name] = float(match_log_inliers(f, params.match)[0])
        assert f["sun_az_deg"][0] == pytest.approx(0.0 if name == "same" else 120.0)
    assert z["apart"] < z["same"]
    assert predict(apart, [0, 1], params).value < predict(same, [0, 1], params).value


def _pair_at(angles_deg: tuple[float, float], *, range_m: float = 30.0, sun_az_deg: float = 180.0,
             sun_el_deg: float = 30.0):
    """Two images of one patch (patch 6 of a wall in the cameras' plane, normal -y), from
    ``range_m`` away at horizontal angles ``angles_deg`` to its normal: their pair features."""
    centre_x = 6 * 4.0
    cams = [(centre_x + range_m * math.sin(math.radians(a)), -range_m * math.cos(math.radians(a)))
            for a in angles_deg]
    inst = wall_instance(cams, [[6], [6]], [sun_az_deg] * 2, sun_el_deg=sun_el_deg,
                         wall_depth_m=0.0)
    t = view_table(inst)
    return pair_features(t, *entry_pairs(t, entries_of_images(t, np.array([0, 1]))))[2]


def test_the_transition_tilt_of_simple_views():
    """1 for two views alike; 1 / cos against a square-on view; t * s for two grazing views
    at right angles on the plane; the same in the compiled kernel."""
    from planner.recon.kernels import _log_transition_tilt
    from planner.recon.pairs import log_transition_tilt

    def tilt(dot, ca, cb):
        return float(log_transition_tilt(ca, cb, dot - ca * cb))

    c60 = 0.5
    assert tilt(1.0, c60, c60) == pytest.approx(0.0, abs=1e-6)
    assert tilt(c60, 1.0, c60) == pytest.approx(math.log(2.0))
    # two rays at 60 degrees to the normal whose projections on the plane are at right angles
    assert tilt(c60 * c60, c60, c60) == pytest.approx(math.log(4.0))
    # mirror views (+-60 degrees in one plane): the stretch of one undone and applied again
    assert tilt(math.cos(math.radians(120.0)), c60, c60) == pytest.approx(0.0, abs=1e-6)
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.normal(size=3), rng.normal(size=3)
        a[2], b[2] = abs(a[2]), abs(b[2])  # the normal is +z
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        dot, ca, cb = float(a @ b), float(a[2]), float(b[2])
        assert _log_transition_tilt(ca, cb, dot - ca * cb, 1e-3) == pytest.approx(
            tilt(dot, ca, cb), rel=1e-9, abs=1e-7)


def test_the_same_view_angle_matches_worse_on_a_wall_seen_obliquely(params):
    """Two pairs 30 degrees apart: views at -15 and +15 degrees to the wall's normal match
    better than views at 50 and 80 degrees (the affine stretch between them is larger)."""
    square, oblique = _pair_at((-15.0, 15.0)), _pair_at((50.0, 80.0))
    assert square["view_angle_deg"][0] == pytest.approx(oblique["view_angle_deg"][0], abs=0.5)
    assert square["ln_range_ratio"][0] == pytest.approx(oblique["ln_range_ratio"][0], abs=1e-6)
    assert oblique["ln_tilt"][0] > square["ln_tilt"][0] + 1.0
    # the tilt term alone (the grazing term, which prices the obliquity too, off)
    rule = replace(params.match, tilt_scale=0.5, grazing_weight=0.0)
    assert match_log_inliers(oblique, rule)[0] < match_log_inliers(square, rule)[0] - 4.0
    # and the term is what makes the difference: without it the two pairs are alike
    flat = replace(rule, tilt_scale=1e6)
    assert match_log_inliers(oblique, flat)[0] == pytest.approx(
        match_log_inliers(square, flat)[0], abs=0.2)


def test_a_grazing_sun_matches_worse_than_a_high_one(params):
    """The same pair with the sun 10 degrees off the wall's plane against 60 degrees off it:
    fewer expected inliers, by the rule's incidence weight times the log of the cosines."""
    rule = replace(params.match, incidence_weight=0.6)
    high = _pair_at((-10.0, 10.0), sun_az_deg=180.0, sun_el_deg=30.0)
    grazing = _pair_at((-10.0, 10.0), sun_az_deg=100.0, sun_el_deg=0.0)
    gap = math.log(math.cos(math.radians(30.0)) / math.cos(math.radians(80.0)))
    assert (match_log_inliers(high, rule)[0] - match_log_inliers(grazing, rule)[0]
            == pytest.approx(0.6 * gap, rel=1e-6))


def test_a_wall_seen_grazing_in_either_image_matches_worse(params):
    """Two pairs 30 degrees apart in view angle and alike in transition tilt's terms of the
    rule otherwise: views at -15 and +15 degrees to the wall's normal against 15 and 45. The
    grazing term takes ``weight * -ln(cos 45)`` off the second, ``weight * -ln(cos 15)`` off
    the first: the more oblique of the two views is what it prices."""
    square, oblique = _pair_at((-15.0, 15.0)), _pair_at((15.0, 45.0))
    assert square["grazing"][0] == pytest.approx(-math.log(math.cos(math.radians(15.0))),
                                                 rel=1e-6)
    assert oblique["grazing"][0] == pytest.approx(-math.log(math.cos(math.radians(45.0))),
                                                  rel=1e-6)
    off = replace(params.match, grazing_weight=0.0)
    on = replace(params.match, grazing_weight=2.0)
    for f in (square, oblique):
        assert (match_log_inliers(f, off)[0] - match_log_inliers(f, on)[0]
                == pytest.approx(2.0 * f["grazing"][0], rel=1e-9))


@pytest.mark.parametrize("join", [None, 400.0])
def test_the_incremental_scorer_agrees_with_the_grazing_term(join, tiny_instance, params):
    """With a heavy grazing term, the compiled scan (adds, gains, losses) still gives the
    from-scratch prediction's values."""
    params = _with_join(replace(params, match=replace(params.match, grazing_weight=2.0)), join)
    rng = np.random.default_rng(11)
    every = np.arange(tiny_instance.n_nodes)
    for nodes in _random_routes(tiny_instance, rng, 4, 9):
        sc = ModelScorer(tiny_instance, params)
        for n in nodes:
            expect = sc.gain(int(n))
            np.testing.assert_allclose(sc.add(int(n)), expect, atol=1e-9)
        np.testing.assert_allclose(sc.total, score_model(tiny_instance, nodes, params).total,
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(sc.gains(every), [sc.gain(int(n)) for n in every], atol=1e-9)
        np.testing.assert_allclose(sc.losses(sc.nodes), [sc.loss(n) for n in sc.nodes],
                                   atol=1e-9)


def test_stereo_needs_two_viewpoints(params):
    """Two images from one camera position reconstruct nothing (no triangulation angle)."""
    inst = wall_instance([(10.0, -30.0), (10.0, -30.0)], [list(range(0, 8)), list(range(2, 10))],
                         [180.0, 180.0])
    pred = predict(inst, [0, 1], params)
    assert pred.model_sizes == [2]
    assert pred.predicted_m2 == 0.0


def _random_routes(inst, rng, n_routes: int, size: int):
    for _ in range(n_routes):
        yield rng.choice(inst.n_nodes, size=min(size, inst.n_nodes), replace=False)


JOIN_LIMITS = [None, 20.0, 400.0, 1500.0]  # the file's, and joins easy to hard


def _with_join(params: ReconParams, join: float | None) -> ReconParams:
    return params if join is None else replace(params, match=replace(params.match,
                                                                     join_inliers=join))


def _with_foot(params: ReconParams, foot: bool) -> ReconParams:
    """A ceiling of 0.4 on the wall's lowest 4 m (of :func:`helpers.footed`), or none."""
    return replace(params, dense=replace(params.dense, foot_band_m=4.0 if foot else 0.0,
                                         foot_coverage=0.4 if foot else 1.0))



@pytest.mark.parametrize("foot", [False, True])
@pytest.mark.parametrize("join", JOIN_LIMITS)
@pytest.mark.parametrize("which", ["tiny", "chain"])
def test_incremental_scorer_agrees_with_the_prediction(which, join, foot, tiny_instance, params):
    """Adding and removing nodes one by one, and all at once, gives the from-scratch value
    (with and without a ceiling at the foot of the wall)."""
    inst = tiny_instance if which == "tiny" else _chain(12, 2, 5)
    if foot and which == "tiny":
        inst = helpers.footed(inst)
    params = _with_foot(_with_join(params, join), foot)
    rng = np.random.default_rng(3)
    for nodes in _random_routes(inst, rng, 6, 9):
        sc = ModelScorer(inst, params)
        for n in nodes:
            expect = sc.gain(int(n))
            np.testing.assert_allclose(sc.add(int(n)), expect, atol=1e-9)
        want = score_model(inst, nodes, params).total
        np.testing.assert_allclose(sc.total, want, rtol=1e-9, atol=1e-9)
        for n in nodes[::3]:
            expect = sc.loss(int(n))
            np.testing.assert_allclose(sc.remove(int(n)), expect, atol=1e-9)
        rest = [int(n) for i, n in enumerate(nodes) if i % 3]
        want = score_model(inst, rest, params).total
        np.testing.assert_allclose(sc.total, want, rtol=1e-9, atol=1e-9)
        bulk = ModelScorer(inst, params)
        bulk.add_many(rest)
        np.testing.assert_allclose(bulk.total, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("foot", [False, True])
@pytest.mark.parametrize("join", JOIN_LIMITS)
def test_many_gains_and_losses_equal_one_at_a_time(join, foot, tiny_instance, params):
    """``gains`` and ``losses`` answer what ``gain`` and ``loss`` answer, node by node."""
    inst = helpers.footed(tiny_instance) if foot else tiny_instance
    params = _with_foot(_with_join(params, join), foot)
    sc = ModelScorer(inst, params)
    every = np.arange(inst.n_nodes)
    rng = np.random.default_rng(5)
    for step in range(12):
        np.testing.assert_allclose(sc.gains(every), [sc.gain(int(n)) for n in every], atol=1e-9)
        if sc.nodes:
            np.testing.assert_allclose(sc.losses(sc.nodes), [sc.loss(n) for n in sc.nodes],
                                       atol=1e-9)
        open_ = [int(n) for n in every if n not in sc]
        if step % 3 == 2 and sc.nodes:
            sc.remove(int(rng.choice(sc.nodes)))
        elif open_:
            sc.add(int(rng.choice(open_)))


def test_the_foot_of_the_wall_is_capped_and_nothing_else(tiny_instance, params):
    """With a foot band the wall patches within it above the floor are predicted
    ``foot_coverage`` times what they were, every other patch the same."""
    from planner.recon.table import view_table

    # tiny's wall is one row and has no floor patch, so no foot
    assert np.isinf(view_table(tiny_instance).patch_foot_height_m).all()
    inst = helpers.footed(tiny_instance)
    t = view_table(inst)
    wall = inst.patch_label == list(inst.patch_label_names).index("wall")
    assert np.isinf(t.patch_foot_height_m[~wall]).all()
    np.testing.assert_allclose(t.patch_foot_height_m[2::2], 2.0)
    imgs = images_of_nodes(inst, range(inst.n_nodes))
    plain = predict(inst, imgs, _with_foot(params, False))
    capped = predict(inst, imgs, _with_foot(params, True))
    foot = t.patch_foot_height_m < 4.0
    assert (foot & (plain.patch_probability > 0)).any() and (~foot & wall).any()
    np.testing.assert_allclose(capped.patch_probability[foot], 0.4 * plain.patch_probability[foot])
    np.testing.assert_array_equal(capped.patch_probability[~foot], plain.patch_probability[~foot])
    with pytest.raises(ValueError, match="foot_coverage"):
        replace(params.dense, foot_coverage=0.0)
    with pytest.raises(ValueError, match="foot_band_m"):
        replace(params.dense, foot_band_m=-1.0)


def test_a_copy_is_independent(tiny_instance, params):
    """Changing a copy leaves the original's value and gains as they were."""
    sc = ModelScorer(tiny_instance, params)
    sc.add_many([0, 3, 5])
    before, gains = sc.total, sc.gains(np.arange(tiny_instance.n_nodes))
    other = sc.copy()
    other.add(7)
    other.remove(0)
    assert sc.total == before
    np.testing.assert_array_equal(sc.gains(np.arange(tiny_instance.n_nodes)), gains)


def test_the_state_images_count_and_rejected_ones_do_not(tiny_instance, params):
    """Images taken (the state's) count as a plan's own; an image left out of them (rejected)
    removes its edges and its share of the value."""
    inst = tiny_instance
    nodes = [0, 3, 5, 9]
    imgs = images_of_nodes(inst, nodes)
    full = predict(inst, imgs, params).value  # the images' value, none of them charged
    assert score_model(inst, nodes, params).total < full or params.objective.image_cost_share == 0
    taken = MissionState(site=int(inst.node_site[9]), t_s=float(inst.node_open_s[9]),
                         visited_nodes=frozenset(nodes), images_taken=imgs,
                         views_ratings_deg=np.zeros((0, 2), dtype=np.int32))
    np.testing.assert_allclose(score_model(inst, [], params, taken).total, full)
    assert ModelScorer(inst, params, taken).total == pytest.approx(full)
    rejected = replace(taken, images_taken=imgs[1:])
    assert score_model(inst, [], params, rejected).total < full
    assert ModelScorer(inst, params, rejected).total == pytest.approx(
        predict(inst, imgs[1:], params).value)  # the state's images cost nothing more


def test_footprints_hold_every_qualifying_view(tiny_instance):
    """An image's footprint on the prior holds the patches it is rated for, and more."""
    inst = tiny_instance
    assert inst.has_view_geometry
    foot = [set(inst.image_foot_patch[inst.image_foot_ptr[i]:inst.image_foot_ptr[i + 1]])
            for i in range(inst.n_images)]
    for v in range(inst.n_views):
        assert int(inst.view_patch[v]) in foot[int(inst.view_image[v])]
    assert sum(map(len, foot)) > inst.n_views


def test_the_model_objective_needs_view_geometry(hand_instance, params):
    """An instance without view geometry is refused with a message that says why."""
    with pytest.raises(ValueError, match="no view geometry"):
        ModelScorer(hand_instance, params)


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace("[objective]", "[objectives]"), r"unknown table \[objectives\]"),
    (lambda t: t.replace("join_inliers = ", "#"), r"\[match\]: missing key 'join_inliers'"),
    (lambda t: re.sub(r"tilt_scale = \S+", "", t),
     r"\[match\]: missing key 'tilt_scale'.*refitted"),
    (lambda t: re.sub(r"tilt_scale = \S+", "tilt_scale = 0.0", t), r"tilt_scale must be > 0"),
    (lambda t: re.sub(r"incidence_weight = \S+", "incidence_weight = -1.0", t),
     r"incidence_weight must be >= 0"),
    (lambda t: re.sub(r"grazing_weight = \S+", "grazing_weight = -0.5", t),
     r"grazing_weight must be >= 0"),
    (lambda t: re.sub(r"min_pair_inliers = \S+", "min_pair_inliers = -1.0", t),
     r"min_pair_inliers must be >= 0"),
    (lambda t: re.sub(r"support_pairs = \d+", "support_pairs = 2.5", t),
     r"support_pairs: expected an integer"),
    (lambda t: t.replace("max_coverage = ", "max_coverage = 1.5 #"), r"max_coverage must be in"),
    (lambda t: t + "\n[dense]\n", r"not valid TOML"),
])
def test_bad_parameter_files_name_the_file_table_and_key(tmp_path, change, message):
    """A wrong parameter file is one ValueError naming the file and what is wrong."""
    bad = tmp_path / "bad.toml"
    bad.write_text(change(PARAMS_FILE.read_text()))
    with pytest.raises(ValueError, match=message) as err:
        ReconParams.from_file(bad)
    assert str(bad) in str(err.value)


def test_a_file_written_before_the_grazing_term_reads_as_it_was_fitted(tmp_path, params):
    """A parameter file without ``grazing_weight`` is the rule it was fitted as: weight 0."""
    old = tmp_path / "old.toml"
    old.write_text(re.sub(r"grazing_weight = \S+\n", "", PARAMS_FILE.read_text()))
    assert "grazing_weight" not in old.read_text()
    assert ReconParams.from_file(old).match.grazing_weight == 0.0


def test_the_parameters_round_trip_through_toml(tmp_path, params):
    """What ``to_toml`` writes, ``from_file`` reads back equal."""
    from planner.recon.params import to_toml

    path = Path(tmp_path / "p.toml")
    path.write_text(to_toml({**params.to_dict(), "fit": {"note": "a test"}}, "header"))
    assert ReconParams.from_file(path) == params


def test_every_solver_plans_under_the_model_objective(tiny_instance, params):
    """greedy, timewindow, routing and exact take the model objective; exact's exhaustive
    search is the best of them, and every plan is judged by the model objective's judge."""
    from planner.solvers import solve_checked

    obj = objective_of("model", params)
    got = {}
    for name in ("greedy", "timewindow", "routing", "exact"):
        # exact stops when it has proven its optimum; the long limit is for a loaded machine
        # (at 5 s, beside two other jobs on two cores, it once ran out first)
        plan, score = solve_checked(name, tiny_instance,
                                    time_limit_s=120 if name == "exact" else 5, objective=obj)
        assert plan.info["objective"] == "model"
        np.testing.assert_allclose(score.total, score_model(tiny_instance, plan.nodes, params).total)
        got[name] = score.total
    assert got["exact"] >= max(got.values()) - 1e-9
    assert got["exact"] > 0


@pytest.mark.parametrize("objective, tries, expected", [
    ("model", None, 3), ("optwind", None, 0), ("model", 0, 0), ("optwind", 5, 5)])
def test_routing_takes_the_replace_tries_of_its_objective(objective, tries, expected, monkeypatch,
                                                          tiny_instance, params):
    """Left unset, ``replace_tries`` is the objective's own (three under the model objective,
    every visit under OPTWIND); set, it is what it says. Seen in the replace moves made."""
    from planner.solvers import solve_checked
    from planner.solvers.routing import RoutingParams, RoutingSolver, ils

    seen = []
    real = ils.replace_visit
    monkeypatch.setattr(ils, "replace_visit",
                        lambda *a, **k: seen.append(a[3] if len(a) > 3 else k["max_tries"])
                        or real(*a, **k))
    solver = RoutingSolver(RoutingParams(ils_iterations=3, ortools_fraction=0.0,
                                         replace_tries=tries))
    obj = objective_of(objective, params if objective == "model" else None)
    solve_checked(solver, tiny_instance, time_limit_s=5, objective=obj)
    assert seen and set(seen) == {expected}


@pytest.mark.parametrize("join", [None, 400.0])
def test_exact_is_the_best_under_harder_joins_too(join, tiny_instance, params):
    """exact's proven optimum is at least what routing finds, under the file's join limit and
    a harder one. (The exhaustive search once took as candidates only the nodes the start
    could drive to next, and bounded a branch by those: on tiny, under the fit of the earlier
    match rule, it proved 253.8 optimal after one route while routing's plan, through a node
    out of a division cap's reach from the start, was worth 344.9.)"""
    from planner.solvers import solve_checked

    obj = objective_of("model", _with_join(params, join))
    routing, r_score = solve_checked("routing", tiny_instance, time_limit_s=5, objective=obj)
    exact, e_score = solve_checked("exact", tiny_instance, time_limit_s=120, objective=obj)
    assert exact.info["optimal"]
    assert e_score.total >= r_score.total - 1e-9


def test_one_weak_bridge_does_not_join_but_many_moderate_pairs_do():
    """Two groups linked by one pair under the limit stay two models; the same groups linked
    by several such pairs whose matches sum past it are one (structure from motion registers
    an image by its matches with the whole model, not with one image)."""
    from planner.recon.graph import join_groups

    # images 0-2 and 3-5 each tightly matched among themselves
    inner_a, inner_b = [0, 1, 0, 3, 4, 3], [1, 2, 2, 4, 5, 5]
    inner_w = [500.0] * 6
    weak = join_groups(6, np.r_[inner_a, 2], np.r_[inner_b, 3], np.r_[inner_w, 60.0], 150.0)
    assert weak.tolist() == [0, 0, 0, 3, 3, 3]
    many = join_groups(6, np.r_[inner_a, 2, 1, 0], np.r_[inner_b, 3, 4, 5],
                       np.r_[inner_w, 60.0, 60.0, 60.0], 150.0)
    assert many.tolist() == [0] * 6


def test_pairs_under_the_verification_minimum_are_no_edge(params):
    """A chain of images whose neighbours expect some inliers each: one model while every
    pair clears ``min_pair_inliers``; apart, in the prediction and in the incremental scorer,
    once the limit is above what each pair expects (structure from motion drops such pairs,
    however many there are)."""
    inst = _chain(4, 3, 6)
    t = view_table(inst)
    imgs = np.arange(4)
    _, _, f = pair_features(t, *entry_pairs(t, entries_of_images(t, imgs)))
    mu = np.expm1(match_log_inliers(f, params.match))
    loose = replace(params, match=replace(params.match, min_pair_inliers=0.0, join_inliers=1.0))
    strict = replace(params, match=replace(loose.match, min_pair_inliers=float(mu.max()) + 1))
    assert predict(inst, imgs, loose).model_sizes == [4]
    assert predict(inst, imgs, strict).model_sizes == [1, 1, 1, 1]
    for p in (loose, strict):
        sc = ModelScorer(inst, p)
        sc.add_many(list(range(inst.n_nodes)))
        assert len(sc.g.models) == len(predict(inst, imgs, p).model_sizes)
        np.testing.assert_allclose(sc.total, score_model(inst, list(range(inst.n_nodes)),
                                                         p).total, rtol=1e-9, atol=1e-9)


def test_the_joined_groups_do_not_depend_on_the_order_of_the_edges():
    """The partition is unique: any order of the same weighted edges gives it, and no two of
    its groups share the limit or more."""
    from planner.recon.graph import join_groups

    rng = np.random.default_rng(11)
    n = 40
    a = rng.integers(0, n, 100)
    b = rng.integers(0, n, 100)
    w = rng.exponential(100.0, 100)
    want = join_groups(n, a, b, w, 150.0)
    assert 1 < len(set(want.tolist())) < n  # neither all one nor all apart: a real test
    for _ in range(5):
        p = rng.permutation(100)
        np.testing.assert_array_equal(join_groups(n, a[p], b[p], w[p], 150.0), want)
        np.testing.assert_array_equal(join_groups(n, b[p], a[p], w[p], 150.0), want)
    sums: dict[tuple[int, int], float] = {}
    for x, y, z in zip(want[a].tolist(), want[b].tolist(), w.tolist(), strict=True):
        if x != y:
            key = (min(x, y), max(x, y))
            sums[key] = sums.get(key, 0.0) + z
    assert max(sums.values()) < 150.0


def test_a_model_without_a_node_stays_one_only_when_the_rest_still_joins(tiny_instance, params):
    """The compiled growth test of a removal (fast_losses' and plan_remove's shortcut) never
    says "one group" where the from-scratch partition of the rest says two."""
    from planner.recon.graph import join_groups

    sc = ModelScorer(tiny_instance, params)
    sc.add_many(list(range(0, tiny_instance.n_nodes, 2)))
    main = sc.g.models[sc.g.main]
    members = np.array(sorted(main.members), dtype=np.int64)
    checked = 0
    for i in members.tolist():
        rest = members[members != i]
        pred = predict(tiny_instance, rest, params)
        if sc.g.still_one(main, np.array([i])):
            checked += 1
            local = {v: k for k, v in enumerate(rest.tolist())}
            ea = [(local[x], local[y], z) for x in rest.tolist()
                  for y, z in sc.g.adj.get(x, {}).items() if y in local and x < y]
            lab = join_groups(rest.size, np.array([e[0] for e in ea], dtype=np.int64),
                              np.array([e[1] for e in ea], dtype=np.int64),
                              np.array([e[2] for e in ea]), params.match.join_inliers)
            assert len(set(lab.tolist())) == 1
            assert len(set(pred.component.tolist())) == 1
    assert checked > 0


def test_shade_is_shown_under_a_dusty_sky_only():
    """Mars's sky lights a shaded wall and floor enough to match (not an overhang's
    underside); the Moon's shade is dark everywhere; Earth's clear sky lights a shaded floor
    but not a wall."""
    from planner.model.photometry import PhotometryParams
    from planner.recon.footprint import shade_shown

    nz = np.array([1.0, 0.0, -1.0])  # a floor, a wall, an overhang's underside
    assert shade_shown(PhotometryParams.for_body("mars"), nz).tolist() == [True, True, False]
    assert shade_shown(PhotometryParams.for_body("moon"), nz).tolist() == [False, False, False]
    assert shade_shown(PhotometryParams.for_body("earth"), nz).tolist() == [True, False, False]


def test_shade_joins_the_footprint_only_while_the_sun_is_up():
    """A patch in shade is in the lit rows of the daytime divisions when its shade is shown,
    never at night, and the lit patches stay as they were."""
    from planner.recon.footprint import lit_rows_of

    incidence = np.array([[30.0, np.nan, np.nan], [np.nan, np.nan, np.nan]])
    sun_up = np.array([True, False])
    div = np.array([0, 1])
    kw = dict(node_division=div, node_open_s=np.zeros(2), node_close_s=np.ones(2),
              node_service_s=np.zeros(2))
    plain, row = lit_rows_of(incidence, sun_up, None, None, **kw)
    assert plain.tolist() == [[True, False, False], [False, False, False]]
    shaded, row2 = lit_rows_of(incidence, sun_up, None, None, shade=np.array([False, True, False]),
                               **kw)
    assert shaded.tolist() == [[True, True, False], [False, False, False]]
    assert row.tolist() == row2.tolist() == [0, 1]


def test_node_patches_are_each_nodes_footprint_union_by_either_path(tiny_instance, monkeypatch):
    """Each node's footprint patches (the marked table, and the sort beyond its size limit)
    are the union of its images' footprints, ascending, the same both ways."""
    from planner.recon import table as table_module

    table = view_table(tiny_instance)
    ptr, patch = table_module.node_patches(table)
    inst = tiny_instance
    for n in range(inst.n_nodes):
        im = inst.images_of(n)
        want = np.unique(inst.image_foot_patch[inst.image_foot_ptr[im.start]:
                                               inst.image_foot_ptr[im.stop]])
        np.testing.assert_array_equal(patch[ptr[n]:ptr[n + 1]], want)
    monkeypatch.setattr(table_module, "NODE_PATCH_TABLE_MAX_CELLS", 0)
    monkeypatch.setattr(table_module, "_NODE_PATCHES", type(table_module._NODE_PATCHES)())
    ptr2, patch2 = table_module.node_patches(table)
    np.testing.assert_array_equal(ptr2, ptr)
    np.testing.assert_array_equal(patch2, patch)


def test_warming_the_model_objective_builds_its_tables(params):
    """warm() builds the view table and the node footprints a first plan would build, so the
    scorer finds them cached; OPTWIND's warm builds nothing and does not fail."""
    from planner.objective import OPTWIND
    from planner.recon import table as table_module

    inst = _chain(5, 2, 4)
    assert inst not in table_module._TABLES
    objective_of("model", params).warm(inst)
    table = table_module._TABLES[inst]
    assert table in table_module._NODE_PATCHES
    OPTWIND.warm(inst)
