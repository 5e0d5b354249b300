"""`skylight prepare`: scenario file -> OPTWIND instance, with a summary of what it holds."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from services.commands import inputs

if TYPE_CHECKING:  # the pipeline loads only when the command runs (fast CLI start-up)
    from services.prepare import Prepared, StageEvent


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
    width = max(len(r[0]) for r in rows)
    out = [f"scenario {s['scenario']}  (instance {s['instance_hash']}"
           + (", from cache" if prep.from_cache else "") + ")"]
    out += [f"  {k:<{width}}  {v}" for k, v in rows]
    out.append("  stage times (s): " + "  ".join(f"{k} {v:.3f}" for k, v in s["stage_s"].items())
               + f"  | total {s['total_s']:.3f}"
               + (f"  (cache load {s['cache_load_s']:.3f})" if prep.from_cache else ""))
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    from services.prepare import prepare

    prep = prepare(args.scenario, cache_dir=args.cache_dir, use_cache=not args.no_cache,
                   on_stage=progress_printer(quiet=args.json))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        from planner.problem import save_instance

        save_instance(prep.instance, args.out)
    if args.json:
        print(json.dumps(prep.summary))
    else:
        print(format_summary(prep))
        if args.out:
            print(f"  instance written to {args.out}")
    return 0
