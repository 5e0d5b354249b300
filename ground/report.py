"""Report pictures a person reads at a glance (matplotlib, Agg backend, PNG).

- ``wall.png``: the wall unrolled, azimuth around the pit (clockwise from north) against depth
  below the rim, each patch a cell coloured by its score (none / single view / stereo pair;
  hatched where nothing is achievable at all), drawn as one raster so cells leave no gaps.
- ``map.png``: framed on the pit: the rim, the traverse graph, the sites, the route along the
  traverse graph, and the sun's azimuth per time division as spokes around the pit (longer =
  higher sun; night divisions dotted).
- ``value.png``: model value (%) over mission time, one line per series (solvers, or a
  mission's achieved and projected value), fault windows shaded and replans marked.

Inputs are plain arrays (:class:`ReportData`); building them from a plan or a mission is the
caller's job (``services.commands.report``, or :func:`report_from_messages`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never a window (tests, servers, containers)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from ground.geometry import FaultWindow, SceneGeometry  # noqa: E402
from ground.scene import COVERAGE_COLORS, STEREO_PAIR, coverage_states  # noqa: E402
from ground.wall import WallRaster, cells_from_corners, wall_raster  # noqa: E402
from schemas.messages import Coverage, RoverState  # noqa: E402
from schemas.plan import Plan  # noqa: E402

__all__ = ["ReportData", "cells_from_corners", "draw_ground", "draw_wall", "finish_map", "plot_map",
           "plot_value", "plot_wall", "report_from_messages", "save_figure", "write_report"]

_STATE_NAMES = ("no view", "single view", "stereo pair")
#: The same states of the model objective's prediction (planner.recon.score)
MODEL_STATE_NAMES = ("not in the model", "shown only", "predicted reconstructed")


@dataclass(frozen=True, eq=False)
class ReportData:
    """What the report pictures show.

    Attributes
    ----------
    title : str
        Scenario / plan name for the figure titles.
    patch_azimuth_deg : (P,) float
        Angle of each patch around the pit axis, clockwise from north.
    patch_depth_m : (P,) float
        Depth of each patch centre below the rim, metres (positive down).
    patch_state : (P,) int
        0 no view, 1 single view, 2 stereo pair.
    patch_achievable : (P,) bool, optional
        False where the instance offers the patch nothing (drawn hatched).
    site_names : tuple of str
    site_xy_m : (L, 2) float
        Site-frame east/north of the sites.
    route_xy_m : (M, 2) float
        The route in order (planned visits or the executed track), starting where it starts.
    rim_xy_m : (R, 2) float, optional
        The rim outline.
    sun_in_site : (K, 3) float
        Unit sun vector per division.
    value_series : dict of str -> ((T,) t_s, (T,) pct)
        Model value over mission time per series.
    route_label : str
        Legend name of the route ("planned route", "executed track").
    patch_width_deg, patch_height_m : (P,) float, optional
        Size of each patch's cell in the unrolled wall (see :func:`cells_from_corners`);
        default: the typical spacing of the patch centres.
    patch_on_wall : (P,) bool, optional
        Patches to draw on the unrolled wall (floor patches have no place there); default all.
    traverse_edges : (E, 2) int, optional
        Site pairs of the traverse graph, drawn faintly on the map.
    fault_windows : list of (kind, start_s, end_s)
        Shaded on the value plot.
    replan_t_s : (R,) float
        Mission times of replans, marked on the value plot.
    state_names : (3,) str
        What states 0, 1, 2 mean (default OPTWIND's: no view, single view, stereo pair); a
        plan for the model objective gives :data:`MODEL_STATE_NAMES`.
    value_label : str
        The value plot's axis name.
    """

    title: str
    patch_azimuth_deg: np.ndarray
    patch_depth_m: np.ndarray
    patch_state: np.ndarray
    site_names: tuple[str, ...]
    site_xy_m: np.ndarray
    route_xy_m: np.ndarray
    sun_in_site: np.ndarray
    patch_achievable: np.ndarray | None = None
    rim_xy_m: np.ndarray | None = None
    value_series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    route_label: str = "route"
    patch_width_deg: np.ndarray | None = None
    patch_height_m: np.ndarray | None = None
    patch_on_wall: np.ndarray | None = None
    traverse_edges: np.ndarray | None = None
    fault_windows: list[tuple[str, float, float]] = field(default_factory=list)
    replan_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_names: tuple[str, str, str] = _STATE_NAMES
    value_label: str = "model value"

    def __post_init__(self) -> None:
        p = self.patch_azimuth_deg.shape
        for name in ("patch_depth_m", "patch_state"):
            if getattr(self, name).shape != p:
                raise ValueError(f"ReportData.{name} has shape {getattr(self, name).shape}, "
                                 f"expected {p} like patch_azimuth_deg")
        if self.site_xy_m.shape != (len(self.site_names), 2):
            raise ValueError(f"ReportData.site_xy_m has shape {self.site_xy_m.shape}, "
                             f"expected ({len(self.site_names)}, 2)")
        if self.route_xy_m.ndim != 2 or self.route_xy_m.shape[1:] != (2,):
            raise ValueError(f"ReportData.route_xy_m has shape {self.route_xy_m.shape}, "
                             "expected (M, 2)")
        for name, (t, v) in self.value_series.items():
            if np.shape(t) != np.shape(v):
                raise ValueError(f"value series {name!r}: {np.shape(t)} times but "
                                 f"{np.shape(v)} values")


def draw_wall(ax: Any, data: ReportData, patch_rgb: np.ndarray) -> WallRaster:
    """Draw the unrolled wall on ``ax``: each wall patch's cell in ``patch_rgb`` (P, 3) uint8,
    one raster so cells leave no gaps, hatched where nothing is achievable; returns the raster."""
    on = (np.ones(data.patch_state.shape, bool) if data.patch_on_wall is None
          else np.asarray(data.patch_on_wall, bool))
    p = data.patch_state.shape[0]
    width = (np.full(p, _cell_size(data.patch_azimuth_deg % 360.0, 10.0))
             if data.patch_width_deg is None else np.asarray(data.patch_width_deg, float))
    height = (np.full(p, _cell_size(data.patch_depth_m, 5.0))
              if data.patch_height_m is None else np.asarray(data.patch_height_m, float))
    raster = wall_raster(data.patch_azimuth_deg, data.patch_depth_m, width, height, on,
                         width_px=720, max_height_px=400)
    picture = raster.paint(patch_rgb, background=np.array([255, 255, 255]))
    ax.imshow(picture, extent=(0.0, 360.0, raster.depth_max_m, 0.0), aspect="auto",
              interpolation="nearest")
    achievable = None if data.patch_achievable is None else np.asarray(data.patch_achievable)
    if achievable is not None and (~achievable & on).any():
        mask = (raster.label >= 0) & ~achievable[np.clip(raster.label, 0, None)]
        ys = np.linspace(0.0, raster.depth_max_m, mask.shape[0])
        xs = np.linspace(0.0, 360.0, mask.shape[1])
        ax.contourf(xs, ys, mask.astype(float), levels=[0.5, 1.5], colors="none",
                    hatches=["////"])
    ax.set_xlim(0, 360)
    ax.set_ylim(raster.depth_max_m, 0.0)  # depth grows downward, rim at the top
    ax.set_xticks(np.arange(0, 361, 45))
    ax.set_xticklabels(["N", "NE", "E", "SE", "S", "SW", "W", "NW", "N"])
    ax.set_xlabel("azimuth around the pit (clockwise from north)")
    ax.set_ylabel("depth below rim (m)")
    return raster


def _with(state_name: str) -> str:
    """A title's words for the patches in the best state."""
    return "with a stereo pair" if state_name == "stereo pair" else state_name


def plot_wall(data: ReportData, path: Path) -> Path:
    """The unrolled wall, coloured by coverage state (one raster, so no gaps between cells)."""
    on = (np.ones(data.patch_state.shape, bool) if data.patch_on_wall is None
          else np.asarray(data.patch_on_wall, bool))
    state = data.patch_state.astype(np.int64)
    fig, ax = plt.subplots(figsize=(11, 4.4), dpi=110)
    draw_wall(ax, data, COVERAGE_COLORS[state])
    achievable = None if data.patch_achievable is None else np.asarray(data.patch_achievable)
    wall_state = state[on]
    counts = np.bincount(wall_state, minlength=3)
    legend = [Patch(facecolor=COVERAGE_COLORS[i] / 255.0, edgecolor="none",
                    label=f"{data.state_names[i]} ({counts[i]})") for i in range(3)]
    if achievable is not None:
        legend.append(Patch(facecolor="white", edgecolor="black", hatch="////",
                            label=f"not achievable at all ({int((~achievable[on]).sum())})"))
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.2),
              ncol=len(legend), frameon=False)
    hidden = int((~on).sum())
    ax.set_title(f"{data.title}: wall coverage, {counts[STEREO_PAIR]} of {wall_state.size} "
                 f"wall patches {_with(data.state_names[STEREO_PAIR])}"
                 + (f" ({hidden} floor patches not shown)" if hidden else ""))
    return save_figure(fig, path)


