"""Where a planned camera stands on the true pit.

The planner puts a site's camera ``mast_height_m`` above the site's ground on the *prior*.
On the rim the truth's surround is the prior's (the truth perturbs only the pit below the
rim), but a site inside the pit can stand where the truth differs: on the talus apron at the
wall foot (up to ``talus_height_m`` above the prior's floor), on rubble or a boulder. The
rover drives to the site's x, y and stands on whatever ground is there, so the rendered
camera must stand on the true surface: :func:`true_ground_z_m` finds it.
"""

from __future__ import annotations

import numpy as np
import trimesh

#: How far above the prior ground the true ground is looked for, metres: more than any apron
#: or boulder the truth builds (talus up to 8 m, boulders up to 2.5 m in the built-in
#: scenarios), and no more, so that a rough wall beside a site is not taken for its ground.
SEARCH_M = 12.0


def true_ground_z_m(truth_mesh: trimesh.Trimesh, xy_m: np.ndarray,
                    prior_z_m: np.ndarray, search_m: float = SEARCH_M) -> np.ndarray:
    """(N,) height of the true ground at each (N, 2) point: the first upward-facing surface a
    vertical line meets coming down from ``search_m`` above the prior ground (a boulder's top,
    the apron's surface, the floor). Interior sites have nothing above them on the prior
    (:mod:`planner.drive`), and the truth only perturbs the prior, so the first such surface is
    the ground. ``prior_z_m`` where the line meets none within ``2 * search_m``."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    z0 = np.asarray(prior_z_m, dtype=float).reshape(-1)
    out = z0.copy()
    if len(xy) == 0:
        return out
    origins = np.c_[xy, z0 + search_m]
    down = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    locs, ray, tri = truth_mesh.ray.intersects_location(origins, down, multiple_hits=True)
    if len(ray) == 0:
        return out
    facing_up = np.asarray(truth_mesh.face_normals)[tri, 2] > 0
    keep = facing_up & (locs[:, 2] >= z0[ray] - search_m)
    best = np.full(len(xy), -np.inf)
    np.maximum.at(best, ray[keep], locs[keep, 2])
    found = np.isfinite(best)
    out[found] = best[found]
    return out
