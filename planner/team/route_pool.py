"""The routes a plain TOPTW search has seen, and the best team of them (set packing).

In a plain TOPTW (:func:`planner.team.toptw.applies`) the vehicles are identical and a
route's feasibility does not depend on the others', so any ``K`` routes that share no node
are a feasible team. The ILS visits thousands of local optima, and their routes recombine:
on pr03 with 4 routes (10 s) the routes of one search held a team of 1,215 where the search's
own best was 1,199. This is the set-partitioning step of ILS-SP (Subramanian et al. 2013,
"A hybrid algorithm for a class of vehicle routing problems"), here a packing: each distinct
node set is kept once (:class:`RoutePool`), and :func:`best_packing` finds the most valuable
``K`` of them pairwise disjoint by a depth-first search over routes in decreasing value, each
route's nodes a bitset, pruned by ``value so far + routes left x next route's value``. It is
not always run to proof: a step budget bounds it (0.05-0.15 s for 20 million steps on pools of
1,000-2,000 routes), and what it finds is only taken when it beats the search's best.
"""

from __future__ import annotations

import numba
import numpy as np

#: Steps of one packing search (about 0.1 s on this project's machines).
PACK_STEPS = 20_000_000


@numba.njit(cache=True, nogil=True)
def best_packing(masks, value, k, lower, max_steps):
    """At most ``k`` rows of ``masks`` ((P, W) uint64 node bitsets, sorted by ``value``
    decreasing) with no bit in common and the largest value sum above ``lower``.

    Returns (value sum, chosen rows padded with -1, whether the search was exhaustive); the
    value is ``lower`` and no row chosen if nothing beats it within ``max_steps``.
    """
    p_count, words = masks.shape
    best = lower
    best_sel = np.full(k, -1, dtype=np.int64)
    sel = np.full(k, -1, dtype=np.int64)
    used = np.zeros((k + 1, words), dtype=np.uint64)
    cur = np.zeros(k + 1)
    nxt = np.zeros(k + 1, dtype=np.int64)  # the next row to try at each depth
    depth = 0
    steps = 0
    while depth >= 0:
        steps += 1
        if steps > max_steps:
            return best, best_sel, False
        i = nxt[depth]
        # rows are sorted by value: none after i can lift this branch above the best
        if i >= p_count or cur[depth] + (k - depth) * value[i] <= best + 1e-9:
            depth -= 1
            continue
        nxt[depth] = i + 1
        clash = False
        for w in range(words):
            if masks[i, w] & used[depth, w]:
                clash = True
                break
        if clash:
            continue
        sel[depth] = i
        for w in range(words):
            used[depth + 1, w] = used[depth, w] | masks[i, w]
        cur[depth + 1] = cur[depth] + value[i]
        if cur[depth + 1] > best + 1e-9:
            best = cur[depth + 1]
            best_sel[:] = -1
            best_sel[:depth + 1] = sel[:depth + 1]
        if depth + 1 < k:
            nxt[depth + 1] = i + 1
            depth += 1
    return best, best_sel, True


class RoutePool:
    """Distinct routes (by node set) of one plain TOPTW, each feasible on its own.

    Parameters
    ----------
    prize : (n,) float
        Each node's prize (the kernels' local candidates).
    seed : int
        Seed of the node keys that identify a node set (a sum of random 64-bit keys: the same
        set in any order has the same key).
    """

    def __init__(self, prize: np.ndarray, seed: int = 0) -> None:
        self.prize = np.asarray(prize, dtype=float)
        n = self.prize.shape[0]
        self.words = max((n + 63) // 64, 1)
        rng = np.random.default_rng(seed)
        self._key = np.asarray(rng.integers(1, 2**63, size=n, dtype=np.uint64))
        self._seen: set[int] = set()
        self.routes: list[np.ndarray] = []
        self._masks = np.zeros((64, self.words), dtype=np.uint64)
        self._value = np.zeros(64)

    def __len__(self) -> int:
        return len(self.routes)

    def add(self, rows: np.ndarray, lengths: np.ndarray) -> int:
        """Add the routes ``rows[i, :lengths[i]]`` not yet held; returns how many were new."""
        new = 0
        for i in range(rows.shape[0]):
            nodes = rows[i, :lengths[i]]
            if nodes.shape[0] == 0:
                continue
            key = int(self._key[nodes].sum(dtype=np.uint64))  # wraps: a set hash
            if key in self._seen:
                continue
            self._seen.add(key)
            at = len(self.routes)
            if at == self._masks.shape[0]:
                self._masks = np.concatenate([self._masks, np.zeros_like(self._masks)])
                self._value = np.concatenate([self._value, np.zeros_like(self._value)])
            np.bitwise_or.at(self._masks[at], nodes // 64,
                             np.left_shift(np.uint64(1), (nodes % 64).astype(np.uint64)))
            self._value[at] = float(self.prize[nodes].sum())
            self.routes.append(nodes.copy())
            new += 1
        return new

    def best_team(self, k: int, lower: float,
                  max_steps: int = PACK_STEPS) -> tuple[list[list[int]] | None, float]:
        """The most valuable ``k`` or fewer pooled routes with no node twice, if worth more
        than ``lower`` (else ``None``), and its value."""
        size = len(self.routes)
        if size == 0 or k < 1:
            return None, lower
        order = np.argsort(-self._value[:size], kind="mergesort")
        value, sel, _ = best_packing(self._masks[order], self._value[order], k, float(lower),
                                     max_steps)
        chosen = [self.routes[int(order[i])].tolist() for i in sel if i >= 0]
        if not chosen:
            return None, lower
        return chosen, float(value)
