"""The onboard scheduler on a real-sized pit: first plan, repair and re-optimisation latency,
journal row size and wire sizes (issue 14, part 5).

Usage (from the repository root)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_onboard_scale.py \
        [--scenario scenarios/scale/r2_10m.toml] [--reoptimise-limit 10] [--max-states 40]

Builds ``services.onboard.scheduler_state.SchedulerCore`` on the scenario's instance with a
temporary journal, as the scheduler service does, and publishes the first plan: its latency
(``replan("start")`` with the scheduler's first-plan budget), the bytes of the wire plan and
of the ``Coverage`` message against the 1 MB payload limit (``schemas.messages
.MAX_PAYLOAD_BYTES``), and the growth of the SQLite journal for that plan row. It then flies
the plan (``planner.synthetic.flown_states``: half of every visit's views accepted, random
delays) and repairs it in every situation (median and p95, the scheduler's default 0.1 s
budget), and re-optimises one mid-mission situation with ``--reoptimise-limit``. Peak RSS of
the whole run is printed last.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "scale" / "r2_10m.toml"))
    ap.add_argument("--reoptimise-limit", type=float, default=10.0)
    ap.add_argument("--max-states", type=int, default=40, help="repairs to time at most")
    ap.add_argument("--plan-limit", type=float, default=30.0,
                    help="time limit of the re-optimised first plan that is flown, s")
    ap.add_argument("--save-situations", type=Path, default=None,
                    help="pickle (plan, flown states) here, for bench_repair_sbs.py time")
    ap.add_argument("--objective", choices=("optwind", "model"), default="optwind",
                    help="what the scheduler's plans, repairs and re-optimisation maximise")
    ap.add_argument("--cache-dir", type=Path, default=None, help="prepare's cache")
    a = ap.parse_args(argv)

    from planner.plan import Plan
    from planner.replan import reoptimise, repair
    from planner.state import initial_state
    from planner.synthetic import flown_states
    from schemas import messages as m
    from services.onboard.journal import Journal, PlanRow, state_to_json
    from services.onboard.scheduler_state import CoreSettings, SchedulerCore
    from services.pipeline.objectives import objective as objective_of
    from services.pipeline.plan_io import plan_to_wire
    from services.pipeline.prepare import prepare

    inst = prepare(Path(a.scenario), cache_dir=a.cache_dir).instance
    goal = objective_of(a.objective)
    print(f"{inst.name}: {inst.n_nodes:,} nodes, {inst.n_views:,} views, "
          f"{inst.n_patches:,} patches, {inst.n_images:,} images")
    start = initial_state(inst.start_site, inst.n_ratings)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "journal.sqlite"
        journal = Journal(path, scenario=inst.name, instance_hash=inst.input_hash or "h")
        core = SchedulerCore(inst, journal, CoreSettings(objective=goal), lambda: 0.0)
        t0 = time.perf_counter()
        goal.warm(inst)  # as the scheduler service does while loading
        print(f"objective {goal.name}: tables built in {time.perf_counter() - t0:.2f} s")
        core.recover()
        t0 = time.perf_counter()
        pub = core.replan("start", budget_s=1.0)  # what the service does first
        first_s = time.perf_counter() - t0
        assert pub is not None
        print(f"scheduler's first plan (repair from nothing, 1 s budget): "
              f"{len(pub.plan.visits)} visits in {first_s:.2f} s")
        t0 = time.perf_counter()  # the plan it then re-optimises towards, and flies
        plan = reoptimise(inst, start, Plan(visits=()), time_limit_s=a.plan_limit,
                          objective=goal)
        print(f"reoptimised first plan ({a.plan_limit:g} s limit): {len(plan.visits)} visits "
              f"in {time.perf_counter() - t0:.1f} s")
        coverage = m.encode(m.Coverage(sender="scheduler-r1", seq=1, **core.coverage_fields()))
        wire = plan_to_wire(inst, plan, version=2, sender="scheduler-r1", seq=2,
                            state=start).model_dump_json().encode()
        size0 = path.stat().st_size
        journal.record_plan(PlanRow(
            version=2, t_s=0.0, method="reoptimise", reason="start", latency_s=0.0,
            visits=[[v.node, v.arrive_s, v.start_s, v.depart_s] for v in plan.visits],
            wire=wire, coverage=coverage, state=state_to_json(start)))
        journal.close()
        row_bytes = path.stat().st_size - size0
    limit = m.MAX_PAYLOAD_BYTES
    print(f"wire plan {len(wire):,} B ({100 * len(wire) / limit:.1f} % of the "
          f"{limit:,} B limit; zlib {len(zlib.compress(wire, 1)):,} B), "
          f"{len(wire) / max(len(plan.visits), 1):,.0f} B per visit")
    print(f"coverage {len(coverage):,} B ({100 * len(coverage) / limit:.1f} % of the limit), "
          f"{len(coverage) / inst.n_patches:.0f} B per patch")
    print(f"journal growth for the plan row: {row_bytes:,} B (SQLite pages; wire and "
          "coverage zlib-compressed)")

    states = flown_states(inst, plan, start)[: a.max_states]
    if a.save_situations is not None:
        import pickle

        a.save_situations.write_bytes(pickle.dumps((plan, states)))
    lat = []
    for s in states:
        t0 = time.perf_counter()
        repair(inst, plan, s, objective=goal)
        lat.append(time.perf_counter() - t0)
    if lat:
        print(f"repair: {len(lat)} situations, median {statistics.median(lat) * 1e3:.1f} ms, "
              f"p95 {np.percentile(lat, 95) * 1e3:.1f} ms, max {max(lat) * 1e3:.1f} ms")
        mid = states[len(states) // 2]
        fixed = repair(inst, plan, mid, objective=goal)
        t0 = time.perf_counter()
        got = reoptimise(inst, mid, fixed, time_limit_s=a.reoptimise_limit, objective=goal)
        print(f"reoptimise ({a.reoptimise_limit:g} s limit): {time.perf_counter() - t0:.2f} s, "
              f"{len(got.visits)} visits")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
