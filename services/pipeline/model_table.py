"""Table 1: the whole loop (plan, render, reconstruct, evaluate) for several plans of one scenario.

For each solver, plus two references, the table gives images, predicted model
value %, registered images, coverage %, % not in truth and the time of each stage, as the
source's Table 1 did:

- ``all``: every image of the instance (every node's images, taken at the start of its window;
  not a route any rover could drive): what imaging everything would give.
- ``random``: whole nodes drawn at random (seeded) until the image count of the largest solver
  plan is reached: the same number of images, no planning.
- ``fullview``: the source's full view set (:mod:`planner.full_view_set`, the scenario's
  ``[full_view_set]``): stations along the rim, every pan and tilt, taken one after another
  from the start of the division whose sun lights most of what the stations see. Its images
  are no instance images, so it has no OPTWIND value or prediction.

Each plan's images, model and evaluation go under ``DIR/<label>/``; ``DIR/table1.json`` and
``DIR/table1.md`` hold the table, ``DIR/wall_<label>.png`` the unrolled wall of predicted score
beside the unrolled wall of reconstructed coverage.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.pipeline.errors import UserError

REFERENCES = ("all", "random", "fullview")

#: Called with (plan label, stage, message) as the loop advances.
OnStep = Callable[[str, str, str], None]


def _noop(label: str, stage: str, message: str) -> None:
    pass


@dataclass(frozen=True)
class PlanImages:
    label: str
    images: list[tuple[int, Any]]  # (index, schemas.plan.PlannedImage)
    predicted: np.ndarray  # (P,) 0 / 0.5 / 1
    model_value_pct: float
    plan_s: float
    objective: str = "optwind"  # what the plan was made for ("-" for a reference)
    nodes: tuple[int, ...] = ()  # a solver's route (references have none)
    # the instance the images' ids index, where it is not the prepared one (the full view
    # set's images are an instance of their own: planner.recon.image_set)
    instance: Any = None


@dataclass(frozen=True)
class ModelPrediction:
    """What the predictor of reconstruction (``planner.recon``) says about a plan's images."""

    coverage_pct: float  # predicted coverage of the achievable wall
    value: float  # the model objective's value, m^2
    registered: int
    models: list[int]  # images per predicted model, largest first
    patch_probability: np.ndarray  # (P,)


def predict_plan(prep: Any, plan: PlanImages, params: Any) -> ModelPrediction:
    """The predictor's view of ``plan``'s images (whatever objective made the plan)."""
    from planner.recon.predict import predict

    inst = plan.instance if plan.instance is not None else prep.instance
    pred = predict(inst, [int(img.image) for _, img in plan.images], params)
    return ModelPrediction(coverage_pct=pred.coverage_pct, value=pred.value,
                           registered=pred.n_registered, models=pred.model_sizes,
                           patch_probability=pred.patch_probability)


def node_images(prep: Any, nodes: list[int]) -> list[tuple[int, Any]]:
    """The planned images of ``nodes``, each visited at the start of its window."""
    from planner.plan import Visit
    from services.pipeline import plan_io
    inst = prep.instance
    start = plan_io._start_utc(inst)
    out: list[Any] = []
    for n in nodes:
        t0 = float(inst.node_open_s[n])
        visit = Visit(node=int(n), arrive_s=t0, start_s=t0,
                      depart_s=t0 + float(inst.node_service_s[n]))
        out.extend(plan_io.visit_images(inst, visit, start))
    return list(enumerate(out))


