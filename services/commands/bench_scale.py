"""`skylight bench scale`: the cost of planning against the size of the work, rung by rung.

Runs the scale ladder (``scenarios/scale/*.toml``: one pit at growing density) or the given
scenarios: for each, ``prepare`` (uncached) and then each solver (default greedy, timewindow
and routing) and prints, per stage and per solver, wall time, peak resident memory, the plan's
value, the achievable maximum and the upper bound (``planner.bound``) with the gap the plan
leaves to it. Each stage runs in its own child process, so its peak RSS is its own
(``ru_maxrss``), under an address-space limit (``--max-memory``): a stage that would not fit
is refused by the size estimate (``planner.footprint``) before it starts, or stopped by a
MemoryError, and reported as such; the machine is never driven into the kernel's OOM killer.
``--png`` draws wall time and peak memory against qualifying views (log-log).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from scenarios import builtin
from services.pipeline.errors import UserError

LADDER = builtin("scale")
SOLVERS = ("greedy", "timewindow", "routing")


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scale", help="prepare and plan the scale ladder: time and memory per size")
    p.add_argument("scenarios", nargs="*", type=Path,
                   help=f"scenario TOMLs (default every rung in {LADDER.name}/, smallest first)")
    p.add_argument("--rungs", type=int, default=None, metavar="N",
                   help="only the N smallest rungs of the ladder")
    p.add_argument("--solvers", nargs="+", default=list(SOLVERS), metavar="SOLVER",
                   help=f"solvers to run on each rung (default {' '.join(SOLVERS)})")
    p.add_argument("--time-limit", type=float, default=60.0, metavar="S",
                   help="solver time limit per rung, s (default 60)")
    p.add_argument("--bound-time-limit", type=float, default=10.0, metavar="S",
                   help="time for the upper bound per rung, s (default 10; 0 = none)")
    p.add_argument("--max-memory", default=None, metavar="SIZE",
                   help="address-space limit of each stage (default half the machine)")
    p.add_argument("--png", type=Path, default=None, metavar="FILE",
                   help="write a plot of wall time and peak memory against views")
    p.add_argument("--out", type=Path, default=None, metavar="FILE", help="write the JSON here")
    p.add_argument("--json", action="store_true", help="print one JSON document instead")
    p.add_argument("--worker", nargs=3, metavar=("STAGE", "SCENARIO", "CACHE"),
                   help=argparse.SUPPRESS)  # internal: one stage in a child process
    p.set_defaults(func=run)


# ----- one stage, in a child process ---------------------------------------------------

def _peak_rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _worker(stage: str, scenario: Path, cache: Path, time_limit_s: float,
            bound_time_limit_s: float, limit_bytes: int) -> dict[str, Any]:
    """Run one stage and return its figures (the child prints them as JSON)."""
    from services.pipeline.prepare import prepare

    if stage == "prepare":
        t0 = time.perf_counter()
        inst = prepare(scenario, cache_dir=cache, use_cache=False).instance
        return {"wall_s": time.perf_counter() - t0, "nodes": inst.n_nodes,
                "views": inst.n_views, "patches": inst.n_patches, "sites": inst.n_sites,
                "divisions": inst.n_divisions, "max_value": inst.max_value}
    inst = prepare(scenario, cache_dir=cache).instance
    if stage == "bound":
        from planner.bound import upper_bound

        t0 = time.perf_counter()
        b = upper_bound(inst, time_limit_s=bound_time_limit_s)
        return {"wall_s": time.perf_counter() - t0, "bound": b.value, "method": b.method,
                "max_value": inst.max_value}
    from planner.footprint import MemoryBudgetError, Sizes, check_fits, estimate
    from planner.solvers import get_solver, solve_checked

    try:
        fp = estimate(Sizes.of(inst), stage)
    except ValueError:  # a solver the estimate does not model
        fp = None
    if fp is not None:
        try:
            check_fits(fp, limit_bytes, knob="bench scale --max-memory")
        except MemoryBudgetError as exc:  # refused before anything is allocated
            return {"refused": str(exc), "estimate_bytes": fp.total_bytes, "wall_s": 0.0}
    t0 = time.perf_counter()
    plan, score = solve_checked(get_solver(stage), inst, time_limit_s=time_limit_s)
    info = {k: v for k, v in plan.info.items() if isinstance(v, (int, float, str, bool))}
    return {"wall_s": time.perf_counter() - t0, "value": score.total,
            "max_value": score.max_value, "visits": len(plan.visits), "info": info,
            "estimate_bytes": fp.total_bytes if fp else None}


def _run_stage(stage: str, scenario: Path, cache: Path, args: argparse.Namespace,
               limit_bytes: int) -> dict[str, Any]:
    """One stage in a child process under an address-space limit; its JSON, or the error."""
    cmd = [sys.executable, "-m", "services.commands.cli", "bench", "scale", "--worker", stage,
           str(scenario), str(cache), "--time-limit", str(args.time_limit),
           "--bound-time-limit", str(args.bound_time_limit), "--max-memory", str(limit_bytes)]

    # the child caps its own address space (run's --worker branch): a preexec_fn would run
    # Python in a forked copy of this process, which aborts when gRPC (Ray's client) is loaded
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = proc.stdout.strip().splitlines()
    if proc.returncode == 0 and lines:
        return json.loads(lines[-1])
    err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return {"error": err, "returncode": proc.returncode, "wall_s": wall}


# ----- the ladder ----------------------------------------------------------------------

def _scenarios(args: argparse.Namespace) -> list[Path]:
    paths = list(args.scenarios) or sorted(LADDER.glob("*.toml"))
    if args.rungs is not None:
        if args.rungs < 1:
            raise UserError(f"--rungs must be >= 1, got {args.rungs}")
        paths = paths[: args.rungs]
    for p in paths:
        if not p.is_file():
            raise UserError(f"{p}: no such scenario file")
    if not paths:
        raise UserError(f"no scenarios given and none in {LADDER}")
    return paths


def measure(args: argparse.Namespace, limit_bytes: int) -> dict[str, Any]:
    """Every rung's figures (see the module docstring)."""
    from planner.solvers import get_solver

    for s in args.solvers:
        get_solver(s)  # an unknown name fails before anything runs
    if not args.time_limit > 0:
        raise UserError(f"--time-limit must be > 0, got {args.time_limit}")
    rows = []
    for scenario in _scenarios(args):
        with tempfile.TemporaryDirectory(prefix="skylight-scale-") as cache:
            row: dict[str, Any] = {"scenario": scenario.stem,
                                   "prepare": _run_stage("prepare", scenario, Path(cache), args,
                                                         limit_bytes)}
            if "error" not in row["prepare"]:
                if args.bound_time_limit > 0:
                    row["bound"] = _run_stage("bound", scenario, Path(cache), args, limit_bytes)
                for s in args.solvers:
                    row[s] = _run_stage(s, scenario, Path(cache), args, limit_bytes)
            rows.append(row)
    return {"time_limit_s": args.time_limit, "max_memory_bytes": limit_bytes,
            "solvers": list(args.solvers), "rungs": rows}


