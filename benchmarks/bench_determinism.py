"""Lockstep determinism under load: one mission, run on an idle machine and beside busy loops.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_determinism.py scenarios/lacus_mortis.toml \
        --faults scenarios/faults/standard.toml --runs 3 --busy 6 --out out/determinism

runs ``skylight mission SCENARIO --faults FAULTS --json`` ``--runs`` times on its own, then
``--runs`` times beside ``--busy`` processes that spin (a loaded rover computer), and compares
every report with the first one, field by field apart from the wall-time fields
(``services.missions.mission_audit.without_wall_fields``). Prints one line per run (wall s,
value, distance, same or the fields that differ) and exits 1 if any report differs.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import subprocess
import sys
import time
from pathlib import Path

from services.missions.mission_audit import without_wall_fields


def _spin() -> None:
    while True:
        pass


def _mission(scenario: str, faults: str, out: Path) -> tuple[float, dict]:
    skylight = str(Path(sys.executable).parent / "skylight")
    t0 = time.monotonic()
    proc = subprocess.run([skylight, "mission", scenario, "--faults", faults, "--report",
                           str(out), "--json"], capture_output=True, text=True)
    wall_s = time.monotonic() - t0
    if proc.returncode != 0:
        raise SystemExit(f"mission into {out} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return wall_s, json.loads((out / "mission.json").read_text())


def _differences(a: dict, b: dict, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{path}.{k}" if path else k)
        return out
    return [] if a == b else [path]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--faults", required=True)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--busy", type=int, default=6, help="busy processes beside the loaded runs")
    ap.add_argument("--out", type=Path, default=Path("out/determinism"))
    a = ap.parse_args(argv)

    first: dict | None = None
    walls: dict[str, list[float]] = {"idle": [], "busy": []}
    differing = 0
    for label in ("idle", "busy"):
        hogs = []
        if label == "busy":
            hogs = [mp.get_context("spawn").Process(target=_spin, daemon=True)
                    for _ in range(a.busy)]
            for h in hogs:
                h.start()
        try:
            for i in range(a.runs):
                wall_s, report = _mission(a.scenario, a.faults, a.out / f"{label}-{i}")
                walls[label].append(wall_s)
                comparable = without_wall_fields(report)
                if first is None:
                    first = comparable
                diff = _differences(first, comparable)
                differing += bool(diff)
                run = report["run"]
                print(f"{label}-{i}: {wall_s:6.1f} wall s  value {run['value_total']:.1f}  "
                      f"{run['distance_m']:.1f} m  {run['images_taken']} images  "
                      f"{run['plans_published']} plans  "
                      + ("same" if not diff else "DIFFERS in " + ", ".join(diff[:8])),
                      flush=True)
        finally:
            for h in hogs:
                h.terminate()
    print(f"median wall s: idle {statistics.median(walls['idle']):.1f}, beside {a.busy} busy "
          f"{statistics.median(walls['busy']):.1f}; reports differing from the first: "
          f"{differing} of {2 * a.runs - 1}")
    return 1 if differing else 0


if __name__ == "__main__":
    raise SystemExit(main())
