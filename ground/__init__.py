"""skylight ground: Rerun telemetry behind a small sink protocol, scene logging, report PNGs.

``ground.sink`` (protocol, memory and null sinks), ``ground.scene`` (what a recording shows)
and ``ground.mission_logger`` (a mission's messages) import no viewer library;
``ground.rerun_sink.open_sink`` is the Rerun entry point and ``ground.report`` the matplotlib
one. Ground's inputs are typed: :class:`SceneGeometry` (built by the services from their
prepared scenario) and the ``schemas`` models. The ground station process is
``services.onboard.ground_station``.
"""

from ground.geometry import FaultWindow, SceneGeometry
from ground.mission_logger import MissionLogger, SchedulerLiveliness, log_mission_messages
from ground.scene import log_coverage, log_plan, log_prepared, log_wire_plan
from ground.sink import MemorySink, NullSink, TelemetrySink

__all__ = [
    "FaultWindow", "MemorySink", "MissionLogger", "NullSink", "SceneGeometry",
    "SchedulerLiveliness", "TelemetrySink", "log_coverage", "log_mission_messages",
    "log_plan", "log_prepared", "log_wire_plan",
]
