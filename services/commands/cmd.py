"""`skylight cmd`: send an operator command to a rover's scheduler and wait for its answer."""

from __future__ import annotations

import argparse
import os
import sys

from services.commands import inputs
from services.pipeline.errors import UserError

#: Sender id the scheduler obeys by default (its configured ground id must match).
DEFAULT_GROUND_ID = "ground"


def register(subparsers: argparse._SubParsersAction) -> None:
    from services.onboard.bus import add_bus_arguments

    p = subparsers.add_parser(
        "cmd", help="send pause / resume / replan / constraints / a match-rule tuning to a "
                    "rover's scheduler",
        description="Publish a Command on skylight/<rover>/cmd as the ground id and wait for "
                    "the scheduler's Event acknowledging it (kind 'command') or refusing it "
                    "(kind 'rejected'). Exit 0 when acknowledged, 1 when refused, 2 on a "
                    "timeout or bad input.")
    p.add_argument("action", choices=("pause", "resume", "replan", "set_constraints",
                                      "tune_match"))
    p.add_argument("--rover", default="r1", help="rover id (default r1)")
    p.add_argument("--ground-id", default=os.environ.get("SKYLIGHT_GROUND_ID", DEFAULT_GROUND_ID),
                   help="sender id of this ground station (default $SKYLIGHT_GROUND_ID or "
                        f"{DEFAULT_GROUND_ID!r}); the scheduler obeys only its configured id")
    p.add_argument("--timeout", type=inputs.duration_s, default=10.0, metavar="SECONDS",
                   help="how long to wait for the acknowledgment (default 10)")
    g = p.add_argument_group("set_constraints")
    g.add_argument("--max-total-distance-m", type=inputs.nonneg_float, default=None)
    g.add_argument("--max-distance-per-division-m", type=inputs.nonneg_float, default=None)
    g.add_argument("--exclude-site", action="append", default=[], metavar="NAME")
    t = p.add_argument_group("tune_match (a scheduler under the model objective)")
    t.add_argument("--match-shift", type=float, default=None, metavar="SHIFT",
                   help="move the match rule's intercept by SHIFT from the scheduler's file "
                        "(the intercept_shift `skylight calibrate --adapt` wrote from the "
                        "images down so far; 0 restores the file's rule)")
    t.add_argument("--match-view-angle-scale", type=float, default=None, metavar="DEG",
                   help="also set the match rule's view-angle scale (the view_angle_scale_deg "
                        "of a `skylight calibrate --adapt --adapt-view-angle` file)")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from services.onboard.bus import bus_settings_from_args
    from services.onboard.ground_station import send_command

    wants = (args.max_total_distance_m is not None or args.max_distance_per_division_m is not None
             or args.exclude_site)
    if args.action == "set_constraints" and not wants:
        raise UserError("set_constraints needs --max-total-distance-m, "
                        "--max-distance-per-division-m or --exclude-site")
    if args.action != "set_constraints" and wants:
        raise UserError(f"{args.action} takes no constraint flags (use set_constraints)")
    if args.action == "tune_match" and args.match_shift is None:
        raise UserError("tune_match needs --match-shift (the intercept_shift of a "
                        "`skylight calibrate --adapt` file)")
    if args.action != "tune_match" and (args.match_shift is not None
                                        or args.match_view_angle_scale is not None):
        raise UserError(f"{args.action} takes no --match-shift (use tune_match)")
    if args.timeout <= 0:
        raise UserError(f"--timeout must be > 0 seconds, got {args.timeout}")
    constraints = None
    if args.action == "set_constraints":
        constraints = {"max_total_distance_m": args.max_total_distance_m,
                       "max_distance_per_division_m": args.max_distance_per_division_m,
                       "exclude_sites": list(args.exclude_site)}
    bus = bus_settings_from_args(args, identity=args.ground_id)
    try:
        outcome = send_command(bus, args.rover, args.action,
                               ground_id=args.ground_id, constraints=constraints,
                               match_shift=args.match_shift,
                               match_view_angle_scale_deg=args.match_view_angle_scale,
                               timeout_s=args.timeout)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if outcome.acknowledged:
        print(f"{args.rover}: {args.action} acknowledged by {outcome.by} "
              f"in {outcome.wait_s:.2f} s: {outcome.text}")
        return 0
    if outcome.refused:
        print(f"{args.rover}: {args.action} refused by {outcome.by}: {outcome.text}",
              file=sys.stderr)
        return 1
    raise UserError(f"no answer to {args.action} from rover {args.rover}'s scheduler within "
                    f"{args.timeout:g} s ({outcome.text}); is it running, and connected to the "
                    "same router (--connect)?"
                    + (f" With TLS only the 'ground' identity may command; this one is "
                       f"{bus.tls.identity!r}." if bus.tls is not None
                       and bus.tls.identity != "ground" else ""))
