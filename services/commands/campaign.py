"""`skylight campaign`: run a campaign file (many plans, missions or reconstructions) on a
local process pool or on Ray, into one results table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.commands import inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "campaign", help="run a campaign: a grid or Monte Carlo of plans, missions or models",
        description="Reads a campaign file (a base scenario, the axes to vary, how to sample "
                    "them, what to run and record; see scenarios/campaigns/), runs every point "
                    "on a local process pool (default) or on Ray, and writes OUT/results."
                    "{parquet,csv} (a row per run) and each run's artefacts under "
                    "OUT/runs/<run id>/. A killed campaign continues with --resume.")
    p.add_argument("campaign", type=Path, help="campaign TOML file")
    p.add_argument("--out", type=inputs.out_dir, required=True, metavar="DIR",
                   help="output folder")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local process pool (default) or ray")
    p.add_argument("--address", default=None,
                   help="with --engine ray: an existing cluster ('auto', 'HOST:6379' or "
                        "'ray://HOST:10001'); default: start Ray on this machine")
    p.add_argument("--workers", type=inputs.int_in(1, 4096), default=None,
                   help="runs at a time on this machine (default: its CPU count; on a Ray "
                        "cluster its CPUs)")
    p.add_argument("--resume", action="store_true",
                   help="continue a campaign folder: finished runs are kept, never redone")
    p.add_argument("--retry-failed", action="store_true",
                   help="with --resume: run the failed runs again")
    p.add_argument("--dry-run", action="store_true",
                   help="list the runs (point, run id, values) and stop")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _bar(quiet: bool):
    tty = sys.stderr.isatty()
    state = {"last": 0.0}

    def show(progress) -> None:
        import time

        if quiet:
            return
        now = time.monotonic()
        if tty:
            end = "\n" if progress.remaining == 0 else ""
            print("\r" + progress.line(), end=end, file=sys.stderr, flush=True)
        elif progress.remaining == 0 or now - state["last"] >= 5.0 or progress.finished == 0:
            print(progress.line(), file=sys.stderr, flush=True)
            state["last"] = now
    return show


def run(args: argparse.Namespace) -> int:
    from services.campaign import load_campaign, make_engine, plan_specs, run_campaign
    from services.campaign.spec import CampaignError
    from services.pipeline.errors import UserError

    if args.address is not None and args.engine != "ray":
        raise UserError("--address is for --engine ray")
    if args.retry_failed and not args.resume:
        raise UserError("--retry-failed goes with --resume")
    try:
        campaign = load_campaign(args.campaign)
    except CampaignError as exc:
        raise UserError(str(exc)) from None
    if args.dry_run:
        for s in plan_specs(campaign):
            values = ", ".join(f"{k}={v}" for k, v in s.point.items())
            print(f"{s.index:>5}  {s.run_id}  {values}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    engine = make_engine(args.engine, args.workers, args.address,
                         cache_dir=str((args.out / "cache").resolve()))
    try:
        if not args.quiet:
            print(f"campaign {campaign.name}: {campaign.run} runs on {engine.name} "
                  f"({engine.workers} at a time) into {args.out}", file=sys.stderr)
        result = run_campaign(campaign, args.out, engine, resume=args.resume,
                              retry_failed=args.retry_failed, on_progress=_bar(args.quiet))
    finally:
        engine.close()
    print(f"{result.total} runs: {result.skipped} finished before, {result.done} done now, "
          f"{result.failed} failed, in {result.wall_s:.1f} s")
    print(f"  table  {result.parquet}")
    print(f"  table  {result.csv}")
    if result.failed:
        print(f"  {result.failed} runs failed this session: their rows say why (status, error)")
    return 1 if result.failed else 0
