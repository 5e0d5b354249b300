"""Candidate rover sites, the traverse graph, and all-pairs shortest path lengths.

Sites come from any mix of sources (:class:`RingSites` round the rim at given standoffs,
:class:`ExplicitSites` named x/y, :class:`KmlSites` named placemarks, :class:`InteriorSites`
a grid inside the rim where the rover can drive). Every rim site keeps at least
``min_standoff_m`` outside the rim outline (closer ones are dropped and reported) and stands
on the mesh: its ground z is a downward ray's first hit. Interior sites are the grid points
:func:`planner.drive.interior_candidates` keeps (slope, edge clearance, overhead).

The traverse graph joins sites within ``neighbour_radius_m`` and/or explicit edges. Between
two rim sites an edge is the straight line and may not cross the pit (its segment must not
meet the rim polygon), both ways. An edge with an interior end follows the prior surface
(:func:`planner.drive.surface_legs`): its length is the surface length and each direction
exists only within the rover's slope limits, so the graph is directed and ``distance_m[a, b]``
(a -> b) may differ from ``distance_m[b, a]``. Path lengths are directed Dijkstra.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import LineString, Polygon

from planner.drive import DriveLimits, interior_candidates, surface_legs
from planner.pit_model import ground_z_m
from planner.terrain import PitModel


@dataclass(frozen=True)
class RingSites:
    """Sites every ``spacing_m`` along rings ``standoffs_m`` outside the rim outline.

    Names are ``{prefix}{ring}_{k:02d}`` (ring 1 is the first standoff), numbered clockwise
    from north.
    """

    standoffs_m: tuple[float, ...] = (5.0,)
    spacing_m: float = 8.0
    prefix: str = "R"

    def __post_init__(self) -> None:
        if not self.standoffs_m or any(not s > 0 for s in self.standoffs_m):
            raise ValueError(f"RingSites: standoffs_m must be one or more distances > 0, got "
                             f"{self.standoffs_m}")
        if not self.spacing_m > 0:
            raise ValueError(f"RingSites: spacing_m must be > 0, got {self.spacing_m}")


@dataclass(frozen=True, eq=False)
class ExplicitSites:
    """Named sites at x, y site-frame metres (e.g. E1..E14, W1..W10)."""

    names: tuple[str, ...]
    xy_m: np.ndarray  # (L, 2)

    def __post_init__(self) -> None:
        xy = np.asarray(self.xy_m, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] != len(self.names):
            raise ValueError(f"ExplicitSites: xy_m must have shape ({len(self.names)}, 2) for "
                             f"{len(self.names)} names, got {xy.shape}")
        if not np.all(np.isfinite(xy)):
            raise ValueError("ExplicitSites: xy_m has non-finite coordinates")


@dataclass(frozen=True)
class KmlSites:
    """Named point placemarks of a KML file, about the site (pit centre) latitude/longitude."""

    path: Path
    site_lat_deg: float
    site_lon_deg: float
    body: str = "moon"


@dataclass(frozen=True)
class InteriorSites:
    """Sites on a square grid ``spacing_m`` apart inside the rim outline where the rover can
    stand (:func:`planner.drive.interior_candidates`); named ``{prefix}{k:03d}`` in grid order
    (rows south to north, west to east within a row)."""

    spacing_m: float = 10.0
    limits: DriveLimits = DriveLimits()
    prefix: str = "I"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.spacing_m) and self.spacing_m > 0):
            raise ValueError(f"InteriorSites: spacing_m must be > 0, got {self.spacing_m}")


SiteSource = RingSites | ExplicitSites | KmlSites | InteriorSites


@dataclass(frozen=True)
class SiteParams:
    sources: tuple[SiteSource, ...] = (RingSites(),)
    min_standoff_m: float = 2.0  # sites closer than this to the rim outline are dropped

    def __post_init__(self) -> None:
        if not self.sources:
            raise ValueError("SiteParams: sources is empty; give at least one site source")
        if not (np.isfinite(self.min_standoff_m) and self.min_standoff_m >= 0):
            raise ValueError(f"SiteParams: min_standoff_m must be >= 0, got "
                             f"{self.min_standoff_m}")


@dataclass(frozen=True, eq=False)
class Sites:
    """L candidate sites. xyz_m (L, 3) ground points in the site frame; names unique.

    dropped: names of candidates removed for standing closer than the minimum standoff to
    the rim (or inside it).
    """

    names: tuple[str, ...]
    xyz_m: np.ndarray
    dropped: tuple[str, ...] = ()
    interior: np.ndarray | None = None  # (L,) bool: inside the rim outline; None = none are
    interior_rejected: dict[str, int] = field(default_factory=dict)  # grid points left out, by reason

    @property
    def interior_mask(self) -> np.ndarray:
        return (np.zeros(len(self.names), dtype=bool) if self.interior is None
                else np.asarray(self.interior, dtype=bool))

    def __len__(self) -> int:
        return len(self.names)

    @property
    def n_dropped(self) -> int:
        return len(self.dropped)

    def index(self, name: str) -> int:
        """Index of site ``name``; ``ValueError`` listing the valid names if there is none."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"no site named {name!r}; valid sites: "
                             f"{', '.join(self.names)}") from None


