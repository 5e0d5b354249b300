"""Which images end up in one model: groups joined by enough matches between them.

Structure from motion grows a model from one image pair by registering images that have
enough matches with the images already in it, from any of them; a model built apart from
another joins it only when enough matches link the two. So the models of a set of images
are taken as the finest partition in which no two groups share ``limit`` or more matches
(summed over their image pairs): start from single images and join any two groups whose
summed weight reaches the limit, until none does. That partition is unique (joining never
lowers the weight between two groups, so a join valid once stays valid), whatever the order
of the joins; :func:`join_groups` finds it. The graph is small (a plan's images).
"""

from __future__ import annotations

import numpy as np


def join_groups(n: int, a: np.ndarray, b: np.ndarray, w: np.ndarray, limit: float,
                start: np.ndarray | None = None) -> np.ndarray:
    """(n,) group label of each of ``n`` vertices, given weighted edges (a, b, w >= 0): the
    finest partition coarser than ``start`` (labels, default every vertex alone) in which no
    two groups have summed weight ``>= limit`` between them. ``start`` must already be such a
    partition of its own vertices' edges among themselves, or be refined by the answer. Labels
    are the smallest vertex of each group, so equal graphs label equally."""
    root = np.arange(n, dtype=np.int64) if start is None else np.asarray(start, np.int64).copy()
    members: dict[int, list[int]] = {}
    for v, r in enumerate(root.tolist()):
        members.setdefault(r, []).append(v)
    nbr: dict[int, dict[int, float]] = {r: {} for r in members}
    for x, y, z in zip(np.asarray(a, dtype=np.int64).tolist(),
                       np.asarray(b, dtype=np.int64).tolist(),
                       np.asarray(w, dtype=float).tolist(), strict=True):
        rx, ry = int(root[x]), int(root[y])
        if rx == ry or z <= 0:
            continue
        s = nbr[rx].get(ry, 0.0) + z
        nbr[rx][ry] = s
        nbr[ry][rx] = s
    todo = [(x, y) for x, d in nbr.items() for y, s in d.items() if x < y and s >= limit]
    lab = {r: r for r in members}  # a group's current root (joined groups point on)

    def find(r: int) -> int:
        while lab[r] != r:
            lab[r] = lab[lab[r]]
            r = lab[r]
        return r

    while todo:
        x, y = todo.pop()
        x, y = find(x), find(y)
        if x == y or nbr[x].get(y, 0.0) < limit:
            continue
        if len(members[x]) < len(members[y]):
            x, y = y, x
        lab[y] = x
        members[x] += members.pop(y)
        for u, s in nbr.pop(y).items():
            if u == x:
                continue
            del nbr[u][y]
            t = nbr[x].get(u, 0.0) + s
            nbr[x][u] = t
            nbr[u][x] = t
            if t >= limit:
                todo.append((x, u))
        nbr[x].pop(y, None)
    out = np.empty(n, dtype=np.int64)
    for vs in members.values():
        out[vs] = min(vs)
    return out


def grows_whole(ptr: np.ndarray, nbr: np.ndarray, weight: np.ndarray, removed: np.ndarray,
                limit: float) -> bool:
    """Whether the vertices not ``removed`` of a weighted CSR graph (``ptr``, ``nbr``,
    ``weight``) certainly make one group of :func:`join_groups`: grown from the first of them,
    a vertex at a time, each with summed weight ``>= limit`` to those grown before. True is
    exact (the growth is a valid sequence of joins); False means "not shown": the group may
    still be one through joins of larger groups. An empty rest counts as one group."""
    from planner.recon.kernels import grow_one_group

    return bool(grow_one_group(ptr, nbr, weight, removed, float(limit)))
