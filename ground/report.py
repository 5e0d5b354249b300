"""Report pictures a person reads at a glance (matplotlib, Agg backend, PNG).

- ``wall.png``: the wall unrolled, azimuth around the pit (clockwise from north) against depth
  below the rim, each patch a cell coloured by its score (none / single view / stereo pair;
  hatched where nothing is achievable at all).
- ``map.png``: the sites (labelled), the route in order, the rim, and the sun's azimuth per
  time division as spokes around the pit (longer = higher sun; night divisions dotted).
- ``value.png``: model value (%) over mission time, one line per series (solvers, or a
  mission's achieved and projected value).

Inputs are plain arrays (:class:`ReportData`); building them from a plan or a mission is the
caller's job (``services.commands.report``, or :func:`report_from_messages`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never a window (tests, servers, containers)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from ground.scene import COVERAGE_COLORS, STEREO_PAIR, SceneGeometry, coverage_states  # noqa: E402

_STATE_NAMES = ("no view", "single view", "stereo pair")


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


def _cell_size(values: np.ndarray, fallback: float) -> float:
    """Typical spacing of patch coordinates (the median gap between distinct values)."""
    u = np.unique(np.round(values, 6))
    gaps = np.diff(u)
    gaps = gaps[gaps > 1e-6]
    return float(np.median(gaps)) if gaps.size else fallback


def cells_from_corners(corners_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell width (degrees of azimuth around the pit axis) and height (m) of each patch.

    ``corners_m`` (P, 4, 3) site frame; azimuth is measured about the vertical axis through
    the site origin (the pit centre), clockwise from north, unwrapped around each patch.
    """
    az = np.degrees(np.arctan2(corners_m[..., 0], corners_m[..., 1]))
    ref = az[:, :1]
    unwrapped = (az - ref + 180.0) % 360.0 - 180.0
    width = unwrapped.max(axis=1) - unwrapped.min(axis=1)
    height = corners_m[..., 2].max(axis=1) - corners_m[..., 2].min(axis=1)
    return width, height


def wall_cells(data: ReportData) -> tuple[np.ndarray, ...]:
    """(on, azimuth, depth, width, height) of the patches drawn on the unrolled wall."""
    on = (np.ones(data.patch_state.shape, bool) if data.patch_on_wall is None
          else np.asarray(data.patch_on_wall, bool))
    az = data.patch_azimuth_deg[on] % 360.0
    depth = data.patch_depth_m[on]
    w_all = (np.full(az.shape, _cell_size(az, 10.0)) if data.patch_width_deg is None
             else np.asarray(data.patch_width_deg)[on])
    h_all = (np.full(az.shape, _cell_size(depth, 5.0)) if data.patch_height_m is None
             else np.asarray(data.patch_height_m)[on])
    return on, az, depth, w_all, h_all


def draw_wall_cells(ax: Any, az: np.ndarray, depth: np.ndarray, width: np.ndarray,
                    height: np.ndarray, facecolors: np.ndarray,
                    hatched: np.ndarray | None = None) -> None:
    """Draw patch cells on an unrolled-wall axes (azimuth 0-360 across, depth down)."""
    many = az.shape[0] > 600  # thin white outlines would grey out a dense wall
    for k in range(az.shape[0]):
        hatch = "///" if hatched is not None and hatched[k] else None
        w, h = max(float(width[k]), 0.2), max(float(height[k]), 0.2)
        ax.add_patch(Rectangle((az[k] - w / 2, depth[k] - h / 2), w, h,
                               facecolor=facecolors[k],
                               edgecolor="none" if many else "white", linewidth=0.3,
                               hatch=hatch))
    ax.set_xlim(0, 360)
    lo = float((depth - height / 2).min()) if depth.size else 0.0
    hi = float((depth + height / 2).max()) if depth.size else 1.0
    ax.set_ylim(hi, min(lo, 0.0))  # depth grows downward, rim at the top
    ax.set_xticks(np.arange(0, 361, 45))
    ax.set_xticklabels(["N", "NE", "E", "SE", "S", "SW", "W", "NW", "N"])
    ax.set_xlabel("azimuth around the pit (clockwise from north)")
    ax.set_ylabel("depth below rim (m)")