def _map_box_m(data: ReportData) -> tuple[np.ndarray, np.ndarray]:
    """Centre (2,) and half sizes (2,) of the box around the pit and the sites near it."""
    pts = [data.site_xy_m]
    if data.rim_xy_m is not None and len(data.rim_xy_m):
        rim = np.asarray(data.rim_xy_m, dtype=float)[:, :2]
        rim_r = float(np.linalg.norm(rim, axis=1).max())
        near = data.site_xy_m[np.linalg.norm(data.site_xy_m, axis=1) <= 1.5 * rim_r]
        pts = [rim, near]
    xy = np.vstack([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 2))
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    half = np.maximum((hi - lo) / 2, 1.0) * 1.08
    return (lo + hi) / 2, half


def plot_map(data: ReportData, path: Path) -> Path:
    """Sites, route and the sun's azimuth per division, seen from above (north up),
    framed on the pit."""
    centre, half = _map_box_m(data)
    spoke_m = 0.25 * float(half.max())
    lim = half + 1.3 * spoke_m
    aspect = float(np.clip(lim[1] / lim[0], 0.5, 1.6))
    fig, ax = plt.subplots(figsize=(8.5, 8.5 * aspect + 1.6), dpi=110)
    draw_ground(ax, data)
    xy = data.site_xy_m
    route = data.route_xy_m
    on_route = (np.linalg.norm(xy[:, None, :] - route[None, :, :], axis=-1) < 0.5).any(axis=1) \
        if len(route) else np.zeros(len(xy), bool)
    for name, (x, y), used in zip(data.site_names, xy, on_route, strict=True):
        if len(xy) <= 20 or used:  # a dense ring of names is unreadable; name the route's
            ax.annotate(name, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=6)
    if len(route):
        ax.plot(route[:, 0], route[:, 1], color="#e0502c", linewidth=1.6, zorder=4,
                label=data.route_label)
        ax.scatter(route[:1, 0], route[:1, 1], marker="*", s=160, color="#e0502c", zorder=5,
                   label="start")
    sun = data.sun_in_site
    cmap = plt.get_cmap("plasma")
    k_n = max(len(sun) - 1, 1)
    for k, s in enumerate(sun):
        horiz = np.hypot(s[0], s[1])
        if horiz < 1e-9:
            continue
        elevation = np.degrees(np.arcsin(np.clip(s[2], -1, 1)))
        u = s[:2] / horiz
        length = spoke_m * (0.3 + 0.7 * max(elevation, 0.0) / 90.0)
        # on the box around the pit, toward the sun
        reach = min(half[0] / max(abs(u[0]), 1e-9), half[1] / max(abs(u[1]), 1e-9))
        start = centre + u * reach
        ax.plot([start[0], start[0] + u[0] * length], [start[1], start[1] + u[1] * length],
                color=cmap(k / k_n), linewidth=2.5 if elevation > 0 else 1.0,
                linestyle="-" if elevation > 0 else ":")
        if len(sun) <= 24 or k % max(len(sun) // 12, 1) == 0:
            tip = start + u * (length + 0.15 * spoke_m)
            ax.text(tip[0], tip[1], str(k), fontsize=7, ha="center", va="center",
                    color=cmap(k / k_n))
    ax.set_xlim(centre[0] - lim[0], centre[0] + lim[0])
    ax.set_ylim(centre[1] - lim[1], centre[1] + lim[1])
    return finish_map(fig, ax, path, f"{data.title}: sites, route and sun azimuth per "
                      "division\n(spokes toward the sun, numbered by division, longer = higher; "
                      "dotted = below the horizon)", legend_below=0.1, legend_columns=3)


#: The map's ground (traverse graph colour, site marker size and colour, the sites' layer):
#: plain under one rover's route; fainter under a team's routes, so the rovers' colours
#: stand out (``ground.team_report``).
_GROUND_STYLE = {False: ("#b8b8c8", 22, "#5a6acf", 3), True: ("#c8c8d4", 14, "#8890b0", 2)}


def draw_ground(ax: Any, data: ReportData, *, faint: bool = False) -> None:
    """Draw the map's ground on ``ax``, under the route(s): the pit (filled, and outlined
    unless ``faint``), the traverse graph and the candidate sites, in site-frame metres."""
    edge_color, site_size, site_color, site_layer = _GROUND_STYLE[faint]
    if data.rim_xy_m is not None and len(data.rim_xy_m):
        rim = np.vstack([data.rim_xy_m, data.rim_xy_m[:1]])
        ax.fill(rim[:, 0], rim[:, 1], color="#3a3a44", alpha=0.35, label="pit")
        if not faint:
            ax.plot(rim[:, 0], rim[:, 1], color="#3a3a44", linewidth=1.2)
    xy = data.site_xy_m
    if data.traverse_edges is not None and len(data.traverse_edges):
        for k, (a, b) in enumerate(np.asarray(data.traverse_edges, dtype=np.int64)):
            ax.plot(xy[[a, b], 0], xy[[a, b], 1], color=edge_color, linewidth=0.6, zorder=1,
                    label="traverse graph" if k == 0 else None)
    ax.scatter(xy[:, 0], xy[:, 1], s=site_size, color=site_color, zorder=site_layer,
               label="candidate sites")


def finish_map(fig: Any, ax: Any, path: Path, title: str, *, legend_below: float,
               legend_columns: int) -> Path:
    """A map's frame: one scale on both axes (east and north, m), ``title``, the legend
    ``legend_below`` (a fraction of the axes' height) under them in ``legend_columns``
    columns and a faint grid; saved to ``path``."""
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -legend_below), ncol=legend_columns,
              fontsize=8, frameon=False)
    ax.grid(alpha=0.2)
    return save_figure(fig, path)


