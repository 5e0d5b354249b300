"""Exact point-to-triangle distances, compiled: the evaluation's settling of unsure points.

The evaluation measures a model point's distance to the truth surface over the faces of its
nearest truth samples (:func:`planner.model.evaluate._surface_distance`). With hundreds of
thousands of points near the not-in-truth limit and eight faces each, trimesh's array version
of the closest-point test (``trimesh.triangles.closest_point``: temporaries of every candidate
for every region test) took half the evaluation's time. This kernel runs the same test, Ericson's
"ClosestPtPointTriangle" (Real-Time Collision Detection, 5.1.5) in trimesh's order of region
tests and with its handling of a triangle whose first two corners coincide, point by point,
keeping only the smallest distance of each point's candidates.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _min_distance(points: np.ndarray, corners: np.ndarray, faces: np.ndarray,
                  out: np.ndarray) -> None:  # pragma: no cover (compiled)
    """``out[i]``: the least distance of ``points[i]`` to the triangles ``faces[i, :]``."""
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best = np.inf
        for m in range(faces.shape[1]):
            f = faces[i, m]
            ax, ay, az = corners[f, 0, 0], corners[f, 0, 1], corners[f, 0, 2]
            bx, by, bz = corners[f, 1, 0], corners[f, 1, 1], corners[f, 1, 2]
            cx, cy, cz = corners[f, 2, 0], corners[f, 2, 1], corners[f, 2, 2]
            abx, aby, abz = bx - ax, by - ay, bz - az
            acx, acy, acz = cx - ax, cy - ay, cz - az
            apx, apy, apz = px - ax, py - ay, pz - az
            d1 = abx * apx + aby * apy + abz * apz
            d2 = acx * apx + acy * apy + acz * apz
            if d1 <= 0.0 and d2 <= 0.0:  # vertex region of A
                qx, qy, qz = ax, ay, az
            elif abx == 0.0 and aby == 0.0 and abz == 0.0:  # A = B: the segment AC
                ll = acx * acx + acy * acy + acz * acz
                t = 0.0
                if ll > 0.0:
                    t = min(max((apx * acx + apy * acy + apz * acz) / ll, 0.0), 1.0)
                qx, qy, qz = ax + t * acx, ay + t * acy, az + t * acz
            else:
                bpx, bpy, bpz = px - bx, py - by, pz - bz
                d3 = abx * bpx + aby * bpy + abz * bpz
                d4 = acx * bpx + acy * bpy + acz * bpz
                vc = d1 * d4 - d3 * d2
                cpx, cpy, cpz = px - cx, py - cy, pz - cz
                d5 = abx * cpx + aby * cpy + abz * cpz
                d6 = acx * cpx + acy * cpy + acz * cpz
                vb = d5 * d2 - d1 * d6
                va = d3 * d6 - d5 * d4
                if d3 >= 0.0 and d4 <= d3:  # vertex region of B
                    qx, qy, qz = bx, by, bz
                elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:  # edge AB
                    v = d1 / (d1 - d3)
                    qx, qy, qz = ax + v * abx, ay + v * aby, az + v * abz
                elif d6 >= 0.0 and d5 <= d6:  # vertex region of C
                    qx, qy, qz = cx, cy, cz
                elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:  # edge AC
                    w = d2 / (d2 - d6)
                    qx, qy, qz = ax + w * acx, ay + w * acy, az + w * acz
                elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:  # edge BC
                    d43 = d4 - d3
                    w = d43 / (d43 + (d5 - d6))
                    qx, qy, qz = bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
                else:  # inside the face
                    denom = 1.0 / (va + vb + vc)
                    v = vb * denom
                    w = vc * denom
                    qx, qy, qz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
            dx, dy, dz = qx - px, qy - py, qz - pz
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d < best:
                best = d
        out[i] = best


def min_distance_to_faces(points: np.ndarray, triangles: np.ndarray,
                          faces: np.ndarray) -> np.ndarray:
    """(N,) least distance of each point to its candidate triangles.

    Parameters
    ----------
    points : (N, 3) float
    triangles : (F, 3, 3) float
        Every face's corners (``trimesh.Trimesh.triangles``).
    faces : (N, k) int
        The candidate faces of each point (indices into ``triangles``).
    """
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(p.shape[0], -1)
    tri = np.ascontiguousarray(triangles, dtype=np.float64)
    if f.size and (f.min() < 0 or f.max() >= tri.shape[0]):
        raise ValueError(f"min_distance_to_faces: face indices must be in [0, {tri.shape[0]})")
    out = np.empty(p.shape[0])
    _min_distance(p, tri, f, out)
    return out
