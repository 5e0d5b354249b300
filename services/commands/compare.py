"""`skylight compare`: every solver on the same instance, re-scored and checked, in one table."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from services.commands import inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "compare", help="run several solvers on one or more scenarios and compare their plans "
                        "(a team scenario: 1, 2, ... rovers side by side)",
        description="Prepares each scenario, runs each solver with the same time limit, "
                    "re-scores every plan with planner.scoring and verifies it with the plan "
                    "checker, and prints value, model value, distance, images, time and the gap "
                    "to the exact solver where it ran; several scenarios share one table.")
    p.add_argument("scenario", type=Path, nargs="+", help="scenario TOML file(s)")
    p.add_argument("--solvers", nargs="+", default=None, metavar="NAME",
                   help="solvers to run (default: all of planner.solvers.SOLVER_NAMES; for team "
                        "scenarios greedy and routing, of planner.team.TEAM_SOLVER_NAMES)")
    p.add_argument("--time-limit", type=inputs.duration_s, default=10.0, help="per solver, s (default 10)")
    p.add_argument("--seed", type=inputs.seed, default=0)
    p.add_argument("--params", type=Path, metavar="FILE.toml", default=None,
                   help="solver parameters: tables [greedy], [timewindow], [routing], [exact] "
                        "(see planner/solvers/params.py)")
    p.add_argument("--json", action="store_true", help="print the rows as one JSON object")
    p.add_argument("--cache-dir", type=inputs.out_dir, default=None,
                   help="cache folder (default .skylight-cache in the working directory)")
    p.set_defaults(func=run)


def compare(instance, solvers: list[str], *, time_limit_s: float, seed: int,
            say=lambda _m: None, params=None) -> list[dict]:
    """One row per solver. A solver that refuses the instance (e.g. exact: too large) gets a row
    with ``error``; a plan failing the checker is reported as ``check`` problems, never scored."""
    from planner.feasibility import check_plan
    from planner.scoring import score_plan
    from planner.solvers import get_solver

    rows: list[dict[str, Any]] = []
    for name in solvers:
        say(f"{name} ...")
        solver = get_solver(name, params)
        t0 = time.perf_counter()
        try:
            plan = solver.solve(instance, time_limit_s=time_limit_s, seed=seed)
        except ValueError as exc:
            rows.append({"solver": name, "error": str(exc)})
            continue
        wall = time.perf_counter() - t0
        problems = check_plan(instance, plan)
        row: dict[str, Any] = {"solver": name, "time_s": round(wall, 3), "check": problems or "ok"}
        if not problems:
            # the one judge, whatever the solver claims
            row.update(plan_figures([instance], [plan], score_plan(instance, plan)))
            for key in ("optimal", "upper_bound"):
                if key in plan.info:
                    row[key] = plan.info[key]
        rows.append(row)
    exact = next((r for r in rows if r["solver"] == "exact" and "value" in r), None)
    for r in rows:
        if exact is not None and "value" in r and exact["value"] > 0:
            r["gap_to_exact_pct"] = 100.0 * (exact["value"] - r["value"]) / exact["value"]
    return rows


def plan_figures(instances: Sequence[Any], plans: Sequence[Any], score: Any) -> dict[str, Any]:
    """A row's figures of checked plans: one rover's plan (a team of one) or a team's
    (``services.commands.compare_team``), ``plans[r]`` over ``instances[r]``, all of them scored
    together as ``score`` (a ``planner.scoring.Score``): value, model value, the distance
    driven and the visits and images of every route, and the patches by state."""
    from planner.feasibility import route_distance_m

    pairs = list(zip(instances, plans, strict=True))
    return {"value": score.total, "model_value_pct": score.model_value_pct,
            "distance_m": sum(route_distance_m(inst, plan.nodes) for inst, plan in pairs),
            "visits": sum(len(plan.visits) for plan in plans),
            "images": int(sum(inst.images_of(v.node).stop - inst.images_of(v.node).start
                              for inst, plan in pairs for v in plan.visits)),
            "patches_0": score.n_zero, "patches_half": score.n_single,
            "patches_1": score.n_pair}


_COLUMNS = (f"{'value':>8}{'model %':>9}{'dist m':>9}{'visits':>7}{'images':>7}"
            f"{'time s':>8}{'gap %':>8}  check")


def _row(lead: str, r: dict, error: str) -> str:
    """One solver's line after its ``lead`` (solver, and scenario in the combined table)."""
    if "error" in r:
        return f"{lead}  not run: {error}"
    if r["check"] != "ok":
        return f"{lead}  INVALID PLAN: {'; '.join(r['check'])}"
    gap = f"{r['gap_to_exact_pct']:.1f}" if "gap_to_exact_pct" in r else "-"
    return (f"{lead}{r['value']:>8.2f}{r['model_value_pct']:>9.1f}{r['distance_m']:>9.1f}"
            f"{r['visits']:>7}{r['images']:>7}{r['time_s']:>8.2f}{gap:>8}  ok{_exact_note(r)}")


