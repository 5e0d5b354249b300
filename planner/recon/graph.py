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


def join_groups(n: int, a: np.ndarray, b: np.ndarray, w: np.ndarray, limit: float
                ) -> np.ndarray:
    """(n,) group label of each of ``n`` vertices, given weighted edges (a, b, w >= 0): the
    finest partition in which no two groups have summed weight ``>= limit`` between them.
    Labels are the smallest vertex of each group, so equal graphs label equally."""
    members: dict[int, list[int]] = {v: [v] for v in range(n)}
    nbr: dict[int, dict[int, float]] = {v: {} for v in range(n)}
    for x, y, z in zip(np.asarray(a, dtype=np.int64).tolist(),
                       np.asarray(b, dtype=np.int64).tolist(),
                       np.asarray(w, dtype=float).tolist(), strict=True):
        if x == y or z <= 0:
            continue
        s = nbr[x].get(y, 0.0) + z
        nbr[x][y] = s
        nbr[y][x] = s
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

