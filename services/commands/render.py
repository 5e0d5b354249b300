"""`skylight render`: render every image of a plan from the scenario's true pit."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render", help="render a plan's images from the true pit (PNG + cameras.json)",
        description="Renders each planned image with the camera at its site, mast height, pan "
                    "and tilt, the sun at the image's own time, Embree primary and shadow rays, "
                    "the body's photometry and an albedo texture fixed to the surface. Writes "
                    "one PNG per image and cameras.json (true poses, for evaluation only).")
    p.add_argument("plan", type=Path, help="plan JSON file (skylight plan --out)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario TOML (default scenarios/<plan's scenario>.toml)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed (default 0)")
    p.add_argument("--images", default=None, metavar="A:B",
                   help="render only the plan's images A to B-1 (plan order)")
    p.add_argument("--rerun", metavar="FILE.rrd|spawn|serve",
                   help="log each rendered image under its camera (pinhole + pose) to Rerun")
    p.add_argument("--cache-dir", type=Path, default=None)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def progress(quiet: bool):
    """An ``on_progress`` callback: one line per step on stderr (nothing with ``quiet``)."""
    def on_progress(done: int, total: int, message: str) -> None:
        if not quiet:
            print(f"  [{done}/{total}] {message}", file=sys.stderr, flush=True)
    return on_progress


def load_plan_and_scenario(plan_path: Path, scenario: Path | None, cache_dir: Path | None):
    """(Prepared, wire plan) of a plan file, checked against the scenario's instance."""
    from schemas.plan import Plan as WirePlan
    from services.commands.prepare import progress_printer
    from services.commands.report import SCENARIOS_DIR
    from services.pipeline import plan_io
    from services.pipeline.errors import UserError
    from services.pipeline.prepare import prepare

    try:
        named = WirePlan.model_validate_json(plan_path.read_text()).scenario
    except FileNotFoundError:
        raise UserError(f"{plan_path}: no such plan file") from None
    except ValueError:
        named = None
    if scenario is None:
        if named is None or not (SCENARIOS_DIR / f"{named}.toml").is_file():
            raise UserError(f"{plan_path}: cannot tell which scenario it belongs to; give "
                            "--scenario FILE")
        scenario = SCENARIOS_DIR / f"{named}.toml"
    prep = prepare(scenario, cache_dir=cache_dir, on_stage=progress_printer(quiet=True))
    msg, _ = plan_io.read_plan_file(plan_path, prep.instance)
    if msg.instance_hash != prep.instance.input_hash:
        raise UserError(f"{plan_path}: made for instance {msg.instance_hash}, but {scenario} "
                        f"gives {prep.instance.input_hash}; give the --scenario it was planned for")
    return prep, msg


def parse_slice(text: str | None) -> slice | None:
    """``"A:B"`` -> slice(A, B); None -> None; anything else is a UserError."""
    from services.pipeline.errors import UserError

    if text is None:
        return None
    try:
        a, b = (int(x) if x.strip() else None for x in text.split(":"))
    except ValueError:
        raise UserError(f"--images {text!r}: expected A:B, e.g. 0:10") from None
    return slice(a, b)


def run(args: argparse.Namespace) -> int:
    from services.pipeline.model_loop import render_plan

    prep, msg = load_plan_and_scenario(args.plan, args.scenario, args.cache_dir)
    if not args.json:
        print(f"rendering {sum(len(v.images) for v in msg.visits)} images of {args.plan} ...",
              file=sys.stderr)
    r = render_plan(prep, msg, args.out, cache_dir=args.cache_dir,
                    on_progress=progress(args.json), seed=args.seed,
                    select=parse_slice(args.images))
    summary = {"images": r.n_images, "out": str(r.out_dir), "truth_s": round(r.truth_s, 3),
               "render_s": round(r.render_s, 3),
               "per_image_s": round(r.render_s / max(r.n_images, 1), 4),
               "rays": r.rays, "rays_per_s": round(r.rays / max(r.render_s, 1e-9)),
               "lit_share": round(r.lit_share, 4)}
    if args.rerun:
        from services.pipeline.model_loop import record_model

        record_model(args.rerun, r.out_dir)
        summary["rerun"] = args.rerun
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"rendered {r.n_images} images to {r.out_dir} in {r.render_s:.1f} s "
              f"({summary['per_image_s']:.2f} s each; truth {r.truth_s:.1f} s); "
              f"lit share of seen rock {r.lit_share:.0%}")
    return 0
