"""Driving on the prior surface: where the rover may stand inside the rim and which legs it may
drive, in which direction.

A rim-only scenario never needs this module: its sites stand on the surrounding surface and
its legs are straight lines that keep out of the rim outline (:mod:`planner.sites`). Sites
*inside* the rim outline (a ramp, a terrace, the floor) stand on the pit's own surface, and
a leg to or from one follows the surface:

- **Profile.** A leg's straight horizontal segment is sampled every ``sample_step_m`` and
  each sample is put on the prior (:func:`planner.pit_model.ground_z_m`, a downward ray); its
  length is the sum of the 3-D steps between samples.
- **Slope, per direction.** Driving a -> b, every step's slope ``atan(dz / dh)`` must be at
  most ``max_slope_up_deg`` where it climbs and at most ``max_slope_down_deg`` where it
  descends; b -> a is the same profile read backwards. Up and down limits differ, so a leg can
  be one-way and the traverse graph is directed.
- **Edge clearance.** Nothing within ``edge_clearance_m`` either side of a leg (and round an
  interior site) may lie lower than the rover could descend to it:
  ``d * tan(max_slope_down_deg) + max_step_m`` at horizontal distance ``d``. A cliff edge
  next to a ramp therefore keeps legs and sites ``edge_clearance_m`` away from it;
  ``max_step_m`` is the ledge height the rover tolerates (a rock, a rim lip).
- **Overhead.** A site's ground is the first surface a downward ray meets, so nothing lies
  above it; a site whose ground is a slab of rock over open space (an overhang's top, a
  bridge: below it the ray meets an upward-facing surface again) is left out.
- **Standing.** An interior site's own ground, sampled on a circle of ``sample_step_m``
  round it, is no steeper than the larger of the two slope limits (the rover stands where it
  can drive in some direction; the legs decide which).

:func:`check_route` is the independent check of a plan's legs: it re-derives, from the
surface alone, which candidate edges are drivable in which direction, finds each leg's
shortest drivable path and verifies the slopes, the clearances, the leg lengths the planner
charged and the drive budget.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import Polygon

from planner.pit_model import PitModel, ground_z_m

#: Directions of the samples round a site (standing slope, edge clearance).
_N_AROUND = 16


@dataclass(frozen=True)
class DriveLimits:
    """What the rover can drive (see the module docstring for how each is used)."""

    max_slope_up_deg: float = 20.0
    max_slope_down_deg: float = 25.0
    max_step_m: float = 0.3
    edge_clearance_m: float = 3.0
    sample_step_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("max_slope_up_deg", "max_slope_down_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v < 90):
                raise ValueError(f"DriveLimits: {name} must be in (0, 90) degrees, got {v}")
        for name in ("max_step_m", "edge_clearance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"DriveLimits: {name} must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.sample_step_m) and self.sample_step_m > 0):
            raise ValueError(f"DriveLimits: sample_step_m must be > 0, got {self.sample_step_m}")

    @property
    def tan_up(self) -> float:
        return math.tan(math.radians(self.max_slope_up_deg))

    @property
    def tan_down(self) -> float:
        return math.tan(math.radians(self.max_slope_down_deg))

    def allowed_drop_m(self, d_m: np.ndarray | float) -> np.ndarray:
        """How much lower than the rover ground at horizontal distance ``d_m`` may lie."""
        return np.asarray(d_m, dtype=float) * self.tan_down + self.max_step_m


# ----- interior sites -----------------------------------------------------------------------


@dataclass(frozen=True)
class InteriorCandidates:
    """Grid points inside the rim outline and what became of each.

    xy_m (N, 2) every grid point; kept (N,) bool; reason (N,) text, "" where kept, else one
    of ``no ground``, ``steep``, ``near a drop``, ``overhang``.
    """

    xy_m: np.ndarray
    z_m: np.ndarray
    kept: np.ndarray
    reason: tuple[str, ...] = field(default=())

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {"kept": int(self.kept.sum())}
        for r in self.reason:
            if r:
                out[r] = out.get(r, 0) + 1
        return out


def interior_grid_xy(rim: Polygon, spacing_m: float) -> np.ndarray:
    """(N, 2) points of a square grid (through the origin, ``spacing_m`` apart) inside ``rim``."""
    x0, y0, x1, y1 = rim.bounds
    xs = np.arange(math.floor(x0 / spacing_m), math.ceil(x1 / spacing_m) + 1) * spacing_m
    ys = np.arange(math.floor(y0 / spacing_m), math.ceil(y1 / spacing_m) + 1) * spacing_m
    gx, gy = np.meshgrid(xs, ys)
    pts = np.c_[gx.ravel(), gy.ravel()]
    inside = shapely.contains_xy(rim, pts[:, 0], pts[:, 1])
    return pts[inside]


def interior_candidates(model: PitModel, spacing_m: float,
                        limits: DriveLimits) -> InteriorCandidates:
    """Grid points inside the rim outline where the rover may stand (module docstring)."""
    xy = interior_grid_xy(model.rim_polygon, spacing_m)
    n = len(xy)
    z = ground_z_m(model, xy)
    reason = np.full(n, "", dtype=object)
    reason[~np.isfinite(z)] = "no ground"
    t = np.linspace(0.0, 2 * np.pi, _N_AROUND, endpoint=False)
    ring = np.c_[np.cos(t), np.sin(t)]
    steep_tan = max(limits.tan_up, limits.tan_down)
    ok = reason == ""
    if ok.any():
        r = limits.sample_step_m
        around = (xy[ok, None, :] + r * ring[None]).reshape(-1, 2)
        za = ground_z_m(model, around).reshape(-1, _N_AROUND)
        dz = np.abs(za - z[ok, None])
        steep = ~np.all(np.isfinite(za) & (dz <= r * steep_tan + 1e-9), axis=1)
        idx = np.flatnonzero(ok)
        reason[idx[steep]] = "steep"
    ok = reason == ""
    if ok.any() and limits.edge_clearance_m > 0:
        idx = np.flatnonzero(ok)
        radii = _clearance_radii(limits)
        low = np.zeros(len(idx), dtype=bool)
        for rad in radii:
            around = (xy[idx, None, :] + rad * ring[None]).reshape(-1, 2)
            za = ground_z_m(model, around).reshape(-1, _N_AROUND)
            drop = z[idx, None] - za
            low |= ~np.all(np.isfinite(za) & (drop <= limits.allowed_drop_m(rad) + 1e-9), axis=1)
        reason[idx[low]] = "near a drop"
    ok = reason == ""
    if ok.any():
        idx = np.flatnonzero(ok)
        reason[idx[_over_a_void(model, xy[idx])]] = "overhang"
    kept = reason == ""
    return InteriorCandidates(xy_m=xy, z_m=z, kept=kept, reason=tuple(str(r) for r in reason))


def _over_a_void(model: PitModel, xy_m: np.ndarray) -> np.ndarray:
    """(N,) True where the ground a downward ray meets first is a slab over open space: below
    it the ray leaves the rock and meets an upward-facing surface again (an overhang, a lip,
    a bridge). The ground being that first hit, nothing lies above a site."""
    top = float(model.mesh.bounds[1, 2]) + 10.0
    origins = np.c_[xy_m, np.full(len(xy_m), top)]
    down = np.tile([0.0, 0.0, -1.0], (len(xy_m), 1))
    _, ray, tri = model.mesh.ray.intersects_location(origins, down, multiple_hits=True)
    facing_up = np.asarray(model.mesh.face_normals)[tri, 2] > 0
    # one upward-facing hit per ray is the ground; a second is the rock again below a void
    return np.bincount(ray[facing_up], minlength=len(xy_m)) > 1


def _clearance_radii(limits: DriveLimits) -> np.ndarray:
    """Radii of the rings checked for a drop: every sample step out to the edge clearance (a
    cliff edge between two rings would otherwise hide)."""
    n = max(1, int(math.ceil(limits.edge_clearance_m / limits.sample_step_m)))
    return np.linspace(limits.edge_clearance_m / n, limits.edge_clearance_m, n)


# ----- legs on the surface ------------------------------------------------------------------


@dataclass(frozen=True)
class Legs:
    """Surface legs of candidate pairs: ok_ab / ok_ba (N,) bool per direction, length_m (N,)
    along the surface; reason (N,) text for pairs drivable in neither direction."""

    ok_ab: np.ndarray
    ok_ba: np.ndarray
    length_m: np.ndarray
    reason: tuple[str, ...]


def surface_legs(model: PitModel, a_xyz_m: np.ndarray, b_xyz_m: np.ndarray,
                 limits: DriveLimits) -> Legs:
    """Which of the (N, 3) -> (N, 3) legs are drivable each way on ``model`` (module docstring).

    The two ends keep their given heights (the sites' ground points); the samples between them
    are put on the surface.
    """
    a = np.asarray(a_xyz_m, dtype=float).reshape(-1, 3)
    b = np.asarray(b_xyz_m, dtype=float).reshape(-1, 3)
    n = len(a)
    ok_ab = np.zeros(n, dtype=bool)
    ok_ba = np.zeros(n, dtype=bool)
    length = np.full(n, np.inf)
    reason = [""] * n
    if n == 0:
        return Legs(ok_ab, ok_ba, length, ())
    h = np.linalg.norm(b[:, :2] - a[:, :2], axis=1)
    steps = np.maximum(1, np.ceil(h / limits.sample_step_m).astype(int))
    # every leg's samples in one ray batch
    owner = np.repeat(np.arange(n), steps + 1)
    frac = np.concatenate([np.arange(k + 1) / k for k in steps])
    xy = a[owner, :2] + frac[:, None] * (b[owner, :2] - a[owner, :2])
    d = b[:, :2] - a[:, :2]
    side = np.c_[-d[:, 1], d[:, 0]] / np.maximum(h, 1e-12)[:, None]
    z = ground_z_m(model, xy)
    first = np.r_[0, np.cumsum(steps + 1)[:-1]]
    last = first + steps
    z[first], z[last] = a[:, 2], b[:, 2]
    lateral_ok = np.ones(n, dtype=bool)
    if limits.edge_clearance_m > 0:
        for rad in _clearance_radii(limits):
            for sgn in (-1.0, 1.0):
                zl = ground_z_m(model, xy + sgn * rad * side[owner])
                bad = ~np.isfinite(zl) | (z - zl > limits.allowed_drop_m(rad) + 1e-9)
                lateral_ok &= ~np.bincount(owner, weights=bad, minlength=n).astype(bool)
    for i in range(n):
        zi = z[first[i]:last[i] + 1]
        if not np.all(np.isfinite(zi)):
            reason[i] = "no ground"
            continue
        dh = h[i] / steps[i]
        dz = np.diff(zi)
        length[i] = float(np.sum(np.hypot(dh, dz)))
        if not lateral_ok[i]:
            reason[i] = "near a drop"
            continue
        up_ok = np.all(dz <= dh * limits.tan_up + 1e-9)
        down_ok = np.all(-dz <= dh * limits.tan_down + 1e-9)
        # a -> b climbs where dz > 0; b -> a climbs where dz < 0
        ok_ab[i] = bool(up_ok and down_ok)
        ok_ba[i] = bool(np.all(-dz <= dh * limits.tan_up + 1e-9)
                        and np.all(dz <= dh * limits.tan_down + 1e-9))
        if not (ok_ab[i] or ok_ba[i]):
            reason[i] = "too steep"
    return Legs(ok_ab, ok_ba, length, tuple(reason))


# ----- the independent route check ----------------------------------------------------------


@dataclass(frozen=True)
class LegCheck:
    """One leg of a route as the check walked it: site indices along the path, its surface
    length, the length the plan charged, the steepest climb and descent met (degrees)."""

    from_site: int
    to_site: int
    path: tuple[int, ...]
    length_m: float
    claimed_m: float
    steepest_up_deg: float
    steepest_down_deg: float


@dataclass(frozen=True)
class RouteCheck:
    ok: bool
    problems: tuple[str, ...]
    legs: tuple[LegCheck, ...]
    total_m: float

    @property
    def steepest_up_deg(self) -> float:
        return max((leg.steepest_up_deg for leg in self.legs), default=0.0)

    @property
    def steepest_down_deg(self) -> float:
        return max((leg.steepest_down_deg for leg in self.legs), default=0.0)


def _walk_profiles(model: PitModel, xyz: np.ndarray, pairs: list[tuple[int, int]],
                   limits: DriveLimits) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """Per pair a -> b: horizontal step lengths, heights along the leg, and whether no side
    drop within the edge clearance exceeds what the rover could descend. Re-sampled here, not
    shared with :func:`surface_legs`, so the check does not inherit a mistake of the planner's;
    all pairs' samples go to the ray caster at once."""
    if not pairs:
        return []
    p = xyz[[a for a, _ in pairs]]
    q = xyz[[b for _, b in pairs]]
    h = np.hypot(q[:, 0] - p[:, 0], q[:, 1] - p[:, 1])
    k = np.maximum(1, np.ceil(h / limits.sample_step_m).astype(int))
    f = [np.linspace(0.0, 1.0, n + 1) for n in k]
    xy = np.concatenate([p[i, :2] + fi[:, None] * (q[i, :2] - p[i, :2]) for i, fi in enumerate(f)])
    cut = np.cumsum([len(fi) for fi in f])[:-1]
    z = np.split(ground_z_m(model, xy), cut)
    for i, zi in enumerate(z):
        zi[0], zi[-1] = p[i, 2], q[i, 2]
    zc = np.concatenate(z)
    bad = np.zeros(len(zc), dtype=bool)
    if limits.edge_clearance_m > 0:
        d = q[:, :2] - p[:, :2]
        side = np.c_[-d[:, 1], d[:, 0]] / np.maximum(h, 1e-12)[:, None]
        side_xy = np.concatenate([np.repeat(side[i:i + 1], len(fi), axis=0)
                                  for i, fi in enumerate(f)])
        for rad in _clearance_radii(limits):
            for sgn in (-1.0, 1.0):
                zl = ground_z_m(model, xy + sgn * rad * side_xy)
                bad |= ~np.isfinite(zl) | (zc - zl > limits.allowed_drop_m(rad) + 1e-9)
    clear = [not b.any() for b in np.split(bad, cut)]
    return [(np.full(n, h[i] / n), z[i], clear[i]) for i, n in enumerate(k)]


def check_route(model: PitModel, site_xyz_m: np.ndarray, pairs: np.ndarray,
                interior: np.ndarray, sequence: Sequence[int], claimed_m: Sequence[float],
                limits: DriveLimits, max_total_m: float = math.inf,
                rim_only_pairs_straight: bool = True) -> RouteCheck:
    """Check a route's legs on the prior surface, independently of the planner's traverse.

    Parameters
    ----------
    site_xyz_m : (L, 3) sites' ground points.
    pairs : (E, 2) candidate site pairs the rover may drive between directly (the traverse's
        edges, either direction); which direction of each is drivable is decided here.
    interior : (L,) bool, sites inside the rim outline.
    sequence : site indices the route visits in order, the start first.
    claimed_m : per leg (len(sequence) - 1), the distance the planner charged for it.
    max_total_m : the drive budget.
    rim_only_pairs_straight : a pair of two rim sites is the straight line the planner allows
        only outside the rim outline; it is checked for that (not for slope: the surround is
        the rim scenarios' flat ground) and weighs its 3-D straight length, as the planner's.

    A leg passes when a path over drivable edges joins its ends and is no longer than the
    distance charged (1 mm slack); on that path every step's slope is within the limit of its
    direction and no side drop within the edge clearance exceeds what the rover could descend.
    """
    xyz = np.asarray(site_xyz_m, dtype=float)
    n = len(xyz)
    inner = np.asarray(interior, dtype=bool)
    e = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    rim = model.rim_polygon
    arcs: dict[tuple[int, int], tuple[float, float, float]] = {}  # (len, up_deg, down_deg)
    surface = []
    for a, b in e.tolist():
        if rim_only_pairs_straight and not inner[a] and not inner[b]:
            if rim.intersects(shapely.LineString([xyz[a, :2], xyz[b, :2]])):
                continue
            length = float(np.linalg.norm(xyz[a] - xyz[b]))
            slope = math.degrees(math.atan2(abs(xyz[b, 2] - xyz[a, 2]),
                                            max(float(np.hypot(*(xyz[b, :2] - xyz[a, :2]))), 1e-9)))
            arcs[(a, b)] = (length, slope if xyz[b, 2] > xyz[a, 2] else 0.0,
                            slope if xyz[b, 2] < xyz[a, 2] else 0.0)
            arcs[(b, a)] = (length, arcs[(a, b)][2], arcs[(a, b)][1])
        else:
            surface.append((a, b))
    tol = 1e-6
    for (a, b), (dh, z, clear) in zip(surface, _walk_profiles(model, xyz, surface, limits),
                                      strict=True):
        if not (clear and np.all(np.isfinite(z))):
            continue
        dz = np.diff(z)
        ang = np.degrees(np.arctan2(dz, dh))
        length = float(np.sum(np.hypot(dh, dz)))
        up_ab, down_ab = float(max(ang.max(), 0.0)), float(max(-ang.min(), 0.0))
        if up_ab <= limits.max_slope_up_deg + tol and down_ab <= limits.max_slope_down_deg + tol:
            arcs[(a, b)] = (length, up_ab, down_ab)
        if down_ab <= limits.max_slope_up_deg + tol and up_ab <= limits.max_slope_down_deg + tol:
            arcs[(b, a)] = (length, down_ab, up_ab)
    keys = list(arcs)
    if keys:
        ij = np.array(keys, dtype=np.int64)
        w = np.array([arcs[k][0] for k in keys]) + 1e-12
        graph = csr_matrix((w, (ij[:, 0], ij[:, 1])), shape=(n, n))
    else:
        graph = csr_matrix((n, n))
    seq = [int(s) for s in sequence]
    problems: list[str] = []
    legs: list[LegCheck] = []
    if len(claimed_m) != max(0, len(seq) - 1):
        raise ValueError(f"check_route: {len(claimed_m)} claimed leg lengths for "
                         f"{len(seq)} sites; expected {max(0, len(seq) - 1)}")
    sources = sorted({a for a, b in zip(seq[:-1], seq[1:], strict=True) if a != b})
    dist, pred = (shortest_path(graph, method="D", directed=True, indices=sources,
                                return_predecessors=True) if sources else (None, None))
    row = {s: i for i, s in enumerate(sources)}
    total = 0.0
    for k, (a, b) in enumerate(zip(seq[:-1], seq[1:], strict=True)):
        if a == b:
            legs.append(LegCheck(a, b, (a,), 0.0, float(claimed_m[k]), 0.0, 0.0))
            continue
        assert dist is not None and pred is not None
        d = float(dist[row[a], b])
        if not math.isfinite(d):
            problems.append(f"leg {k + 1} site {a} -> {b}: no drivable path on the surface")
            legs.append(LegCheck(a, b, (a, b), math.inf, float(claimed_m[k]), math.nan,
                                 math.nan))
            total = math.inf
            continue
        path = [b]
        while path[-1] != a:
            path.append(int(pred[row[a], path[-1]]))
        path.reverse()
        hops = list(zip(path[:-1], path[1:], strict=True))
        length = sum(arcs[h][0] for h in hops)
        up = max(arcs[h][1] for h in hops)
        down = max(arcs[h][2] for h in hops)
        if length > float(claimed_m[k]) + 1e-3:
            problems.append(f"leg {k + 1} site {a} -> {b}: {length:.3f} m on the surface, the "
                            f"plan charged {float(claimed_m[k]):.3f} m")
        if up > limits.max_slope_up_deg + 1e-6 or down > limits.max_slope_down_deg + 1e-6:
            problems.append(f"leg {k + 1} site {a} -> {b}: slope up {up:.1f} / down "
                            f"{down:.1f} deg beyond the limits")
        legs.append(LegCheck(a, b, tuple(path), length, float(claimed_m[k]), up, down))
        total += length
    if total > max_total_m + 1e-3:
        problems.append(f"route drives {total:.1f} m on the surface, more than the budget "
                        f"{max_total_m:.1f} m")
    return RouteCheck(ok=not problems, problems=tuple(problems), legs=tuple(legs), total_m=total)
