"""Campaign engine benchmark: the local pool against the same runs one after another, Ray
against the local pool, and a SIGKILLed-then-resumed campaign against an uninterrupted one.

The campaign is 40 plan runs of the reference scenario (``--scenario``), each with its own
stereo-angle threshold (so each run prepares its own instance: CPU-bound work, a few seconds,
no wall-clock time limit) planned by the timewindow solver. The three sides run alternately in this one process, ``--rounds``
times, each side with a fresh prepare cache and output folder, and the medians are compared:

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_campaign.py --rounds 3

Targets (issue 13): pool <= 0.6 x serial; Ray <= 1.15 x pool (both including their start-up:
the pool's spawned workers, Ray's init); the resumed table equals the uninterrupted one row
for row (wall-time figures aside; checked on the tiny scenario). On a machine shared with other work the ratios are noisy;
rerun on a quiet one. ``serial_cores`` and ``pool_cores`` (CPU seconds over wall seconds)
say how much of the machine each side got: a pool that gets no more cores than one process
(a host busy with other work, Linux autogroup sharing the CPU by session) cannot be faster.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.campaign import (  # noqa: E402
    LocalEngine,
    RayEngine,
    comparable,
    execute,
    load_campaign,
    plan_specs,
    read_table,
    run_campaign,
)


def campaign_text(n: int, solver: str, scenario: Path) -> str:
    values = ", ".join(f"{40.0 + i * 0.25:.2f}" for i in range(n))
    return f'''schema_version = 1
name = "bench"
scenario = "{scenario}"
run = "plan"
[settings]
solver = "{solver}"
time_limit_s = 30.0
[[axis]]
path = "thresholds.view_h_deg.rel_deg[1]"
values = [{values}]
'''


def _cpu_s(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def serial(cf: Path, work: Path) -> tuple[float, float]:
    """(wall, CPU seconds) of the runs one after another in this process."""
    specs = plan_specs(load_campaign(cf))
    cache = str(work / "cache")
    t0, c0 = time.perf_counter(), _cpu_s(resource.RUSAGE_SELF)
    for s in specs:
        out = execute(s, cache)
        assert out.status == "ok", out.error
    return time.perf_counter() - t0, _cpu_s(resource.RUSAGE_SELF) - c0


def pool(cf: Path, work: Path, workers: int) -> tuple[float, float]:
    """(wall, CPU seconds of the driver and its workers) of the local pool."""
    t0 = time.perf_counter()
    c0 = _cpu_s(resource.RUSAGE_SELF) + _cpu_s(resource.RUSAGE_CHILDREN)
    r = run_campaign(load_campaign(cf), work / "out", LocalEngine(workers, str(work / "cache")))
    assert r.failed == 0
    c1 = _cpu_s(resource.RUSAGE_SELF) + _cpu_s(resource.RUSAGE_CHILDREN)
    return time.perf_counter() - t0, c1 - c0


def ray_side(cf: Path, work: Path, workers: int) -> tuple[float, float]:
    """(wall with Ray's start-up, wall of the runs alone)."""
    t0 = time.perf_counter()
    engine = RayEngine(workers, cache_dir=str(work / "cache"))
    t1 = time.perf_counter()
    try:
        r = run_campaign(load_campaign(cf), work / "out", engine)
    finally:
        engine.close()
    t2 = time.perf_counter()
    assert r.failed == 0
    return t2 - t0, t2 - t1


def kill_and_resume(cf: Path, work: Path, workers: int) -> tuple[int, int, bool]:
    """(runs finished at the kill, total, resumed table == uninterrupted table)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cli = [sys.executable, "-m", "services.commands.cli", "campaign", str(cf), "--workers",
           str(workers), "--quiet"]
    full, cut = work / "full", work / "cut"
    subprocess.run([*cli, "--out", str(full)], env=env, check=True, capture_output=True)
    total = len(read_table(full / "results.parquet")["run_id"])
    p = subprocess.Popen([*cli, "--out", str(cut)], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    while len(list(cut.glob("runs/*/result.json"))) < total // 2 and p.poll() is None:
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    at_kill = len(list(cut.glob("runs/*/result.json")))
    subprocess.run([*cli, "--out", str(cut), "--resume"], env=env, check=False,
                   capture_output=True)
    same = comparable(read_table(cut / "results.parquet")) == \
        comparable(read_table(full / "results.parquet"))
    return at_kill, total, same


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--solver", default="timewindow")
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "lacus_mortis.toml")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    cf = base / "bench.toml"
    cf.write_text(campaign_text(args.runs, args.solver, args.scenario.resolve()))
    rows: list[dict[str, float]] = []
    try:
        for r in range(args.rounds):
            row: dict[str, float] = {}
            # alternate the order, so a burst of load elsewhere does not always hit one side
            order = ("serial", "pool", "ray") if r % 2 == 0 else ("ray", "pool", "serial")
            for side in order:
                if side == "ray" and args.no_ray:
                    continue
                work = base / f"{side}-{r}"
                if side == "serial":
                    row["serial"], cpu = serial(cf, work)
                    row["serial_cores"] = cpu / row["serial"]
                elif side == "pool":
                    row["pool"], cpu = pool(cf, work, args.workers)
                    row["pool_cores"] = cpu / row["pool"]
                else:
                    row["ray"], row["ray_runs"] = ray_side(cf, work, args.workers)
                shutil.rmtree(work, ignore_errors=True)
            rows.append(row)
            print(f"round {r + 1}: " + ", ".join(
                f"{k} {v:.2f}" if k.endswith("cores") else f"{k} {v:.1f} s"
                for k, v in row.items()), flush=True)
        med = {k: statistics.median(x[k] for x in rows) for k in rows[0]}
        print(f"\n{args.runs} plan runs ({args.solver}, {args.scenario.stem}, each its own "
              "instance), "
              f"{args.workers} workers, {os.cpu_count()} CPUs, medians of {args.rounds} rounds:")
        for k, v in med.items():
            unit = "cores busy on average (CPU s / wall s)" if k.endswith("cores") else "s"
            print(f"  {k:<12} {v:7.2f} {unit}")
        ratios = [x["pool"] / x["serial"] for x in rows]
        print(f"  pool / serial: median {statistics.median(ratios):.2f} "
              f"(rounds {', '.join(f'{q:.2f}' for q in ratios)}; target <= 0.60)")
        if "ray" in med:
            rr = [x["ray"] / x["pool"] for x in rows]
            rn = [x["ray_runs"] / x["pool"] for x in rows]
            print(f"  ray / pool (with ray.init): median {statistics.median(rr):.2f} "
                  f"(rounds {', '.join(f'{q:.2f}' for q in rr)}; target <= 1.15)")
            print(f"  ray / pool (runs only):     median {statistics.median(rn):.2f}")
        # correctness, not speed: the same 40 runs on the tiny scenario (quick)
        kf = base / "kill.toml"
        kf.write_text(campaign_text(args.runs, args.solver, ROOT / "scenarios" / "tiny.toml"))
        at_kill, total, same = kill_and_resume(kf, base / "kill", args.workers)
        print(f"  SIGKILL at {at_kill}/{total} runs finished, resumed: table equals the "
              f"uninterrupted one row for row (wall-time figures aside): {same}")
        return 0 if same else 1
    finally:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
