"""`skylight report`: PNG pictures of a plan or a mission (wall coverage, map, value over time).

Accepted inputs:

- a plan file (``skylight plan --out plan.json``): scored by ``planner.scoring``;
- a mission report directory of ``skylight mission --report-dir`` (or its ``mission.json``):
  value over time of the run, the fault-free run and the offline plan, coverage from the
  rover's log of accepted views;
- a ground-station message log (``skylight ground --message-log messages.jsonl``);
- a campaign folder (``skylight campaign --out DIR``): the answers as pictures
  (``ground.campaign_report``) from its results table.

The scenario is found from ``--scenario``, else from the input (a mission names it; a plan
names its instance, looked up as ``scenarios/<name>.toml``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import path_of_builtins
from schemas.messages import load_json
from services.commands import inputs
from services.pipeline.errors import UserError

SCENARIOS_DIR = path_of_builtins()


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report", help="PNG pictures of a plan, a mission or a campaign",
        description="Write wall.png (the wall unrolled, coloured by coverage), map.png (sites, "
                    "route, sun azimuth per division) and value.png (model value over time) "
                    "for a plan file, a mission report directory or a ground-station message "
                    "log; for a campaign folder, the value against each varied axis, the best "
                    "start date, the threshold heat map and the distribution under faults.")
    p.add_argument("input", type=Path, metavar="PLAN_OR_MISSION",
                   help="plan .json, mission report directory (or its mission.json), "
                        "ground message log .jsonl, or campaign folder")
    p.add_argument("--out", type=inputs.out_dir, required=True, metavar="DIR", help="output directory")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario TOML (default: found from the input)")
    p.add_argument("--rover", default=None, help="rover of a message log (default: the first)")
    p.set_defaults(func=run)


def _scenario_for(args: argparse.Namespace, named: str | None) -> Path:
    if args.scenario is not None:
        if not args.scenario.is_file():
            raise UserError(f"--scenario {args.scenario}: no such file")
        return args.scenario
    if named:
        for candidate in (Path(named), SCENARIOS_DIR / f"{named}.toml"):
            if candidate.suffix == ".toml" and candidate.is_file():
                return candidate
    raise UserError(f"{args.input}: cannot tell which scenario it belongs to"
                    + (f" (it names {named!r})" if named else "") + "; give --scenario FILE")


def _base_data(prepared: Any, title: str, state: np.ndarray, route_sites: list[int],
               series: dict, route_label: str, *, faults: list | None = None,
               replan_t_s: list[float] | None = None) -> Any:
    """Report data with the route through ``route_sites`` along the traverse graph."""
    from ground.report import ReportData, cells_from_corners
    from planner.scoring import achievable_per_patch
    from services.pipeline.plan_io import scene_geometry

    g = prepared.geometry
    geom = scene_geometry(prepared)
    route_xy = (geom.site_xyz_m[geom.route_path(route_sites), :2] if route_sites
                else np.zeros((0, 2)))
    width_deg, height_m = cells_from_corners(np.asarray(g.patch_corners_m, dtype=float))
    names = tuple(g.patch_label_names)
    floor = names.index("floor") if "floor" in names else -1
    return ReportData(
        patch_width_deg=width_deg, patch_height_m=height_m,
        patch_on_wall=np.asarray(g.patch_label) != floor,
        title=title, patch_azimuth_deg=np.asarray(g.patch_azimuth_deg, dtype=float),
        patch_depth_m=np.asarray(g.patch_depth_m, dtype=float), patch_state=state,
        patch_achievable=achievable_per_patch(prepared.instance) > 0,
        site_names=tuple(g.site_names), site_xy_m=np.asarray(g.site_xyz_m)[:, :2],
        route_xy_m=route_xy, sun_in_site=np.asarray(g.sun_in_site, dtype=float),
        rim_xy_m=np.asarray(g.rim_xy_m, dtype=float), value_series=series,
        route_label=route_label, traverse_edges=geom.traverse_edges,
        fault_windows=list(faults or []), replan_t_s=np.asarray(replan_t_s or [], dtype=float))


def plan_report(args: argparse.Namespace, path: Path) -> Any:
    """Report data of a plan file."""
    from planner.objective import OPTWIND
    from schemas.plan import Plan as WirePlan
    from services.pipeline.objectives import objective
    from services.pipeline.plan_io import read_plan_file
    from services.pipeline.prepare import prepare

    try:
        named = WirePlan.model_validate_json(path.read_text()).scenario
    except ValueError:
        named = None  # read_plan_file below gives the precise error
    prepared = prepare(_scenario_for(args, named))
    inst = prepared.instance
    wire, plan = read_plan_file(path, inst)
    if wire.instance_hash and inst.input_hash and wire.instance_hash != inst.input_hash:
        raise UserError(f"{path}: made for instance {wire.instance_hash}, but the scenario "
                        f"gives {inst.input_hash}; give the --scenario it was planned for")
    nodes = plan.nodes
    # the pictures score the plan by the objective it was made for, as its summary did
    model = wire.score is not None and wire.score.objective == "model"
    goal = objective("model") if model else OPTWIND
    state = goal.score(inst, nodes).status
    t = [0.0] + [v.depart_s for v in plan.visits]
    v = [0.0] + [goal.score(inst, nodes[: i + 1]).model_value_pct for i in range(len(nodes))]
    sites = [inst.start_site] + [int(inst.node_site[n]) for n in nodes]
    data = _base_data(prepared, f"{inst.name} ({wire.solver or 'plan'})", state, sites,
                      {f"plan ({wire.solver or 'plan'})": (np.array(t), np.array(v))},
                      "planned route, along the traverse graph")
    if not model:
        return data
    from dataclasses import replace

    from ground.report import MODEL_STATE_NAMES

    return replace(data, state_names=MODEL_STATE_NAMES,
                   value_label="predicted model of the achievable wall")


def mission_report(args: argparse.Namespace, mission_json: Path) -> Any:
    """Report data of a mission report directory."""
    from services.missions.mission_audit import accepted_views, value_of_views
    from services.onboard.journal import read_plans
    from services.pipeline.prepare import prepare

    try:
        result = load_json(mission_json.read_bytes(), what=str(mission_json), max_depth=64)
        run = result["run"]
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{mission_json}: not a mission report ({exc})") from None
    prepared = prepare(_scenario_for(args, result.get("scenario")))
    inst = prepared.instance

    def series_of(rows: list) -> tuple[np.ndarray, np.ndarray]:
        a = np.array([[0.0, 0.0], *rows], dtype=float).reshape(-1, 2)
        return a[:, 0], a[:, 1]

    series = {f"mission ({run.get('label', 'run')})": series_of(run["value_over_time"])}
    if result.get("fault_free"):
        series["fault-free run"] = series_of(result["fault_free"]["value_over_time"])
    if result.get("offline", {}).get("value_over_time"):
        series[f"offline plan ({result['offline'].get('solver', '')})"] = series_of(
            result["offline"]["value_over_time"])
    # under the model objective: what it predicts of the same runs, beside OPTWIND's value
    predicted = {f"predicted: mission ({run.get('label', 'run')})": run,
                 "predicted: fault-free run": result.get("fault_free") or {},
                 "predicted: offline plan": result.get("offline") or {}}
    for name, rows in predicted.items():
        if rows.get("predicted_over_time"):
            series[name] = series_of(rows["predicted_over_time"])
    rover_log = mission_json.parent / "run" / "rover.sqlite"
    journal = mission_json.parent / "run" / "journal.sqlite"
    state = np.zeros(inst.n_patches, dtype=np.int64)
    route: list[int] = []
    if rover_log.is_file():
        patch, ratings = accepted_views(rover_log, inst.rating_names)
        state = value_of_views(inst, patch, ratings).status
        route = _track_from_rover_log(rover_log, inst)
    faults = [(str(f["kind"]), float(f["start_s"]), float(f["end_s"]))
              for f in run.get("faults", []) if {"kind", "start_s", "end_s"} <= set(f)]
    # every plan after the first is a replan; the journal holds when each was made
    plans = read_plans(journal) if journal.is_file() else []
    replans = [float(p.t_s) for p in plans[1:]]
    from dataclasses import replace

    data = _base_data(prepared, f"{inst.name} mission", state, route, series,
                      "sites imaged from, along the traverse graph", faults=faults,
                      replan_t_s=replans)
    if run.get("predicted_over_time"):
        data = replace(data, value_label="OPTWIND value, predicted model")
    return data


def _track_from_rover_log(rover_log: Path, inst: Any) -> list[int]:
    """The sites of the rover's image reports in order (consecutive repeats dropped)."""
    from services.onboard.rover_outbox import read_reports

    index = {name: i for i, name in enumerate(inst.site_names)}
    order = [inst.start_site]
    for report in read_reports(rover_log, kind="image"):
        site = index.get(json.loads(report.payload).get("site"))
        if site is not None and site != order[-1]:
            order.append(site)
    return order


