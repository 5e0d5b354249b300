"""Repair latency on fixed situations, so two checkouts can be timed on the same input.

Usage (from the repository root whose code is to be timed; ``PYTHONPATH`` picks the code)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_repair_sbs.py make \
        --scenario scenarios/scale/r3_7m.toml --plan-limit 30 --out /tmp/situations.pkl
    PYTHONPATH=/path/to/checkout .venv/bin/python benchmarks/bench_repair_sbs.py time \
        --scenario scenarios/scale/r3_7m.toml --situations /tmp/situations.pkl

``make`` re-optimises a first plan from the start (as ``bench_onboard_scale.py`` does) and
flies it (``planner.synthetic.flown_states``), then pickles the plan and the flown states;
``time`` repairs the plan in every state, in order, in a fresh process (the scorer's caches
start cold, as in the onboard bench), and prints the median, p95 and max latency.
Unlike ``bench_onboard_scale.py`` it does not put its own checkout first on ``sys.path``.
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("make", "time"))
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--plan-limit", type=float, default=30.0)
    ap.add_argument("--out", "--situations", dest="path", required=True)
    a = ap.parse_args(argv)

    import planner
    from planner.replan import repair
    from services.pipeline.prepare import prepare

    inst = prepare(Path(a.scenario)).instance
    if a.mode == "make":
        from planner.plan import Plan
        from planner.replan import reoptimise
        from planner.state import initial_state
        from planner.synthetic import flown_states

        start = initial_state(inst.start_site, inst.n_ratings)
        plan = reoptimise(inst, start, Plan(visits=()), time_limit_s=a.plan_limit)
        states = flown_states(inst, plan, start)
        Path(a.path).write_bytes(pickle.dumps((plan, states)))
        print(f"{len(plan.visits)} visits, {len(states)} situations -> {a.path}")
        return 0
    plan, states = pickle.loads(Path(a.path).read_bytes())
    lat, values = [], []
    for s in states:
        t0 = time.perf_counter()
        got = repair(inst, plan, s)
        lat.append(time.perf_counter() - t0)
        values.append(len(got.visits))
    print(f"{Path(planner.__file__).parents[1]}: repair {len(lat)} situations, "
          f"median {statistics.median(lat) * 1e3:.1f} ms, p95 {np.percentile(lat, 95) * 1e3:.1f} ms, "
          f"max {max(lat) * 1e3:.1f} ms; after the first {statistics.median(lat[1:]) * 1e3:.1f} / "
          f"{np.percentile(lat[1:], 95) * 1e3:.1f} ms; ms {[round(x * 1e3) for x in lat]}; "
          f"visits {values}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
