"""The hard limits as flown: what the rover's own log says it did, against the instance.

A plan check says whether the plans were valid; this says whether the rover stayed inside
the limits whatever it was told: the total drive budget, each division's distance cap, each
image inside its node's time window, and nothing done at night (no image in a division with
the sun down, no driving then). Any breach fails the run (``services.missions.mission_audit``),
in the report and in the exit code of ``skylight mission``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from planner.feasibility import division_of
from planner.problem import Instance
from schemas.messages import ImageReport, RoverState

#: Metres (or seconds) by which a figure may pass its limit before it is a breach (rounding of
#: the rover's own arithmetic, never a real leg).
TOL = 1e-3


def hard_limit_breaches(inst: Instance, reports: Sequence[tuple[Any, Any]],
                        final_odometer_m: float | None = None) -> list[str]:
    """Every breach of a hard limit in a rover log, as sentences (empty: none).

    Parameters
    ----------
    inst : Instance
    reports : sequence of (row, message)
        The rover log's reports in seq order (``RoverLog.reports``): ``row.t_s`` is the true
        mission time, the message a ``RoverState`` or an ``ImageReport``.
    final_odometer_m : float or None
        The rover's odometer at the end (its last snapshot), when known.
    """
    out: list[str] = []
    budget = float(inst.max_total_distance_m)
    states = [(float(r.t_s), m) for r, m in reports if isinstance(m, RoverState)]
    odo_end = max([m.odometer_m for _t, m in states] + [final_odometer_m or 0.0])
    if odo_end > budget + TOL:
        out.append(f"distance: odometer {odo_end:.1f} m passes the drive budget "
                   f"max_total_distance_m = {budget:.1f} m")
    cap = float(inst.max_distance_per_division_m)
    if math.isfinite(cap) and states:
        by_div: dict[int, tuple[float, float]] = {}
        before = 0.0
        for t, m in sorted(states, key=lambda x: x[0]):
            d = division_of(inst, min(t, inst.n_divisions * inst.division_length_s - 1e-9))
            lo, hi = by_div.get(d, (before, before))
            by_div[d] = (lo, max(hi, m.odometer_m))
            before = max(before, m.odometer_m)
        for d, (lo, hi) in sorted(by_div.items()):
            if hi - lo > cap + TOL:
                out.append(f"division {d}: drove {hi - lo:.1f} m, past the division cap "
                           f"max_distance_per_division_m = {cap:.1f} m")
    site_index = {name: i for i, name in enumerate(inst.site_names)}
    first_start: dict[int, float] = {}
    for r, m in reports:
        if not isinstance(m, ImageReport):
            continue
        t = float(r.t_s)
        d = division_of(inst, t)
        if not inst.division_sun_up[d]:
            out.append(f"night: image {m.image_id} taken at t={t:.0f}s, in division {d} with "
                       "the sun down")
            continue
        site = site_index.get(m.site)
        n = inst.node_index(d, site) if site is not None else -1
        if n < 0:
            out.append(f"window: image {m.image_id} at {m.site} in division {d}, where no "
                       "node is")
            continue
        first_start[n] = min(first_start.get(n, math.inf), t)
    for n, t in sorted(first_start.items()):
        lo, hi = float(inst.node_open_s[n]), float(inst.node_close_s[n])
        if not lo - TOL <= t <= hi + TOL:
            out.append(f"window: node {n} imaged from t={t:.0f}s, outside its window "
                       f"[{lo:.0f}, {hi:.0f}] s")
    for t, m in states:
        if m.mode == "driving" and t < inst.n_divisions * inst.division_length_s \
                and not inst.division_sun_up[division_of(inst, t)]:
            out.append(f"night: driving at t={t:.0f}s, in a division with the sun down")
    return out
