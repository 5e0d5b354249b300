"""`skylight mission`: a whole simulated mission (scheduler + rover over Zenoh) and its report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from services.commands import inputs
from services.commands.inputs import require_scenario_or_instance
from services.pipeline.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "mission", help="run a simulated mission with a fault script and report on it",
        description="Runs the onboard scheduler and the rover simulator as two processes over "
                    "loopback Zenoh (mutual TLS with certificates made for the run, "
                    "unless --insecure), on a shared simulated clock faster than real time, "
                    "injects the faults of a fault script, and reports the model value over "
                    "time against the offline plan (and the fault-free run with "
                    "--compare-fault-free).")
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML file")
    p.add_argument("--instance", type=Path, help="an instance .npz instead of a scenario")
    p.add_argument("--faults", type=Path, help="TOML fault script (default: none)")
    p.add_argument("--report", type=inputs.out_dir, metavar="DIR",
                   help="write mission.json and the runs' logs and databases here")
    p.add_argument("--clock", choices=("lockstep", "wall"), default="lockstep",
                   help="lockstep (default): mission time moves in steps, each once the "
                        "scheduler and the rover have done all that was due, so the same "
                        "mission gives the same report on any machine; wall: a clock that runs "
                        "at --rate times wall time (hardware in the loop)")
    p.add_argument("--start-timeout", type=inputs.duration_s, default=None, metavar="S",
                   help="the scheduler's first plan must come within S: mission seconds in "
                        "lockstep (default 3600), wall seconds with --clock wall (default 30)")
    p.add_argument("--rate", type=inputs.positive_float,
                   help="--clock wall: mission seconds per wall second (default: fit --wall-s)")
    p.add_argument("--wall-s", type=inputs.duration_s, default=30.0,
                   help="--clock wall: wall seconds the mission should take when --rate is not "
                        "given (default 30)")
    p.add_argument("--compare-fault-free", action="store_true",
                   help="also run the mission without faults and report the value ratio")
    p.add_argument("--solver", default="routing",
                   help="solver of the offline plan and of the scheduler's re-optimisation "
                        "(default routing)")
    p.add_argument("--time-limit", type=inputs.duration_s, default=5.0, help="offline solver time limit, s")
    p.add_argument("--objective", choices=("optwind", "model"), default=None,
                   help="what the offline plan and the scheduler's repairs maximise: model "
                        "(the predicted reconstruction; the default, as for skylight plan) or "
                        "optwind (the source's eqs. 8-12; a team's default and only choice, and "
                        "an instance's without view geometry). The report gives OPTWIND's "
                        "figures either way, and the predicted model beside them")
    p.add_argument("--seed", type=inputs.seed, default=0)
    p.add_argument("--rerun", metavar="FILE.rrd|spawn|serve",
                   help="record the mission for review in Rerun (a .rrd file, or 'spawn' a "
                        "viewer, or 'serve' a web viewer); needs SCENARIO")
    p.add_argument("--render", action="store_true",
                   help="the rover renders each image from the scenario's true pit and judges "
                        "it by its pixels (needs SCENARIO with a [truth] table)")
    p.add_argument("--render-scale", type=float, default=1.0,
                   help="with --render: rendered size relative to the camera's resolution")
    p.add_argument("--insecure", action="store_true",
                   help="run the processes on an open bus (plain TCP, no access rules: any "
                        "local process can read and forge every message) instead of mutual "
                        "TLS with certificates made for the run")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _fault_lines(faults: list[dict], *, say_caught: bool) -> list[str]:
    """The report's "faults injected" block: a verdict and the effect per fault (and whether
    the scheduler caught it, where the report says)."""
    if not faults:
        return []
    lines = ["\nfaults injected:"]
    for f in faults:
        effect = ", ".join(f"{k} {v}" for k, v in f.get("effect", {}).items())
        verdict = "survived" if f["survived"] else "FAILED  "
        if f["survived"] and not f.get("took_effect", True):
            verdict = "no effect"
        if say_caught and f.get("caught") is not None:
            effect += "; caught by the scheduler" if f["caught"] else \
                "; NOT caught by the scheduler"
        lines.append(f"  {verdict:<9} {f['what']}" + (f": {effect}" if effect else ""))
    return lines


def format_report(rep: dict) -> str:
    """The printed table of a mission report (``MissionResult.to_dict()``)."""
    runs: list[tuple[str, dict]] = [("run", rep["run"])]
    if rep.get("fault_free"):
        runs.append(("fault-free", rep["fault_free"]))
    off = rep["offline"]
    # under the model objective the plans maximised the predicted reconstruction: it is
    # printed beside OPTWIND's figures (a column and a time series), which every run has
    predicted = rep["run"].get("predicted_pct") is not None
    objective = rep["run"].get("objective", "optwind")
    lines = [f"mission {rep['instance']}: {rep['n_divisions']} divisions, "
             f"{rep['mission_length_s'] / 3600:.1f} h of mission time; objective {objective}",
             ""]
    head = f"{'':<14}{'value':>8}{'model %':>9}" + (f"{'predicted %':>13}" if predicted else "") \
        + f"{'dist m':>9}{'images':>8}{'acc.':>6}" \
        f"{'rej.':>6}{'lost':>6}{'plans':>7}{'bad':>5}{'repair p95 s':>14}{'wall s':>8}"

    def pred(r: dict) -> str:
        return f"{r['predicted_pct']:>13.1f}" if predicted else ""

    lines.append(head)
    lines.append(f"{'offline plan':<14}{off['value_total']:>8.2f}{off['model_value_pct']:>9.1f}"
                 f"{pred(off)}{off['distance_m']:>9.0f}{off['images']:>8}")
    for name, r in runs:
        p95 = r["replan_latency_s"].get("repair", {}).get("p95")
        lines.append(
            f"{name:<14}{r['value_total']:>8.2f}{r['model_value_pct']:>9.1f}{pred(r)}"
            f"{r['distance_m']:>9.0f}{r['images_taken']:>8}{r['images_with_accepted']:>6}"
            f"{r['images_taken'] - r['images_with_accepted']:>6}{r['accepted_images_lost']:>6}"
            f"{r['plans_published']:>7}{r['plans_failing_check']:>5}"
            f"{(f'{p95:.3f}' if p95 is not None else '-'):>14}{r['wall_s']:>8.1f}")
    for name, r in runs:
        for method, q in r["replan_latency_s"].items():
            if method != "all":
                lines.append(f"{name} {method}: {int(q['n'])} plans, latency p50 "
                             f"{q['p50']:.3f} s, p95 {q['p95']:.3f} s, max {q['max']:.3f} s")
    if "value_ratio_vs_fault_free" in rep:
        lines.append(f"\nvalue under faults / fault-free: {rep['value_ratio_vs_fault_free']:.3f}")
    if "value_ratio_vs_offline" in rep:
        lines.append(f"value / offline plan: {rep['value_ratio_vs_offline']:.3f}")
    # model value by division end, side by side
    lines.append("\nmodel value % by division end (OPTWIND"
                 + (f"; then predicted %, the {objective} objective" if predicted else "")
                 + "):")
    cols = [("offline", off["value_over_time"])] + [(n, r["value_over_time"]) for n, r in runs]
    if predicted:
        cols += [(f"{n} pred.", r["predicted_over_time"])
                 for n, r in [("offline", off), *runs]]
    width = max(12, *(len(n) + 2 for n, _ in cols))
    lines.append(f"{'t h':>8}" + "".join(f"{n:>{width}}" for n, _ in cols))
    for i, (t, _) in enumerate(off["value_over_time"]):
        lines.append(f"{t / 3600:>8.1f}" + "".join(f"{c[i][1]:>{width}.1f}" for _, c in cols))
    lines += _fault_lines(rep["run"]["faults"], say_caught=True)
    for name, r in runs:
        for breach in r.get("hard_limit_breaches", [])[:10]:
            lines.append(f"HARD LIMIT ({name}): {breach}")
        if r.get("startup_s"):
            lines.append(f"scheduler start-up ({name}), wall s: " + ", ".join(
                f"{k.removesuffix('_s')} {v:.2f}" for k, v in r["startup_s"].items()))
    for name, r in runs:
        for note in r["notes"]:
            lines.append(f"note ({name}): {note}")
        for prob in r["plan_check_problems"][:5]:
            lines.append(f"plan check ({name}): {prob}")
    return "\n".join(lines)


def format_team_report(rep: dict) -> str:
    """The printed table of a team mission report (``services.missions.mission_team.main``)."""
    runs = [("run", rep["run"])]
    if rep.get("survivors_alone"):
        runs.append(("survivors alone", rep["survivors_alone"]))
    lines = [f"team mission {rep['instance']}: rovers {', '.join(rep['team'])}, "
             f"{rep['n_divisions']} divisions, {rep['mission_length_s'] / 3600:.1f} h", ""]
    lines.append(f"{'':<16}{'rover':<7}{'value':>8}{'model %':>9}{'dist m':>9}{'images':>8}"
                 f"{'acc.':>6}{'lost':>6}{'plans':>7}{'bad':>5}  fate")
    for name, r in runs:
        for rv, p in r["per_rover"].items():
            fate = f"lost at t={p['lost_at_s']:.0f}s" if p.get("lost_at_s") is not None \
                else "flew to the end"
            lines.append(f"{name:<16}{rv:<7}{p['value_total']:>8.2f}{p['model_value_pct']:>9.1f}"
                         f"{p['distance_m']:>9.0f}{p['images_taken']:>8}"
                         f"{p['images_with_accepted']:>6}{p['accepted_images_lost']:>6}"
                         f"{p['plans_published']:>7}{p['plans_failing_check']:>5}  {fate}")
        lines.append(f"{name:<16}{'team':<7}{r['value_total']:>8.2f}{r['model_value_pct']:>9.1f}"
                     f"{'':>9}{'':>8}{'':>6}{r['accepted_views_lost']:>6}"
                     f"{r['plans_published']:>7}{r['plans_failing_team_check']:>5}  "
                     f"views held {r['views_held']} of {r['views_accepted']} accepted")
    if "value_ratio_vs_survivors_alone" in rep:
        lines.append(f"\nteam value / the survivors alone from the start: "
                     f"{rep['value_ratio_vs_survivors_alone']:.3f}")
    r = rep["run"]
    lines.append("\nstereo pairs by whose images made them: " + ", ".join(
        f"{k} {v}" for k, v in sorted(r["pairs_by_maker"].items())) +
        f" ({r['pairs_across_rovers']} across rovers)")
    lines.append(f"every published plan re-checked by the team checker: "
                 f"{r['plans_team_checked']} checked, {r['plans_failing_team_check']} failing; "
                 f"keep-out conflicts as flown: {r['n_keep_out_violations_flown']}")
    lines.append("\nteam model value % by division end:")
    cols = [(n, x["value_over_time"]) for n, x in runs]
    lines.append(f"{'t h':>8}" + "".join(f"{n:>18}" for n, _ in cols))
    for i, (t, _) in enumerate(cols[0][1]):
        lines.append(f"{t / 3600:>8.1f}" + "".join(f"{c[i][1]:>18.1f}" for _, c in cols))
    faults = list(r["team_faults"]) + [dict(f, what=f"{rv}: {f['what']}")
                                       for rv, p in r["per_rover"].items() for f in p["faults"]]
    lines += _fault_lines(faults, say_caught=False)
    for note in r["notes"]:
        lines.append(f"note: {note}")
    for prob in r["team_check_problems"][:5]:
        lines.append(f"team check: {prob}")
    return "\n".join(lines)


def _is_team(scenario: Path | None) -> bool:
    """Whether the scenario has ``[[rovers]]`` (a team mission)."""
    if scenario is None:
        return False
    from schemas.scenario import ScenarioError, load_scenario

    try:
        return bool(load_scenario(scenario).rovers)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None


def run_team(args: argparse.Namespace, rerun: str | None) -> int:
    """``skylight mission`` on a scenario with ``[[rovers]]``: a scheduler and a rover each."""
    from services.missions.mission_team import TeamMissionSettings, main
    from services.onboard.signals import interrupt_on_sigterm

    if args.compare_fault_free or args.render:
        raise UserError("a team mission takes neither --compare-fault-free nor --render (with "
                        "a rover_lost fault it flies the survivors alone from the start instead)")
    if args.objective not in (None, "optwind"):
        raise UserError(f"--objective {args.objective}: a team's schedulers maximise the "
                        "OPTWIND objective only")
    settings = TeamMissionSettings(
        scenario=args.scenario, faults=args.faults, report_dir=args.report, rate=args.rate,
        target_wall_s=args.wall_s, solver=args.solver, seed=args.seed, rerun=rerun,
        clock=args.clock, startup_timeout_s=args.start_timeout, insecure=args.insecure)
    try:
        restore = interrupt_on_sigterm()
        try:
            rep = main(settings, on_event=lambda m: print(m, file=sys.stderr, flush=True))
        finally:
            restore()
    except RuntimeError as exc:
        print(f"skylight mission: failed: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(json.dumps(rep, indent=2) if args.json else format_team_report(rep))
    r = rep["run"]
    ok = r["finished"] and r["accepted_views_lost"] == 0 and r["plans_failing_check"] == 0 \
        and r["plans_failing_team_check"] == 0 and not r.get("hard_limit_breaches")
    return 0 if ok else 1


def run(args: argparse.Namespace) -> int:
    from services.missions.mission import MissionSettings, main
    from services.onboard.signals import interrupt_on_sigterm

    require_scenario_or_instance(args, "faults")
    rerun = args.rerun
    if rerun is not None and rerun.endswith(".rrd"):
        if args.scenario is None:
            raise UserError("--rerun needs a SCENARIO file (an --instance has no geometry)")
        rerun = str(Path(rerun).resolve())
        Path(rerun).parent.mkdir(parents=True, exist_ok=True)
    if _is_team(args.scenario):
        return run_team(args, rerun)
    if args.render and args.scenario is None:
        raise UserError("--render needs a SCENARIO file (its true pit and camera), not an "
                        "--instance")
    if args.render:  # build (or load) the true pit once, before the rover's start-up clock
        from schemas.scenario import load_scenario
        from services.pipeline.model_loop import load_truth

        print("the rover's camera: building the true pit (cached) ...", file=sys.stderr,
              flush=True)
        load_truth(load_scenario(args.scenario), args.scenario)
    settings = MissionSettings(
        scenario=args.scenario, instance_path=args.instance, faults=args.faults,
        report_dir=args.report, rate=args.rate, target_wall_s=args.wall_s,
        clock=args.clock, startup_timeout_s=args.start_timeout,
        compare_fault_free=args.compare_fault_free, solver=args.solver,
        solver_time_limit_s=args.time_limit, seed=args.seed, rerun=rerun,
        objective=args.objective, insecure=args.insecure,
        rover_args=(("--render", "--render-scale", str(args.render_scale),
                     "--render-scenario", str(Path(args.scenario).resolve())) if args.render
                    else ()))
    try:
        # SIGTERM stops the mission as Ctrl-C does: children stopped cleanly, scratch removed
        # (SIGKILL cannot be caught; the children then end by themselves, services.onboard.signals)
        restore = interrupt_on_sigterm()
        try:
            result = main(settings, on_event=lambda m: print(m, file=sys.stderr, flush=True))
        finally:
            restore()
    except RuntimeError as exc:  # a process died or never came up: its log tail says why
        print(f"skylight mission: failed: {exc}", file=sys.stderr)
        return 1
    rep = result.to_dict()
    print(json.dumps(rep, indent=2) if args.json else format_report(rep))
    return 0 if result.run.ok else 1

