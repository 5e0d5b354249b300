"""Which rim sites see the most: per site, the value in view from it over the whole mission.

A site's reach is the sum of ``best_score`` over the patches with at least one qualifying view
from any of its nodes (every division). It is an optimistic figure (a stereo pair needs two view
angles, which one site never gives a patch), but it says where a rover must be to see anything,
and so whether a pit leaves room for a team: when from one site most of the achievable value is
in view, a second rover adds little. Usage::

    PYTHONPATH=. python benchmarks/site_reach.py scenarios/kings_bowl_team.toml
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from services.pipeline.prepare import prepare


def site_reach(instance) -> np.ndarray:
    """(L,) value in view from each site over the mission."""
    reach = np.zeros(instance.n_sites)
    for s in range(instance.n_sites):
        views = [np.arange(instance.node_view_ptr[n], instance.node_view_ptr[n + 1])
                 for n in np.flatnonzero(instance.node_site == s)]
        if views:
            patches = np.unique(instance.view_patch[np.concatenate(views)])
            reach[s] = float(instance.best_score[patches].sum())
    return reach


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--cache-dir", default=".skylight-cache")
    args = ap.parse_args()
    inst = prepare(args.scenario, cache_dir=args.cache_dir).instance
    reach = site_reach(inst)
    total = float(inst.best_score.sum())
    print(f"{inst.name}: achievable {total:g}, {inst.n_sites} sites")
    print("site       azimuth  from centre   reach  % of achievable  from start")
    for s in range(inst.n_sites):
        x, y, _ = inst.site_xyz_m[s]
        print(f"{inst.site_names[s]:8s} {math.degrees(math.atan2(x, y)) % 360:7.0f} deg "
              f"{math.hypot(x, y):8.1f} m {reach[s]:7.1f} {100 * reach[s] / total:12.1f} % "
              f"{inst.distance_m[inst.start_site, s]:9.1f} m")


if __name__ == "__main__":
    main()
