"""How much memory planning an instance will take, known before anything is allocated.

A planner that runs out of memory is killed by the kernel with no plan and no message. This
module estimates the peak resident memory of a solve from the instance's *sizes* alone
(:class:`Sizes`: counts, no arrays), so a caller can refuse an instance that would not fit
the memory it is allowed, say how big it is, and name the knob to turn, before solving.

The model counts the arrays each stage holds (bytes per view, per node, per site pair) plus
the one quadratic structure left, OR-Tools' transit matrices in the routing solver (one entry
per pair of the model's nodes, for the time, distance and division dimensions, and the
element tables), bounded since the model holds at most
:data:`planner.solvers.routing.ortools_model.MAX_MODEL_NODES` candidates. The constants were
measured on the scale ladder (``scenarios/scale/``, ``skylight bench scale``) and rounded up,
so the estimate errs on the side of refusing; the estimates beside the measured peaks are in
the docs' scale results (docs/results/scale.md).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from planner.problem import Instance

#: Fraction of the machine's physical memory a solve may use when the user sets no limit.
DEFAULT_MEMORY_SHARE = 0.5

#: Resident memory of the interpreter with the planner imported, measured and rounded up
#: (docs/results/scale.md, "Timings and sizes from the code's comments").
BASE_BYTES = 150 * 2**20

#: Bytes per qualifying view held by the instance: patch (8), image (8), ratings (4 Z).
_INSTANCE_VIEW_BYTES = 16
#: Bytes per view of the scorer's per-instance index: float32 ratings (4 Z), the (patch,
#: rating) order and its keys (16), the by-patch order (8).
_INDEX_VIEW_BYTES = 24
#: Bytes per view of one RouteScorer's counters (partner counts, int64).
_SCORER_VIEW_BYTES = 8
#: The scorer's bounded working sets: partner LRU (int32) and chunked pair tests.
_SCORER_FIXED_BYTES = (1 << 23) * 4 + (1 << 20) * 80 + (1 << 22) * 8
#: Scorer copies each solver holds at its peak (current and best routes, trials, the bound).
_SCORER_COPIES = {"greedy": 2, "timewindow": 3, "routing": 6, "exact": 2}
#: Bytes per node-sized entry across the instance and the solvers' per-node arrays.
_NODE_BYTES = 400
#: Bytes per entry of the first OR-Tools transit matrix: the numpy float64 and int64 matrices
#: the routing solver keeps while building (~5 x 8), the Python list handed to
#: RegisterTransitMatrix and OR-Tools' own copy. Measured 68 B for one bare matrix and +9 B for
#: each further one (a 2,000-node model, peak RSS), rounded up.
_MATRIX_ENTRY_BYTES = 100
#: Bytes per entry of each further matrix (OR-Tools keeps every registered one), and of the
#: element tables (the departure rule's and the division credit's, one row per node).
_MATRIX_EXTRA_BYTES = 10


@dataclass(frozen=True)
class Sizes:
    """The counts that drive a solve's memory (no arrays: a hypothetical instance is fine)."""

    n_nodes: int
    n_views: int
    n_patches: int
    n_sites: int
    n_divisions: int
    n_ratings: int = 2
    n_images: int = 0
    n_candidates: int | None = None  # routing's candidate nodes; None = every node
    has_division_caps: bool = True

    def __post_init__(self) -> None:
        for name in ("n_nodes", "n_views", "n_patches", "n_sites", "n_divisions", "n_ratings",
                     "n_images"):
            if getattr(self, name) < 0:
                raise ValueError(f"Sizes.{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def of(cls, instance: Instance) -> Sizes:
        """The sizes of ``instance``, with routing's candidates bounded by what the total
        distance cap lets the rover reach from its start (a node is a candidate only then)."""
        reach = np.asarray(instance.distance_m[instance.start_site], dtype=float)
        ok = reach[instance.node_site] <= instance.max_total_distance_m + 1e-9
        return cls(n_nodes=instance.n_nodes, n_views=instance.n_views,
                   n_patches=instance.n_patches, n_sites=instance.n_sites,
                   n_divisions=instance.n_divisions, n_ratings=instance.n_ratings,
                   n_images=instance.n_images, n_candidates=int(np.count_nonzero(ok)),
                   has_division_caps=bool(math.isfinite(instance.max_distance_per_division_m)))


@dataclass(frozen=True)
class Footprint:
    """An estimate of a solve's peak resident memory, by part (bytes)."""

    solver: str
    sizes: Sizes
    parts: dict[str, int] = field(default_factory=dict)

    @property
    def total_bytes(self) -> int:
        return int(sum(self.parts.values()))

    def describe(self) -> str:
        """One line: the total and its largest parts, with the sizes that drive them."""
        s = self.sizes
        big = sorted(self.parts.items(), key=lambda kv: -kv[1])[:3]
        return (f"{self.solver} on {s.n_nodes:,} nodes and {s.n_views:,} qualifying views "
                f"needs about {format_bytes(self.total_bytes)} ("
                + ", ".join(f"{k} {format_bytes(v)}" for k, v in big) + ")")


def estimate(sizes: Sizes, solver: str) -> Footprint:
    """The estimated peak memory of solving an instance of ``sizes`` with ``solver``.

    Parameters
    ----------
    sizes : Sizes
    solver : {"greedy", "timewindow", "routing", "exact"}

    Returns
    -------
    Footprint
    """
    if solver not in _SCORER_COPIES:
        raise ValueError(f"unknown solver {solver!r}; expected one of {sorted(_SCORER_COPIES)}")
    v, n, z = sizes.n_views, sizes.n_nodes, sizes.n_ratings
    parts = {
        "interpreter": BASE_BYTES,
        "instance": v * (_INSTANCE_VIEW_BYTES + 4 * z) + n * _NODE_BYTES
                    + sizes.n_sites ** 2 * 8 * 3 + sizes.n_images * 16 + sizes.n_patches * 64,
        "scorer": v * (_INDEX_VIEW_BYTES + 4 * z) + _SCORER_FIXED_BYTES
                  + _SCORER_COPIES[solver] * (v * _SCORER_VIEW_BYTES + sizes.n_patches * 32),
    }
    if solver == "routing":
        from planner.solvers.routing.ortools_model import MAX_MODEL_NODES

        cand = sizes.n_nodes if sizes.n_candidates is None else sizes.n_candidates
        # the model holds at most MAX_MODEL_NODES candidates (ortools_model.model_nodes), plus
        # the start and the end
        entries = (min(cand, MAX_MODEL_NODES) + 2) ** 2
        # time and distance; with division caps, one division dimension and two element
        # tables per node (each table about as big as a matrix row)
        n_mats = 2 + (3 if sizes.has_division_caps else 0)
        # numpy temporaries and the Python list exist for one matrix at a time; OR-Tools keeps
        # every registered matrix and table
        parts["ortools matrices"] = entries * (_MATRIX_ENTRY_BYTES
                                                  + _MATRIX_EXTRA_BYTES * (n_mats - 1))
    return Footprint(solver=solver, sizes=sizes, parts=parts)


class MemoryBudgetError(ValueError):
    """An instance would not fit the memory the user allows; the message says what to do."""


def check_fits(footprint: Footprint, limit_bytes: int, *, knob: str = "--max-memory") -> None:
    """Refuse (raise :class:`MemoryBudgetError`) if ``footprint`` exceeds ``limit_bytes``.

    The message names the estimate, the sizes behind it, the limit and the knobs: raise the
    limit with ``knob``, or make the instance smaller (fewer rim sites or divisions).
    """
    if footprint.total_bytes <= limit_bytes:
        return
    raise MemoryBudgetError(
        f"{footprint.describe()}, over the {format_bytes(limit_bytes)} allowed. "
        f"Raise the limit with {knob} SIZE, or plan a smaller instance: wider [sites] "
        f"spacing_m, fewer [mission] n_divisions, or larger [patches] size_m")


def machine_memory_bytes() -> int:
    """Physical memory of this machine (0 if unknown)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0


def default_limit_bytes() -> int:
    """:data:`DEFAULT_MEMORY_SHARE` of physical memory, and never above an address-space
    limit already set on this process (``ulimit -v``)."""
    limit = int(DEFAULT_MEMORY_SHARE * machine_memory_bytes()) or 4 * 2**30
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft not in (resource.RLIM_INFINITY, -1) and soft > 0:
            limit = min(limit, int(soft))
    except (ImportError, ValueError, OSError):
        pass
    return limit


_UNITS = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def parse_bytes(text: str) -> int:
    """``"4G"``, ``"512M"``, ``"1.5GiB"``, ``"2000000"`` -> bytes (binary units)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([KMGT]?)(i?B)?\s*", str(text), flags=re.I)
    if not m:
        raise ValueError(f"memory size {text!r}: expected a number with an optional unit "
                         "K, M, G or T (e.g. 4G, 512M)")
    value = float(m.group(1)) * _UNITS[m.group(2).upper()]
    if value <= 0:
        raise ValueError(f"memory size {text!r} must be > 0")
    return int(value)


def format_bytes(n: float) -> str:
    """Bytes as a short human figure (binary units)."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"
