"""What recording a mission costs: the .rrd's size and the ground station's logging time.

Replays a ground-station message log (``messages.jsonl``, written beside a mission recorded
with ``skylight mission ... --rerun``) through :class:`ground.mission_logger.MissionLogger`
three times in one process, alternating: into a :class:`ground.sink.NullSink` (decoding and
bookkeeping only), and into a Rerun ``.rrd`` file. The logging overhead is the Rerun replay's
extra time against the mission's wall time (the recorder runs beside the mission, so this is
the share of a core the recording takes while the mission flies).

Usage::

    python benchmarks/bench_recording.py scenarios/lacus_mortis.toml out/ref/run/messages.jsonl \
        --mission-wall-s 30 [--faults scenarios/faults/standard.toml]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", type=Path)
    p.add_argument("messages", type=Path)
    p.add_argument("--mission-wall-s", type=float, required=True,
                   help="wall seconds the mission took (the recorder ran alongside)")
    p.add_argument("--faults", type=Path, default=None)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()

    from ground.blueprint import default_blueprint
    from ground.mission_logger import MissionLogger
    from ground.rerun_sink import open_sink
    from ground.sink import NullSink
    from services.onboard.ground_station import read_message_log
    from services.pipeline.plan_io import fault_windows, scene_geometry
    from services.pipeline.prepare import prepare

    geom = scene_geometry(prepare(args.scenario))
    faults = fault_windows(args.faults, geom.mission_length_s)
    msgs = list(read_message_log(args.messages))
    times: dict[str, list[float]] = {"null": [], "rerun": []}
    size = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for kind in ("null", "rerun"):
                rrd = Path(tmp) / f"r{i}.rrd"
                t0 = time.perf_counter()
                sink = (NullSink() if kind == "null"
                        else open_sink(rrd, blueprint=default_blueprint(geom)))
                logger = MissionLogger(sink, geom, faults=faults)
                for rover, k, m in msgs:
                    logger.handle(rover, k, m)
                sink.close()
                times[kind].append(time.perf_counter() - t0)
                if kind == "rerun":
                    size = rrd.stat().st_size
    null_s, rerun_s = statistics.median(times["null"]), statistics.median(times["rerun"])
    print(f"messages          {len(msgs)}")
    print(f"replay, null sink {null_s:.2f} s (median of {args.repeat})")
    print(f"replay, .rrd      {rerun_s:.2f} s (median of {args.repeat})")
    print(f"recording size    {size / 1e6:.1f} MB")
    print(f"logging overhead  {100 * (rerun_s - null_s) / args.mission_wall_s:.1f} % of the "
          f"mission's {args.mission_wall_s:g} wall seconds "
          f"({100 * rerun_s / args.mission_wall_s:.1f} % for the whole recorder)")


if __name__ == "__main__":
    main()