def reference_plan(prep: Any, which: str, n_images: int, seed: int = 0,
                   all_max_images: int = 0) -> PlanImages:
    """The ``all`` or ``random`` reference (see the module docstring).

    ``all_max_images`` > 0 caps the ``all`` reference at a seeded sample of whole nodes with
    about that many images (labelled ``all-sample``): every image of a large instance takes
    hours to render and reconstruct.
    """
    from planner.scoring import score_route

    inst = prep.instance
    t0 = time.perf_counter()
    with_images = [n for n in range(inst.n_nodes)
                   if inst.node_image_ptr[n + 1] > inst.node_image_ptr[n]]
    n_all = int(inst.node_image_ptr[-1])
    label = which
    if which == "all" and all_max_images and n_all > all_max_images:
        which, n_images, seed, label = "random", all_max_images, seed + 1, "all-sample"
    if which == "all":
        nodes = with_images
    elif which == "random":
        rng = np.random.default_rng(seed)
        nodes, count = [], 0
        for n in rng.permutation(with_images):
            if count >= n_images:
                break
            nodes.append(int(n))
            count += int(inst.node_image_ptr[n + 1] - inst.node_image_ptr[n])
    else:
        raise UserError(f"unknown reference {which!r}; expected one of {', '.join(REFERENCES)}")
    sc = score_route(inst, nodes)
    return PlanImages(label, node_images(prep, sorted(nodes)), np.asarray(sc.status, float) / 2,
                      float(sc.model_value_pct), time.perf_counter() - t0, "-")


def full_view_plan(prep: Any) -> PlanImages:
    """The ``fullview`` reference (see the module docstring). Its images are numbered in the
    set's own order (``PlannedImage.image``), not the instance's, and serve no patch; they are
    the images of the plan's own ``instance`` (:func:`images_instance`), which the predictor
    reads."""
    import shapely
    from shapely.geometry import Polygon

    from planner.full_view_set import FullViewSetParams, full_view_set, rim_ring, stations_along
    from schemas.plan import PlannedImage
    from services.pipeline import plan_io

    t0 = time.perf_counter()
    s, geo, inst = prep.scenario, prep.geometry, prep.instance
    spec = s.full_view_set
    if spec is None:
        raise UserError(f"{prep.scenario_path}: no [full_view_set] table (station_spacing_m, "
                        "optionally stations, pan_step_deg, tilts_deg): the fullview reference "
                        "needs one")
    params = FullViewSetParams(station_spacing_m=spec.station_spacing_m,
                               pan_step_deg=spec.pan_step_deg, tilts_deg=tuple(spec.tilts_deg))
    names = list(geo.site_names)
    if spec.stations:
        unknown = [n for n in spec.stations if n not in names]
        if unknown:
            raise UserError(f"{prep.scenario_path}: full_view_set.stations: {unknown} are not "
                            f"sites of the scenario (it has {', '.join(names[:10])}"
                            f"{', ...' if len(names) > 10 else ''})")
        stations = np.array([names.index(n) for n in spec.stations], dtype=np.int64)
    else:
        rim = Polygon(np.asarray(geo.rim_xy_m, dtype=float))
        site_xy = np.asarray(geo.site_xyz_m, dtype=float)[:, :2]
        dist = shapely.distance(rim.exterior, shapely.points(site_xy))
        centre = np.asarray(rim.centroid.coords[0], dtype=float)
        ring = rim_ring(site_xy, dist, centre, params.ring_tolerance_m)
        stations = ring[stations_along(site_xy[ring], params.station_spacing_m)]
    fvs = full_view_set(stations, geo.vis_site, geo.vis_pan_deg, s.camera.fov_h_deg, params)
    # one imaging session: the division whose sun lights most of what the stations see
    seen = np.isin(np.asarray(geo.vis_site), stations)
    lit = np.isfinite(np.asarray(geo.incidence_deg)[:, np.asarray(geo.vis_patch)[seen]]).sum(axis=1)
    k = int(np.argmax(lit))
    t_first = float(geo.division_t_s[k]) - inst.division_length_s / 2.0
    t_last = float(inst.node_close_s.max()) if inst.n_nodes else t_first
    start = plan_io._start_utc(inst)
    images = []
    for i in range(len(fvs)):
        t_s = min(t_first + i * s.camera.imaging_time_s, t_last)
        images.append((i, PlannedImage(
            image=i, t_s=t_s, time_utc=plan_io._utc(start, t_s),
            site=names[int(fvs.image_site[i])], pan_deg=float(fvs.image_pan_deg[i]),
            tilt_deg=float(fvs.image_tilt_deg[i]), patches=(), ratings_deg=())))
    own = images_instance(prep, [img for _, img in images]) if inst.has_view_geometry else None
    return PlanImages("fullview", images, np.zeros(inst.n_patches), float("nan"),
                      time.perf_counter() - t0, "-", instance=own)


