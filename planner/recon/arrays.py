"""Distinct values by sorting: ``numpy.unique`` of plain integers (numpy 2.4 hashes them) is
far slower than a sort on a large instance's footprint keys (docs/results/objective.md,
"Distinct footprint keys by sorting")."""

from __future__ import annotations

import numpy as np


def distinct(a: np.ndarray) -> np.ndarray:
    """The sorted distinct values of ``a`` (flattened), as ``numpy.unique(a)`` gives them."""
    s = np.sort(np.asarray(a).reshape(-1))
    if s.size == 0:
        return s
    return s[np.r_[True, s[1:] != s[:-1]]]


def union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.union1d(a, b)`` by sorting."""
    return distinct(np.concatenate([np.asarray(a).reshape(-1), np.asarray(b).reshape(-1)]))
