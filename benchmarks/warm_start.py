"""What the re-planner's warm start buys: reoptimise warm against cold, same time limit.

Usage (from the repository root)::

    .venv/bin/python benchmarks/warm_start.py [--scenario scenarios/lacus_mortis.toml]
        [--limits 0.5 1 2] [--states 6]

The situations are those of ``benchmarks/profile_replan.py`` (``planner.synthetic.
flown_states``: a 10 s plan flown visit by visit, half of every visit's views accepted, a
random delay after each). In every ``--states``-th situation, spread over the mission, the
plan is re-optimised by ``planner.replan.reoptimise`` twice at each time limit: warm (the
repaired current plan is the routing solver's starting route and its first OR-Tools warm
start) and cold (``warm=False``: the solver starts from nothing; the repaired plan is still
the floor). It prints, per limit, the mean value of the solver's own plan and of the returned
plan, warm and cold, interleaved in one process so that machine load affects both alike.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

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
    ap.add_argument("--limits", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    ap.add_argument("--states", type=int, default=6, help="situations re-optimised")
    ap.add_argument("--cache-dir", default=None)
    a = ap.parse_args(argv)

    inst = prepare(Path(a.scenario), cache_dir=a.cache_dir).instance
    start = initial_state(inst.start_site, inst.n_ratings)
    plan = reoptimise(inst, start, repair(inst, Plan(visits=()), start,
                                          params=RepairParams(time_budget_s=5.0)),
                      time_limit_s=10.0)
    states = flown_states(inst, plan, start)
    picks = [states[i * len(states) // (a.states + 1)] for i in range(1, a.states + 1)]
    print(f"{inst.name}: {len(picks)} situations of {len(states)}, max value {inst.max_value:g}")
    print(f"{'limit s':>8}{'solver warm':>13}{'solver cold':>13}{'plan warm':>11}"
          f"{'plan cold':>11}{'warm better':>13}")
    for limit in a.limits:
        got: dict[str, list[float]] = {k: [] for k in ("sw", "sc", "pw", "pc")}
        better = 0
        for s in picks:
            for warm in (True, False):
                out = reoptimise(inst, s, plan, time_limit_s=limit, warm=warm)
                solver_value = out.info["candidates"].get("routing", float("nan"))
                got["sw" if warm else "sc"].append(solver_value)
                got["pw" if warm else "pc"].append(out.info["score"]["total"])
            better += got["sw"][-1] > got["sc"][-1] + 1e-9
        print(f"{limit:>8g}" + "".join(f"{statistics.mean(got[k]):>{w}.2f}" for k, w in
                                       (("sw", 13), ("sc", 13), ("pw", 11), ("pc", 11)))
              + f"{better:>9}/{len(picks)}")


if __name__ == "__main__":
    main()