def images_instance(prep: Any, images: list[Any]) -> Any:
    """The prepared instance with ``images`` (``schemas.plan.PlannedImage``, numbered 0, 1,
    ... in order) as its only nodes and images (:func:`planner.recon.image_set.
    instance_of_images`): each image's footprint on the prior (:mod:`planner.recon.footprint`,
    lit as at its division's centre, as the instance's own images are without lighting
    samples) and the sun at its own time."""
    from planner.feasibility import division_of
    from planner.model.photometry import PhotometryParams
    from planner.recon.footprint import image_footprints, lit_rows_of, shade_shown
    from planner.recon.image_set import instance_of_images
    from services.pipeline import convert

    s, geo, inst = prep.scenario, prep.geometry, prep.instance
    index = {n: i for i, n in enumerate(inst.site_names)}
    unknown = sorted({img.site for img in images} - set(index))
    if unknown:
        raise UserError(f"{prep.scenario_path}: images at {', '.join(unknown)}, which are not "
                        "sites of the scenario")
    site = np.array([index[img.site] for img in images], dtype=np.int64)
    t_s = np.array([img.t_s for img in images], dtype=float)
    pan = np.array([img.pan_deg for img in images], dtype=float)
    tilt = np.array([img.tilt_deg for img in images], dtype=float)
    division = np.array([division_of(inst, t) for t in t_s.tolist()], dtype=np.int64)
    shade = shade_shown(PhotometryParams.for_body(s.body), np.asarray(geo.patch_normal)[:, 2])
    rows, row_of = lit_rows_of(np.asarray(geo.incidence_deg), inst.division_sun_up, None, None,
                               division, t_s, t_s, np.zeros_like(t_s), shade=shade)
    ptr, foot = image_footprints(
        node_site=site, node_image_ptr=np.arange(site.size + 1), image_pan_deg=pan,
        image_tilt_deg=tilt, camera_m=inst.site_camera_m, vis_site=np.asarray(geo.vis_site),
        vis_patch=np.asarray(geo.vis_patch), patch_centre_m=inst.patch_centre_m,
        lit_rows=rows, node_lit_row=row_of, fov_h_deg=s.camera.fov_h_deg,
        fov_v_deg=s.camera.fov_v_deg)
    sun = (np.asarray(convert.sun_of(s, prep.scenario_path).directions_in_site(t_s), float)
           if site.size else np.zeros((0, 3)))
    return instance_of_images(inst, image_site=site, image_t_s=t_s, image_division=division,
                              image_pan_deg=pan,
                              image_tilt_deg=tilt, image_sun_in_site=sun, foot_ptr=ptr,
                              foot_patch=foot, service_s=s.camera.imaging_time_s)


def solver_plan(prep: Any, solver: str, time_limit_s: float, seed: int = 0,
                objective: Any = None) -> PlanImages:
    """A solver's checked plan and its images; ``objective`` (``planner.objective``; None:
    OPTWIND, labelled by the solver alone) is what it maximises, and labels the plan
    ``SOLVER-OBJECTIVE``. ``predicted`` and ``model_value_pct`` are OPTWIND's either way
    (the model objective's figures: :func:`predict_plan`). With a data budget only the
    images that arrive home are the plan's (:func:`services.pipeline.plan_io.arrived_images`):
    the ground reconstructs nothing else."""
    from planner.scoring import score_route
    from planner.solvers import solve_checked
    from services.pipeline import plan_io
    t0 = time.perf_counter()
    plan, score = solve_checked(solver, prep.instance, time_limit_s=time_limit_s, seed=seed,
                                objective=objective)
    plan_s = time.perf_counter() - t0
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    images = plan_io.arrived_images(prep.instance, plan,
                                    [img for v in msg.visits for img in v.images])
    name = "optwind" if objective is None else objective.name
    label = solver if objective is None else f"{solver}-{name}"
    ow = score_route(prep.instance, plan.nodes)
    return PlanImages(label, list(enumerate(images)), np.asarray(ow.status, float) / 2,
                      float(ow.model_value_pct), plan_s, name, tuple(int(n) for n in plan.nodes))


