"""The default Rerun layout: what a ground team looks at first.

Left, the pit: the 3-D scene (by coverage, by lighting) beside the top map, and below it
the unrolled wall (by coverage, by lighting per division). Right, the numbers: model value
(%), distance (m), images (counts), replan latency (s), each in its own plot with one unit;
the timeline tracks (rover mode, link, scheduler, fault windows); the alerts and the event
log. The time panel opens on ``mission_time``, paused at the start, playing the whole mission
in about a minute. The entity paths are :mod:`ground.paths`.

A plan recording (``kind="plan"``) has no tracks, alerts or latency: it shows the plan.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import rerun as rr
import rerun.blueprint as rrb

from ground import paths
from ground.geometry import SceneGeometry
from ground.sink import MISSION_TIMELINE

#: Wall seconds a played-back mission takes at the blueprint's playback speed.
PLAYBACK_WALL_S = 60.0


def eye_controls(geom: SceneGeometry) -> rrb.EyeControls3D:
    """An orbit camera above the rim to the south, looking down into the pit's middle."""
    (cx, cy), half = geom.rim_box_m()
    depth = geom.depth_m
    # seen from the south, the pit's north-south extent is foreshortened but still needs room
    d = 1.1 * float(half.max()) + 0.3 * float(half[1]) + 0.5 * depth
    return rrb.EyeControls3D(position=(cx, cy - d, 1.1 * d), look_target=(cx, cy, -0.4 * depth),
                             eye_up=(0.0, 0.0, 1.0))


def map_bounds(geom: SceneGeometry) -> rrb.VisualBounds2D:
    """The map framed on the pit, with the sun spokes just outside the rim."""
    (cx, cy), half = geom.rim_box_m()
    lim = 1.45 * float(half.max())
    return rrb.VisualBounds2D(x_range=(cx - lim, cx + lim), y_range=(-cy - lim, -cy + lim))


def _whole_mission() -> rr.VisibleTimeRange:
    return rr.VisibleTimeRange(MISSION_TIMELINE, start=rr.TimeRangeBoundary.infinite(),
                               end=rr.TimeRangeBoundary.infinite())


def _mission_axis(geom: SceneGeometry | None) -> rrb.TimeAxis | None:
    """The time axis of a plot or track: the whole mission, not a minute around the cursor."""
    if geom is None:
        return None
    return rrb.TimeAxis(view_range=rrb.TimeRange(
        start=rr.TimeRangeBoundary.absolute(seconds=0.0),
        end=rr.TimeRangeBoundary.absolute(seconds=geom.mission_length_s)))


def _plot(name: str, origin: str, geom: SceneGeometry | None, *,
          y_range: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        name=name, origin=origin, contents="$origin/**", time_ranges=[_whole_mission()],
        axis_x=_mission_axis(geom), axis_y=rrb.ScalarAxis(range=y_range) if y_range else None,
        plot_legend=rrb.Corner2D.LeftTop)


def default_blueprint(geom: SceneGeometry | None = None, *, rovers: Sequence[str] = ("r1",),
                      kind: Literal["mission", "plan"] = "mission",
                      live: bool = False, data_budget: bool = False) -> rrb.Blueprint:
    """The layout above; ``geom`` frames the 3-D view and the map (auto-framed without).

    ``live`` (a viewer watching a mission as it flies) follows the latest data instead of
    opening paused at the start. ``data_budget`` (the scenario has a ``[data]`` table) adds
    the plot of the bytes stored on board, waiting for a downlink window.
    """
    eye = eye_controls(geom) if geom is not None else None
    coverage_3d = rrb.Spatial3DView(
        name="Coverage 3D", origin=paths.WORLD, eye_controls=eye,
        contents=[f"+ {paths.WORLD}/**", f"- {paths.LIGHTING}"])
    lighting_3d = rrb.Spatial3DView(
        name="Lighting 3D", origin=paths.WORLD, eye_controls=eye,
        contents=[f"+ {paths.WORLD}/**", f"- {paths.COVERAGE}/**", f"- {paths.IMAGES}/**",
                  f"- {paths.ROVERS}/**"])
    top_map = rrb.Spatial2DView(name="Map (north up)", origin=paths.MAP,
                                visual_bounds=map_bounds(geom) if geom is not None else None)
    wall_coverage = rrb.Spatial2DView(name="Wall by coverage (N E S W, rim at top)",
                                      origin=f"{paths.WALL}/coverage")
    wall_lighting = rrb.Spatial2DView(name="Wall by lighting, per division",
                                      origin=paths.WALL_LIGHTING)
    team = len(rovers) > 1
    wall_pairs = rrb.Spatial2DView(name="Wall by whose images made each pair",
                                   origin=paths.WALL_PAIRS)
    value = _plot("Model value (%)", paths.VALUE, geom, y_range=(0.0, 100.0))
    pit = rrb.Vertical(
        rrb.Horizontal(rrb.Tabs(coverage_3d, lighting_3d), top_map, column_shares=[3, 2]),
        rrb.Horizontal(rrb.Tabs(wall_coverage, wall_lighting), wall_pairs) if team
        else rrb.Tabs(wall_coverage, wall_lighting), row_shares=[3, 2])
    if kind == "plan":
        numbers = rrb.Vertical(value, rrb.TextLogView(name="Events", origin=paths.EVENTS),
                               row_shares=[1, 1])
    else:
        first = rovers[0] if rovers else "r1"
        numbers = rrb.Vertical(
            value,
            rrb.Horizontal(_plot("Distance (m)", paths.DISTANCE, geom),
                           _plot("Images (count)", paths.IMAGE_COUNTS, geom),
                           _plot("Replan latency (s)", paths.LATENCY, geom),
                           *((_plot("Stored on board (MB)", paths.STORAGE, geom),)
                             if data_budget else ())),
            rrb.StateTimelineView(name="Tracks: mode, link, scheduler, faults",
                                  origin=paths.TRACKS, time_ranges=[_whole_mission()],
                                  time_view=_mission_axis(geom)),
            rrb.Tabs(rrb.TextDocumentView(name="Alerts", origin=paths.alerts(first)),
                     rrb.TextLogView(name="Events", origin=paths.EVENTS),
                     *((rrb.TextDocumentView(name="Pairs", origin=paths.PAIRS),) if team
                       else ())),
            row_shares=[2, 2, 3, 2])
    speed = (geom.mission_length_s / PLAYBACK_WALL_S) if geom is not None else None
    return rrb.Blueprint(
        rrb.Horizontal(pit, numbers, column_shares=[3, 2]),
        rrb.TimePanel(state="expanded", timeline=MISSION_TIMELINE, playback_speed=speed,
                      play_state="following" if live else "paused"),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False)
