"""Report pictures of a team mission: every rover, its route, and whose images made each pair.

- ``wall.png`` and ``value.png`` as for one rover (``ground.report``): the team's coverage, and
  the team's model value over time beside the survivors flown alone;
- ``pairs.png``: the wall unrolled, each patch with a stereo pair coloured by whose images made
  it (a colour per rover, magenta for a pair of one image from each of two rovers), counted;
- ``map.png``: every rover's route (the sites it imaged from, along the traverse graph) in its
  colour, its start, and where a lost rover was lost.

Inputs are plain arrays (:class:`TeamReportData`); the command (``services.commands.report``)
builds them from a team mission's ``mission.json`` and each rover's log.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from ground.report import (  # noqa: E402
    ReportData,
    draw_ground,
    draw_wall,
    finish_map,
    plot_value,
    plot_wall,
    save_figure,
)
from ground.scene import (  # noqa: E402
    COVERAGE_COLORS,
    NO_VIEW,
    PAIR_ACROSS_COLOR,
    PAIR_ROVER_COLORS,
)

__all__ = ["TeamReportData", "plot_team_map", "plot_team_pairs", "write_team_report"]


@dataclass(frozen=True, eq=False)
class TeamReportData:
    """What the team pictures show.

    Attributes
    ----------
    base : ReportData
        The pit, the team's coverage (``patch_state``) and the value series.
    rovers : tuple of str
        The team in order (its colours).
    routes_xy_m : dict of str -> (M, 2) float
        Each rover's route, site-frame east/north, from its start.
    pair_makers : dict of int -> tuple of str
        Patch -> the rovers whose images made its pair (one, or two).
    lost_at_s : dict of str -> float
        Rovers lost, and when.
    """

    base: ReportData
    rovers: tuple[str, ...]
    routes_xy_m: dict[str, np.ndarray]
    pair_makers: dict[int, tuple[str, ...]] = field(default_factory=dict)
    lost_at_s: dict[str, float] = field(default_factory=dict)

    def color(self, rover: str) -> np.ndarray:
        """The rover's colour (uint8 RGB), the same as in the recording's pairs wall."""
        i = self.rovers.index(rover) if rover in self.rovers else len(self.rovers)
        return PAIR_ROVER_COLORS[i % len(PAIR_ROVER_COLORS)]


def _rgb(c: np.ndarray) -> tuple[float, float, float]:
    """A uint8 colour as matplotlib's 0..1 triple."""
    return (float(c[0]) / 255.0, float(c[1]) / 255.0, float(c[2]) / 255.0)


def plot_team_pairs(data: TeamReportData, path: Path) -> Path:
    """The unrolled wall by whose images made each stereo pair."""
    n = data.base.patch_state.shape[0]
    rgb = np.repeat(COVERAGE_COLORS[NO_VIEW][None, :], n, axis=0)
    counts: dict[tuple[str, ...], int] = {}
    for k, who in data.pair_makers.items():
        if 0 <= k < n:
            rgb[k] = PAIR_ACROSS_COLOR if len(who) > 1 else data.color(who[0])
            counts[who] = counts.get(who, 0) + 1
    fig, ax = plt.subplots(figsize=(11, 4.6), dpi=110)
    draw_wall(ax, data.base, rgb)
    legend = [Patch(facecolor=_rgb(data.color(r)), edgecolor="none",
                    label=f"{r}'s two images ({counts.get((r,), 0)})") for r in data.rovers]
    across = sum(v for k, v in counts.items() if len(k) > 1)
    legend.append(Patch(facecolor=_rgb(PAIR_ACROSS_COLOR), edgecolor="none",
                        label=f"one image each from two rovers ({across})"))
    legend.append(Patch(facecolor=_rgb(COVERAGE_COLORS[NO_VIEW]), edgecolor="none",
                        label="no stereo pair"))
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.2),
              ncol=min(len(legend), 5), frameon=False, fontsize=8)
    ax.set_title(f"{data.base.title}: whose images made each stereo pair "
                 f"({sum(counts.values())} pairs, {across} across rovers)")
    return save_figure(fig, path)


def plot_team_map(data: TeamReportData, path: Path) -> Path:
    """Every rover's route in its colour, its start, and where a lost rover was lost."""
    b = data.base
    span = np.ptp(np.vstack([b.site_xy_m, *(r for r in data.routes_xy_m.values() if len(r))]),
                  axis=0)
    aspect = float(np.clip(span[1] / max(span[0], 1e-9), 0.4, 1.6))
    fig, ax = plt.subplots(figsize=(8.5, 8.5 * aspect + 2.2), dpi=110)
    draw_ground(ax, b, faint=True)
    xy = b.site_xy_m
    for i, r in enumerate(data.rovers):
        route = np.asarray(data.routes_xy_m.get(r, np.zeros((0, 2))), dtype=float)
        c = _rgb(data.color(r))
        if not len(route):
            continue
        # each rover a little apart, so shared legs stay visible
        off = (i - (len(data.rovers) - 1) / 2) * 0.004 * float(np.ptp(xy, axis=0).max() or 1)
        lost = f", lost at t={data.lost_at_s[r] / 3600:.0f} h" if r in data.lost_at_s else ""
        ax.plot(route[:, 0] + off, route[:, 1] + off, color=c, linewidth=2.0, zorder=4,
                label=f"{r}{lost}")
        ax.scatter(route[:1, 0], route[:1, 1], marker="*", s=180, color=c, zorder=5,
                   edgecolors="black", linewidths=0.5)
        if r in data.lost_at_s:
            ax.scatter(route[-1:, 0], route[-1:, 1], marker="X", s=160, color=c, zorder=6,
                       edgecolors="black", linewidths=0.8)
    return finish_map(fig, ax, path, f"{b.title}: every rover's route (the sites it imaged "
                      "from; star = start, X = where it was lost)", legend_below=0.08,
                      legend_columns=2)


def write_team_report(data: TeamReportData, out_dir: str | Path) -> list[Path]:
    """Write ``wall.png``, ``pairs.png``, ``map.png`` and ``value.png`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_wall(data.base, out / "wall.png"), plot_team_pairs(data, out / "pairs.png"),
            plot_team_map(data, out / "map.png"), plot_value(data.base, out / "value.png")]