def team_mission_report(args: argparse.Namespace, mission_json: Path, result: dict) -> Any:
    """Team report data of a team mission report (``skylight mission TEAM --report DIR``)."""
    from ground.scene import pair_makers
    from ground.team_report import TeamReportData
    from services.missions.mission_team import scenario_team
    from services.missions.mission_team_audit import held_views
    from services.pipeline.plan_io import scene_geometry
    from services.pipeline.prepare import prepare

    scenario = _scenario_for(args, result.get("scenario"))
    prepared = prepare(scenario)
    team = scenario_team(scenario)
    inst = team.instance
    run = result["run"]

    def series_of(rows: list) -> tuple[np.ndarray, np.ndarray]:
        a = np.array([[0.0, 0.0], *rows], dtype=float).reshape(-1, 2)
        return a[:, 0], a[:, 1]

    series = {"team (run)": series_of(run["value_over_time"])}
    if result.get("survivors_alone"):
        series["survivors alone from the start"] = series_of(
            result["survivors_alone"]["value_over_time"])
    work = mission_json.parent / "run"
    held: dict = {}
    for r in run["survivors"]:
        if (work / r / "journal.sqlite").is_file():
            held.update(held_views(work / r / "journal.sqlite", r, inst.rating_names)[1])
    from services.missions.mission_audit import value_of_views

    patch = np.array([k[2] for k in held], dtype=np.int64)
    ratings = np.array([v[1] for v in held.values()], dtype=float).reshape(-1, inst.n_ratings)
    state = value_of_views(inst, patch, ratings).status
    geom = scene_geometry(prepared)
    routes = {}
    for i, r in enumerate(team.rover_ids):
        log = work / r / "rover.sqlite"
        sites = _track_from_rover_log(log, team.rovers[i]) if log.is_file() \
            else [team.rovers[i].start_site]
        routes[r] = geom.site_xyz_m[geom.route_path(sites), :2] if len(sites) > 1 \
            else geom.site_xyz_m[sites, :2]
    faults = [(str(f["kind"]), float(f.get("start_s", 0.0)), float(f.get("end_s", 0.0)))
              for f in [*run.get("team_faults", []),
                        *(x for rv in run["per_rover"].values() for x in rv.get("faults", []))]
              if {"kind", "start_s", "end_s"} <= set(f)]
    base = _base_data(prepared, f"{inst.name} team mission", state, [], series,
                      "routes", faults=faults)
    pairs = {int(k): v for k, v in run.get("pairs", {}).items()}
    return TeamReportData(base=base, rovers=tuple(team.rover_ids), routes_xy_m=routes,
                          pair_makers=pair_makers(pairs),
                          lost_at_s={r: float(t) for r, t in run.get("lost", {}).items()})


