"""Would the match rule adapt to a pit from its first images? An offline test.

For each ``skylight model --out`` folder: take one plan's verified pairs (``--source``, default
the OPTWIND greedy plan, the smallest of Table 1 as a stand-in for a mission's first images),
shift the repository's match-rule intercept by their mean residual of ``ln(1 + inliers)``, and
judge the folder's other plans with and without the shift
(:func:`planner.recon.calibrate.evaluate`). Nothing is written.

    .venv/bin/python benchmarks/recon_intercept_adaptation.py out/builtin/mars_skylight \\
        out/builtin/indian_tunnel out/rank_tiny out/rank_kings_bowl out/rank_lunar_funnel \\
        out/builtin/lacus_mortis out/builtin/marius_hills
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", type=Path, nargs="+")
    ap.add_argument("--source", default="greedy-optwind")
    ap.add_argument("--params", type=Path,
                    default=Path("scenarios/params/reconstructability.toml"))
    args = ap.parse_args()

    import numpy as np

    from planner.recon.calibrate import evaluate, match_residuals
    from planner.recon.params import ReconParams
    from services.pipeline.loop_outcomes import read_outcomes

    base = ReconParams.from_file(args.params)
    for folder in args.folders:
        outs = [o for o in read_outcomes([folder], on_skip=lambda why: None)
                if o.pairs is not None]
        src = [o for o in outs if o.label == args.source] or outs[:1]
        if not src or len(outs) < 4:
            print(f"{folder}: too few plans with verified pairs")
            continue
        res = match_residuals(src[0], base.match)
        shift = float(np.mean(res))
        adapted = replace(base, match=replace(base.match,
                                              intercept=base.match.intercept + shift))
        rest = [o for o in outs if o is not src[0]]
        for name, p in (("file", base), ("adapted", adapted)):
            r = evaluate(rest, p)
            pit = rest[0].pit
            print(f"{pit:<14} {name:<8} shift {shift:+.2f} from {src[0].label} "
                  f"({res.size} pairs): Spearman {r['pits'][pit]['spearman']:.2f}, largest "
                  f"error {r['pits'][pit]['max_abs_error_pct']:.1f}, mean "
                  f"{r['mean_abs_error_pct']:.1f}, within 10: {r['within_10_points']} of "
                  f"{len(rest)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
