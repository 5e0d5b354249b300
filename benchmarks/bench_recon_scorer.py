"""The model objective's incremental scorer beside OPTWIND's, on one plan per scenario.

For each scenario: a routing plan (OPTWIND, a few seconds), then for each objective's scorer,
alternately (A B A B, medians of ``--reps``): building it with the plan's nodes, the gains of
every other node, the losses of the plan's nodes, one node removed and added back, a copy;
and the peak memory of the process. Prints one table.

    .venv/bin/python benchmarks/bench_recon_scorer.py scenarios/lacus_mortis.toml \
        scenarios/scale/r3_7m.toml --reps 5
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", type=Path, nargs="+")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--plan-time", type=float, default=5.0)
    args = ap.parse_args()

    import numpy as np

    from planner.objective import objective_of
    from planner.recon.params import ReconParams
    from planner.solvers import solve_checked
    from services.pipeline.objectives import DEFAULT_RECON_PARAMS
    from services.pipeline.prepare import prepare

    model = objective_of("model", ReconParams.from_file(DEFAULT_RECON_PARAMS))
    optw = objective_of("optwind")
    print(f"{'scenario':<14} {'objective':<8} {'views':>8} {'plan':>5} {'build ms':>9} "
          f"{'gains ms':>9} {'(nodes)':>7} {'losses ms':>9} {'rm+add ms':>9} {'copy ms':>8}")
    for path in args.scenarios:
        inst = prepare(path).instance
        plan, _ = solve_checked("routing", inst, time_limit_s=args.plan_time)
        nodes = plan.nodes
        others = np.setdiff1d(np.arange(inst.n_nodes), nodes)
        times: dict[str, dict[str, list[float]]] = {"optwind": {}, "model": {}}
        for obj in (optw, model):  # tables, caches and compiled kernels before the clock
            _built(obj, inst, nodes).gains(others[:10])
        for _ in range(args.reps):
            for obj in (optw, model):
                _time_once(times[obj.name], obj, inst, nodes, others)
        for name, t in times.items():
            med = {k: statistics.median(v) for k, v in t.items()}
            print(f"{path.stem:<14} {name:<8} {inst.n_views:>8} {len(nodes):>5} "
                  f"{med['build']:>9.1f} {med['gains']:>9.1f} {others.size:>7} "
                  f"{med['losses']:>9.1f} {med['rm+add']:>9.2f} {med['copy']:>8.2f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak:.0f} MiB")
    return 0


def _time_once(t: dict, obj, inst, nodes: list[int], others) -> None:
    """One round of the operations the table reports, each timed into ``t`` (ms)."""
    t0 = time.perf_counter()
    sc = _built(obj, inst, nodes)
    t1 = time.perf_counter()
    sc.gains(others)
    t2 = time.perf_counter()
    sc.losses(nodes)
    t3 = time.perf_counter()
    n = nodes[len(nodes) // 2]
    sc.remove(n)
    sc.add(n)
    t4 = time.perf_counter()
    sc.copy()
    t5 = time.perf_counter()
    for name, a, b in (("build", t0, t1), ("gains", t1, t2), ("losses", t2, t3),
                       ("rm+add", t3, t4), ("copy", t4, t5)):
        t.setdefault(name, []).append(1e3 * (b - a))


def _built(obj, inst, nodes):
    sc = obj.scorer(inst)
    sc.add_many(nodes)
    return sc


if __name__ == "__main__":
    raise SystemExit(main())
