"""The join rule on real matches: do COLMAP's own two-view inliers, joined the predictor's
way, give the models structure from motion built?

For each plan of ``skylight model --out`` folders (their ``model/colmap/database.db``): the
models built (images per model, largest first), the connected components of the pairs with at
least ``--min-inliers`` verified inliers (joining every matched pair), and the groups
:func:`planner.recon.graph.join_groups` makes of the real inliers at each ``--join`` limit. No
prediction is involved: this tests the rule that turns matches into models, not the rule that
predicts the matches.

    .venv/bin/python benchmarks/real_inlier_joins.py out/rank_tiny out/rank_lunar_funnel \\
        out/rank_kings_bowl out/indian_model --join 60 150 400
"""

from __future__ import annotations

import argparse
from pathlib import Path


def sizes(labels) -> list[int]:
    import numpy as np

    return sorted(np.unique(labels, return_counts=True)[1].tolist(), reverse=True)[:3]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", type=Path, nargs="+")
    ap.add_argument("--join", type=float, nargs="+", default=[150.0])
    ap.add_argument("--min-inliers", type=int, default=15)
    args = ap.parse_args()

    import numpy as np

    from planner.recon.graph import join_groups
    from services.pipeline.loop_outcomes import read_outcomes

    outs = read_outcomes(args.folders, on_skip=lambda why: print(f"skipped: {why}"))
    head = f"{'pit':<16} {'plan':<20} {'built':<14} {'pairs >= ' + str(args.min_inliers):<14}"
    print(head + "".join(f" {'join ' + format(j, 'g'):<14}" for j in args.join))
    hits = {j: 0 for j in args.join}
    cc_hits = 0
    n = 0
    for o in outs:
        if o.pairs is None:
            continue
        n += 1
        imgs = np.unique(o.images)
        local = np.searchsorted(imgs, o.pairs[:, :2])
        built = [int(c) for c in np.bincount(o.model[o.model >= 0])] if (o.model >= 0).any() \
            else []
        built = sorted(built, reverse=True)[:3]
        strong = o.pairs[:, 2] >= args.min_inliers
        cc = join_groups(imgs.size, local[strong, 0], local[strong, 1],
                         np.ones(int(strong.sum())), 1.0)
        row = f"{o.pit:<16} {o.label:<20} {str(built):<14} {str(sizes(cc)):<14}"
        cc_hits += bool(built) and abs(sizes(cc)[0] - built[0]) <= 3
        for j in args.join:
            got = sizes(join_groups(imgs.size, local[:, 0], local[:, 1],
                                    o.pairs[:, 2].astype(float), j))
            row += f" {str(got):<14}"
            hits[j] += bool(built) and abs(got[0] - built[0]) <= 3
        print(row)
    print(f"pairs >= {args.min_inliers}: largest component within 3 images of the largest "
          f"model built on {cc_hits} of {n} plans")
    for j in args.join:
        print(f"join {j:g}: largest group within 3 images of the largest model built on "
              f"{hits[j]} of {n} plans")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
