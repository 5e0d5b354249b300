"""Pictures of a campaign's table: the answers a mission team asks for (matplotlib, PNG).

- ``value_vs_<axis>.png``: the headline figure against each varied axis, the median over
  everything else (seeds, the other axes) as a line, the spread as a band (5th-95th
  percentile) and every run as a dot.
- ``launch_window.png`` (an axis ``mission.start_utc``): the figure against the start date,
  the best start date starred and named.
- ``threshold_heatmap.png`` (two threshold axes; else ``heatmap.png`` for the first two
  numeric axes): the median figure over the grid of the two, one cell per value pair.
- ``fault_distribution.png`` (a mission campaign): the distribution of the mission value under
  faults over all runs, its 5th percentile (what can be promised 19 times in 20) and median.

The input is plain columns (:class:`CampaignTable`); reading the Parquet table is the
caller's job (``services.commands.report``). Failed runs are left out and counted in titles.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never a window

import matplotlib.dates as mdates  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["ABSOLUTE", "HEADLINE", "CampaignTable", "best_start", "write_campaign_report"]

#: The figure each run kind is judged by, and its label.
HEADLINE = {
    "prepare": ("max_value", "achievable value"),
    "plan": ("model_value_pct", "plan model value, % of achievable"),
    "mission": ("mission_model_value_pct", "mission model value under faults, %"),
    "model": ("coverage_achievable_pct", "reconstructed coverage, % of achievable wall"),
}
#: The absolute figure of each kind: where the achievable value itself moves with an axis
#: (start dates, thresholds), a percentage of it hides which point is really better.
ABSOLUTE = {
    "prepare": ("max_value", "achievable value"),
    "plan": ("value", "plan value (sum of patch scores)"),
    "mission": ("mission_value", "mission value under faults (sum of patch scores)"),
    "model": ("coverage_pct", "reconstructed coverage, % of the wall"),
}
#: Axes that are repetitions (their spread is the answer), not questions.
SEED_AXES = ("run.seed", "faults.seed")


@dataclass(frozen=True)
class CampaignTable:
    """A campaign's results: ``columns`` (column name -> one value per run), the varied
    ``axes`` (column names), the run ``kind`` and the campaign's ``name``."""

    name: str
    kind: str
    axes: tuple[str, ...]
    columns: dict[str, list[Any]]

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.columns.get("status", [])], dtype=bool)

    def figure(self, name: str) -> np.ndarray:
        """A figure column as floats (NaN where a run failed or has none)."""
        return np.array([np.nan if v is None else float(v)
                         for v in self.columns.get(name, [])], dtype=float)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")


def _as_time(v: Any) -> datetime | None:
    if isinstance(v, datetime):
        return v
    if isinstance(v, str):
        try:
            return datetime.fromisoformat(v.replace("Z", "+00:00"))
        except ValueError:
            return None
    return None


def _numeric(values: list[Any]) -> np.ndarray | None:
    """The axis values as floats, or None when they are not numbers (solver names, dates)."""
    try:
        out = np.array([float(v) for v in values], dtype=float)
    except (TypeError, ValueError):
        return None
    return out


def _groups(keys: list[Any], y: np.ndarray) -> tuple[list[Any], list[np.ndarray]]:
    """Distinct keys in first-seen order and the finite ``y`` of each."""
    order: list[Any] = []
    for k in keys:
        if k not in order:
            order.append(k)
    return order, [y[[k == key for k in keys]] for key in order]


