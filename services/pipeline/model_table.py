"""Table 1: the whole loop (plan, render, reconstruct, evaluate) for several plans of one scenario.

Owner: model. For each solver, plus two references, the table gives images, predicted model
value %, registered images, coverage %, % not in truth and the time of each stage, as the
source's Table 1 did:

- ``all``: every image of the instance (every node's images, taken at the start of its window;
  not a route any rover could drive): what imaging everything would give.
- ``random``: whole nodes drawn at random (seeded) until the image count of the largest solver
  plan is reached: the same number of images, no planning.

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

REFERENCES = ("all", "random")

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
                      float(sc.model_value_pct), time.perf_counter() - t0)


def solver_plan(prep: Any, solver: str, time_limit_s: float, seed: int = 0) -> PlanImages:
    """A solver's checked plan and its images."""
    from planner.solvers import solve_checked
    from services.pipeline import plan_io
    t0 = time.perf_counter()
    plan, score = solve_checked(solver, prep.instance, time_limit_s=time_limit_s, seed=seed)
    msg = plan_io.plan_to_wire(prep.instance, plan, score=score)
    images = [img for v in msg.visits for img in v.images]
    return PlanImages(solver, list(enumerate(images)), np.asarray(score.status, float) / 2,
                      float(score.model_value_pct), time.perf_counter() - t0)


def run_loop(prep: Any, plan: PlanImages, out_dir: Path, *, cache_dir: Path | None = None,
             reconstruct_params: Any = None, eval_params: Any = None,
             on_step: OnStep = _noop) -> dict[str, Any]:
    """Render, reconstruct and evaluate one plan's images; the Table 1 row (JSON-able)."""
    from services.pipeline.model_loop import evaluate_model_dir, reconstruct_images, render_images

    label = plan.label
    row: dict[str, Any] = {"plan": label, "images": len(plan.images),
                           "model_value_pct": plan.model_value_pct,
                           "stage_s": {"plan": round(plan.plan_s, 3)}}
    if not plan.images:
        row.update(registered=0, coverage_pct=0.0, coverage_achievable_pct=0.0,
                   not_in_truth_pct=float("nan"), problems=["the plan has no images"])
        return row
    img_dir, model_dir = out_dir / label / "images", out_dir / label / "model"
    on_step(label, "render", f"{len(plan.images)} images")
    r = render_images(prep, plan.images, plan.predicted, img_dir, cache_dir=cache_dir,
                      on_progress=lambda d, n, m: on_step(label, "render", f"{d}/{n}"),
                      meta={"solver": label})
    row["stage_s"]["render"] = round(r.render_s + r.truth_s, 3)
    on_step(label, "reconstruct", "")
    rec = reconstruct_images(img_dir, model_dir, reconstruct_params,
                             on_progress=lambda st, d, n: on_step(label, st, f"{d}/{n}"))
    for k, v in rec["timing_s"].items():
        row["stage_s"][k] = v
    row.update(registered=rec["registered"], models=rec["models"], matcher=rec["matcher"],
               problems=rec["problems"])
    if rec["registered"] < 3 or rec["model_file"] is None:
        row.update(coverage_pct=0.0, coverage_achievable_pct=0.0, not_in_truth_pct=float("nan"))
        return row
    on_step(label, "evaluate", "")
    t0 = time.perf_counter()
    try:
        ev_summary, ev = evaluate_model_dir(model_dir, prep.scenario_path, params=eval_params,
                                            cache_dir=cache_dir, prep=prep)
    except UserError as exc:  # one plan's bad model must not lose the other rows
        row.update(coverage_pct=0.0, coverage_achievable_pct=0.0, not_in_truth_pct=float("nan"),
                   problems=[*row["problems"], f"evaluation failed: {exc}"])
        return row
    row["stage_s"]["evaluate"] = round(time.perf_counter() - t0, 3)
    (out_dir / label / "eval.json").write_text(json.dumps(ev_summary, indent=1))
    np.savez_compressed(out_dir / label / "eval.points.npz",
                        aligned_m=ev.aligned_m.astype(np.float32),
                        distance_m=ev.distance_m.astype(np.float32))
    row.update(coverage_pct=ev_summary["coverage_pct"],
               coverage_achievable_pct=ev_summary["coverage_achievable_pct"],
               not_in_truth_pct=ev_summary["not_in_truth_pct"], spearman=ev_summary["spearman"],
               class_mean_coverage=ev_summary["class_mean_coverage"],
               camera_rms_m=ev_summary["camera_rms_m"])
    row["_patch"] = (plan.predicted, ev.patch_coverage)
    return row


def format_table(rows: list[dict[str, Any]]) -> str:
    """Table 1 as Markdown."""
    stages = []
    for r in rows:
        for k in r["stage_s"]:
            if k not in stages:
                stages.append(k)
    head = ["plan", "images", "predicted %", "registered", "coverage %", "achievable cov. %",
            "not in truth %", "Spearman"] + [f"{s} s" for s in stages]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["plan"], str(r["images"]), f"{r['model_value_pct']:.1f}",
                 f"{r.get('registered', 0)}", f"{r.get('coverage_pct', 0.0):.1f}",
                 f"{r.get('coverage_achievable_pct', 0.0):.1f}",
                 f"{r.get('not_in_truth_pct', float('nan')):.1f}",
                 f"{r.get('spearman', float('nan')):.2f}"]
        cells += [f"{r['stage_s'][s]:.1f}" if s in r["stage_s"] else "-" for s in stages]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
