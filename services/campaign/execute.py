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
                                seed=settings["seed"], objective=_objective(settings))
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
        clock=st.get("clock", "lockstep"),
        # a campaign's runs keep their meaning (and ids): OPTWIND unless the spec says model
        objective=st.get("objective", "optwind"))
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


def _objective(settings: dict[str, Any]) -> Any:
    """The run's objective (``run.objective``; absent: OPTWIND, None)."""
    from services.pipeline.objectives import objective

    name = settings.get("objective", "optwind")
    return None if name == "optwind" else objective(name)


def _node_of(instance: Any, image: int) -> int:
    """The node an instance image belongs to."""
    import numpy as np

    return int(np.searchsorted(instance.node_image_ptr, image, side="right") - 1)


def _loop_plan(prep: Any, st: dict[str, Any]) -> Any:
    """The plan a model run renders (``settings.plan``): the solver's, a random one with the
    greedy plan's image count, or the solver's with a share of its visits left out."""
    from services.pipeline.model_table import node_images, reference_plan, solver_plan

    kind = st.get("plan", "solver")
    obj = _objective(st)
    if kind == "solver":
        return solver_plan(prep, st["solver"], st["time_limit_s"], st["seed"], objective=obj)
    if kind == "random":
        n = len(solver_plan(prep, "greedy", st["time_limit_s"], 0).images)
        return reference_plan(prep, "random", n, st["seed"])
    import numpy as np

    from planner.scoring import score_route
    from services.pipeline.model_table import PlanImages

    base = solver_plan(prep, st["solver"], st["time_limit_s"], st["seed"], objective=obj)
    nodes = sorted({_node_of(prep.instance, img.image) for _, img in base.images})
    rng = np.random.default_rng([st["seed"], 7])
    keep = sorted(int(n) for n in nodes if rng.random() >= st.get("thin_share", 0.3)) or nodes[:1]
    sc = score_route(prep.instance, keep)
    return PlanImages(f"{base.label}-thinned", node_images(prep, keep),
                      np.asarray(sc.status, float) / 2, float(sc.model_value_pct), base.plan_s)


def loop_record(prep: Any, plan: Any, row: dict[str, Any]) -> dict[str, Any]:
    """What a predictor of reconstruction is fitted against, for one loop (JSON-able).

    ``images``: per planned image, in plan order: its plan index, instance image and node,
    site, time, pan and tilt, credited patches, footprint on the prior
    (:func:`services.pipeline.model_loop.footprint_pairs`' footprints), sun direction at its time,
    whether it registered in the largest model, the model (component) index that holds it
    (-1: none; 0 the largest), keypoints, verified pairs, best inliers, the reason it is out,
    and the lit share of the true surface under its credited patches. ``patches``: per prior
    patch, the plan's predicted score (0 / 0.5 / 1), the reconstructed coverage in the largest
    model (None where no sample), achievable, and how many of the plan's images hold it in
    their footprint per component (``footprint_images_by_model``: {model index: count},
    ``-1`` for unregistered images). ``models``: registered images per model. ``pairs``: the
    image pairs matched (plan indices); ``pair_inliers``: per pair matched, the two instance
    images and the two-view inliers structure from motion verified.
    """
    import numpy as np

    from planner.model.pairs import image_footprints
    from services.pipeline.model_loop import image_name, image_suffix, intrinsics_of

    inst, geo = prep.instance, prep.geometry
    rec = row.get("_reconstruction") or {}
    ev = row.get("_eval") or {}
    status = {s["name"]: s for s in rec.get("image_status", [])}
    site_index = {n: i for i, n in enumerate(geo.site_names)}
    images = plan.images
    sites = np.array([site_index.get(img.site, -1) for _, img in images], dtype=np.int64)
    centres = np.array([geo.camera_xyz_m[s] if s >= 0 else np.zeros(3) for s in sites])
    feet = image_footprints(centres, np.array([img.pan_deg for _, img in images]),
                            np.array([img.tilt_deg for _, img in images]), sites,
                            intrinsics_of(prep.scenario), geo.patch_centre_m, geo.patch_normal,
                            geo.vis_site, geo.vis_patch, prep.scenario.camera.max_range_m)
    from services.pipeline import convert

    suns = np.asarray(convert.sun_of(prep.scenario, prep.scenario_path).directions_in_site(
        np.array([img.t_s for _, img in images], dtype=float)), dtype=float)
    lit = ev.get("lit_share_per_image") or [None] * len(images)
    out_images = []
    by_patch: list[dict[int, int]] = [dict() for _ in range(inst.n_patches)]
    for j, ((k, img), foot) in enumerate(zip(images, feet, strict=True)):
        st = status.get(image_name(k, img, image_suffix(prep.scenario)), {})
        model = int(st.get("model", -1))
        for p in foot.tolist():
            by_patch[p][model] = by_patch[p].get(model, 0) + 1
        out_images.append({
            "index": int(k), "image": int(img.image), "node": _node_of(inst, img.image),
            "site": img.site, "t_s": float(img.t_s), "pan_deg": float(img.pan_deg),
            "tilt_deg": float(img.tilt_deg), "patches": [int(p) for p in img.patches],
            "footprint": foot.tolist(), "sun_in_site": suns[j].tolist(),
            "registered": model == 0, "model": model,
            "keypoints": int(st.get("keypoints", 0)),
            "verified_pairs": int(st.get("verified_pairs", 0)),
            "best_inliers": int(st.get("best_inliers", 0)), "reason": st.get("reason", ""),
            "lit_share": lit[j] if j < len(lit) else None})
    coverage = ev.get("patch_coverage") or [None] * inst.n_patches
    patches = {
        "predicted": np.asarray(plan.predicted, float).tolist(),
        "coverage": coverage,
        "achievable": (np.asarray(inst.best_score) > 0).tolist(),
        "footprint_images_by_model": [{str(m): c for m, c in sorted(d.items())}
                                      for d in by_patch],
    }
    names = {image_name(k, img, image_suffix(prep.scenario)): int(k) for k, img in images}
    pair_file = Path(rec.get("colmap_dir", "")) / "pairs.txt" if rec.get("colmap_dir") else None
    pairs = None
    if pair_file is not None and pair_file.exists():
        pairs = [[names[a], names[b]] for a, b in (ln.split() for ln in
                                                   pair_file.read_text().splitlines() if ln)]
    # the two-view inliers of every pair matched, by instance image: the match rule's fit
    # (planner.recon.calibrate) reads them; None where the database is gone
    from services.pipeline.loop_outcomes import verified_pairs

    db = Path(rec["colmap_dir"]) / "database.db" if rec.get("colmap_dir") else None
    inliers = None if db is None else verified_pairs(
        db, {image_name(k, img, image_suffix(prep.scenario)): int(img.image) for k, img in images},
        on_skip=lambda why: None)
    return {"scenario": prep.scenario.name, "plan": plan.label,
            "model_value_pct": plan.model_value_pct, "models": rec.get("models", []),
            "matched_pairs": pairs,
            "pair_inliers": None if inliers is None else inliers.tolist(),
            "images": out_images, "patches": patches,
            "figures": {k: row.get(k) for k in (
                "registered", "wall_coverage_pct", "coverage_pct", "coverage_achievable_pct",
                "upper_bound_wall_coverage_pct", "not_in_truth_pct", "by_voxel",
                "lit_share_under_views_pct", "spearman")}}


