"""The picture of a model check: predicted score beside reconstructed coverage, wall unrolled.

Left, the unrolled wall (:func:`ground.report.draw_wall`, one raster) coloured by the plan's
predicted score per patch (none / single view / stereo pair, the coverage colours); right, the
same cells coloured by the share of each patch's true surface the reconstructed model covers
(grey where the patch has no truth samples). A plan whose estimate is honest shows the same
picture twice.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from ground.report import ReportData, draw_wall  # noqa: E402
from ground.scene import COVERAGE_COLORS  # noqa: E402

_STATE_NAMES = ("predicted 0", "predicted 0.5", "predicted 1")
#: The left wall of a plan with no prediction: white, so no cell reads as a predicted score.
NO_PREDICTION_RGB = (255, 255, 255)


def plot_predicted_vs_coverage(data: ReportData, coverage: np.ndarray, path: Path,
                               summary: str = "", predicted: bool = True) -> Path:
    """Two unrolled walls: ``data.patch_state`` (predicted) and ``coverage`` (P,) in [0, 1].

    ``predicted=False`` (a reference whose images were not planned on the patches, such as the
    full view set) draws the left wall blank under "no prediction" rather than as predicted 0.
    """
    coverage = np.asarray(coverage, dtype=float)
    if coverage.shape != data.patch_state.shape:
        raise ValueError(f"coverage has shape {coverage.shape}, expected "
                         f"{data.patch_state.shape} like patch_state")
    on = (np.ones(data.patch_state.shape, bool) if data.patch_on_wall is None
          else np.asarray(data.patch_on_wall, bool))
    state = data.patch_state.astype(np.int64)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(16, 4.6), dpi=100, sharey=True)
    if predicted:
        draw_wall(ax0, data, COVERAGE_COLORS[state])
        counts = np.bincount(state[on], minlength=3)
        ax0.legend(handles=[Patch(facecolor=COVERAGE_COLORS[i] / 255.0,
                                  label=f"{_STATE_NAMES[i]} ({counts[i]})") for i in range(3)],
                   loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, frameon=False)
        ax0.set_title(f"{data.title}: predicted score")
    else:
        draw_wall(ax0, data, np.full((state.size, 3), NO_PREDICTION_RGB, dtype=np.uint8))
        ax0.set_title(f"{data.title}: no prediction (images not planned on the patches)")
    cmap = plt.get_cmap("viridis")
    rgb = np.where(np.isfinite(coverage)[:, None], cmap(np.nan_to_num(coverage))[:, :3],
                   np.array([0.8, 0.8, 0.8]))  # grey: a patch with no truth samples
    draw_wall(ax1, data, np.round(rgb * 255.0).astype(np.uint8))
    ax1.set_ylabel("")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, 100))
    fig.colorbar(sm, ax=ax1, label="reconstructed coverage (%)", fraction=0.04, pad=0.01)
    ax1.set_title("reconstructed coverage of the true wall" + (f" ({summary})" if summary else ""))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
