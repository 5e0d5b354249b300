"""Where the onboard re-planning time goes: cProfile of repair and reoptimise on a real instance.

Usage (from the repository root)::

    .venv/bin/python benchmarks/profile_replan.py [--scenario scenarios/lacus_mortis.toml]
        [--limit 2.0] [--top 15]

The situations are those of ``tests/planner/test_replan.py::test_reference_scenario_replan_latency``
(``planner.synthetic.flown_states``): a 10 s plan is flown visit by visit with half of every visit's views accepted (seeded) and a
random delay of 0, 10 or 60 minutes after each, and the plan is repaired in every situation.
One mid-mission situation is then re-optimised with the given time limit. It prints the
unprofiled repair latencies (median, p95) and the profiles sorted by cumulative time (repair)
and by own time (reoptimise), so what dominates can be read off.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.plan import Plan  # noqa: E402
from planner.replan import RepairParams, reoptimise, repair  # noqa: E402
from planner.state import initial_state  # noqa: E402
from planner.synthetic import flown_states  # noqa: E402
from services.pipeline.prepare import prepare  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "lacus_mortis.toml"))
    ap.add_argument("--limit", type=float, default=2.0, help="reoptimise time limit, s")
    ap.add_argument("--top", type=int, default=15, help="profile rows to print")
    a = ap.parse_args(argv)

    inst = prepare(Path(a.scenario)).instance
    start = initial_state(inst.start_site, inst.n_ratings)
    plan = reoptimise(inst, start, repair(inst, Plan(visits=()), start,
                                          params=RepairParams(time_budget_s=5.0)),
                      time_limit_s=10.0)
    states = flown_states(inst, plan, start)

    lat = []
    for s in states:  # unprofiled first: the profiler's overhead distorts the latencies
        t0 = time.perf_counter()
        repair(inst, plan, s)
        lat.append(time.perf_counter() - t0)
    print(f"{inst.name}: {len(states)} repairs, median {statistics.median(lat) * 1e3:.1f} ms, "
          f"p95 {np.percentile(lat, 95) * 1e3:.1f} ms (unprofiled)\n")

    prof = cProfile.Profile()
    prof.enable()
    for s in states:
        repair(inst, plan, s)
    prof.disable()
    print("repair, by cumulative time:")
    pstats.Stats(prof).sort_stats("cumulative").print_stats(a.top)

    mid = states[len(states) // 2]
    fixed = repair(inst, plan, mid)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    reoptimise(inst, mid, fixed, time_limit_s=a.limit)
    prof.disable()
    print(f"reoptimise ({a.limit:g} s limit) took {time.perf_counter() - t0:.2f} s; "
          "by own time:")
    pstats.Stats(prof).sort_stats("tottime").print_stats(a.top)


if __name__ == "__main__":
    main()