#: How image pairs are chosen for matching: footprints overlapping on the prior (from the
#: plan: :func:`services.pipeline.model_loop.footprint_pairs`), or every pair (sequential beyond
#: ``ReconstructParams.exhaustive_max_images``).
MATCHING = ("footprint", "exhaustive")


def run_loop(prep: Any, plan: PlanImages, out_dir: Path, *, cache_dir: Path | None = None,
             reconstruct_params: Any = None, eval_params: Any = None,
             on_step: OnStep = _noop, matching: str = "footprint",
             pose_error: Any = None) -> dict[str, Any]:
    """Render, reconstruct and evaluate one plan's images; the Table 1 row (JSON-able).

    ``matching`` is one of :data:`MATCHING`; ``pose_error`` the rover's localisation error
    the headline alignment starts from (``planner.model.pose_estimate.PoseErrorParams``).
    The row's headline is ``wall_coverage_pct`` (the whole pit's wall, under any overhang),
    beside ``coverage_achievable_pct``, the same from the true poses
    (``upper_bound_wall_coverage_pct``), both again at 0.4 m (``by_voxel``), and
    ``lit_share_under_views_pct``. The row also keeps ``_patch`` (predicted, coverage) and
    ``_eval`` (the evaluation summary) for callers that want more; pop them before storing.
    """
    from services.pipeline.model_loop import (
        CAMERAS_FILE,
        estimated_centres,
        evaluate_model_dir,
        footprint_pairs,
        read_json,
        reconstruct_images,
        render_images,
    )

    if matching not in MATCHING:
        raise UserError(f"matching: unknown {matching!r}; expected one of {', '.join(MATCHING)}")

    label = plan.label
    row: dict[str, Any] = {"plan": label, "images": len(plan.images),
                           "model_value_pct": plan.model_value_pct,
                           "stage_s": {"plan": round(plan.plan_s, 3)}}
    if not plan.images:
        row.update(registered=0, coverage_pct=0.0, wall_coverage_pct=0.0,
                   coverage_achievable_pct=0.0, not_in_truth_pct=float("nan"),
                   problems=["the plan has no images"])
        return row
    img_dir, model_dir = out_dir / label / "images", out_dir / label / "model"
    on_step(label, "render", f"{len(plan.images)} images")
    r = render_images(prep, plan.images, plan.predicted, img_dir, cache_dir=cache_dir,
                      on_progress=lambda d, n, m: on_step(label, "render", f"{d}/{n}"),
                      meta={"solver": label})
    row["stage_s"]["render"] = round(r.render_s + r.truth_s, 3)
    # what the images weigh as rendered (PNG, lossless; JPEG where the scenario's data budget
    # says the rover encodes so): the plan's data volume, measured
    row["image_bytes"] = sum(f.stat().st_size for f in [*img_dir.glob("img*.png"),
                                                          *img_dir.glob("img*.jpg")])
    on_step(label, "reconstruct", "")
    pairs = footprint_pairs(prep, plan.images) if matching == "footprint" else None
    # what the rover believes of its poses judges the mapping (never places a camera)
    priors = estimated_centres(read_json(img_dir / CAMERAS_FILE, "cameras file"), pose_error)
    rec = reconstruct_images(img_dir, model_dir, reconstruct_params,
                             on_progress=lambda st, d, n: on_step(label, st, f"{d}/{n}"),
                             pairs=pairs, prior_centres_m=priors)
    for k, v in rec["timing_s"].items():
        row["stage_s"][k] = v
    row.update(registered=rec["registered"], models=rec["models"], matcher=rec["matcher"],
               matched_pairs=rec.get("matched_pairs"), problems=rec["problems"])
    row["_reconstruction"] = rec
    if rec["registered"] < 3 or rec["model_file"] is None:
        row.update(coverage_pct=0.0, wall_coverage_pct=0.0, coverage_achievable_pct=0.0,
                   not_in_truth_pct=float("nan"))
        return row
    on_step(label, "evaluate", "")
    t0 = time.perf_counter()
    try:
        ev_summary, ev = evaluate_model_dir(model_dir, prep.scenario_path, params=eval_params,
                                            cache_dir=cache_dir, prep=prep,
                                            pose_error=pose_error)
    except UserError as exc:  # one plan's bad model must not lose the other rows
        row.update(coverage_pct=0.0, wall_coverage_pct=0.0, coverage_achievable_pct=0.0,
                   not_in_truth_pct=float("nan"),
                   problems=[*row["problems"], f"evaluation failed: {exc}"])
        return row
    row["stage_s"]["evaluate"] = round(time.perf_counter() - t0, 3)
    (out_dir / label / "eval.json").write_text(json.dumps(ev_summary, indent=1))
    np.savez_compressed(out_dir / label / "eval.points.npz",
                        aligned_m=ev.aligned_m.astype(np.float32),
                        distance_m=ev.distance_m.astype(np.float32))
    keys = ("wall_coverage_pct", "coverage_pct", "coverage_achievable_pct", "not_in_truth_pct",
            "by_voxel", "aligned_from", "upper_bound_wall_coverage_pct",
            "upper_bound_coverage_achievable_pct", "lit_share_under_views_pct", "spearman",
            "class_mean_coverage", "camera_rms_m")
    row.update({k: ev_summary[k] for k in keys})
    row["_patch"] = (plan.predicted, ev.patch_coverage)
    row["_eval"] = ev_summary
    return row


