"""One campaign run: a pure function of its :class:`~services.campaign.runspec.RunSpec`.

:func:`execute` validates the point's scenario, prepares it (from the shared cache when the
instance is unchanged), and then, by kind, stops there (``prepare``), plans it with the
solver and re-scores and checks the plan (``plan``), flies a whole simulated mission with the
fault script (``mission``, :mod:`services.missions.mission`), or plans, renders, reconstructs and
evaluates (``model``, :mod:`services.pipeline.model_table`). It never raises: anything that goes wrong
is a failure outcome carrying the error, so one bad point does not stop a campaign.

Artefacts (the plan JSON, the mission report) come back as bytes in the outcome; the driver
writes them under the output folder, so a worker on another host needs no shared disk.

Concurrent missions on one host never hear each other: each mission runner opens its own
Zenoh router on a free loopback port, its scheduler and rover are clients of that router
only, and multicast scouting is off (:mod:`services.missions.mission`, :mod:`services.onboard.bus`).
"""

from __future__ import annotations

import json
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.campaign.runspec import RunSpec


@dataclass
class RunOutcome:
    """What a run gives back: its figures (or its error) and its artefacts."""

    run_id: str
    index: int
    status: str  # "ok" or "failed"
    figures: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    wall_s: float = 0.0
    artefacts: dict[str, bytes] = field(default_factory=dict)

    def result_dict(self) -> dict[str, Any]:
        """The JSON-able record of the run (everything but the artefacts)."""
        return {"run_id": self.run_id, "index": self.index, "status": self.status,
                "error": self.error, "wall_s": round(self.wall_s, 4), "figures": self.figures,
                "artefacts": sorted(self.artefacts)}


def _prepared(spec: RunSpec, cache_dir: Path | None) -> Any:
    from schemas.scenario import parse_scenario
    from services.pipeline.prepare import prepare

    base = Path(spec.scenario_path)
    scenario = parse_scenario(spec.scenario, base)
    t0 = time.perf_counter()
    prep = prepare(base, cache_dir=cache_dir, scenario=scenario)
    return prep, 0.0 if prep.from_cache else time.perf_counter() - t0


def _prepare_figures(prep: Any, prepare_s: float) -> dict[str, Any]:
    inst = prep.instance
    return {"n_patches": int(inst.n_patches), "n_sites": int(inst.n_sites),
            "n_nodes": int(inst.n_nodes), "n_views": int(inst.n_views),
            "max_value": float(inst.max_value), "prepare_s": round(prepare_s, 4)}