def _stats(vals: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median, 5th and 95th percentile of each group (NaN for an empty one)."""
    med, lo, hi = (np.full(len(vals), np.nan) for _ in range(3))
    for i, v in enumerate(vals):
        v = v[np.isfinite(v)]
        if v.size:
            med[i], lo[i], hi[i] = np.median(v), np.percentile(v, 5), np.percentile(v, 95)
    return med, lo, hi


def _title(t: CampaignTable, what: str) -> str:
    n, ok = len(t.ok), int(t.ok.sum())
    failed = f", {n - ok} failed (left out)" if ok < n else ""
    return f"{t.name}: {what}\n{ok} runs{failed}"


def plot_value_vs_axis(t: CampaignTable, axis: str, path: Path) -> Path:
    """The headline figure against one axis: median line, 5-95 % band, every run a dot."""
    fig_name, label = HEADLINE[t.kind]
    y = t.figure(fig_name)
    ok = t.ok & np.isfinite(y)
    keys = list(t.columns[axis])
    times = [_as_time(k) for k in keys]
    is_time = all(x is not None for x in times) and axis.endswith("_utc")
    num = None if is_time else _numeric(keys)
    fig, ax = plt.subplots(figsize=(8, 4.8), layout="constrained")
    order, vals = _groups([k for k, g in zip(keys, ok, strict=True) if g], y[ok])
    med, lo, hi = _stats(vals)
    xs: list[Any]
    run_x: list[Any]
    if is_time:
        x_of = {k: _as_time(k) for k in order}
        xs = [x_of[k] for k in order]
        run_x = [_as_time(k) for k, g in zip(keys, ok, strict=True) if g]
    elif num is not None:
        xs = [float(k) for k in order]
        run_x = list(num[ok])
    else:
        xs = list(range(len(order)))
        pos = {k: i for i, k in enumerate(order)}
        run_x = [pos[k] for k, g in zip(keys, ok, strict=True) if g]
        ax.set_xticks(xs, [str(k) for k in order], rotation=20)
    idx = np.argsort(np.array(xs, dtype=float)) if (num is not None and not is_time) \
        else np.arange(len(xs))
    xs_sorted = [xs[i] for i in idx]
    spread = any(v.size > 1 for v in vals)
    if spread:
        ax.fill_between(xs_sorted, lo[idx], hi[idx], color="tab:blue", alpha=0.18,
                        label="5th-95th percentile over the other axes and seeds")
    ax.plot(xs_sorted, med[idx], "-o", color="tab:blue", ms=4,
            label="median" if spread else "value")
    ax.scatter(run_x, y[ok], s=10, color="k", alpha=0.35, zorder=3, label="each run")
    if is_time:
        ax.xaxis.set_major_formatter(mdates.DateFormatter("%Y-%m-%d"))
        fig.autofmt_xdate()
    ax.set_xlabel(axis)
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(_title(t, f"{fig_name} against {axis}"), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def best_start(t: CampaignTable, axis: str = "mission.start_utc") -> tuple[datetime, float] | None:
    """The start date with the best median absolute figure, and that median (None when
    every run failed)."""
    fig_name, _ = ABSOLUTE[t.kind]
    y = t.figure(fig_name)
    ok = t.ok & np.isfinite(y)
    order, vals = _groups([k for k, g in zip(t.columns[axis], ok, strict=True) if g], y[ok])
    med = _stats(vals)[0]
    if not np.isfinite(med).any():
        return None
    b = int(np.nanargmax(med))
    when = _as_time(order[b])
    return (when, float(med[b])) if when is not None else None


def plot_launch_window(t: CampaignTable, axis: str, path: Path) -> Path:
    """The absolute figure against the start date (what is achievable moves with the sun,
    so a percentage of it would not say which start is better), the best start starred and
    named, the achievable value dashed."""
    fig_name, label = ABSOLUTE[t.kind]
    y = t.figure(fig_name)
    ok = t.ok & np.isfinite(y)
    keys = [k for k, g in zip(t.columns[axis], ok, strict=True) if g]
    order, vals = _groups(keys, y[ok])
    med, lo, hi = _stats(vals)
    dates = [_as_time(k) for k in order]
    x = np.array([np.nan if d is None else mdates.date2num(d) for d in dates])
    fig, ax = plt.subplots(figsize=(9, 4.8), layout="constrained")
    if any(v.size > 1 for v in vals):
        ax.fill_between(x, lo, hi, color="tab:orange", alpha=0.2,
                        label="5th-95th percentile over the other axes and seeds")
    ax.plot(x, med, "-o", color="tab:orange", ms=4, label="median by start date")
    if t.kind in ("plan", "mission") and "max_value" in t.columns:
        _, ach = _groups(keys, t.figure("max_value")[ok])
        ax.plot(x, _stats(ach)[0], "--", color="0.4", lw=1,
                label="achievable value (every qualifying view taken)")
    found = best_start(t, axis)
    if found is not None:
        best, _ = found
        b = dates.index(best)
        ax.scatter([x[b]], [med[b]], marker="*", s=260, color="crimson", zorder=5,
                   label=f"best start {best:%Y-%m-%d %H:%M} UTC: {med[b]:.1f}")
        ax.annotate(f"best: {best:%Y-%m-%d}", (x[b], med[b]),
                    textcoords="offset points", xytext=(10, -16), color="crimson")
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%Y-%m-%d"))
    fig.autofmt_xdate()
    ax.set_xlabel("mission start (UTC)")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(_title(t, "launch window: value by start date"), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_heatmap(t: CampaignTable, ax_x: str, ax_y: str, path: Path, what: str,
                 figure: tuple[str, str] | None = None) -> Path:
    """The median of ``figure`` (default the headline) over the grid of two axes, each cell
    labelled."""
    fig_name, label = figure or HEADLINE[t.kind]
    y = t.figure(fig_name)
    ok = t.ok & np.isfinite(y)
    xs = sorted({v for v in t.columns[ax_x]}, key=lambda v: (_numeric([v]) is None, v))
    ys = sorted({v for v in t.columns[ax_y]}, key=lambda v: (_numeric([v]) is None, v))
    grid = np.full((len(ys), len(xs)), np.nan)
    for j, vy in enumerate(ys):
        for i, vx in enumerate(xs):
            sel = ok & np.array([a == vx and b == vy for a, b in
                                 zip(t.columns[ax_x], t.columns[ax_y], strict=True)])
            if sel.any():
                grid[j, i] = np.median(y[sel])
    fig, ax = plt.subplots(figsize=(1.2 * len(xs) + 3.5, 0.8 * len(ys) + 2.5),
                           layout="constrained")
    im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
    for j in range(len(ys)):
        for i in range(len(xs)):
            v = grid[j, i]
            text = "failed" if not np.isfinite(v) else f"{v:.4g}"
            bright = np.isfinite(v) and v > np.nanmean(grid)
            ax.text(i, j, text, ha="center", va="center", fontsize=8,
                    color="k" if bright else "w")
    ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
    ax.set_xlabel(ax_x)
    ax.set_ylabel(ax_y)
    fig.colorbar(im, ax=ax, label=f"median {label}")
    ax.set_title(_title(t, what), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_fault_distribution(t: CampaignTable, path: Path) -> Path:
    """Histogram of the mission value under faults, its 5th percentile and median marked."""
    return plot_distribution(t, path, "mission_model_value_pct",
                             "mission model value under faults, % of achievable",
                             "mission value under faults")


def plot_distribution(t: CampaignTable, path: Path, fig_name: str, label: str,
                      what: str) -> Path:
    """Histogram of one figure over the runs, its 5th percentile and median marked (and,
    for a mission, the offline plan's value without faults)."""
    y = t.figure(fig_name)
    v = y[t.ok & np.isfinite(y)]
    offline = t.figure("model_value_pct") if t.kind == "mission" else np.zeros(0)
    offline = offline[t.ok & np.isfinite(offline)] if offline.size else offline
    fig, ax = plt.subplots(figsize=(8, 4.8), layout="constrained")
    if v.size:
        bins = max(5, min(30, int(np.sqrt(v.size)) * 2))
        ax.hist(v, bins=bins, color="tab:green", alpha=0.7, edgecolor="k", lw=0.5,
                label="runs")
        p5, p50 = np.percentile(v, 5), np.median(v)
        ax.axvline(p5, color="crimson", lw=2, label=f"5th percentile {p5:.4g}")
        ax.axvline(p50, color="k", lw=1.5, ls="--", label=f"median {p50:.4g}")
        if offline.size:
            ax.axvline(float(np.median(offline)), color="tab:blue", lw=1.5, ls=":",
                       label=f"offline plan (no faults) {np.median(offline):.1f} %")
    ax.set_xlabel(label)
    ax.set_ylabel("runs")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(_title(t, what), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_campaign_report(t: CampaignTable, out_dir: str | Path) -> list[Path]:
    """Every picture the table supports (see the module docstring); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    made: list[Path] = []
    # an axis of one value is a setting held for every point, not a question
    questions = [a for a in t.axes if a not in SEED_AXES
                 and len({str(v) for v in t.columns.get(a, [])}) > 1]
    # against a seed a line means nothing: a campaign of seeds only is a distribution
    for a in questions:
        made.append(plot_value_vs_axis(t, a, out / f"value_vs_{_slug(a)}.png"))
    if not questions and t.kind != "mission":
        fig_name, label = HEADLINE[t.kind]
        made.append(plot_distribution(t, out / "distribution.png", fig_name, label,
                                      f"{fig_name} over seeds"))
    if "mission.start_utc" in t.axes:
        made.append(plot_launch_window(t, "mission.start_utc", out / "launch_window.png"))
    numeric = [a for a in questions if _numeric(list(t.columns[a])) is not None]
    thresholds = [a for a in numeric if a.startswith("thresholds.")]
    if len(thresholds) >= 2:
        made.append(plot_heatmap(t, thresholds[0], thresholds[1],
                                 out / "threshold_heatmap.png", "threshold sensitivity"))
        # the thresholds move what is achievable too: the absolute value beside the share
        made.append(plot_heatmap(t, thresholds[0], thresholds[1],
                                 out / "threshold_heatmap_value.png",
                                 "threshold sensitivity (absolute value)", ABSOLUTE[t.kind]))
    elif len(numeric) >= 2:
        made.append(plot_heatmap(t, numeric[0], numeric[1], out / "heatmap.png",
                                 f"{numeric[0]} x {numeric[1]}"))
    if t.kind == "mission":
        made.append(plot_fault_distribution(t, out / "fault_distribution.png"))
    return made