def make_sites(model: PitModel, params: SiteParams) -> Sites:
    """All candidate sites of ``params.sources`` standing on ``model``'s surface.

    Raises ``ValueError`` if two sites share a name or a site lies outside the modelled
    surface (beyond the mesh's surround).
    """
    names: list[str] = []
    xy_parts: list[np.ndarray] = []
    rim = Polygon(model.rim_xy_m)
    inner_names: list[str] = []
    inner_xyz: list[np.ndarray] = []
    rejected: dict[str, int] = {}
    for source in params.sources:
        if isinstance(source, InteriorSites):
            cand = interior_candidates(model, source.spacing_m, source.limits)
            keep_i = np.flatnonzero(cand.kept)
            inner_names += [f"{source.prefix}{k:03d}" for k in range(1, len(keep_i) + 1)]
            inner_xyz.append(np.c_[cand.xy_m[keep_i], cand.z_m[keep_i]])
            for reason, count in cand.counts().items():
                if reason != "kept":
                    rejected[reason] = rejected.get(reason, 0) + count
            continue
        n, xy = _source_xy(source, rim)
        names += n
        xy_parts.append(xy)
    xy = np.concatenate(xy_parts) if xy_parts else np.zeros((0, 2))
    every = names + inner_names
    dup = sorted({n for n in every if every.count(n) > 1})
    if dup:
        raise ValueError(f"site names must be unique; repeated: {', '.join(dup)}")
    pts = shapely.points(xy)
    too_close = shapely.contains(rim, pts) | (shapely.distance(rim.exterior, pts)
                                             < params.min_standoff_m)
    keep = ~too_close
    dropped = tuple(n for n, c in zip(names, too_close, strict=True) if c)
    names = [n for n, k in zip(names, keep, strict=True) if k]
    xy = xy[keep]
    z = ground_z_m(model, xy)
    missing = np.flatnonzero(np.isnan(z))
    if missing.size:
        bad = ", ".join(f"{names[i]} at ({xy[i, 0]:.1f}, {xy[i, 1]:.1f})" for i in missing[:5])
        raise ValueError(f"sites outside the modelled surface (surround radius "
                         f"{model.surround_radius_m:.1f} m): {bad}")
    if not any(isinstance(src, InteriorSites) for src in params.sources):
        return Sites(names=tuple(names), xyz_m=np.c_[xy, z], dropped=dropped)
    xyz = np.concatenate([np.c_[xy, z], *inner_xyz]) if inner_xyz else np.c_[xy, z]
    interior = np.r_[np.zeros(len(names), dtype=bool), np.ones(len(inner_names), dtype=bool)]
    return Sites(names=tuple(names + inner_names), xyz_m=xyz, dropped=dropped,
                 interior=interior, interior_rejected=rejected)


def _source_xy(source: SiteSource, rim: Polygon) -> tuple[list[str], np.ndarray]:
    if isinstance(source, RingSites):
        return _ring_xy(source, rim)
    if isinstance(source, ExplicitSites):
        return list(source.names), np.asarray(source.xy_m, dtype=float)
    if isinstance(source, KmlSites):
        from planner.kml import read_points_m

        names, xy = read_points_m(source.path, source.site_lat_deg, source.site_lon_deg,
                                  source.body)
        return list(names), xy
    raise ValueError(f"unknown site source {type(source).__name__}; expected RingSites, "
                     "ExplicitSites, KmlSites or InteriorSites")