def _model(spec: RunSpec, prep: Any, work: Path, cache_dir: Path | None
           ) -> tuple[dict[str, Any], dict[str, bytes]]:
    from planner.model.evaluate import EvalParams
    from planner.model.pose_estimate import PoseErrorParams
    from planner.model.reconstruct import ReconstructParams
    from services.pipeline.model_loop import intrinsics_of
    from services.pipeline.model_table import run_loop

    st = spec.settings
    plan = _loop_plan(prep, st)
    t0 = time.perf_counter()
    row = run_loop(prep, plan, work, cache_dir=cache_dir,
                   reconstruct_params=ReconstructParams(
                       dense=st["dense"], focal_px=intrinsics_of(prep.scenario).focal_px),
                   eval_params=EvalParams(voxel_m=st["voxel_m"]),
                   matching=st.get("matching", "footprint"),
                   pose_error=PoseErrorParams(position_error_m=st.get("pose_error_m", 1.0),
                                              heading_error_deg=st.get("pose_error_deg", 1.5),
                                              seed=st["seed"]))
    wall_s = time.perf_counter() - t0
    record = loop_record(prep, plan, row)
    row.pop("_patch", None)
    row.pop("_eval", None)
    row.pop("_reconstruction", None)
    nit = row.get("not_in_truth_pct")
    by04 = (row.get("by_voxel") or {}).get("0.4", {})
    figs = {"model_value_pct": float(plan.model_value_pct), "images": len(plan.images),
            "solve_time_s": round(plan.plan_s, 4), "registered": int(row.get("registered", 0)),
            "models": len(row.get("models") or []),
            "wall_coverage_pct": float(row.get("wall_coverage_pct", 0.0)),
            "coverage_pct": float(row.get("coverage_pct", 0.0)),
            "coverage_achievable_pct": float(row.get("coverage_achievable_pct", 0.0)),
            "upper_bound_wall_coverage_pct": row.get("upper_bound_wall_coverage_pct"),
            "wall_coverage_04_pct": by04.get("wall_coverage_pct"),
            "not_in_truth_pct": None if nit is None or nit != nit else float(nit),
            "lit_share_under_views_pct": row.get("lit_share_under_views_pct"),
            "model_wall_s": round(wall_s, 3)}
    return figs, {"model.json": json.dumps(row, indent=1, default=str).encode(),
                  "loop.json": json.dumps(record, default=str).encode()}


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
