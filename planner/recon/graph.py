"""Connected components of a view graph: which images can end up in one model.

Structure from motion grows a model from one image pair by adding images that match images
already in it, so images join one model only through a path of matching pairs. The graph is
small (a plan's images), so components are found by union-find with path halving.
"""

from __future__ import annotations

import numpy as np


def components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) component label of each of ``n`` vertices given edges (a, b); labels are the
    smallest vertex of each component, so equal graphs label equally."""
    parent = np.arange(n, dtype=np.int64)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = int(parent[x])
        return x

    for u, v in zip(np.asarray(a, dtype=np.int64).tolist(), np.asarray(b, dtype=np.int64).tolist(),
                    strict=True):
        ru, rv = find(u), find(v)
        if ru != rv:
            parent[max(ru, rv)] = min(ru, rv)
    return np.array([find(x) for x in range(n)], dtype=np.int64)


def connected_pieces(members: list[int], adjacency: dict[int, set[int]]) -> list[list[int]]:
    """The connected pieces of ``members`` under ``adjacency`` (edges to non-members ignored),
    each sorted, in order of their smallest member."""
    left = set(members)
    pieces: list[list[int]] = []
    for start in sorted(members):
        if start not in left:
            continue
        left.discard(start)
        piece, todo = [start], [start]
        while todo:
            for nb in adjacency.get(todo.pop(), ()):
                if nb in left:
                    left.discard(nb)
                    piece.append(nb)
                    todo.append(nb)
        pieces.append(sorted(piece))
    return pieces