def _ring_xy(source: RingSites, rim: Polygon) -> tuple[list[str], np.ndarray]:
    names, parts = [], []
    for r, standoff in enumerate(source.standoffs_m, start=1):
        ring = rim.buffer(standoff, quad_segs=16).exterior
        n = max(3, int(round(ring.length / source.spacing_m)))
        pts = shapely.get_coordinates(
            shapely.line_interpolate_point(ring, np.arange(n) * ring.length / n))
        order = np.argsort(np.degrees(np.arctan2(pts[:, 0], pts[:, 1])) % 360.0, kind="stable")
        parts.append(pts[order])
        names += [f"{source.prefix}{r}_{k:02d}" for k in range(1, n + 1)]
    return names, np.concatenate(parts)


# ----- traverse --------------------------------------------------------------------------


@dataclass(frozen=True)
class TraverseParams:
    """How sites connect. Neighbour edges join every pair within ``neighbour_radius_m``
    (0 = none); ``edges`` adds named pairs, with ``edge_lengths_m`` (same order) when the
    drivable path is longer than the straight line. Lengths default to the 3-D straight line
    between ground points. No edge may come within ``pit_clearance_m`` of the rim outline.
    """

    neighbour_radius_m: float = 15.0
    edges: tuple[tuple[str, str], ...] = ()
    edge_lengths_m: tuple[float, ...] | None = None
    pit_clearance_m: float = 0.0

    def __post_init__(self) -> None:
        if not (self.neighbour_radius_m >= 0):
            raise ValueError(f"TraverseParams: neighbour_radius_m must be >= 0, got "
                             f"{self.neighbour_radius_m}")
        if self.edge_lengths_m is not None:
            if len(self.edge_lengths_m) != len(self.edges):
                raise ValueError(f"TraverseParams: {len(self.edge_lengths_m)} edge_lengths_m "
                                 f"for {len(self.edges)} edges; expected one length per edge")
            if any(not (x > 0 and np.isfinite(x)) for x in self.edge_lengths_m):
                raise ValueError("TraverseParams: edge_lengths_m must all be finite and > 0")
        if not self.pit_clearance_m >= 0:
            raise ValueError(f"TraverseParams: pit_clearance_m must be >= 0, got "
                             f"{self.pit_clearance_m}")


@dataclass(frozen=True, eq=False)
class Traverse:
    """The traverse graph and its all-pairs shortest path lengths (Dijkstra).

    edges (E, 2) int: site pairs joined in at least one direction (a < b); edge_length_m (E,);
    distance_m (L, L), ``distance_m[a, b]`` the shortest drive from a to b, inf where there is
    none (directed: with interior sites it may differ from ``distance_m[b, a]``);
    unreachable: names of sites that cannot be reached from the start site.
    start: index of the start site; rejected_edges (R, 2) int: candidate pairs left out
    because their segment crosses the pit or, with an interior end, the surface is too steep
    both ways or near a drop. arcs (A, 2) int, arc_length_m (A,): the drivable directions
    (a -> b), both directions of every edge when no site is interior.
    """

    edges: np.ndarray
    edge_length_m: np.ndarray
    distance_m: np.ndarray
    unreachable: tuple[str, ...]
    start: int = 0
    rejected_edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    arcs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    arc_length_m: np.ndarray = field(default_factory=lambda: np.zeros(0))


