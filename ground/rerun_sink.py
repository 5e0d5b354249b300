"""The Rerun implementation of :class:`ground.sink.TelemetrySink` (rerun-sdk 0.41).

Every call goes to an explicit ``rr.RecordingStream``; nothing here touches Rerun's global
recording, so several sinks (a plan and a mission, two rovers) can coexist in one process.
This module is the only place in skylight that calls ``rr.log``.
"""

from __future__ import annotations

import math
import threading
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ground.blueprint import default_blueprint
from ground.sink import (
    MISSION_TIMELINE,
    PLAN_TIMELINE,
    UTC_TIMELINE,
    MemorySink,
    NullSink,
    TelemetrySink,
)

APPLICATION_ID = "skylight"

#: Modes accepted by :func:`open_sink` besides a ``.rrd`` path or a ``rerun+http://`` URL.
MODES = ("spawn", "serve", "connect", "memory", "null")


class RerunSink:
    """A sink that logs to one ``rr.RecordingStream``.

    Parameters
    ----------
    recording : rr.RecordingStream
        Already connected to its destination (file, viewer, gRPC server) by the caller or by
        :func:`open_sink`.

    Notes
    -----
    Rerun keeps the current time per thread. The sink remembers the time it was given and
    re-applies it whenever a log call comes from another thread than the last one, so a
    Zenoh callback thread and the main thread may both log.
    """

    def __init__(self, recording: rr.RecordingStream) -> None:
        self.recording = recording
        self._mission_s: float | None = None
        self._utc: datetime | None = None
        self._plan_version: int | None = None
        self._applied_in: int | None = None  # thread that last received the time
        self._lock = threading.Lock()
        self.closed = False
        recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # ----- time -------------------------------------------------------------------------
    def set_time(self, *, mission_s: float | None = None, utc: datetime | None = None,
                 plan_version: int | None = None) -> None:
        with self._lock:
            if mission_s is not None:
                self._mission_s = float(mission_s)
            if utc is not None:
                self._utc = utc
            if plan_version is not None:
                self._plan_version = int(plan_version)
            self._applied_in = None

    def _stamp(self) -> None:
        me = threading.get_ident()
        if self._applied_in == me:
            return
        rec = self.recording
        if self._mission_s is not None:
            rec.set_time(MISSION_TIMELINE, duration=self._mission_s)
        if self._utc is not None:
            rec.set_time(UTC_TIMELINE, timestamp=self._utc)
        if self._plan_version is not None:
            rec.set_time(PLAN_TIMELINE, sequence=self._plan_version)
        self._applied_in = me

    def _log(self, path: str, entity: Any, static: bool = False) -> None:
        with self._lock:
            if not static:
                self._stamp()
            self.recording.log(path, entity, static=static)

    # ----- primitives -------------------------------------------------------------------
    def log_mesh(self, path, vertices_m, faces, *, vertex_colors=None, color=None,
                 static=False) -> None:
        self._log(path, rr.Mesh3D(vertex_positions=np.asarray(vertices_m, np.float32),
                                  triangle_indices=np.asarray(faces, np.uint32),
                                  vertex_colors=vertex_colors, albedo_factor=color), static)

    def log_mesh_colors(self, path, vertex_colors) -> None:
        # a partial update: the positions logged before stay, only the colours change
        self._log(path, rr.Mesh3D.from_fields(vertex_colors=np.asarray(vertex_colors)))

    def log_points(self, path, xyz_m, *, colors=None, radii_m=None, labels=None,
                   show_labels=None, static=False) -> None:
        xyz = np.asarray(xyz_m, np.float32)
        kind = rr.Points2D if xyz.ndim == 2 and xyz.shape[1] == 2 else rr.Points3D
        self._log(path, kind(xyz, colors=colors, radii=radii_m, labels=labels,
                             show_labels=show_labels), static)

    def log_lines(self, path, strips_m, *, colors=None, radii_m=None, labels=None,
                  show_labels=None, static=False) -> None:
        strips = [np.asarray(s, np.float32) for s in strips_m]
        flat = bool(strips) and all(s.ndim == 2 and s.shape[1] == 2 for s in strips)
        kind = rr.LineStrips2D if flat else rr.LineStrips3D
        self._log(path, kind(strips, colors=colors, radii=radii_m, labels=labels,
                             show_labels=show_labels), static)

    def log_arrows(self, path, origins_m, vectors_m, *, colors=None, labels=None,
                   static=False) -> None:
        self._log(path, rr.Arrows3D(origins=np.asarray(origins_m, np.float32),
                                    vectors=np.asarray(vectors_m, np.float32),
                                    colors=colors, labels=labels), static)

    def _log_pose(self, path, position_m, site_from_camera, static: bool) -> None:
        """The camera's pose in the site frame (caller holds the lock)."""
        self.recording.log(path, rr.Transform3D(translation=np.asarray(position_m, np.float32),
                                                mat3x3=np.asarray(site_from_camera, np.float32)),
                           static=static)

    def log_camera(self, path, position_m, site_from_camera, *, fov_h_deg, fov_v_deg,
                   frustum_m, static=False) -> None:
        aspect = math.tan(math.radians(fov_h_deg) / 2) / math.tan(math.radians(fov_v_deg) / 2)
        with self._lock:
            if not static:
                self._stamp()
            rec = self.recording
            self._log_pose(path, position_m, site_from_camera, static)
            rec.log(path, rr.TransformAxes3D(0.0), static=static)  # a frustum, no axis arrows
            rec.log(path, rr.Pinhole(fov_y=math.radians(fov_v_deg), aspect_ratio=aspect,
                                     camera_xyz=rr.ViewCoordinates.RDF,
                                     image_plane_distance=frustum_m), static=static)

    def log_camera_image(self, path, position_m, site_from_camera, image, *, focal_px,
                         static=False) -> None:
        image = np.asarray(image)
        h, w = image.shape[:2]
        with self._lock:
            if not static:
                self._stamp()
            rec = self.recording
            self._log_pose(path, position_m, site_from_camera, static)
            rec.log(path, rr.Pinhole(focal_length=float(focal_px), width=w, height=h,
                                     camera_xyz=rr.ViewCoordinates.RDF), static=static)
            rec.log(f"{path}/image", rr.Image(image), static=static)

    def log_scalar(self, path, value) -> None:
        self._log(path, rr.Scalars(float(value)))

    def log_text(self, path, text, *, level="INFO") -> None:
        self._log(path, rr.TextLog(text, level=level))

    def log_image(self, path, rgb) -> None:
        self._log(path, rr.Image(np.ascontiguousarray(rgb, np.uint8),
                                 magnification_filter="Nearest"))

    def log_document(self, path, markdown) -> None:
        self._log(path, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))

    def log_state(self, path, state) -> None:
        self._log(path, rr.StateChange(state=state))

    def log_series_style(self, path, name, color) -> None:
        self._log(path, rr.SeriesLines(names=name, colors=np.asarray(color, np.uint8), widths=2.0),
                  static=True)

    def log_state_style(self, path, values, colors) -> None:
        self._log(path, rr.StateConfiguration(values=list(values),
                                              colors=np.asarray(colors, np.uint8)), static=True)

    def flush(self) -> None:
        self.recording.flush()

    def close(self) -> None:
        if self.closed:
            return
        self.recording.flush()
        self.recording.disconnect()  # finalises an .rrd file (footer) and closes servers
        self.closed = True


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A fresh, explicit recording stream (never the global one)."""
    return rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or uuid.uuid4().hex)


def open_sink(target: str | Path, *, recording_id: str | None = None,
              grpc_port: int | None = None, web_port: int | None = None,
              blueprint: bool | rrb.Blueprint = True) -> TelemetrySink:
    """A sink for a destination named by a path, a URL or a mode.

    Parameters
    ----------
    target : str or Path
        ``out/plan.rrd`` (any path ending in ``.rrd``): save to that file (parents created).
        ``"spawn"``: start a native viewer and stream to it.
        ``"serve"``: serve over gRPC (``grpc_port``, default 9876) and host a web viewer on
        ``web_port`` connected to it (browser not opened).
        ``"connect"`` or a ``rerun+http://host:port/proxy`` URL: stream to a running viewer.
        ``"memory"``: a :class:`~ground.sink.MemorySink`. ``"null"``: a
        :class:`~ground.sink.NullSink`.
    recording_id : str, optional
        Give two processes the same id to merge their data into one recording.
    blueprint : bool or rrb.Blueprint
        The default layout to send: a blueprint (``ground.blueprint.default_blueprint(geom)``
        frames the pit), True for the unframed default, False for none.

    Raises
    ------
    ValueError
        For a target that is none of the above (the message lists what is accepted).
    """
    text = str(target)
    if text == "memory":
        return MemorySink()
    if text == "null":
        return NullSink()
    bp = (blueprint if isinstance(blueprint, rrb.Blueprint)
          else default_blueprint() if blueprint else None)
    rec = new_recording(recording_id)
    if text.endswith(".rrd"):
        path = Path(text)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(path, default_blueprint=bp)
    elif text == "spawn":
        rec.spawn(default_blueprint=bp)
    elif text == "serve":
        url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=bp)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=url)
    elif text == "connect" or text.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        rec.connect_grpc(None if text == "connect" else text, default_blueprint=bp)
    else:
        raise ValueError(f"telemetry target {text!r}: expected a path ending in .rrd, a "
                         f"rerun+http:// URL or one of {', '.join(MODES)}")
    return RerunSink(rec)