def _sizes(models: Any) -> str:
    """Images per model, largest first, as ``72+3`` (at most four)."""
    if not models:
        return "0"
    got = [str(int(m)) for m in list(models)[:4]]
    return "+".join(got) + ("+..." if len(models) > 4 else "")


def format_table(rows: list[dict[str, Any]]) -> str:
    """Table 1 as Markdown: the whole pit's wall coverage first (from the rover's pose
    estimates), the achievable wall beside it, the true-pose upper bound, both figures again
    at the coarser voxel, not in truth at the same voxels, and the light under the views."""
    from services.pipeline.model_loop import finite_or_none

    stages = []
    for r in rows:
        for k in r["stage_s"]:
            if k not in stages:
                stages.append(k)
    extra = sorted({v for r in rows for v in (r.get("by_voxel") or {}) if v != "0.2"})
    both = any("model_predicted_pct" in r for r in rows)
    head = ["plan", "images", "predicted %", "registered", "wall cov. %", "achievable cov. %",
            "wall cov. % (true poses)", "not in truth %"]
    if both:
        head[2:3] = ["objective", "OPTWIND %", "predicted vs reconstructed %",
                     "models (predicted / built)"]
    for v in extra:
        head += [f"wall cov. % @{v} m", f"achievable % @{v} m", f"not in truth % @{v} m"]
    head += ["images MB", "lit under views %", "Spearman"] + [f"{s} s" for s in stages]

    def f1(x: Any, fmt: str = ".1f") -> str:  # a figure a row does not have (None, NaN): "-"
        return "-" if finite_or_none(x) is None else format(x, fmt)

    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["plan"], str(r["images"]), f1(r["model_value_pct"])]
        if both:
            pred = r.get("model_predicted_pct")
            got = r.get("coverage_achievable_pct", 0.0)
            cells[2:3] = [r.get("objective", "-"), f1(r["model_value_pct"]),
                          "-" if pred is None else f"{pred:.1f} vs {got:.1f} ({pred - got:+.1f})",
                          f"{_sizes(r.get('model_predicted_models'))} / {_sizes(r.get('models'))}"]
        cells += [f"{r.get('registered', 0)}", f1(r.get("wall_coverage_pct", 0.0)),
                 f1(r.get("coverage_achievable_pct", 0.0)),
                 f1(r.get("upper_bound_wall_coverage_pct")), f1(r.get("not_in_truth_pct"))]
        for v in extra:
            bv = (r.get("by_voxel") or {}).get(v, {})
            cells += [f1(bv.get("wall_coverage_pct")), f1(bv.get("coverage_achievable_pct")),
                      f1(bv.get("not_in_truth_pct"))]
        mb = r.get("image_bytes")
        cells += [f1(None if mb is None else mb / 1e6), f1(r.get("lit_share_under_views_pct")),
                  f1(r.get("spearman"), ".2f")]
        cells += [f"{r['stage_s'][s]:.1f}" if s in r["stage_s"] else "-" for s in stages]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
