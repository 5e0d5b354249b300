"""`skylight prepare`: scenario file -> OPTWIND instance, with a summary of what it holds."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from services.commands import inputs

if TYPE_CHECKING:  # the pipeline loads only when the command runs (fast CLI start-up)
    from services.pipeline.prepare import Prepared, StageEvent


#: Stages announced on stderr when they start (those that can take more than a moment).
_SLOW_STAGES = ("lighting", "visibility", "instance")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "prepare", help="build the OPTWIND instance of a scenario and summarise it",
        description="Runs terrain -> patches -> sun -> lighting -> sites/traverse -> visibility "
                    "-> instance for a scenario TOML, caches the result under its content hash "
                    "and prints what the instance holds and how long each stage took.")
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--out", type=inputs.out_file, metavar="FILE", help="also write the instance .npz here")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-cache", action="store_true", help="recompute even if cached")
    p.add_argument("--cache-dir", type=inputs.out_dir, default=None,
                   help="cache folder (default .skylight-cache in the working directory)")
    p.set_defaults(func=run)


def progress_printer(quiet: bool = False):
    """An ``on_stage`` callback printing slow stages and warnings to stderr."""
    def on_stage(ev: StageEvent) -> None:
        if ev.status == "warning":
            print(f"warning: {ev.message}", file=sys.stderr)
        elif not quiet and ev.status == "start" and ev.stage in _SLOW_STAGES:
            print(f"  {ev.stage} ...", file=sys.stderr, flush=True)
    return on_stage


def format_summary(prep: Prepared) -> str:
    s = prep.summary
    labels = ", ".join(f"{k} {v}" for k, v in s["patches"]["by_label"].items())
    ach = s["achievable"]
    rows = [
        ("patches", f"{s['patches']['total']} ({labels})"),
        ("sites", f"{s['sites']['total']}"
                  + (f" ({len(s['sites']['unreachable'])} unreachable: "
                     f"{', '.join(s['sites']['unreachable'])})" if s["sites"]["unreachable"] else "")
                  + (f", {s['sites']['dropped_by_standoff']} dropped by the standoff"
                     if s["sites"]["dropped_by_standoff"] else "")),
        ("divisions", f"{s['divisions']['total']} ({s['divisions']['lit']} lit), "
                      f"{s['divisions']['length_s'] / 3600:.2f} h each"),
        ("nodes", f"{s['nodes']}"),
        ("images", f"{s['images']}"),
        ("visible site-patch pairs", f"{s['visible_site_patch_pairs']}"),
        ("qualifying node-patch pairs", f"{s['qualifying_node_patch_pairs']}"),
        ("achievable maximum", f"{ach['max_value']:g} (pair {ach['patches_pair']}, single only "
                               f"{ach['patches_single_only']}, none {ach['patches_none']})"),
    ]
    if "interior" in s:
        inner = s["interior"]
        rejected = ", ".join(f"{n} {k}" for k, n in sorted(inner["rejected"].items()))
        rows.append(("interior sites", f"{inner['sites']} ({inner['reachable']} reachable)"
                     + (f"; grid points left out: {rejected}" if rejected else "")))
        for label, a in (("achievable wall, with interior", inner["achievable_with"]),
                         ("achievable wall, rim only", inner["achievable_rim_only"])):
            w = max(a["wall_patches"], 1)
            rows.append((label, f"{100 * a['wall_any'] / w:.1f} % of {a['wall_patches']} wall "
                                f"patches (pair {100 * a['wall_pair'] / w:.1f} %)"))
    width = max(len(r[0]) for r in rows)
    out = [f"scenario {s['scenario']}  (instance {s['instance_hash']}"
           + (", from cache" if prep.from_cache else "") + ")"]
    out += [f"  {k:<{width}}  {v}" for k, v in rows]
    out.append("  stage times (s): " + "  ".join(f"{k} {v:.3f}" for k, v in s["stage_s"].items())
               + f"  | total {s['total_s']:.3f}"
               + (f"  (cache load {s['cache_load_s']:.3f})" if prep.from_cache else ""))
    return "\n".join(out)


# ----- the sun per division ------------------------------------------------------------------

def local_solar_time_h(sun_in_site: np.ndarray, latitude_deg: float) -> np.ndarray:
    """Local true solar time (hours, 24 per solar day; 12 at the sun's meridian transit) of
    unit sun vectors (N, 3) in the site's east-north-up frame.

    The hour angle is the sun's angle west of the local meridian about the body's spin axis:
    ``atan2(-east, up cos(lat) - north sin(lat))`` (the denominator is the component along
    the celestial equator's meridian point).
    """
    s = np.atleast_2d(np.asarray(sun_in_site, dtype=float))
    lat = np.radians(latitude_deg)
    hour_angle = np.degrees(np.arctan2(-s[:, 0], s[:, 2] * np.cos(lat) - s[:, 1] * np.sin(lat)))
    return (12.0 + hour_angle / 15.0) % 24.0


def _hhmm(hours: float) -> str:
    minutes = int(round(hours * 60)) % (24 * 60)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"


def sun_table(prep: Prepared, *, samples: int = 4000) -> dict:
    """The sun at each division's centre (UTC, local true solar time, azimuth, elevation) and
    the sunrises and sunsets within the mission, found on a fine grid of the scenario's own
    sun model and refined by bisection to a second."""
    from datetime import datetime, timedelta

    from services.pipeline import convert
    s = prep.scenario
    inst = prep.instance
    start = datetime.fromisoformat(str(inst.mission_start_utc).replace("Z", "+00:00"))
    t_mid = np.asarray(prep.geometry.division_t_s, dtype=float)
    sun = np.asarray(prep.geometry.sun_in_site, dtype=float)
    az = np.degrees(np.arctan2(sun[:, 0], sun[:, 1])) % 360.0
    el = np.degrees(np.arcsin(np.clip(sun[:, 2], -1, 1)))
    ltst = local_solar_time_h(sun, s.latitude_deg)
    rows = [{"division": k, "t_s": float(t), "utc": (start + timedelta(seconds=float(t)))
             .isoformat().replace("+00:00", "Z"), "local_solar_time": _hhmm(float(h)),
             "azimuth_deg": round(float(a), 2), "elevation_deg": round(float(e), 2)}
            for k, (t, h, a, e) in enumerate(zip(t_mid, ltst, az, el, strict=True))]
    model = convert.sun_of(s, prep.scenario_path)
    length = inst.n_divisions * inst.division_length_s
    grid = np.linspace(0.0, length, samples)

    def elevation(t: np.ndarray) -> np.ndarray:
        return np.asarray(model.directions_in_site(np.atleast_1d(t)), dtype=float)[:, 2]

    up = elevation(grid) > 0
    events = []
    for i in np.flatnonzero(up[1:] != up[:-1]):
        lo, hi = float(grid[i]), float(grid[i + 1])
        rising = bool(up[i + 1])
        while hi - lo > 1.0:
            mid = 0.5 * (lo + hi)
            if (elevation(np.array([mid]))[0] > 0) == rising:
                hi = mid
            else:
                lo = mid
        events.append({"event": "sunrise" if rising else "sunset", "t_s": round(hi, 1),
                       "utc": (start + timedelta(seconds=hi)).isoformat(timespec="seconds")
                       .replace("+00:00", "Z")})
    always = None if events else ("up" if up.all() else "down" if not up.any() else None)
    return {"divisions": rows, "events": events, "sun_all_mission": always,
            "local_solar_time": "local true solar time, 24 h per solar day of the body"}


def format_sun_table(table: dict) -> str:
    out = ["  sun per division (at its centre; LTST = local true solar time, 24 h per solar "
           "day)", "    div  UTC                    LTST   azimuth  elevation"]
    for r in table["divisions"]:
        out.append(f"    {r['division']:>3}  {r['utc'][:19]:<21}  {r['local_solar_time']}  "
                   f"{r['azimuth_deg']:7.1f}°  {r['elevation_deg']:8.1f}°")
    if table["events"]:
        out += [f"  {e['event']:<8} {e['utc']}  (t = {e['t_s'] / 3600:.2f} h)"
                for e in table["events"]]
    else:
        out.append(f"  no sunrise or sunset in the mission: the sun is "
                   f"{table['sun_all_mission']} throughout")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    from services.pipeline.prepare import prepare

    prep = prepare(args.scenario, cache_dir=args.cache_dir, use_cache=not args.no_cache,
                   on_stage=progress_printer(quiet=args.json))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        from planner.problem import save_instance

        save_instance(prep.instance, args.out)
    sun = sun_table(prep)
    if args.json:
        print(json.dumps({**prep.summary, "sun": sun}))
    else:
        print(format_summary(prep))
        print(format_sun_table(sun))
        if args.out:
            print(f"  instance written to {args.out}")
    return 0