def _plan(prep: Any, settings: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
    from planner.solvers import SolverParams, get_solver, solve_checked
    from services.pipeline import plan_io
    params = None
    if settings.get("params") is not None:
        params = SolverParams.from_dict(settings["params"], "settings.params")
    solver = get_solver(settings["solver"], params)
    plan, score = solve_checked(solver, prep.instance, time_limit_s=settings["time_limit_s"],
                                seed=settings["seed"])
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    sc = msg.score
    assert sc is not None  # plan_to_wire scores every plan
    figs = {"value": float(sc.total), "model_value_pct": float(sc.model_value_pct),
            "patches_pair": int(sc.n_pair), "patches_single": int(sc.n_single),
            "distance_m": float(sc.distance_m), "visits": len(msg.visits),
            "images": int(sc.n_images), "solve_time_s": round(float(plan.solve_time_s), 4)}
    return figs, msg.model_dump_json(indent=1).encode()


def _mission(spec: RunSpec, prep: Any, work: Path) -> tuple[dict[str, Any], dict[str, bytes]]:
    import tomli_w

    from planner.problem import save_instance
    from services.missions.mission import MissionSettings, main

    st = spec.settings
    npz = save_instance(prep.instance, work / "instance.npz")
    faults = None
    if st.get("faults") is not None:
        faults = work / "faults.toml"
        faults.write_text(tomli_w.dumps(st["faults"]))
    settings = MissionSettings(
        instance_path=npz, faults=faults, report_dir=work / "mission",
        target_wall_s=st["wall_s"], compare_fault_free=st["compare_fault_free"],
        solver=st["solver"], solver_time_limit_s=st["time_limit_s"], seed=st["seed"],
        clock=st.get("clock", "lockstep"))
    rep = main(settings).to_dict()
    off, run = rep["offline"], rep["run"]
    latency = run["replan_latency_s"].get("all", {})
    figs = {"value": float(off["value_total"]), "model_value_pct": float(off["model_value_pct"]),
            "distance_m": float(off["distance_m"]), "visits": int(off["visits"]),
            "images": int(off["images"]), "solve_time_s": round(float(off["solve_time_s"]), 4),
            "mission_value": float(run["value_total"]),
            "mission_model_value_pct": float(run["model_value_pct"]),
            "mission_value_ratio": rep.get("value_ratio_vs_offline"),
            "fault_free_value": (float(rep["fault_free"]["value_total"])
                                 if rep.get("fault_free") else None),
            "mission_distance_m": float(run["distance_m"]),
            "images_taken": int(run["images_taken"]),
            "images_rejected": int(run["images_taken"] - run["images_with_accepted"]),
            "images_lost": int(run["accepted_images_lost"]),
            "plans_published": int(run["plans_published"]),
            "plans_failing_check": int(run["plans_failing_check"]),
            "hard_limit_breaches": len(run.get("hard_limit_breaches", [])),
            "replans": int(run["replans"]),
            "replan_p50_s": latency.get("p50"), "replan_p95_s": latency.get("p95"),
            "finished": bool(run["finished"]), "mission_wall_s": round(float(run["wall_s"]), 3)}
    return figs, {"mission.json": json.dumps(rep, indent=1).encode()}


def _model(spec: RunSpec, prep: Any, work: Path, cache_dir: Path | None
           ) -> tuple[dict[str, Any], dict[str, bytes]]:
    from planner.model.evaluate import EvalParams
    from planner.model.reconstruct import ReconstructParams
    from services.pipeline.model_loop import intrinsics_of
    from services.pipeline.model_table import run_loop, solver_plan

    st = spec.settings
    plan = solver_plan(prep, st["solver"], st["time_limit_s"], st["seed"])
    t0 = time.perf_counter()
    row = run_loop(prep, plan, work, cache_dir=cache_dir,
                   reconstruct_params=ReconstructParams(
                       dense=st["dense"], focal_px=intrinsics_of(prep.scenario).focal_px),
                   eval_params=EvalParams(voxel_m=st["voxel_m"]))
    row.pop("_patch", None)
    nit = row.get("not_in_truth_pct")
    figs = {"model_value_pct": float(plan.model_value_pct), "images": len(plan.images),
            "solve_time_s": round(plan.plan_s, 4), "registered": int(row.get("registered", 0)),
            "coverage_pct": float(row.get("coverage_pct", 0.0)),
            "coverage_achievable_pct": float(row.get("coverage_achievable_pct", 0.0)),
            "not_in_truth_pct": None if nit is None or nit != nit else float(nit),
            "model_wall_s": round(time.perf_counter() - t0, 3)}
    return figs, {"model.json": json.dumps(row, indent=1, default=str).encode()}


def execute(spec: RunSpec, cache_dir: str | None = None) -> RunOutcome:
    """Run ``spec`` (see the module docstring); never raises.

    Parameters
    ----------
    spec : the run.
    cache_dir : the prepare cache (shared by the runs of a host; not part of the spec, since
        a cached instance is the same instance).
    """
    t0 = time.perf_counter()
    cache = Path(cache_dir) if cache_dir is not None else None
    out = RunOutcome(run_id=spec.run_id, index=spec.index, status="ok")
    try:
        prep, prepare_s = _prepared(spec, cache)
        figs = _prepare_figures(prep, prepare_s)
        if spec.kind == "plan":
            plan_figs, plan_json = _plan(prep, spec.settings)
            figs.update(plan_figs)
            out.artefacts["plan.json"] = plan_json
        elif spec.kind in ("mission", "model"):
            with tempfile.TemporaryDirectory(prefix=f"skylight-run-{spec.run_id}-") as tmp:
                run_figs, arts = (_mission(spec, prep, Path(tmp)) if spec.kind == "mission"
                                  else _model(spec, prep, Path(tmp), cache))
            figs.update(run_figs)
            out.artefacts.update(arts)
        out.figures = {k: figs.get(k) for k in spec.record} if spec.record else figs
    except Exception as exc:  # a failure row, whatever it was (Ctrl-C still stops the run)
        out.status = "failed"
        out.error = _describe(exc)
        out.figures = {}
        out.artefacts = {"traceback.txt": traceback.format_exc().encode()}
    out.wall_s = time.perf_counter() - t0
    return out


def _describe(exc: BaseException) -> str:
    """One line (or a few) saying what went wrong."""
    text = str(exc).strip() or type(exc).__name__
    from services.pipeline.errors import UserError

    if isinstance(exc, UserError | ValueError) and type(exc).__name__ in (
            "UserError", "ScenarioError", "ValueError"):
        return text
    return f"{type(exc).__name__}: {text}"