def build_traverse(sites: Sites, model: PitModel, params: TraverseParams,
                   start_site_name: str, limits: DriveLimits | None = None) -> Traverse:
    """Traverse graph over ``sites`` avoiding the pit, and all-pairs Dijkstra path lengths.

    ``limits`` (the rover's slopes and clearances) decides the edges with an interior end
    (:func:`planner.drive.surface_legs`); it is needed when ``sites`` has interior sites.

    Raises ``ValueError`` if the start site or an explicit edge's site does not exist (naming
    it and listing the valid names) or an explicit edge crosses the pit.
    """
    start = sites.index(start_site_name)
    xyz = np.asarray(sites.xyz_m, dtype=float)
    n = len(sites)
    inner = sites.interior_mask
    if inner.any() and limits is None:
        raise ValueError("build_traverse: interior sites need the rover's drive limits")
    rim = Polygon(model.rim_xy_m)
    keep_out = rim.buffer(params.pit_clearance_m) if params.pit_clearance_m > 0 else rim

    cand: list[tuple[int, int]] = []
    if params.neighbour_radius_m > 0 and n > 1:
        i, j = np.triu_indices(n, k=1)
        near = np.linalg.norm(xyz[i, :2] - xyz[j, :2], axis=1) <= params.neighbour_radius_m
        cand = list(zip(i[near].tolist(), j[near].tolist(), strict=True))
    explicit_len: dict[tuple[int, int], float] = {}
    for k, (a, b) in enumerate(params.edges):
        ia, ib = sites.index(a), sites.index(b)
        if ia == ib:
            raise ValueError(f"traverse edge {a!r}-{b!r} joins a site to itself")
        if inner[ia] or inner[ib]:
            raise ValueError(f"traverse edge {a!r}-{b!r}: explicit edges join rim sites only; "
                             "interior sites are joined by neighbour_radius_m on the surface")
        key = (min(ia, ib), max(ia, ib))
        seg = LineString([xyz[ia, :2], xyz[ib, :2]])
        if keep_out.intersects(seg):
            raise ValueError(f"traverse edge {a!r}-{b!r} crosses the pit (its straight segment "
                             "meets the rim outline); route it through intermediate sites")
        explicit_len[key] = (params.edge_lengths_m[k] if params.edge_lengths_m is not None
                             else float(np.linalg.norm(xyz[ia] - xyz[ib])))

    pairs = np.array(cand, dtype=np.int64).reshape(-1, 2)
    on_surface = inner[pairs[:, 0]] | inner[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    rim_pairs, surf_pairs = pairs[~on_surface], pairs[on_surface]
    if len(rim_pairs):
        lines = shapely.linestrings(np.stack([xyz[rim_pairs[:, 0], :2],
                                              xyz[rim_pairs[:, 1], :2]], 1))
        crosses = shapely.intersects(keep_out, lines)
    else:
        crosses = np.zeros(0, bool)
    lengths = {(int(a), int(b)): float(np.linalg.norm(xyz[a] - xyz[b]))
               for a, b in rim_pairs[~crosses]}
    lengths.update(explicit_len)  # a given length wins over the straight line
    arc_len: dict[tuple[int, int], float] = {}
    for (ia, ib), d in lengths.items():
        arc_len[(ia, ib)] = arc_len[(ib, ia)] = d
    rejected = [rim_pairs[crosses]]
    if len(surf_pairs):
        assert limits is not None
        legs = surface_legs(model, xyz[surf_pairs[:, 0]], xyz[surf_pairs[:, 1]], limits)
        for (ia, ib), ab, ba, d in zip(surf_pairs.tolist(), legs.ok_ab, legs.ok_ba,
                                       legs.length_m, strict=True):
            if ab:
                arc_len[(ia, ib)] = float(d)
            if ba:
                arc_len[(ib, ia)] = float(d)
            if ab or ba:
                lengths[(ia, ib)] = float(d)
        rejected.append(surf_pairs[~(legs.ok_ab | legs.ok_ba)])
    edges = np.array(sorted(lengths), dtype=np.int64).reshape(-1, 2)
    edge_len = np.array([lengths[(i, j)] for i, j in edges.tolist()], dtype=np.float64)
    arcs = np.array(sorted(arc_len), dtype=np.int64).reshape(-1, 2)
    arc_w = np.array([arc_len[(i, j)] for i, j in arcs.tolist()], dtype=np.float64)

    if inner.any():
        graph = csr_matrix((arc_w, (arcs[:, 0], arcs[:, 1])), shape=(n, n))
        dist = shortest_path(graph, method="D", directed=True)
    else:  # today's rim-only graph, bit for bit
        graph = csr_matrix((edge_len, (edges[:, 0], edges[:, 1])), shape=(n, n))
        dist = shortest_path(graph, method="D", directed=False)
    unreachable = tuple(sites.names[k] for k in np.flatnonzero(~np.isfinite(dist[start])))
    return Traverse(edges=edges, edge_length_m=edge_len, distance_m=dist,
                    unreachable=unreachable, start=start,
                    rejected_edges=np.concatenate(rejected).reshape(-1, 2),
                    arcs=arcs, arc_length_m=arc_w)
