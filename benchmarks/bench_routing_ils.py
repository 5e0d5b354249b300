"""Counted ILS runs of the routing solver from its greedy route, one line per seed.

Usage (from the repository root; ``PYTHONPATH`` picks the code, so two checkouts can be run
side by side on the same seeds)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_routing_ils.py \
        --scenario scenarios/scale/r3_7m.toml --iterations 400 --seeds 0,1,2 \
        --params '{"dist_weight": 2.0}'

This is the 60 s plan's trajectory on scale r3_7m: there the OR-Tools round is worse than
the greedy route and is dropped, so the ILS starts from the greedy route, and on a free core
400 iterations take about the ILS's share of 60 s (400 counted iterations of main's code
gave the three 60 s plans' values exactly). Counted runs are deterministic, so variants can
be compared without the machine's load in the figures. Each line is JSON: the seed, the
value, the wall time, the iterations and each new best as ``[seconds, iteration, value]``.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--iterations", type=int, default=400)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--params", default="{}", help="RoutingParams fields as a JSON object")
    args = ap.parse_args(argv)

    from dataclasses import replace

    import numpy as np

    from planner.feasibility import residual_of
    from planner.solvers.routing.ils import ils, local_search, make_route
    from planner.solvers.routing.params import RoutingParams
    from planner.solvers.routing.values import Valuer
    from services.pipeline.prepare import prepare

    inst = prepare(args.scenario, cache_dir=args.cache_dir).instance
    res = residual_of(inst, None)
    valuer = Valuer(res, None)
    params = RoutingParams(ils_iterations=args.iterations, **json.loads(args.params))
    for seed in [int(s) for s in args.seeds.split(",") if s.strip()]:
        t0 = time.monotonic()
        empty = make_route(res, valuer, [])
        assert empty is not None
        # as RoutingSolver starts: priced by time alone
        start = local_search(res, empty, None, 0.0, float("inf"), replace(params, dist_weight=0.0))
        hist: list[tuple[float, int, float]] = []

        def seen(value: float, it: int, t0: float = t0, hist: list = hist) -> None:
            hist.append((round(time.monotonic() - t0, 1), it, value))

        best, iters = ils(res, valuer, start, params, np.random.default_rng(seed), float("inf"),
                          seen)
        print(json.dumps({"seed": seed, "start": start.value, "value": best.value,
                          "wall_s": round(time.monotonic() - t0, 1), "iterations": iters,
                          "bests": hist}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