def plot_wall(data: ReportData, path: Path) -> Path:
    """The unrolled wall, coloured by coverage state."""
    on, az, depth, w_all, h_all = wall_cells(data)
    state = data.patch_state[on]
    achievable = None if data.patch_achievable is None else data.patch_achievable[on]
    fig, ax = plt.subplots(figsize=(11, 4.2), dpi=110)
    colors = COVERAGE_COLORS / 255.0
    draw_wall_cells(ax, az, depth, w_all, h_all, colors[state.astype(np.int64)],
                    None if achievable is None else ~achievable)
    counts = np.bincount(state.astype(np.int64), minlength=3)
    legend = [Patch(facecolor=colors[i], label=f"{_STATE_NAMES[i]} ({counts[i]})")
              for i in range(3)]
    if achievable is not None:
        legend.append(Patch(facecolor="white", edgecolor="grey", hatch="///",
                            label=f"not achievable at all ({int((~achievable).sum())})"))
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=4,
              frameon=False)
    hidden = int((~on).sum())
    ax.set_title(f"{data.title}: wall coverage, {counts[STEREO_PAIR]} of {state.size} wall "
                 "patches with a stereo pair" + (f" ({hidden} floor patches not shown)"
                                                 if hidden else ""))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_map(data: ReportData, path: Path) -> Path:
    """Sites, route and the sun's azimuth per division, seen from above (north up)."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=110)
    if data.rim_xy_m is not None and len(data.rim_xy_m):
        rim = np.vstack([data.rim_xy_m, data.rim_xy_m[:1]])
        ax.fill(rim[:, 0], rim[:, 1], color="#3a3a44", alpha=0.35, label="pit")
        ax.plot(rim[:, 0], rim[:, 1], color="#3a3a44", linewidth=1.2)
    xy = data.site_xy_m
    ax.scatter(xy[:, 0], xy[:, 1], s=28, color="#5a6acf", zorder=3, label="candidate sites")
    route = data.route_xy_m
    on_route = (np.linalg.norm(xy[:, None, :] - route[None, :, :], axis=-1) < 0.5).any(axis=1) \
        if len(route) else np.zeros(len(xy), bool)
    for name, (x, y), used in zip(data.site_names, xy, on_route, strict=True):
        if len(xy) <= 20 or used:  # a dense ring of names is unreadable; name the route's
            ax.annotate(name, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=7)
    if len(route):
        ax.plot(route[:, 0], route[:, 1], color="#e0502c", linewidth=1.6, zorder=4,
                label=f"{data.route_label} ({len(route)} points)")
        ax.scatter(route[:1, 0], route[:1, 1], marker="*", s=160, color="#e0502c", zorder=5,
                   label="start")
        if len(route) > 1:
            mid = (route[:-1] + route[1:]) / 2
            d = route[1:] - route[:-1]
            keep = np.linalg.norm(d, axis=1) > 1e-6
            ax.quiver(mid[keep, 0], mid[keep, 1], d[keep, 0], d[keep, 1], color="#e0502c",
                      angles="xy", scale_units="xy", scale=4.0, width=0.004, zorder=4)
    radius = float(np.abs(np.vstack([xy, route]) if len(route) else xy).max()) * 1.15 + 1.0
    sun = data.sun_in_site
    cmap = plt.get_cmap("plasma")
    k_n = max(len(sun) - 1, 1)
    for k, s in enumerate(sun):
        horiz = np.hypot(s[0], s[1])
        if horiz < 1e-9:
            continue
        elevation = np.degrees(np.arcsin(np.clip(s[2], -1, 1)))
        u = s[:2] / horiz
        length = radius * (0.15 + 0.25 * max(elevation, 0.0) / 90.0)
        start = u * radius
        ax.plot([start[0], start[0] + u[0] * length], [start[1], start[1] + u[1] * length],
                color=cmap(k / k_n), linewidth=2.5 if elevation > 0 else 1.0,
                linestyle="-" if elevation > 0 else ":")
        if len(sun) <= 24 or k % max(len(sun) // 12, 1) == 0:
            tip = start + u * (length + radius * 0.04)
            ax.text(tip[0], tip[1], str(k), fontsize=7, ha="center", va="center",
                    color=cmap(k / k_n))
    ax.set_aspect("equal")
    lim = radius * 1.5
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{data.title}: sites, route and sun azimuth per division\n"
                 "(spokes: toward the sun, numbered by division, longer = higher; "
                 "dotted = below the horizon)", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_value(data: ReportData, path: Path) -> Path:
    """Model value over mission time, one line per series."""
    fig, ax = plt.subplots(figsize=(9, 4.2), dpi=110)
    t_end = max((float(np.max(t)) for t, _ in data.value_series.values() if len(t)), default=0)
    unit_s, unit = (86400.0, "d") if t_end > 3 * 86400 else (3600.0, "h")
    for name, (t_s, pct) in data.value_series.items():
        t_u = np.asarray(t_s, dtype=float) / unit_s
        ax.step(t_u, pct, where="post", linewidth=1.8,
                label=f"{name} (final {float(pct[-1]) if len(pct) else 0:.1f} %)")
    ax.set_ylim(0, 100)
    ax.set_xlabel(f"mission time ({unit})")
    ax.set_ylabel("model value (%)")
    ax.set_title(f"{data.title}: model value over time")
    ax.grid(alpha=0.3)
    if data.value_series:
        ax.legend(loc="lower right")
    else:
        ax.text(0.5, 0.5, "no value series", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(data: ReportData, out_dir: str | Path) -> list[Path]:
    """Write ``wall.png``, ``map.png`` and ``value.png`` into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_wall(data, out / "wall.png"), plot_map(data, out / "map.png"),
            plot_value(data, out / "value.png")]