def _fmt_stage(r: dict[str, Any]) -> str:
    if "refused" in r:
        return f"refused: {r['refused'].split(', over')[0]}"
    if "error" in r:
        return f"failed: {r['error'][:110]}"
    mem = r.get("peak_rss_bytes", 0) / 2**20
    out = f"{r['wall_s']:7.1f} s {mem:7.0f} MiB"
    if r.get("estimate_bytes"):  # the footprint estimate beside the measured peak
        out += f" (est. {r['estimate_bytes'] / 2**20:6.0f})"
    if "value" in r:
        out += f"  value {r['value']:8.1f}"
    if "bound" in r:
        out += f"  bound {r['bound']:8.1f} ({r['method']})"
    return out


def format_report(rep: dict[str, Any]) -> str:
    lines = [f"scale ladder: solvers {', '.join(rep['solvers'])}, time limit "
             f"{rep['time_limit_s']:g} s, memory limit {rep['max_memory_bytes'] / 2**30:.1f} GiB"]
    for row in rep["rungs"]:
        p = row["prepare"]
        if "error" in p:
            lines.append(f"{row['scenario']}: prepare {_fmt_stage(p)}")
            continue
        lines.append(f"{row['scenario']}: {p['nodes']:,} nodes, {p['views']:,} qualifying views,"
                     f" {p['patches']:,} patches, {p['sites']} sites, {p['divisions']} divisions;"
                     f" achievable maximum {p['max_value']:g}")
        for stage in ("prepare", "bound", *rep["solvers"]):
            if stage in row:
                extra = ""
                r = row[stage]
                b = row.get("bound", {}).get("bound")
                if "value" in r and b:
                    extra = f"  gap to bound {100 * (b - r['value']) / b:5.1f} %"
                lines.append(f"  {stage:<11} {_fmt_stage(r)}{extra}")
    return "\n".join(lines)