def log_report(args: argparse.Namespace, path: Path) -> Any:
    """Report data of a ground-station message log."""
    from ground.report import report_from_messages
    from services.onboard.ground_station import read_message_log
    from services.pipeline.plan_io import scene_geometry
    from services.pipeline.prepare import prepare

    prepared = prepare(_scenario_for(args, None))
    geom = scene_geometry(prepared)
    try:
        msgs = list(read_message_log(path))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return report_from_messages(geom, msgs, rover=args.rover,
                                title=f"{prepared.instance.name} (ground log)")


def campaign_report(args: argparse.Namespace, folder: Path) -> int:
    """The pictures of a campaign folder's results table."""
    from ground.campaign_report import CampaignTable, write_campaign_report
    from services.campaign import read_meta, read_table

    try:
        meta = read_meta(folder)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    table = folder / "results.parquet"
    if not table.is_file():
        raise UserError(f"{folder}: a campaign folder without results.parquet (has the "
                        "campaign run? `skylight campaign ... --resume` finishes it)")
    try:
        columns = read_table(table)
    except (OSError, ValueError) as exc:
        raise UserError(f"{table}: not a readable Parquet table ({exc})") from None
    missing = [a for a in meta["axes"] if a not in columns]
    if missing or "status" not in columns:
        raise UserError(f"{table}: not this campaign's table (no column "
                        f"{(missing or ['status'])[0]!r})")
    data = CampaignTable(name=str(meta.get("name", folder.name)), kind=str(meta["run"]),
                         axes=tuple(meta["axes"]), columns=columns)
    for f in write_campaign_report(data, args.out):
        print(f)
    return 0


def run(args: argparse.Namespace) -> int:
    from ground.report import write_report

    src: Path = args.input
    if src.is_dir() and (src / "campaign.json").is_file():
        return campaign_report(args, src)
    if src.is_dir():
        src = src / "mission.json"
        if not src.is_file():
            raise UserError(f"{args.input}: a directory without mission.json; give a plan "
                            "file, a mission report directory or a message log")
    if not src.is_file():
        raise UserError(f"{src}: no such file")
    if src.suffix == ".jsonl":
        data = log_report(args, src)
    else:
        try:
            head = load_json(src.read_bytes(), what=str(src), max_depth=64)
        except (OSError, ValueError) as exc:
            raise UserError(f"{src}: not JSON ({exc})") from None
        if isinstance(head, dict) and "run" in head and "team" in head:
            from ground.team_report import write_team_report

            for f in write_team_report(team_mission_report(args, src, head), args.out):
                print(f)
            return 0
        if isinstance(head, dict) and "run" in head and "offline" in head:
            data = mission_report(args, src)
        elif isinstance(head, dict) and "visits" in head:
            data = plan_report(args, src)
        else:
            raise UserError(f"{src}: neither a plan file (no 'visits') nor a mission report "
                            "(no 'run'/'offline')")
    for f in write_report(data, args.out):
        print(f)
    return 0