def save_figure(fig: Any, path: Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` and free it (a report makes many); ``path``."""
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


#: Colours of the fault kinds on the value plot (others grey).
_FAULT_COLORS = {"blackout": "#7a3cbf", "scheduler_kill": "#d62728", "rover_stuck": "#ff7f0e",
                 "rover_slow": "#e3b505", "reject_burst": "#8c564b", "drop": "#17becf",
                 "duplicate": "#9edae5", "reorder": "#aec7e8", "delay": "#c5b0d5",
                 "malformed": "#f7b6d2", "clock_jump": "#bcbd22", "partition": "#2ca02c",
                 "rover_lost": "#000000"}


def plot_value(data: ReportData, path: Path) -> Path:
    """Model value over mission time, one line per series; fault windows shaded, replans
    marked."""
    fig, ax = plt.subplots(figsize=(10, 4.8), dpi=110)
    t_end = max((float(np.max(t)) for t, _ in data.value_series.values() if len(t)), default=0)
    t_end = max([t_end] + [f[2] for f in data.fault_windows])
    unit_s, unit = (86400.0, "d") if t_end > 3 * 86400 else (3600.0, "h")
    handles: list[Any] = []
    seen_kinds: dict[str, Any] = {}
    min_w = max(t_end, 1.0) / 300
    for kind, start_s, end_s in sorted(data.fault_windows, key=lambda f: f[1]):
        color = _FAULT_COLORS.get(kind, "#999999")
        span = ax.axvspan(start_s / unit_s, max(end_s, start_s + min_w) / unit_s, color=color,
                          alpha=0.25, linewidth=0, zorder=0)
        seen_kinds.setdefault(kind, span)
    # a marker at every sample, so a value reached at the very end (a zero-width last step)
    # still shows; a line style per series, so two equal series do not hide each other
    styles = ("-", "--", ":", "-.")
    for i, (name, (t_s, pct)) in enumerate(data.value_series.items()):
        t_u = np.asarray(t_s, dtype=float) / unit_s
        (line,) = ax.step(t_u, pct, where="post", linewidth=1.8, linestyle=styles[i % 4],
                          marker="o", markersize=3.5, zorder=3 + i,
                          label=f"{name} (final {float(pct[-1]) if len(pct) else 0:.1f} %)")
        handles.append(line)
    if len(data.replan_t_s):
        for t in data.replan_t_s:
            ax.axvline(float(t) / unit_s, color="#444444", linewidth=0.6, linestyle="--",
                       alpha=0.6, zorder=1)
        handles.append(Line2D([], [], color="#444444", linewidth=0.8, linestyle="--",
                              label=f"replans ({len(data.replan_t_s)})"))
    for kind, span in seen_kinds.items():
        handles.append(Patch(facecolor=span.get_facecolor(), edgecolor="none",
                             label=kind.replace("_", " ")))
    ax.set_ylim(0, 100)
    ax.set_xlim(0, max(t_end, 1.0) / unit_s)
    ax.set_xlabel(f"mission time ({unit})")
    ax.set_ylabel(f"{data.value_label} (%)")
    ax.set_title(f"{data.title}: {data.value_label} over time"
                 + (" (shaded: fault windows)" if data.fault_windows else ""))
    ax.grid(alpha=0.3)
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                  frameon=False)
    else:
        ax.text(0.5, 0.5, "no value series", ha="center", transform=ax.transAxes)
    return save_figure(fig, path)


def write_report(data: ReportData, out_dir: str | Path) -> list[Path]:
    """Write ``wall.png``, ``map.png`` and ``value.png`` into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_wall(data, out / "wall.png"), plot_map(data, out / "map.png"),
            plot_value(data, out / "value.png")]


def _cell_size(values: np.ndarray, fallback: float) -> float:
    """Typical spacing of patch coordinates (the median gap between distinct values)."""
    u = np.unique(np.round(values, 6))
    gaps = np.diff(u)
    gaps = gaps[gaps > 1e-6]
    return float(np.median(gaps)) if gaps.size else fallback


# ----- building report data ----------------------------------------------------------------

def report_from_messages(geom: SceneGeometry, messages: Iterable[tuple[str, str, object]],
                         *, rover: str | None = None, title: str = "mission",
                         faults: Sequence[FaultWindow] = ()) -> ReportData:
    """Report data of a mission from its ``(rover, kind, message)`` stream (schemas models).

    The wall shows the last Coverage; the map the sites the rover reported being at, joined
    along the traverse graph; the value plot the achieved and projected model value of every
    Coverage, with every new plan version after the first as a replan and ``faults`` shaded.
    Only ``rover``'s messages count (default: the first rover seen). The geometry must have
    ``patch_azimuth_deg`` and ``patch_depth_m``.
    """
    if geom.patch_azimuth_deg is None or geom.patch_depth_m is None:
        raise ValueError("a mission report needs patch_azimuth_deg and patch_depth_m in the "
                         "scene geometry")
    site_of = geom.site_index()
    visited: list[int] = []
    t_now, v_now, v_proj, replans = [], [], [], []
    last_cov: Coverage | None = None
    versions: set[int] = set()
    for who, _kind, msg in messages:
        rover = rover or who
        if who != rover:
            continue
        if isinstance(msg, RoverState) and msg.site in site_of:
            site = site_of[msg.site]
            if not visited or visited[-1] != site:
                visited.append(site)
        elif isinstance(msg, Coverage):
            last_cov = msg
            t_now.append(msg.t_s)
            v_now.append(msg.model_value_pct)
            v_proj.append(msg.model_value_if_plan_completes_pct)
        elif isinstance(msg, Plan) and msg.version not in versions:
            if versions:
                replans.append(min(msg.made_at_s, geom.mission_length_s))
            versions.add(msg.version)
    if last_cov is not None:
        state = coverage_states(geom.n_patches, [e.patch for e in last_cov.patches],
                                [e.views for e in last_cov.patches],
                                [e.score for e in last_cov.patches], geom.score_single)
    else:
        state = np.zeros(geom.n_patches, dtype=np.int64)
    series = {}
    if t_now:
        series = {"achieved": (np.array(t_now), np.array(v_now)),
                  "if the plan completes": (np.array(t_now), np.array(v_proj))}
    route = geom.site_xyz_m[geom.route_path(visited), :2] if visited else np.zeros((0, 2))
    width_deg, height_m = cells_from_corners(geom.patch_corners_m)
    return ReportData(
        title=title, patch_azimuth_deg=np.asarray(geom.patch_azimuth_deg, dtype=float),
        patch_depth_m=np.asarray(geom.patch_depth_m, dtype=float), patch_state=state,
        site_names=geom.site_names, site_xy_m=geom.site_xyz_m[:, :2],
        route_xy_m=route, sun_in_site=geom.sun_in_site,
        rim_xy_m=geom.rim_xy_m, value_series=series, route_label="driven, along the traverse graph",
        patch_width_deg=width_deg, patch_height_m=height_m, patch_on_wall=geom.on_wall(),
        traverse_edges=geom.traverse_edges,
        fault_windows=[(f.kind, f.start_s, f.end_s) for f in faults],
        replan_t_s=np.asarray(replans, dtype=float))
