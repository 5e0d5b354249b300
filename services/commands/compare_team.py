"""`skylight compare` on a team scenario: the first 1, 2, ... rovers of the team side by side.

Rows: each rover alone, then the teams of the scenario's first 2, 3, ... rovers (each rover
under its own ``[[rovers]]`` limits throughout), planned by one team solver, the plans checked
by the team checker and re-scored by ``planner.scoring``. ``x one`` is the value over what the
same solver reaches with the first rover alone (the scenario's one-rover case), ``x best``
over the best of the rovers alone (a fairer baseline when the first rover starts badly).
"""

from __future__ import annotations

import time
from typing import Any

DEFAULT_TEAM_SOLVERS = ("greedy", "routing")


def compare_team(team, solvers: list[str], *, time_limit_s: float, seed: int,
                 say=lambda _m: None, params=None) -> list[dict]:
    """One row per (number of rovers, solver); a refused solve gets ``error``, plans the team
    checker refuses get ``check`` problems and no value."""
    from planner.team import check_team, get_team_solver, score_team
    from services.commands.compare import plan_figures

    rows: list[dict[str, Any]] = []
    subsets = [[r] for r in range(team.n_rovers)] + [list(range(k))
                                                    for k in range(2, team.n_rovers + 1)]
    for members in subsets:
        sub = team.subteam(members)
        k = len(members)
        for name in solvers:
            say(f"{', '.join(sub.rover_ids)}: {name} ...")
            solver = get_team_solver(name, params)
            t0 = time.perf_counter()
            try:
                plans = solver.solve(sub, time_limit_s=time_limit_s, seed=seed)
            except ValueError as exc:
                rows.append({"rovers": k, "rover_ids": list(sub.rover_ids), "solver": name,
                             "error": str(exc)})
                continue
            wall = time.perf_counter() - t0
            problems = check_team(sub, plans)
            row: dict[str, Any] = {"rovers": k, "rover_ids": list(sub.rover_ids),
                                   "solver": name, "time_s": round(wall, 3),
                                   "check": problems or "ok"}
            if not problems:
                row.update(plan_figures(sub.rovers, plans, score_team(sub, plans)))
                if "optimal" in plans[0].info:
                    row["optimal"] = plans[0].info["optimal"]
            rows.append(row)
    first = team.rover_ids[0]
    one = {r["solver"]: r["value"] for r in rows
           if r.get("rover_ids") == [first] and "value" in r}
    best: dict[str, float] = {}
    for r in rows:
        if r["rovers"] == 1 and "value" in r:
            best[r["solver"]] = max(best.get(r["solver"], 0.0), r["value"])
    for r in rows:
        if "value" in r and one.get(r["solver"], 0) > 0:
            r["times_one_rover"] = r["value"] / one[r["solver"]]
        if "value" in r and best.get(r["solver"], 0) > 0:
            r["times_best_one_rover"] = r["value"] / best[r["solver"]]
    return rows


def format_team_rows(name: str, max_value: float, keep_out_m: float | None,
                     rows: list[dict]) -> str:
    keep = "none" if keep_out_m is None else f"{keep_out_m:g} m"
    out = [f"compare {name}: each rover alone, then the first 2..{max(r['rovers'] for r in rows)}"
           f" together, each under its own limits  (achievable maximum {max_value:g}, "
           f"keep-out {keep})",
           f"{'rovers':<14} {'solver':<11}{'value':>8}{'model %':>9}{'x one':>7}{'x best':>7}"
           f"{'dist m':>9}{'visits':>7}{'images':>7}{'time s':>8}  check"]
    for r in rows:
        lead = f"{','.join(r.get('rover_ids', [str(r['rovers'])])):<14} {r['solver']:<11}"
        if "error" in r:
            out.append(f"{lead}  not run: {r['error']}")
        elif r["check"] != "ok":
            out.append(f"{lead}  INVALID PLANS: {'; '.join(r['check'])}")
        else:
            times = f"{r['times_one_rover']:.2f}" if "times_one_rover" in r else "-"
            t_best = f"{r['times_best_one_rover']:.2f}" if "times_best_one_rover" in r else "-"
            note = (" (optimal)" if r.get("optimal") else "") if "optimal" in r else ""
            out.append(f"{lead}{r['value']:>8.2f}{r['model_value_pct']:>9.1f}{times:>7}{t_best:>7}"
                       f"{r['distance_m']:>9.1f}{r['visits']:>7}{r['images']:>7}"
                       f"{r['time_s']:>8.2f}  ok{note}")
    return "\n".join(out)
