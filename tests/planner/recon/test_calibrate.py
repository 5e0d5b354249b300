"""The predictor's calibration on outcomes it made itself: the fit finds parameters that
predict them again, and the judge reports what it is given."""

from __future__ import annotations

from dataclasses import replace

import helpers
import numpy as np
import pytest

from ground.ranking import plot_ranking
from planner.recon.calibrate import Outcome, evaluate, fit, fit_dense, rank_correlation
from planner.recon.params import ReconParams
from planner.recon.predict import images_of_nodes, predict


@pytest.fixture(scope="module")
def truth() -> ReconParams:
    return ReconParams.from_file(helpers.SCENARIOS / "params" / "reconstructability.toml")


def _outcomes(inst, params, n: int, seed: int, pit: str) -> list[Outcome]:
    """Loops "run" by the predictor itself: its registered images and patch probabilities."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        nodes = rng.choice(inst.n_nodes, size=8, replace=False)
        imgs = images_of_nodes(inst, nodes)
        pred = predict(inst, imgs, params)
        model = np.where(pred.registered, 0, -1)
        out.append(Outcome(pit=pit, label=f"plan{i}", instance=inst, images=pred.images,
                           model=model, coverage=pred.patch_probability.copy(),
                           coverage_achievable_pct=pred.coverage_pct))
    return out


def test_the_dense_fit_recovers_what_made_the_coverage(tiny_instance, truth):
    """Coverage made by known dense parameters is fitted back to a small residual from a start
    far from them."""
    data = _outcomes(tiny_instance, truth, 6, 0, "tiny")
    start = replace(truth.dense, pair_rate=truth.dense.pair_rate * 8.0, max_coverage=0.5)
    got, figures = fit_dense(data, start)
    assert figures["dense_weighted_rms"] < 0.02
    assert got.max_coverage == pytest.approx(truth.dense.max_coverage, abs=0.05)


def test_the_dense_fit_recovers_the_foot_of_the_wall(tiny_instance, truth):
    """Coverage made with a ceiling of 0.3 at the foot of the wall is fitted back to it from a
    start of 0.9 (tiny made to have a floor: ``helpers.footed``)."""
    inst = helpers.footed(tiny_instance)
    made = replace(truth, dense=replace(truth.dense, foot_band_m=4.0, foot_coverage=0.3))
    data = _outcomes(inst, made, 6, 0, "tiny")
    got, figures = fit_dense(data, replace(made.dense, foot_coverage=0.9))
    assert figures["dense_weighted_rms"] < 0.02
    assert got.foot_band_m == 4.0 and got.foot_coverage == pytest.approx(0.3, abs=0.03)


def test_the_judge_reports_held_out_pits(tiny_instance, truth):
    """evaluate gives per-plan errors and per-pit rank correlations; the same parameters that
    made the outcomes predict them exactly."""
    held = _outcomes(tiny_instance, truth, 4, 1, "tiny")
    rep = evaluate(held, truth)
    assert len(rep["rows"]) == 4 and set(rep["pits"]) == {"tiny"}
    assert rep["mean_abs_error_pct"] < 1e-9
    assert rep["within_10_points"] == 4
    params, figures = fit(_outcomes(tiny_instance, truth, 6, 2, "tiny-fit"), truth)
    assert figures["outcomes"] == 6 and figures["pits"] == ["tiny-fit"]
    assert evaluate(held, params)["mean_abs_error_pct"] < 5.0


def test_rank_correlation():
    """Spearman's rank correlation: +1, -1, ties, and too few values."""
    assert rank_correlation([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert rank_correlation([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert rank_correlation([1, 2, 2, 3], [1, 2, 3, 4]) > 0.9
    assert np.isnan(rank_correlation([1, 2], [1, 2]))
    assert np.isnan(rank_correlation([1, 1, 1], [1, 2, 3]))


def test_optwinds_rank_correlation_leaves_out_a_plan_it_does_not_score():
    """A pit's plans with a full view set among them (no OPTWIND value: NaN): the predictor's
    rank correlation takes every plan, OPTWIND's the plans it scores."""
    from planner.recon.calibrate import per_pit

    rows = [{"pit": "p", "predicted_pct": v, "reconstructed_pct": v + 1.0, "error_pct": -1.0,
             "optwind_pct": o} for v, o in ((10.0, 30.0), (20.0, 50.0), (30.0, 70.0),
                                            (40.0, float("nan")))]
    got = per_pit(rows)["p"]
    assert got["plans"] == 4 and got["spearman"] == pytest.approx(1.0)
    assert got["spearman_optwind"] == pytest.approx(1.0)


def test_the_ranking_picture(tmp_path):
    """ranking.png is written; mismatched inputs are refused."""
    path = plot_ranking(["a", "b", "c"], [10.0, 20.0, 30.0], [12.0, 25.0, 28.0],
                        tmp_path / "r.png", title="test")
    assert path.stat().st_size > 1000
    with pytest.raises(ValueError, match="one predicted and one reconstructed"):
        plot_ranking(["a"], [1.0, 2.0], [1.0], tmp_path / "x.png")


def _rule_made(inst, imgs, match, *, min_log_inliers: float = -np.inf) -> Outcome:
    """An outcome of ``imgs`` whose verified pairs are the ones the rule ``match`` expects
    (rounded to whole matches), keeping pairs with ``ln(1 + mu) > min_log_inliers``."""
    from planner.recon.pairs import (
        entries_of_images,
        entry_pairs,
        expected_inliers,
        match_log_inliers,
        pair_features,
    )
    from planner.recon.table import view_table

    t = view_table(inst)
    a, b, f = pair_features(t, *entry_pairs(t, entries_of_images(t, imgs)))
    z = match_log_inliers(f, match)
    keep = z > min_log_inliers
    pairs = np.column_stack([a[keep], b[keep], np.round(expected_inliers(z[keep]))])
    return Outcome(pit="tiny", label="p", instance=inst, images=imgs,
                   model=np.zeros(imgs.size, dtype=np.int64), coverage=np.zeros(inst.n_patches),
                   coverage_achievable_pct=0.0, pairs=pairs.astype(np.int64))


@pytest.mark.parametrize("loss", ["log", "counts"])
def test_the_match_fit_recovers_the_rule_from_verified_pairs(tiny_instance, truth, loss):
    """Pairs whose inliers the rule itself made give the rule back (its intercept and scales),
    under either loss."""
    from planner.recon.calibrate import fit_match

    rng = np.random.default_rng(4)
    # a rule with every term at work, whatever the repository's file holds
    rule = replace(truth.match, tilt_scale=0.5, incidence_weight=0.6)
    data = [_rule_made(tiny_instance, images_of_nodes(
        tiny_instance, rng.choice(tiny_instance.n_nodes, size=10, replace=False)), rule,
        min_log_inliers=1.0) for _ in range(6)]
    far = replace(rule, intercept=1.0, view_angle_scale_deg=10.0, tilt_scale=5.0,
                  incidence_weight=0.0)
    got, figures = fit_match(data, far, loss=loss)
    assert figures["match_fitted"] == 1 and figures["match_pairs"] > 50
    assert got.intercept == pytest.approx(rule.intercept, abs=0.3)
    assert got.view_angle_scale_deg == pytest.approx(rule.view_angle_scale_deg, rel=0.2)
    assert got.tilt_scale == pytest.approx(rule.tilt_scale, rel=0.2)
    assert got.incidence_weight == pytest.approx(rule.incidence_weight, abs=0.15)
    # without verified pairs the rule is kept as it was
    bare = [replace(o, pairs=None) for o in data]
    kept, f2 = fit_match(bare, far, loss=loss)
    assert kept == far and f2["match_fitted"] == 0


def test_the_counts_loss_lowers_the_rule_where_pairs_fail(tiny_instance, truth):
    """Half the rule's pairs verifying nothing (the other half as the rule expects): the
    least-squares fit on ln(1 + inliers) expects far fewer inliers (the mean of logs), the
    counts fit about half as many, the factor the summed inliers fell by."""
    from planner.recon.calibrate import fit_match

    rng = np.random.default_rng(5)
    data = [_rule_made(tiny_instance, images_of_nodes(
        tiny_instance, rng.choice(tiny_instance.n_nodes, size=12, replace=False)), truth.match,
        min_log_inliers=3.0) for _ in range(6)]
    failed = []
    for o in data:
        pairs = o.pairs.copy()
        pairs[rng.random(len(pairs)) < 0.5, 2] = 0
        failed.append(replace(o, pairs=pairs))
    log_fit, _ = fit_match(failed, truth.match, loss="log")
    counts_fit, _ = fit_match(failed, truth.match, loss="counts")

    def summed(rule):
        """The rule's summed 1 + mu over the pairs (exp of ln(1 + inliers) less residual)."""
        from planner.recon.calibrate import match_residuals

        return sum(float(np.sum((1 + o.pairs[:, 2]) * np.exp(-match_residuals(o, rule))))
                   for o in failed)

    # the other weights may take part of the fall (several columns move together), so the
    # sums are what is checked
    assert summed(counts_fit) / summed(truth.match) == pytest.approx(0.5, abs=0.1)
    assert summed(log_fit) / summed(truth.match) < 0.3
    with pytest.raises(ValueError, match="match loss"):
        fit_match(failed, truth.match, loss="squares")


def test_match_residuals_measure_how_far_a_rule_is_from_the_verified_pairs(tiny_instance, truth):
    """Pairs made by the rule itself leave residuals near 0; the same pairs judged by a rule
    whose intercept is 0.7 higher leave a mean residual of -0.7."""
    from planner.recon.calibrate import match_residuals

    imgs = images_of_nodes(tiny_instance, list(range(0, tiny_instance.n_nodes, 2)))
    # pairs of 20 inliers or more: the rounding to whole matches is small there
    o = _rule_made(tiny_instance, imgs, truth.match, min_log_inliers=3.0)
    assert len(o.pairs) > 10
    assert abs(float(np.mean(match_residuals(o, truth.match)))) < 0.05
    higher = replace(truth.match, intercept=truth.match.intercept + 0.7)
    assert float(np.mean(match_residuals(o, higher))) == pytest.approx(-0.7, abs=0.05)


def test_adapting_to_a_pit_moves_only_the_intercept_back_to_its_pairs(tiny_instance, truth):
    """A rule 0.8 too low for a pit's pairs (its pairs made by the true rule) is moved back by
    the pit's own verified pairs: the intercept to within 0.05, every scale as it was; with
    too few pairs it says so instead."""
    from planner.recon.calibrate import adapt_intercept

    imgs = images_of_nodes(tiny_instance, list(range(0, tiny_instance.n_nodes, 2)))
    o = _rule_made(tiny_instance, imgs, truth.match, min_log_inliers=3.0)
    low = replace(truth, match=replace(truth.match, intercept=truth.match.intercept - 0.8))
    got, figures = adapt_intercept([o], low)
    assert got.match.intercept == pytest.approx(truth.match.intercept, abs=0.05)
    assert figures["intercept_shift"] == pytest.approx(0.8, abs=0.05)
    assert replace(got.match, intercept=0.0) == replace(low.match, intercept=0.0)
    assert got.dense == low.dense
    with pytest.raises(ValueError, match="needs at least 20"):
        adapt_intercept([replace(o, pairs=o.pairs[:5])], low)
    with pytest.raises(ValueError, match="0 verified pairs"):
        adapt_intercept([replace(o, pairs=None)], low)


def test_adapting_the_view_angle_finds_a_pits_steeper_fall(tiny_instance, truth):
    """A pit whose matches fall off with the view angle twice as fast as the start's rule
    (its pairs made by that rule): with ``view_angle`` the adaptation finds the scale (within
    15 %) and the intercept, every other weight kept; without it the scale stays."""
    from planner.recon.calibrate import adapt_intercept

    steep = replace(truth.match, view_angle_scale_deg=truth.match.view_angle_scale_deg / 2)
    imgs = images_of_nodes(tiny_instance, list(range(tiny_instance.n_nodes)))
    o = _rule_made(tiny_instance, imgs, steep, min_log_inliers=1.0)
    got, figures = adapt_intercept([o], truth, view_angle=True)
    assert got.match.view_angle_scale_deg == pytest.approx(steep.view_angle_scale_deg, rel=0.15)
    assert got.match.intercept == pytest.approx(steep.intercept, abs=0.3)
    assert figures["view_angle_scale_deg"] == got.match.view_angle_scale_deg
    keep = {"overlap_weight", "range_ratio_scale", "sun_azimuth_scale_deg",
            "sun_elevation_scale_deg", "tilt_scale", "incidence_weight", "min_pair_inliers",
            "join_inliers", "min_overlap"}
    assert all(getattr(got.match, k) == getattr(truth.match, k) for k in keep)
    only, _ = adapt_intercept([o], truth)
    assert only.match.view_angle_scale_deg == truth.match.view_angle_scale_deg
