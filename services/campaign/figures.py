"""The figures a campaign run can record, by what it runs, and which of them depend on wall
time (so they differ between two runs of the same spec, and tables are compared without them).
"""

from __future__ import annotations

RUN_KINDS = ("prepare", "plan", "mission", "model")

_PREPARE = {
    "n_patches": "surface patches",
    "n_sites": "candidate rover sites",
    "n_nodes": "OPTWIND nodes (divisions x sites)",
    "n_views": "qualifying node-patch pairs",
    "max_value": "achievable value",
    "prepare_s": "preparation wall time, s (0 from the cache)",
}
_PLAN = {
    **_PREPARE,
    "value": "plan value (planner.scoring)",
    "model_value_pct": "plan value as % of the achievable value",
    "patches_pair": "patches with a stereo pair",
    "patches_single": "patches with one view",
    "distance_m": "route length, m",
    "visits": "visits",
    "images": "images",
    "solve_time_s": "solver wall time, s",
}
_MISSION = {
    **{k: v for k, v in _PLAN.items() if k not in ("patches_pair", "patches_single")},
    "mission_value": "value of the views the rover had accepted at the end, under faults",
    "mission_model_value_pct": "the same as % of the achievable value",
    "mission_value_ratio": "mission value / offline plan value",
    "fault_free_value": "value of the fault-free run (settings.compare_fault_free)",
    "mission_distance_m": "distance driven, m",
    "images_taken": "images taken",
    "images_rejected": "images with no accepted view",
    "images_lost": "accepted images the scheduler never journaled",
    "plans_published": "plan versions published",
    "plans_failing_check": "published plans failing planner.feasibility",
    "hard_limit_breaches": "breaches of a hard limit as flown (distance, division cap, windows, night)",
    "replans": "replans",
    "replan_p50_s": "replan latency p50, wall s",
    "replan_p95_s": "replan latency p95, wall s",
    "finished": "the mission ran to its end and its log was fully acknowledged",
    "mission_wall_s": "mission wall time, s",
}
_MODEL = {
    **_PREPARE,
    **{k: _PLAN[k] for k in ("model_value_pct", "images", "solve_time_s")},
    "registered": "images registered by the reconstruction (in its largest model)",
    "models": "models (components) the reconstruction found",
    "wall_coverage_pct": "the pit's whole wall covered by the model, % (0.2 m voxels; aligned "
                         "from the rover's pose estimates)",
    "coverage_pct": "the pit's whole surface covered, %",
    "coverage_achievable_pct": "the achievable wall covered, %",
    "upper_bound_wall_coverage_pct": "whole wall covered when aligned from the true poses, %",
    "wall_coverage_04_pct": "whole wall covered at 0.4 m voxels, %",
    "not_in_truth_pct": "model points farther than a voxel from the true pit, %",
    "lit_share_under_views_pct": "true surface under credited views lit at image time, %",
    "model_wall_s": "render + reconstruct + evaluate wall time, s",
}

#: kind -> {figure: meaning}, in table order.
FIGURES: dict[str, dict[str, str]] = {
    "prepare": _PREPARE, "plan": _PLAN, "mission": _MISSION, "model": _MODEL}

#: Figures that depend on wall time (or on how loaded the machine was): left out when two
#: tables of the same campaign are compared. A lockstep mission's figures are reproducible
#: too; one on the wall clock (``clock = "wall"``) depends on the machine's load throughout.
WALL_TIME_FIGURES = frozenset({
    "prepare_s", "solve_time_s", "replan_p50_s", "replan_p95_s", "mission_wall_s",
    "model_wall_s"})

#: The run settings each kind reads (the others are left out of its spec, so changing one
#: that a kind ignores does not change its run ids).
SETTINGS_READ: dict[str, tuple[str, ...]] = {
    "prepare": (),
    "plan": ("solver", "time_limit_s", "seed", "params", "objective"),
    "mission": ("solver", "time_limit_s", "seed", "faults", "wall_s", "compare_fault_free",
                "clock", "objective"),
    "model": ("solver", "time_limit_s", "seed", "voxel_m", "dense", "plan", "thin_share",
              "matching", "pose_error_m", "pose_error_deg", "objective"),
}
