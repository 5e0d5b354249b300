"""The picture of Table 1 both ways: plans ranked by predicted value and by the model they built.

Left, the plans ordered by their predicted value (the predictor's coverage of the achievable
wall, or another estimate); right, the same plans ordered by the coverage their reconstructed
model reached; one colour per plan on both sides, and a line from each plan's place on the left
to its place on the right. An honest estimate draws parallel lines: the plan it ranks first
builds the best model.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_ranking(labels: Sequence[str], predicted: Sequence[float],
                 reconstructed: Sequence[float], path: Path, *, title: str = "",
                 predicted_name: str = "predicted", reconstructed_name: str = "reconstructed"
                 ) -> Path:
    """Two ranked bar charts side by side (see the module docstring); ``title`` heads them
    (the caller's rank correlation, say); returns ``path``."""
    n = len(labels)
    if not (len(predicted) == len(reconstructed) == n) or n == 0:
        raise ValueError("plot_ranking needs one predicted and one reconstructed value per plan")
    pred, rec = np.asarray(predicted, float), np.asarray(reconstructed, float)
    colours = plt.get_cmap("tab20")(np.arange(n) % 20)
    by_pred = np.argsort(-pred, kind="stable")
    by_rec = np.argsort(-rec, kind="stable")
    place_pred = np.empty(n, dtype=int)
    place_pred[by_pred] = np.arange(n)
    place_rec = np.empty(n, dtype=int)
    place_rec[by_rec] = np.arange(n)
    fig, (ax0, mid, ax1) = plt.subplots(1, 3, figsize=(13, 0.45 * n + 2.2), dpi=100,
                                        gridspec_kw={"width_ratios": [5, 1.2, 5]})
    top = max(100.0, float(np.nanmax(np.r_[pred, rec])) * 1.05)
    for ax, order, values, name in ((ax0, by_pred, pred, predicted_name),
                                    (ax1, by_rec, rec, reconstructed_name)):
        y = np.arange(n)
        ax.barh(y, values[order], color=colours[order])
        for yy, i in zip(y, order, strict=True):
            ax.text(min(values[i], top) + 0.01 * top, yy, f"{labels[i]}  {values[i]:.1f}",
                    va="center", fontsize=8)
        ax.set_yticks([])
        ax.set_ylim(n - 0.5, -0.5)
        ax.set_xlim(0, top * 1.45)  # room for the labels right of the bars
        ax.set_xticks(np.linspace(0.0, 100.0, 6) if top <= 100.0 else ax.get_xticks())
        ax.spines[["top", "right"]].set_visible(False)
        ax.set_xlabel(f"{name}, % of the achievable wall")
        ax.set_title(f"ranked by {name}")
    for i in range(n):
        mid.plot([0, 1], [place_pred[i], place_rec[i]], color=colours[i], lw=2)
    mid.set_ylim(n - 0.5, -0.5)
    mid.set_xlim(0, 1)
    mid.axis("off")
    fig.suptitle(title or f"{n} plans")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
