"""Light at the image's own time: each lighting rule's cost in value and nodes, and the judge.

Usage (from the repository root)::

    .venv/bin/python benchmarks/image_time.py [--solver routing] [--time-limit 5]
        [--rules centre,whole,clipped] [--out out/image_time.json] [scenario.toml ...]

For every scenario (default: ``scenarios/*.toml`` and ``scenarios/variants/*.toml``) and
every rule, the instance is prepared with that rule (``[sun] lighting_rule``), one plan is
made by the solver, and the plan is judged by ``planner.image_time.judge_plan``: every
credited view re-lit with the sun at its image's scheduled time. The table gives the instance
(nodes, views, achievable value), the plan's value as the scorer counts it, the value it
earns at image time (invalid views dropped, image-time incidence ratings), and the share of
credited views valid at image time (all, and in the worst division). All rows come from one
run, so rules compare side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.image_time import RULES, judge_plan  # noqa: E402
from planner.solvers import get_solver, solve_checked  # noqa: E402
from schemas.scenario import load_scenario  # noqa: E402
from services.pipeline.prepare import light_scene, prepare  # noqa: E402


def _variants(rules: list[str]) -> list[tuple[str, dict]]:
    out = []
    for r in rules:
        name, _, share = r.partition("@")
        if name not in RULES:
            raise SystemExit(f"unknown rule {name!r}; expected one of {RULES} (clipped@0.9 "
                             "sets lighting_keep_share)")
        update = {"lighting_rule": name}
        if share:
            update["lighting_keep_share"] = float(share)
        out.append((r, update))
    return out


def run(path: Path, label: str, update: dict, solver: str, time_limit_s: float,
        cache_dir: Path) -> dict:
    s = load_scenario(path)
    s = s.model_copy(update={"sun": s.sun.model_copy(update=update)})
    t0 = time.perf_counter()
    prep = prepare(path, cache_dir=cache_dir, scenario=s)
    prep_s = time.perf_counter() - t0
    inst = prep.instance
    plan, score = solve_checked(get_solver(solver), inst, time_limit_s=time_limit_s, seed=0)
    t0 = time.perf_counter()
    j = judge_plan(inst, plan, light_scene(prep))
    judge_s = time.perf_counter() - t0
    summ = j.summary()
    worst = min((d["valid_pct"] for d in summ["by_division"].values()), default=100.0)
    return {"scenario": inst.name, "rule": label, "nodes": inst.n_nodes, "views": inst.n_views,
            "max_value": inst.max_value, "visits": len(plan.visits),
            "value_planned": summ["value_planned"],
            "value_at_image_time": summ["value_at_image_time"],
            "model_value_pct": round(score.model_value_pct, 2),
            "credited_views": summ["credited_views"], "valid_pct": summ["valid_pct"],
            "worst_division_valid_pct": worst, "reasons": summ["reasons"],
            "incidence_error_deg": summ["incidence_error_deg"],
            "samples_per_division": inst.meta.get("samples_per_division", 0),
            "prepare_s": round(prep_s, 2), "judge_s": round(judge_s, 3)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", type=Path)
    ap.add_argument("--solver", default="routing")
    ap.add_argument("--time-limit", type=float, default=5.0)
    ap.add_argument("--rules", default="centre,whole,clipped")
    ap.add_argument("--cache-dir", type=Path, default=ROOT / ".skylight-cache")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    paths = a.scenarios or sorted((ROOT / "scenarios").glob("*.toml")) + sorted(
        (ROOT / "scenarios" / "variants").glob("*.toml"))
    rows = []
    head = (f"{'scenario':<16} {'rule':<12} {'nodes':>6} {'views':>7} {'max':>7} {'value':>7} "
            f"{'at img t':>8} {'valid %':>8} {'worst div %':>11}")
    print(head)
    for path in paths:
        for label, update in _variants(a.rules.split(",")):
            r = run(path, label, update, a.solver, a.time_limit, a.cache_dir)
            rows.append(r)
            print(f"{r['scenario']:<16} {label:<12} {r['nodes']:>6} {r['views']:>7} "
                  f"{r['max_value']:>7.1f} {r['value_planned']:>7.1f} "
                  f"{r['value_at_image_time']:>8.1f} {r['valid_pct']:>8.2f} "
                  f"{r['worst_division_valid_pct']:>11.2f}", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"solver": a.solver, "time_limit_s": a.time_limit,
                                     "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