def format_rows(name: str, max_value: float, rows: list[dict]) -> str:
    out = [f"compare {name}  (achievable maximum {max_value:g})", f"{'solver':<11}{_COLUMNS}"]
    out += [_row(f"{r['solver']:<11}", r, r.get("error", "")) for r in rows]
    return "\n".join(out)


def format_table(results: list[tuple[str, float, list[dict]]]) -> str:
    """One table for several scenarios: (name, achievable maximum, rows) each."""
    width = max(len("scenario"), *(len(name) for name, _, _ in results)) + 2
    out = [f"{'scenario':<{width}}{'max':>7} {'solver':<11}{_COLUMNS}"]
    for name, max_value, rows in results:
        out += [_row(f"{name:<{width}}{max_value:>7g} {r['solver']:<11}", r,
                     r.get("error", "").split(";")[0]) for r in rows]
    return "\n".join(out)


def _exact_note(r: dict) -> str:
    if r["solver"] != "exact" or "optimal" not in r:
        return ""
    return " (optimal)" if r["optimal"] else f" (bound {r.get('upper_bound', '?')})"


def _jsonable(x: Any) -> Any:
    """numpy scalars in solver extras (bounds, flags) as plain numbers."""
    return x.item() if hasattr(x, "item") else str(x)


def run(args: argparse.Namespace) -> int:
    from planner.solvers import SOLVER_NAMES, get_solver
    from services.commands.plan import load_params
    from services.commands.prepare import progress_printer
    from services.pipeline.errors import UserError
    from services.pipeline.prepare import prepare

    params = load_params(args.params)
    say = (lambda _m: None) if args.json else (lambda m: print(m, file=sys.stderr, flush=True))
    from services.commands.plan import _is_team

    teams = [p for p in args.scenario if _is_team(p)]
    if teams:  # team scenarios: 1, 2, ... rovers side by side, one table each
        if len(teams) != len(args.scenario):
            raise UserError("compare: give team scenarios ([[rovers]]) and one-rover "
                            "scenarios in separate runs")
        return _run_teams(args, teams, params, say)
    names = args.solvers or list(SOLVER_NAMES)
    for n in names:
        try:
            get_solver(n)
        except ValueError as exc:
            raise UserError(f"--solvers: {exc}") from None
    results, docs = [], []
    for path in args.scenario:
        prep = prepare(path, cache_dir=args.cache_dir, on_stage=progress_printer(quiet=True))
        say(f"{prep.instance.name}:")
        rows = compare(prep.instance, names, time_limit_s=args.time_limit, seed=args.seed,
                       say=say, params=params)
        results.append((prep.instance.name, prep.instance.max_value, rows))
        docs.append({"scenario": prep.instance.name, "instance_hash": prep.instance.input_hash,
                     "max_value": prep.instance.max_value, "time_limit_s": args.time_limit,
                     "rows": rows})
    if args.json:  # one scenario: its object; several: {"scenarios": [...]}
        doc = docs[0] if len(docs) == 1 else {"time_limit_s": args.time_limit, "scenarios": docs}
        print(json.dumps(doc, default=_jsonable))
    elif len(results) == 1:
        print(format_rows(*results[0]))
    else:
        print(format_table(results))
    return 1 if any(r.get("check", "ok") != "ok" for _, _, rows in results for r in rows) else 0


def _run_teams(args: argparse.Namespace, paths: list[Path], params, say) -> int:
    """``compare`` for team scenarios (``services.commands.compare_team``)."""
    from planner.team import get_team_solver
    from services.commands.compare_team import (
        DEFAULT_TEAM_SOLVERS,
        compare_team,
        format_team_rows,
    )
    from services.commands.prepare import progress_printer
    from services.pipeline.errors import UserError
    from services.pipeline.team import prepare_team

    names = args.solvers or list(DEFAULT_TEAM_SOLVERS)
    for n in names:
        try:
            get_team_solver(n)
        except ValueError as exc:
            raise UserError(f"--solvers: {exc}") from None
    docs, tables, bad = [], [], False
    for path in paths:
        team = prepare_team(path, cache_dir=args.cache_dir,
                            on_stage=progress_printer(quiet=True)).team
        say(f"{team.instance.name}:")
        rows = compare_team(team, names, time_limit_s=args.time_limit, seed=args.seed,
                            say=say, params=params)
        bad |= any(r.get("check", "ok") != "ok" for r in rows)
        docs.append({"scenario": team.instance.name, "team_hash": team.instance.input_hash,
                     "rovers": list(team.rover_ids), "keep_out_m": team.keep_out_m,
                     "max_value": team.instance.max_value, "time_limit_s": args.time_limit,
                     "rows": rows})
        tables.append(format_team_rows(team.instance.name, team.instance.max_value,
                                       team.keep_out_m, rows))
    if args.json:
        print(json.dumps(docs[0] if len(docs) == 1 else {"scenarios": docs},
                         default=_jsonable))
    else:
        print("\n\n".join(tables))
    return 1 if bad else 0
