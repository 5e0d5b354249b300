"""`skylight plan`: prepare a scenario, solve it, check the plan, and write it out."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from services.commands import inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "plan", help="plan a scenario with one solver and write the plan",
        description="Prepares the scenario (from the cache when unchanged), runs the solver, "
                    "re-scores the plan with planner.scoring, checks it with the plan checker "
                    "and writes the plan JSON and optionally a CSV of image commands and a "
                    "GeoJSON of rover positions.")
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--solver", default="routing",
                   help="greedy, timewindow, routing or exact (default routing); for a team "
                        "scenario ([[rovers]]): greedy, routing, exact or sequential[-SOLVER]")
    p.add_argument("--time-limit", type=inputs.duration_s, default=10.0, help="solver time limit, s (default 10)")
    p.add_argument("--seed", type=inputs.seed, default=0)
    from services.pipeline.objectives import add_arguments

    add_arguments(p)
    p.add_argument("--params", type=Path, metavar="FILE.toml", default=None,
                   help="solver parameters: tables [greedy], [timewindow], [routing], [exact] "
                        "(see planner/solvers/params.py; e.g. the deterministic routing mode)")
    p.add_argument("--out", type=inputs.out_file, metavar="FILE",
                   help="plan JSON file (a team scenario: one team plan file, a plan per rover)")
    p.add_argument("--csv", type=Path, metavar="FILE", help="CSV of image commands")
    p.add_argument("--geojson", type=Path, metavar="FILE", help="GeoJSON of rover positions")
    p.add_argument("--kml", type=Path, metavar="FILE",
                   help="KML of the route (along the traverse graph), the sites and the image "
                        "footprints in the body's longitude/latitude (Google Earth's Moon and "
                        "Mars modes read it)")
    p.add_argument("--rerun", metavar="FILE.rrd|spawn|serve",
                   help="record the scene and the plan for review in Rerun: a .rrd file, or "
                        "'spawn' a viewer, or 'serve' a web viewer")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--cache-dir", type=inputs.out_dir, default=None,
                   help="cache folder (default .skylight-cache in the working directory)")
    p.add_argument("--max-memory", metavar="SIZE", default=None,
                   help="refuse, before solving, an instance whose estimated peak memory "
                        "exceeds SIZE (e.g. 4G, 512M; default half of this machine's memory)")
    p.add_argument("--bound-time-limit", type=float, default=5.0, metavar="S",
                   help="time for the upper bound reported beside the plan (planner.bound), "
                        "s (default 5; 0 = the reachable relaxation only)")
    p.set_defaults(func=run)


def memory_limit_bytes(text: str | None) -> int:
    """``--max-memory`` as bytes (the default share of the machine when unset)."""
    from planner.footprint import default_limit_bytes, parse_bytes
    from services.pipeline.errors import UserError

    if text is None:
        return default_limit_bytes()
    try:
        return parse_bytes(text)
    except ValueError as exc:
        raise UserError(f"--max-memory: {exc}") from exc


def check_memory(instance, solver_name: str, limit_bytes: int, knob: str = "--max-memory"):
    """Refuse (UserError) a solve whose estimated footprint exceeds ``limit_bytes``; returns
    the :class:`planner.footprint.Footprint` (None for a solver the estimate does not know)."""
    from planner.footprint import MemoryBudgetError, Sizes, check_fits, estimate
    from services.pipeline.errors import UserError

    try:
        fp = estimate(Sizes.of(instance), solver_name)
    except ValueError:
        return None
    try:
        check_fits(fp, limit_bytes, knob=knob)
    except MemoryBudgetError as exc:
        raise UserError(str(exc)) from exc
    return fp


def record_plan(target: str, prep, plan, msg, objective=None) -> None:
    """Log the prepared scene and the plan to a Rerun sink: after each visit the patches'
    states and the value, both by ``objective`` (a ``planner.objective`` object; default
    OPTWIND), the one the plan was made for."""
    from ground.blueprint import default_blueprint
    from ground.rerun_sink import open_sink
    from ground.scene import log_prepared, log_wire_plan
    from planner.objective import OPTWIND
    from services.pipeline.plan_io import scene_geometry

    inst = prep.instance
    geom = scene_geometry(prep)
    nodes = plan.nodes
    goal = objective or OPTWIND
    after = [(sc.status, sc.model_value_pct)
             for sc in (goal.score(inst, nodes[:i + 1]) for i in range(len(nodes)))]
    sink = open_sink(target, blueprint=default_blueprint(geom, kind="plan"))
    try:
        log_prepared(sink, geom)
        log_wire_plan(sink, geom, msg, start_site=inst.site_names[inst.start_site],
                      coverage_after_visit=after, objective=goal.name)
    finally:
        sink.close()


def plan_summary(msg, solver: str, solve_time_s: float, bound=None) -> dict:
    sc = msg.score
    extra = {} if bound is None else {"upper_bound": bound.value, "bound_method": bound.method,
                                      "gap_to_bound_pct": bound.gap_pct(sc.total)}
    return {"scenario": msg.scenario, "instance_hash": msg.instance_hash, "solver": solver,
            "objective": sc.objective,
            "value": sc.total, "max_value": sc.max_value, "model_value_pct": sc.model_value_pct,
            "patches_0": sc.n_zero, "patches_half": sc.n_single, "patches_1": sc.n_pair,
            "distance_m": sc.distance_m, "visits": len(msg.visits), "images": sc.n_images,
            "solve_time_s": solve_time_s, **extra}


def image_time_summary(prep, plan) -> dict:
    """The plan's credited views re-lit at their images' own times (planner.image_time)."""
    from planner.image_time import judge_plan
    from services.pipeline.prepare import light_scene

    j = judge_plan(prep.instance, plan, light_scene(prep)).summary()
    return {"rule": prep.instance.meta.get("image_time_rule", "centre"),
            "credited_views": j["credited_views"], "valid_pct": j["valid_pct"],
            "value_at_image_time": j["value_at_image_time"],
            "model_value_at_image_time_pct": j["model_value_at_image_time_pct"]}


def data_summary(inst, plan) -> dict:
    """The plan's images in the data budget's queue (planner.downlink): bytes, storage, arrivals."""
    from planner.downlink import downlink_of, link_of

    dl = downlink_of(inst, plan.visits)
    return {"images_stored": int(dl.image.size), "images_arrive": int(dl.arrived.sum()),
            "bytes_B": float(inst.image_size_B[dl.image].sum()), "peak_storage_B": dl.peak_B,
            "storage_B": float(inst.storage_B), "downlink_capacity_B": link_of(inst).total_B,
            "windows": int(inst.downlink_start_s.size)}


def format_plan_summary(s: dict) -> str:
    lines = _summary_lines(s)
    if "data" in s:
        d = s["data"]
        lines.append(f"  data            {d['images_arrive']} of {d['images_stored']} images home "
                     f"({d['bytes_B'] / 1e6:.2f} MB of {d['downlink_capacity_B'] / 1e6:.2f} MB "
                     f"the {d['windows']} windows can send); storage peak "
                     f"{d['peak_storage_B'] / 1e6:.2f} of {d['storage_B'] / 1e6:.2f} MB")
    if "image_time" in s:
        it = s["image_time"]
        lines.append(f"  at image time   {it['valid_pct']:.1f} % of {it['credited_views']} credited "
                     f"views lit and within thresholds; model value "
                     f"{it['model_value_at_image_time_pct']:.1f} % (lighting rule {it['rule']})")
    return "\n".join(lines)


def _summary_lines(s: dict) -> list[str]:
    if s.get("objective", "optwind") == "model":
        head = [f"plan {s['scenario']} with {s['solver']} for the model objective  "
                f"(instance {s['instance_hash']})",
                f"  predicted       {s['model_value_pct']:.1f} % of the achievable wall "
                f"reconstructed in one model (objective {s['value']:.1f} of "
                f"{s['max_value']:.1f} m2)",
                f"  patches         {s['patches_1']} predicted reconstructed, "
                f"{s['patches_half']} shown only, {s['patches_0']} not in the model"]
    else:
        head = [f"plan {s['scenario']} with {s['solver']}  (instance {s['instance_hash']})",
                f"  model value     {s['model_value_pct']:.1f} %  ({s['value']:g} of "
                f"{s['max_value']:g})",
                f"  patches         {s['patches_1']} with a pair (1), {s['patches_half']} single "
                f"(0.5), {s['patches_0']} none (0)"]
    return head + [
        f"  distance        {s['distance_m']:.1f} m over {s['visits']} visits",
        f"  images          {s['images']}",
        f"  solver time     {s['solve_time_s']:.2f} s",
    ] + ([f"  upper bound     {s['upper_bound']:g} ({s['bound_method']} relaxation; the plan is "
          f"{s['gap_to_bound_pct']:.1f} % below it)"] if "upper_bound" in s else [])


def load_params(path: Path | None):
    """The ``--params`` file as :class:`planner.solvers.SolverParams` (None: defaults); a bad
    file is a :class:`UserError` naming the file and the key."""
    from planner.solvers import SolverParams
    from services.pipeline.errors import UserError

    if path is None:
        return None
    try:
        return SolverParams.from_file(path)
    except ValueError as exc:
        raise UserError(f"--params {exc}") from None


def _is_team(path: Path) -> bool:
    """Whether the scenario file has ``[[rovers]]`` (read it; errors surface in prepare)."""
    from schemas.scenario import ScenarioError, load_scenario

    try:
        return bool(load_scenario(path).rovers)
    except ScenarioError:
        return False  # prepare reports it, naming the file and field


def run(args: argparse.Namespace) -> int:
    from planner.solvers import get_solver, solve_checked
    from services.commands.prepare import progress_printer
    from services.pipeline import objectives, plan_io
    from services.pipeline.errors import UserError
    from services.pipeline.prepare import prepare

    params = load_params(args.params)
    team = _is_team(args.scenario)
    # a team's schedulers maximise OPTWIND only, so a team scenario's default is OPTWIND
    objective = objectives.objective(args.objective or ("optwind" if team else None),
                                     args.recon_params)
    limit_bytes = memory_limit_bytes(args.max_memory)  # a bad size fails before the prepare
    if not args.bound_time_limit >= 0:  # NaN fails this too
        raise UserError(f"--bound-time-limit must be >= 0 s, got {args.bound_time_limit}")
    if team:
        from services.commands.plan_team import run_team

        if objective.name != "optwind":
            raise UserError("--objective model: team plans maximise the OPTWIND objective only")
        return run_team(args, params, limit_bytes)
    prep = prepare(args.scenario, cache_dir=args.cache_dir, on_stage=progress_printer(quiet=True))
    try:
        solver = get_solver(args.solver, params)
    except ValueError as exc:
        raise UserError(f"--solver: {exc}") from None
    check_memory(prep.instance, solver.name, limit_bytes)
    if not args.json:
        print(f"solving with {args.solver} (time limit {args.time_limit:g} s) ...", file=sys.stderr)
    try:
        plan, score = solve_checked(solver, prep.instance, time_limit_s=args.time_limit,
                                    seed=args.seed, objective=objective)
    except ValueError as exc:  # e.g. an instance without view geometry, too large for exact
        raise UserError(f"{args.scenario}: {exc}") from None
    from dataclasses import replace

    from planner.bound import upper_bound

    bound = None
    if objective.name == "optwind":  # planner.bound relaxes eqs. 8-12
        bound = upper_bound(prep.instance, time_limit_s=args.bound_time_limit)
        plan = replace(plan, info={**plan.info, "upper_bound": bound.summary()})
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    s = prep.scenario
    if args.out:
        plan_io.write_plan_file(args.out, msg)
    if args.csv:
        plan_io.write_image_csv(args.csv, msg)
    if args.geojson:
        plan_io.write_geojson(args.geojson, msg, prep.instance, body=s.body,
                              latitude_deg=s.latitude_deg, longitude_deg=s.longitude_deg)
    if args.kml:
        plan_io.write_kml(args.kml, msg, prep.instance, body=s.body,
                          latitude_deg=s.latitude_deg, longitude_deg=s.longitude_deg,
                          patch_corners_m=prep.geometry.patch_corners_m,
                          route_xy_m=plan_io.route_xy_along_traverse(prep, msg))
    if args.rerun:
        if args.rerun.endswith(".rrd"):
            Path(args.rerun).parent.mkdir(parents=True, exist_ok=True)
        record_plan(args.rerun, prep, plan, msg, objective)
    summary = plan_summary(msg, plan.solver, plan.solve_time_s, bound)
    summary["image_time"] = image_time_summary(prep, plan)
    if prep.instance.has_data_budget:
        summary["data"] = data_summary(prep.instance, plan)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_plan_summary(summary))
        for what, path in (("plan", args.out), ("image commands", args.csv),
                           ("rover positions", args.geojson), ("kml", args.kml),
                           ("rerun", args.rerun)):
            if path:
                print(f"  {what:<15} {path}")
    return 0
