"""Scorer speed on a real instance with a mid-mission state: a baseline revision vs the tree.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_scoring.py [--scenario scenarios/lacus_mortis.toml]
        [--baseline REV] [--reps 15]

The baseline is ``planner/scoring.py`` as of git revision ``REV`` (default: the last commit
before the scorer was vectorised), loaded as a separate module with its own caches; the
current one is the working tree's. Both run in the same process, interleaved rep by rep, so
machine noise hits them alike; the table gives median milliseconds and the ratio.

The state is what the repair sees mid-mission: the first half of a ``timewindow`` plan done
(its nodes visited, all their instance views accepted, ``t_s`` at the last visit). Each
"fresh state" rep uses a state with different accepted views (one fewer each time), as every
scheduler event brings a new state, so a per-state cache cannot help there; "same state"
repeats one state, as the repair's several scorers and ``score_route`` calls do.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_BASELINE = "da3fd1a^"



@dataclass(frozen=True)
class _ModuleObjective:
    """OPTWIND scored by one scoring module (the baseline's or the current one)."""

    mod: Any
    name: str = "optwind"

    def scorer(self, inst, state=None):
        return self.mod.RouteScorer(inst, state)

    def score(self, inst, nodes, state=None):
        return self.mod.score_route(inst, nodes, state)

def load_baseline(rev: str):
    """``planner/scoring.py`` at ``rev`` as a module named ``scoring_baseline``."""
    src = subprocess.run(["git", "show", f"{rev}:planner/scoring.py"], check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "scoring_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("scoring_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["scoring_baseline"] = module  # dataclasses look their module up here
    spec.loader.exec_module(module)
    return module


def states_and_route(inst, n_states: int):
    """Distinct mid-mission states (fewer accepted views each) and a 30-visit route."""
    from planner.solvers import get_solver
    from planner.state import MissionState

    tw = get_solver("timewindow").solve(inst, time_limit_s=10.0)
    greedy = get_solver("greedy").solve(inst, time_limit_s=10.0)
    half = tw.visits[: len(tw.visits) // 2]
    done = frozenset(v.node for v in half)
    idx = np.concatenate([np.arange(inst.node_view_ptr[v.node], inst.node_view_ptr[v.node + 1])
                          for v in half])
    states = []
    for i in range(n_states):
        j = idx[: idx.size - i]
        states.append(MissionState(t_s=half[-1].start_s, site=int(inst.node_site[half[-1].node]),
                                   views_patch=inst.view_patch[j].astype(np.int64),
                                   views_ratings_deg=inst.view_ratings_deg[j].copy(),
                                   visited_nodes=done))
    route = [v.node for v in tw.visits[len(tw.visits) // 2:]]
    route += [v.node for v in greedy.visits if v.node not in done and v.node not in route]
    return states, route[:30], idx.size


def median_ms(times: list[float]) -> float:
    return 1000.0 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/lacus_mortis.toml")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE, help="git revision to compare with")
    ap.add_argument("--reps", type=int, default=15)
    args = ap.parse_args(argv)

    from planner import scoring as cur
    from services.pipeline.prepare import prepare

    base = load_baseline(args.baseline)
    inst = prepare(args.scenario).instance
    states, route, n_state_views = states_and_route(inst, 2 * args.reps + 1)
    rng = np.random.default_rng(0)
    gain_nodes = [int(n) for n in rng.integers(0, inst.n_nodes, 1000)]
    print(f"{inst.name}: {inst.n_nodes} nodes, {inst.n_patches} patches, {inst.n_views} views; "
          f"state: {len(states[0].visited_nodes)} visited nodes, {n_state_views} accepted views; "
          f"route: {len(route)} visits; baseline {args.baseline}; {args.reps} reps, median ms")

    # correctness first: both must score alike
    for st in (None, states[0]):
        a, b = base.score_route(inst, route, st), cur.score_route(inst, route, st)
        assert a.total == b.total and a.max_value == b.max_value, "baseline and current disagree"
        assert base.scorer_for(inst, route, st).total == cur.scorer_for(inst, route, st).total

    rows: dict[str, dict[str, list[float]]] = {}

    def timed(name: str, label: str, fn) -> None:
        t0 = time.perf_counter()
        fn()
        rows.setdefault(name, {}).setdefault(label, []).append(time.perf_counter() - t0)

    for label, mod in (("baseline", base), ("current", cur)):  # once per instance
        # the pair table until the scorer stopped listing pairs, its view index since
        build = getattr(mod, "_view_index", mod._pair_table)
        for name in ("_PAIR_CACHE", "_INDEX_CACHE", "_NODE_PARTNER_CACHE"):
            getattr(mod, name, {}).pop(inst, None)
        timed("scorer's instance index build (once)", label, lambda b=build: b(inst))
    for r in range(args.reps):
        fresh = states[1 + r]
        for label, mod in (("baseline", base), ("current", cur)):
            timed("RouteScorer() no state", label, lambda m=mod: m.RouteScorer(inst))
            timed("RouteScorer(state) fresh state", label,
                  lambda m=mod, s=fresh: m.RouteScorer(inst, s))
            timed("achievable_per_patch fresh state", label,
                  lambda m=mod, s=states[1 + args.reps + r]: m.achievable_per_patch(inst, s))
            timed("RouteScorer(state) same state", label,
                  lambda m=mod: m.RouteScorer(inst, states[0]))
            sc = mod.RouteScorer(inst, states[0])
            for n in route[:15]:
                sc.add(n)
            timed("1000 x gain(node)", label,
                  lambda s=sc: [s.gain(n) for n in gain_nodes])
            timed("gains(1000 nodes)", label, lambda s=sc: s.gains(gain_nodes))

            def add_remove(s=sc):
                for n in route[15:]:
                    s.add(n)
                for n in route[15:]:
                    s.remove(n)
            timed("15 add + 15 remove", label, add_remove)
            timed("score_route 30 visits, no state", label,
                  lambda m=mod: m.score_route(inst, route))
            timed("score_route 30 visits, fresh state", label,
                  lambda m=mod, s=fresh: m.score_route(inst, route, s))
            timed("score_route 30 visits, same state", label,
                  lambda m=mod: m.score_route(inst, route, states[0]))

    # the onboard repair (its default 0.1 s insertion budget) with either scorer plugged in
    from planner import replan
    from planner.plan import Plan
    from planner.solvers import get_solver

    tw = get_solver("timewindow").solve(inst, time_limit_s=10.0)
    rest = Plan(visits=tw.visits[len(tw.visits) // 2:])
    values: dict[str, list[float]] = {}
    for r in range(args.reps):
        for label, mod in (("baseline", base), ("current", cur)):
            out: list = []
            timed("repair (default budget), fresh state", label,
                  lambda s=states[1 + r], o=out, m=mod: o.append(
                      replan.repair(inst, rest, s, objective=_ModuleObjective(m))))
            values.setdefault(label, []).append(out[0].info["score"]["total"])

    width = max(len(k) for k in rows)
    print(f"{'':{width}}  {'baseline':>9}  {'current':>9}  {'speed-up':>8}")
    for name, by in rows.items():
        b, c = median_ms(by["baseline"]), median_ms(by["current"])
        print(f"{name:{width}}  {b:9.2f}  {c:9.2f}  {b / c if c > 0 else float('inf'):7.1f}x")
    for label, v in values.items():  # a slower scorer may run out of budget and insert less
        print(f"repaired plan value, {label}: median {statistics.median(v):.1f} "
              f"(min {min(v):.1f}, max {max(v):.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