def write_png(rep: dict[str, Any], path: Path) -> None:
    """Wall time and peak RSS against qualifying views, one line per stage (log-log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(11, 4.5))
    stages = ["prepare", "bound", *rep["solvers"]]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, stage in enumerate(stages):
        colour = colours[i % len(colours)]
        pts = [(row["prepare"]["views"], row[stage]) for row in rep["rungs"]
               if "peak_rss_bytes" in row.get(stage, {}) and "refused" not in row[stage]]
        if pts:
            v = [x for x, _ in pts]
            ax_t.plot(v, [r["wall_s"] for _, r in pts], "o-", color=colour, label=stage)
            ax_m.plot(v, [r["peak_rss_bytes"] / 2**20 for _, r in pts], "o-", color=colour,
                      label=stage)
        refused = [(row["prepare"]["views"], row[stage]["estimate_bytes"]) for row in rep["rungs"]
                   if "refused" in row.get(stage, {})]
        if refused:  # what the estimate said it would need, where it refused to start
            ax_m.plot([x for x, _ in refused], [b / 2**20 for _, b in refused], "x",
                      color=colour, markersize=10, label=f"{stage}: refused (estimated need)")
    views = [row["prepare"]["views"] for row in rep["rungs"] if "views" in row["prepare"]]
    if len(views) >= 2:  # a line through the first rung's memory, growing linearly in views
        first = rep["rungs"][0]["prepare"]
        ref = [first["peak_rss_bytes"] / 2**20 * v / views[0] for v in views]
        ax_m.plot(views, ref, "k:", label="linear in views (from prepare's first rung)")
    ax_t.set(xscale="log", yscale="log", xlabel="qualifying views", ylabel="wall time, s",
             title=f"time (solvers: {rep['time_limit_s']:g} s limit)")
    limit = rep["max_memory_bytes"] / 2**20
    ax_m.axhline(limit, color="r", lw=0.8, ls="--", label=f"memory limit {limit / 1024:.1f} GiB")
    ax_m.set(xscale="log", yscale="log", xlabel="qualifying views", ylabel="peak RSS, MiB",
             title="peak resident memory per stage")
    for ax in (ax_t, ax_m):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from services.commands.plan import memory_limit_bytes

    limit_bytes = memory_limit_bytes(args.max_memory)
    if args.worker:
        # MemoryError past the limit, not the kernel's OOM killer
        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
        stage, scenario, cache = args.worker
        out = _worker(stage, Path(scenario), Path(cache), args.time_limit,
                      args.bound_time_limit, limit_bytes)
        out["peak_rss_bytes"] = _peak_rss_bytes()
        print(json.dumps(out))
        return 0
    rep = measure(args, limit_bytes)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rep, indent=1))
    if args.png:
        write_png(rep, args.png)
    print(json.dumps(rep) if args.json else format_report(rep))
    return 0
