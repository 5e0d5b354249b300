"""The telemetry sink: the one narrow interface between skylight's data and a viewer.

The planner and the services never call a viewer library; :mod:`ground.scene` turns plans,
geometry and wire messages into the primitive calls below, and only a sink implementation
(:class:`ground.rerun_sink.RerunSink`) turns those into ``rr.log``. :class:`MemorySink` keeps
every call for tests and :class:`NullSink` drops them (the cost of "telemetry off").

Conventions
-----------
- Positions are site-frame metres (east, north, up), arrays of shape ``(N, 3)``; points and
  lines of shape ``(N, 2)`` are 2-D (the top map, the unrolled wall) and go to 2-D views.
- Colours are ``(N, 3)`` or ``(N, 4)`` uint8 RGB(A), or one ``(3,)``/``(4,)`` colour for all.
- Entity paths are ``/``-separated (``world/patches/coverage``); scene decides them.
- Time: :meth:`TelemetrySink.set_time` sets the current mission time (seconds since mission
  start), UTC (a timezone-aware ``datetime``) and plan version (a counter); every later
  non-static call is stamped with the latest values until they change.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Protocol, runtime_checkable

import numpy as np

#: Timeline names, shared by every sink so recordings and tests agree.
MISSION_TIMELINE = "mission_time"  # duration since mission start
UTC_TIMELINE = "utc"  # absolute timestamp
PLAN_TIMELINE = "plan_version"  # sequence: the version of the plan in force


@runtime_checkable
class TelemetrySink(Protocol):
    """What a telemetry backend must accept. All methods return ``None``."""

    def set_time(self, *, mission_s: float | None = None, utc: datetime | None = None,
                 plan_version: int | None = None) -> None:
        """Set the stamp of later calls; arguments left ``None`` keep their value."""
        ...

    def log_mesh(self, path: str, vertices_m: np.ndarray, faces: np.ndarray, *,
                 vertex_colors: np.ndarray | None = None, color: np.ndarray | None = None,
                 static: bool = False) -> None:
        """A triangle mesh: vertices (V, 3) metres, faces (F, 3) int indices."""
        ...

    def log_mesh_colors(self, path: str, vertex_colors: np.ndarray) -> None:
        """New vertex colours (V, 3|4) for a mesh logged before at ``path``."""
        ...

    def log_points(self, path: str, xyz_m: np.ndarray, *, colors: np.ndarray | None = None,
                   radii_m: float | np.ndarray | None = None,
                   labels: list[str] | None = None, show_labels: bool | None = None,
                   static: bool = False) -> None:
        """Points (N, 3) or (N, 2) metres, optionally labelled.

        ``show_labels=False`` keeps the labels for hovering and selection without drawing
        them (a ring of forty names is unreadable); None lets the viewer decide.
        """
        ...

    def log_lines(self, path: str, strips_m: list[np.ndarray], *,
                  colors: np.ndarray | None = None, radii_m: float | None = None,
                  labels: list[str] | None = None, show_labels: bool | None = None,
                  static: bool = False) -> None:
        """Polylines, each (M_i, 3) or (M_i, 2) metres (``show_labels`` as for points)."""
        ...

    def log_arrows(self, path: str, origins_m: np.ndarray, vectors_m: np.ndarray, *,
                   colors: np.ndarray | None = None, labels: list[str] | None = None,
                   static: bool = False) -> None:
        """Arrows from origins (N, 3) along vectors (N, 3), metres."""
        ...

    def log_camera(self, path: str, position_m: np.ndarray, site_from_camera: np.ndarray, *,
                   fov_h_deg: float, fov_v_deg: float, frustum_m: float,
                   static: bool = False) -> None:
        """A camera frustum at ``position_m`` (3,).

        ``site_from_camera`` (3, 3) has columns right, down, forward (the camera's RDF axes)
        in the site frame; ``frustum_m`` is how far the drawn frustum reaches.
        """
        ...

    def log_camera_image(self, path: str, position_m: np.ndarray, site_from_camera: np.ndarray,
                         image: np.ndarray, *, focal_px: float, static: bool = False) -> None:
        """An image (H, W) or (H, W, 3) uint8 seen by a pinhole camera of focal ``focal_px``
        (principal point at the centre) at ``position_m`` with RDF axes ``site_from_camera``."""
        ...

    def log_scalar(self, path: str, value: float) -> None:
        """One sample of a time series at the current time."""
        ...

    def log_text(self, path: str, text: str, *, level: str = "INFO") -> None:
        """A log line; ``level`` is TRACE, DEBUG, INFO, WARN, ERROR or CRITICAL."""
        ...

    def log_image(self, path: str, rgb: np.ndarray) -> None:
        """An (H, W, 3) uint8 picture at the current time, drawn with square pixels."""
        ...

    def log_document(self, path: str, markdown: str) -> None:
        """A markdown document at the current time (replaces the one shown before)."""
        ...

    def log_state(self, path: str, state: str) -> None:
        """A state on a timeline track from now on; ``""`` ends the state (a gap)."""
        ...

    def log_series_style(self, path: str, name: str, color: np.ndarray) -> None:
        """Legend name and colour (3,) of the time series at ``path`` (static)."""
        ...

    def log_state_style(self, path: str, values: list[str], colors: np.ndarray) -> None:
        """Colours (len(values), 3) of the states of the track at ``path`` (static)."""
        ...

    def flush(self) -> None:
        """Push buffered data to its destination."""
        ...

    def close(self) -> None:
        """Flush and release the destination (file, viewer connection)."""
        ...


@dataclass(frozen=True)
class Record:
    """One call made on a :class:`MemorySink`: its kind, path, stamp and arguments."""

    kind: str  # method name without "log_": mesh, mesh_colors, points, lines, ...
    path: str
    static: bool
    mission_s: float | None
    utc: datetime | None
    plan_version: int | None
    data: dict[str, Any] = field(default_factory=dict)


class MemorySink:
    """Keeps every call as a :class:`Record`, for tests and for in-process inspection."""

    def __init__(self) -> None:
        self.records: list[Record] = []
        self._mission_s: float | None = None
        self._utc: datetime | None = None
        self._plan_version: int | None = None
        self.closed = False

    def set_time(self, *, mission_s: float | None = None, utc: datetime | None = None,
                 plan_version: int | None = None) -> None:
        if mission_s is not None:
            self._mission_s = float(mission_s)
        if utc is not None:
            self._utc = utc
        if plan_version is not None:
            self._plan_version = int(plan_version)

    def _add(self, kind: str, path: str, static: bool = False, **data: Any) -> None:
        if static:
            self.records.append(Record(kind, path, True, None, None, None, data))
        else:
            self.records.append(Record(kind, path, False, self._mission_s, self._utc,
                                       self._plan_version, data))

    def log_mesh(self, path, vertices_m, faces, *, vertex_colors=None, color=None,
                 static=False) -> None:
        self._add("mesh", path, static, vertices_m=np.asarray(vertices_m),
                  faces=np.asarray(faces), vertex_colors=vertex_colors, color=color)

    def log_mesh_colors(self, path, vertex_colors) -> None:
        self._add("mesh_colors", path, vertex_colors=np.asarray(vertex_colors))

    def log_points(self, path, xyz_m, *, colors=None, radii_m=None, labels=None,
                   show_labels=None, static=False) -> None:
        self._add("points", path, static, xyz_m=np.asarray(xyz_m), colors=colors,
                  radii_m=radii_m, labels=labels, show_labels=show_labels)

    def log_lines(self, path, strips_m, *, colors=None, radii_m=None, labels=None,
                  show_labels=None, static=False) -> None:
        self._add("lines", path, static, strips_m=[np.asarray(s) for s in strips_m],
                  colors=colors, radii_m=radii_m, labels=labels, show_labels=show_labels)

    def log_arrows(self, path, origins_m, vectors_m, *, colors=None, labels=None,
                   static=False) -> None:
        self._add("arrows", path, static, origins_m=np.asarray(origins_m),
                  vectors_m=np.asarray(vectors_m), colors=colors, labels=labels)

    def log_camera(self, path, position_m, site_from_camera, *, fov_h_deg, fov_v_deg,
                   frustum_m, static=False) -> None:
        self._add("camera", path, static, position_m=np.asarray(position_m),
                  site_from_camera=np.asarray(site_from_camera), fov_h_deg=fov_h_deg,
                  fov_v_deg=fov_v_deg, frustum_m=frustum_m)

    def log_camera_image(self, path, position_m, site_from_camera, image, *, focal_px,
                         static=False) -> None:
        self._add("camera_image", path, static, position_m=np.asarray(position_m),
                  site_from_camera=np.asarray(site_from_camera), image=np.asarray(image),
                  focal_px=float(focal_px))

    def log_scalar(self, path, value) -> None:
        self._add("scalar", path, value=float(value))

    def log_text(self, path, text, *, level="INFO") -> None:
        self._add("text", path, text=text, level=level)

    def log_image(self, path, rgb) -> None:
        self._add("image", path, rgb=np.asarray(rgb))

    def log_document(self, path, markdown) -> None:
        self._add("document", path, markdown=markdown)

    def log_state(self, path, state) -> None:
        self._add("state", path, state=state)

    def log_series_style(self, path, name, color) -> None:
        self._add("series_style", path, True, name=name, color=np.asarray(color))

    def log_state_style(self, path, values, colors) -> None:
        self._add("state_style", path, True, values=list(values), colors=np.asarray(colors))

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True

    # ----- queries for tests ------------------------------------------------------------
    def of(self, kind: str, path: str | None = None) -> list[Record]:
        """The records of one kind, optionally only at ``path`` or below it."""
        return [r for r in self.records if r.kind == kind
                and (path is None or r.path == path or r.path.startswith(path + "/"))]

    def paths(self) -> set[str]:
        return {r.path for r in self.records}


class NullSink:
    """Accepts every call and does nothing: telemetry switched off."""

    def set_time(self, **_: Any) -> None:
        pass

    def _drop(self, *_: Any, **__: Any) -> None:
        pass

    log_mesh = log_mesh_colors = log_points = log_lines = log_arrows = _drop
    log_camera = log_camera_image = log_scalar = log_text = log_image = log_document = log_state = _drop
    log_series_style = log_state_style = _drop

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass
