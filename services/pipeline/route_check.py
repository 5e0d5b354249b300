"""The independent route check of a plan on a scenario with interior sites.

The planner's traverse decides which legs exist and how long they are
(:func:`planner.sites.build_traverse`); this re-derives them from the prior surface alone
(:func:`planner.drive.check_route`) for the legs a plan drives: every leg within the rover's
slope limits in its direction, clear of drops, no longer than the planner charged, and the
whole route within the drive budget.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.pipeline import convert


def route_check(prep: Any, nodes: list[int] | tuple[int, ...], from_site: int | None = None,
                budget_m: float | None = None) -> dict[str, Any] | None:
    """The check of the plan ``nodes`` on ``prep`` (a ``Prepared``), JSON-able; None for a
    rim-only scenario (no interior sites: its legs are straight lines outside the rim).
    ``from_site`` and ``budget_m``: a plan made from a mission state (the rover's site and the
    drive budget left); default the instance's start and its whole budget."""
    from planner.drive import check_route
    from planner.terrain import build_pit_model

    inst, geo, s = prep.instance, prep.geometry, prep.scenario
    inner_names = set(inst.meta.get("interior_names", ()))
    if not getattr(s.sites, "interior", False):
        return None
    model = build_pit_model(convert.prior_of(s, prep.scenario_path))
    limits = convert.drive_limits_of(s, prep.scenario_path)
    interior = np.array([n in inner_names for n in geo.site_names], dtype=bool)
    start = int(inst.start_site) if from_site is None else int(from_site)
    budget = float(inst.max_total_distance_m) if budget_m is None else float(budget_m)
    seq = [start] + [int(inst.node_site[n]) for n in nodes]
    seq = [x for k, x in enumerate(seq) if k == 0 or x != seq[k - 1]]
    claimed = [float(inst.distance_m[a, b]) for a, b in zip(seq[:-1], seq[1:], strict=True)]
    res = check_route(model, geo.site_xyz_m, geo.traverse_edges, interior, seq, claimed, limits,
                      max_total_m=budget)
    names = geo.site_names
    return {"ok": res.ok, "problems": list(res.problems), "legs": len(res.legs),
            "interior_sites_visited": sorted({names[x] for x in seq if interior[x]}),
            "deepest_site_z_m": float(min(geo.site_xyz_m[x, 2] for x in seq)),
            "driven_m": res.total_m, "budget_m": budget,
            "steepest_up_deg": res.steepest_up_deg,
            "steepest_down_deg": res.steepest_down_deg,
            "limit_up_deg": limits.max_slope_up_deg, "limit_down_deg": limits.max_slope_down_deg}


def format_route_check(label: str, rc: dict[str, Any]) -> str:
    verdict = "ok" if rc["ok"] else "FAILED: " + "; ".join(rc["problems"])
    return (f"route check {label}: {verdict} ({rc['legs']} legs, "
            f"{len(rc['interior_sites_visited'])} interior sites, deepest site z "
            f"{rc['deepest_site_z_m']:.1f} m; driven {rc['driven_m']:.1f} of "
            f"{rc['budget_m']:.0f} m; steepest climb {rc['steepest_up_deg']:.1f} deg (limit "
            f"{rc['limit_up_deg']:g}), descent {rc['steepest_down_deg']:.1f} deg (limit "
            f"{rc['limit_down_deg']:g}))")