# ----- building report data ----------------------------------------------------------------

def _get(msg: Any, name: str, default: Any = None) -> Any:
    return msg.get(name, default) if isinstance(msg, dict) else getattr(msg, name, default)


def report_from_messages(geom: SceneGeometry, messages: Iterable[tuple[str, str, Any]],
                         *, rover: str | None = None, title: str = "mission") -> ReportData:
    """Report data of a mission from its ``(rover, kind, message)`` stream.

    The wall shows the last Coverage; the map the executed track (RoverState positions or
    sites); the value plot the achieved and projected model value of every Coverage.
    Only ``rover``'s messages count (default: the first rover seen). The geometry must have
    ``patch_azimuth_deg`` and ``patch_depth_m``.
    """
    if geom.patch_azimuth_deg is None or geom.patch_depth_m is None:
        raise ValueError("a mission report needs patch_azimuth_deg and patch_depth_m in the "
                         "scene geometry")
    site_of = geom.site_index()
    track: list[np.ndarray] = []
    t_now, v_now, v_proj = [], [], []
    last_cov = None
    for who, kind, msg in messages:
        rover = rover or who
        if who != rover:
            continue
        if kind == "state":
            pos = _get(msg, "position_m")
            name = _get(msg, "site")
            xy = (np.asarray(pos[:2], dtype=float) if pos is not None
                  else geom.site_xyz_m[site_of[name], :2] if name in site_of else None)
            if xy is not None and (not track or np.linalg.norm(track[-1] - xy) > 0.5):
                track.append(xy)
        elif kind == "coverage":
            last_cov = msg
            t_now.append(float(_get(msg, "t_s")))
            v_now.append(float(_get(msg, "model_value_pct")))
            v_proj.append(float(_get(msg, "model_value_if_plan_completes_pct")))
    if last_cov is not None:
        entries = _get(last_cov, "patches", [])
        state = coverage_states(geom.n_patches, [_get(e, "patch") for e in entries],
                                [_get(e, "views") for e in entries],
                                [_get(e, "score") for e in entries], geom.score_single)
    else:
        state = np.zeros(geom.n_patches, dtype=np.int64)
    series = {}
    if t_now:
        series = {"achieved": (np.array(t_now), np.array(v_now)),
                  "if the plan completes": (np.array(t_now), np.array(v_proj))}
    return ReportData(
        title=title, patch_azimuth_deg=np.asarray(geom.patch_azimuth_deg, dtype=float),
        patch_depth_m=np.asarray(geom.patch_depth_m, dtype=float), patch_state=state,
        site_names=geom.site_names, site_xy_m=geom.site_xyz_m[:, :2],
        route_xy_m=np.array(track).reshape(-1, 2), sun_in_site=geom.sun_in_site,
        rim_xy_m=geom.rim_xy_m, value_series=series, route_label="executed track")
