"""Tests of ground.model_report: the predicted-against-reconstructed wall picture, by its pixels."""

from __future__ import annotations

import numpy as np
from PIL import Image

from ground.model_report import NO_PREDICTION_RGB, plot_predicted_vs_coverage
from ground.report import ReportData
from ground.scene import COVERAGE_COLORS


def _data(state: np.ndarray) -> ReportData:
    n_around, n_down = 12, 3
    az = np.repeat(np.arange(n_around) * 360.0 / n_around, n_down)
    depth = np.tile(5.0 + 10.0 * np.arange(n_down), n_around)
    return ReportData(title="cyl / plan", patch_azimuth_deg=az, patch_depth_m=depth,
                      patch_state=state, site_names=("a",), site_xy_m=np.zeros((1, 2)),
                      route_xy_m=np.zeros((0, 2)), sun_in_site=np.array([[0.0, 0.0, 1.0]]),
                      patch_width_deg=np.full(az.shape, 30.0),
                      patch_height_m=np.full(az.shape, 10.0))


def _left_half(path) -> np.ndarray:
    rgb = np.asarray(Image.open(path).convert("RGB"))
    return rgb[:, : rgb.shape[1] // 2]


def _count(rgb: np.ndarray, colour) -> int:
    return int(np.all(rgb == np.asarray(colour, np.uint8), axis=2).sum())


def test_a_plan_with_a_prediction_paints_its_scores(tmp_path):
    """Every patch predicted a stereo pair: the left wall is the pair colour, no blank cells."""
    state = np.full(36, 2)
    png = plot_predicted_vs_coverage(_data(state), np.full(36, 0.5), tmp_path / "w.png")
    left = _left_half(png)
    assert _count(left, COVERAGE_COLORS[2]) > 10_000
    assert _count(left, COVERAGE_COLORS[0]) < 1_000  # its legend swatch at most


def test_a_reference_without_a_prediction_draws_no_scores(tmp_path):
    """The full view set (no prediction): no cell reads as "predicted 0"; the wall is blank and
    the title says why, while the right wall still shows the coverage."""
    state = np.zeros(36, int)
    png = plot_predicted_vs_coverage(_data(state), np.full(36, 1.0), tmp_path / "w.png",
                                     predicted=False)
    rgb = np.asarray(Image.open(png).convert("RGB"))
    left = rgb[:, : rgb.shape[1] // 2]
    assert _count(left, COVERAGE_COLORS[0]) == 0
    assert _count(left, NO_PREDICTION_RGB) > 10_000
    right = rgb[:, rgb.shape[1] // 2:].reshape(-1, 3).astype(int)
    yellow = (right[:, 0] > 200) & (right[:, 1] > 200) & (right[:, 2] < 80)  # viridis at 100 %
    assert yellow.sum() > 10_000
