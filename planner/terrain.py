"""Prior pit models -> a triangle mesh in the site frame (ENU metres, origin at the pit centre
on the surrounding surface, z up; the surface around the pit is at z = 0 for analytic priors).

The mesh includes the surrounding surface out to ``surround_radius_m`` so
that rims cast shadows and block views.

Analytic priors (cylinder, parametric, outline) are built the same way: a stack of closed
rings from the rim down to the floor, all with the same number of vertices, stitched into the
wall; the surrounding surface (an annulus out to a circle), an outer skirt and a bottom close
the rock into a watertight solid whose face normals point out of the rock into the open air.
Without a floor the shaft is a hole through the solid (still watertight, rays fall through).
A user's mesh file is loaded, checked and mended in :mod:`planner.mesh_file`, a DEM in
:mod:`planner.dem`; both are re-exported through :func:`build_pit_model` (and this module
re-exports ``MeshPrior``, ``load_mesh_prior``, ``find_rim`` and ``PitModel``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
import trimesh
from shapely.geometry import Polygon

# the mesh-file half (a user's mesh: load, check, mend) and the result type, re-exported here
from planner.mesh_file import MeshPrior, find_rim, load_mesh_prior
from planner.pit_model import PitModel

#: Surrounding surface radius as a multiple of the largest rim radius when left automatic.
AUTO_SURROUND_FACTOR = 3.0


@dataclass(frozen=True)
class CylinderPrior:
    radius_m: float
    depth_m: float
    floor: bool = True
    surround_radius_m: float = 0.0  # 0 = automatic (a few pit radii)
    mesh_step_m: float = 0.0  # target edge length of the wall mesh; 0 = automatic

    def __post_init__(self) -> None:
        _check_positive("CylinderPrior", radius_m=self.radius_m, depth_m=self.depth_m)
        _check_surround("CylinderPrior", self.surround_radius_m, self.radius_m)
        _check_non_negative("CylinderPrior", mesh_step_m=self.mesh_step_m)


@dataclass(frozen=True)
class ParametricPrior:
    """Elliptic shaft, optional funnel above it, overhang at the lip, ramp from rim to floor.

    The funnel is a cone from ``funnel_width_m`` outside the shaft at the surface down to the
    shaft lip at ``funnel_depth_m``; ``depth_m`` is from the surrounding surface to the floor.
    The overhang juts ``overhang_m`` in over the wall below it, ``overhang_thickness_m`` thick,
    on sectors ``overhang_sector_width_deg`` wide centred on ``overhang_azimuths_deg`` (all
    round if empty). The ramp is a straight slope of ``ramp_slope_deg`` from the surface to
    the floor, ``ramp_width_m`` wide at the shaft wall; ``ramp_inward_fraction`` of its
    horizontal run lies inside the shaft (over the floor), the rest cuts back into the rim.
    """

    semi_major_m: float
    semi_minor_m: float
    depth_m: float
    azimuth_deg: float = 0.0  # major axis direction, clockwise from north
    funnel_width_m: float = 0.0  # extra radius of the funnel at the surface (0 = none)
    funnel_depth_m: float = 0.0
    overhang_m: float = 0.0  # how far the lip juts in over the wall below it
    overhang_thickness_m: float = 0.0
    overhang_azimuths_deg: tuple[float, ...] = ()  # centres of overhung wall sectors; () = all
    ramp_azimuth_deg: float | None = None  # direction of the ramp's top, clockwise from north
    ramp_width_m: float = 0.0
    floor: bool = True
    surround_radius_m: float = 0.0
    overhang_sector_width_deg: float = 60.0
    ramp_slope_deg: float = 30.0
    ramp_inward_fraction: float = 0.25
    mesh_step_m: float = 0.0

    def __post_init__(self) -> None:
        name = "ParametricPrior"
        _check_positive(name, semi_major_m=self.semi_major_m, semi_minor_m=self.semi_minor_m,
                        depth_m=self.depth_m)
        if self.semi_minor_m > self.semi_major_m:
            raise ValueError(f"{name}: semi_minor_m ({self.semi_minor_m}) must be <= "
                             f"semi_major_m ({self.semi_major_m})")
        _check_non_negative(name, funnel_width_m=self.funnel_width_m,
                            funnel_depth_m=self.funnel_depth_m, overhang_m=self.overhang_m,
                            overhang_thickness_m=self.overhang_thickness_m,
                            ramp_width_m=self.ramp_width_m, mesh_step_m=self.mesh_step_m)
        if (self.funnel_width_m > 0) != (self.funnel_depth_m > 0):
            raise ValueError(f"{name}: funnel_width_m and funnel_depth_m must both be > 0 or "
                             f"both 0, got {self.funnel_width_m} and {self.funnel_depth_m}")
        if self.funnel_depth_m + self.overhang_thickness_m >= self.depth_m:
            raise ValueError(f"{name}: funnel_depth_m + overhang_thickness_m "
                             f"({self.funnel_depth_m + self.overhang_thickness_m}) must be less "
                             f"than depth_m ({self.depth_m})")
        if (self.overhang_m > 0) != (self.overhang_thickness_m > 0):
            raise ValueError(f"{name}: overhang_m and overhang_thickness_m must both be > 0 or "
                             f"both 0, got {self.overhang_m} and {self.overhang_thickness_m}")
        if self.overhang_m >= 0.8 * self.semi_minor_m:
            raise ValueError(f"{name}: overhang_m ({self.overhang_m}) must be less than 0.8 x "
                             f"semi_minor_m ({0.8 * self.semi_minor_m})")
        if not 0 < self.overhang_sector_width_deg <= 360:
            raise ValueError(f"{name}: overhang_sector_width_deg must be in (0, 360], got "
                             f"{self.overhang_sector_width_deg}")
        if self.ramp_azimuth_deg is not None:
            if self.ramp_width_m <= 0:
                raise ValueError(f"{name}: ramp_width_m must be > 0 when ramp_azimuth_deg is "
                                 f"given, got {self.ramp_width_m}")
            if not 5 <= self.ramp_slope_deg <= 60:
                raise ValueError(f"{name}: ramp_slope_deg must be in [5, 60], got "
                                 f"{self.ramp_slope_deg}")
            if not 0 <= self.ramp_inward_fraction <= 1:
                raise ValueError(f"{name}: ramp_inward_fraction must be in [0, 1], got "
                                 f"{self.ramp_inward_fraction}")
            run_in_m = self.ramp_run_m * self.ramp_inward_fraction
            if run_in_m >= 0.8 * self.semi_minor_m:
                raise ValueError(
                    f"{name}: the ramp reaches {run_in_m:.1f} m into the shaft (run "
                    f"{self.ramp_run_m:.1f} m x ramp_inward_fraction {self.ramp_inward_fraction})"
                    f", more than 0.8 x semi_minor_m ({0.8 * self.semi_minor_m:.1f} m); lower "
                    f"ramp_inward_fraction or raise ramp_slope_deg")
        r_top = self.semi_major_m + self.funnel_width_m + self._ramp_run_out_m
        _check_surround(name, self.surround_radius_m, r_top)

    @property
    def ramp_run_m(self) -> float:
        """Horizontal length of the ramp from the surface to the floor (m)."""
        return self.depth_m / np.tan(np.radians(self.ramp_slope_deg))

    @property
    def _ramp_run_out_m(self) -> float:
        if self.ramp_azimuth_deg is None:
            return 0.0
        return self.ramp_run_m * (1.0 - self.ramp_inward_fraction)


@dataclass(frozen=True)
class OutlinePrior:
    """A rim polygon (site-frame metres, counter-clockwise or not) extruded straight down."""

    outline_xy_m: np.ndarray  # (M, 2)
    depth_m: float
    floor: bool = True
    surround_radius_m: float = 0.0
    mesh_step_m: float = 0.0
    source: str = "outline_xy_m"  # named in error messages (e.g. the KML file it came from)

    def __post_init__(self) -> None:
        _check_positive("OutlinePrior", depth_m=self.depth_m)
        _check_non_negative("OutlinePrior", mesh_step_m=self.mesh_step_m,
                            surround_radius_m=self.surround_radius_m)


@dataclass(frozen=True)
class DemPrior:
    path: Path  # GeoTIFF heightfield; the pit centre is the lowest point unless given
    centre_xy_m: tuple[float, float] | None = None  # in DEM metres from its upper-left corner
    max_cells: int = 40_000  # the DEM is block-averaged down to at most this many cells

    def __post_init__(self) -> None:
        if self.max_cells < 16:
            raise ValueError(f"DemPrior {self.path}: max_cells must be >= 16, "
                             f"got {self.max_cells}")


Prior = CylinderPrior | ParametricPrior | OutlinePrior | MeshPrior | DemPrior


def build_pit_model(prior: Prior) -> PitModel:
    """Build the mesh of any prior. Raises ``ValueError`` naming the file/field on bad input."""
    if isinstance(prior, CylinderPrior):
        return _build_cylinder(prior)
    if isinstance(prior, ParametricPrior):
        return _build_parametric(prior)
    if isinstance(prior, OutlinePrior):
        return _build_outline(prior)
    if isinstance(prior, MeshPrior):
        return load_mesh_prior(prior)
    if isinstance(prior, DemPrior):
        from planner.dem import build_dem_model

        return build_dem_model(prior)
    raise ValueError(f"unknown prior type {type(prior).__name__}; expected one of "
                     "CylinderPrior, ParametricPrior, OutlinePrior, MeshPrior, DemPrior")


# ----- analytic priors -----------------------------------------------------------------------


def _auto_step_m(r_max_m: float, step_m: float) -> float:
    # ~150 columns round a 50 m pit keeps lacus-mortis-sized meshes at ~10^4 triangles.
    return step_m if step_m > 0 else float(np.clip(r_max_m / 25.0, 0.25, 5.0))


def _surround_m(requested_m: float, r_max_m: float) -> float:
    return requested_m if requested_m > 0 else AUTO_SURROUND_FACTOR * r_max_m


def _build_cylinder(p: CylinderPrior) -> PitModel:
    param = ParametricPrior(semi_major_m=p.radius_m, semi_minor_m=p.radius_m,
                            depth_m=p.depth_m, floor=p.floor,
                            surround_radius_m=p.surround_radius_m, mesh_step_m=p.mesh_step_m)
    model = _build_parametric(param)
    return PitModel(mesh=model.mesh, rim_xy_m=model.rim_xy_m, rim_z_m=0.0, depth_m=p.depth_m,
                    surround_radius_m=model.surround_radius_m, has_floor=p.floor,
                    source="cylinder")


def _sector_weight(az_deg: np.ndarray, centre_deg: float, half_width_deg: float,
                   taper_deg: float) -> np.ndarray:
    """1 inside ``centre +- half_width``, falling linearly to 0 over ``taper`` outside it."""
    d = np.abs((az_deg - centre_deg + 180.0) % 360.0 - 180.0)
    return np.clip(1.0 - (d - half_width_deg) / taper_deg, 0.0, 1.0)


def _build_parametric(p: ParametricPrior) -> PitModel:
    r_top_max = p.semi_major_m + p.funnel_width_m + p._ramp_run_out_m
    step = _auto_step_m(p.semi_major_m, p.mesh_step_m)
    n_az = int(np.clip(np.ceil(2 * np.pi * p.semi_major_m / step), 24, 2000))
    phi = np.linspace(0.0, 2 * np.pi, n_az, endpoint=False)  # math angle, CCW from east
    az_deg = (90.0 - np.degrees(phi)) % 360.0
    psi = phi - np.radians(90.0 - p.azimuth_deg)
    a, b = p.semi_major_m, p.semi_minor_m
    shaft_r = a * b / np.sqrt((b * np.cos(psi)) ** 2 + (a * np.sin(psi)) ** 2)

    if p.overhang_m > 0:
        if p.overhang_azimuths_deg:
            w_over = np.max([_sector_weight(az_deg, c, p.overhang_sector_width_deg / 2, 10.0)
                             for c in p.overhang_azimuths_deg], axis=0)
        else:
            w_over = np.ones(n_az)
        over_r = p.overhang_m * w_over
    else:
        over_r = np.zeros(n_az)

    # Profile nodes top to bottom, each (radius per azimuth, z per azimuth).
    nodes: list[tuple[np.ndarray, float]] = []
    fd = p.funnel_depth_m
    if p.funnel_width_m > 0:
        nodes.append((shaft_r + p.funnel_width_m, 0.0))
    nodes.append((shaft_r - over_r, -fd))
    if p.overhang_m > 0:
        nodes.append((shaft_r - over_r, -fd - p.overhang_thickness_m))
        nodes.append((shaft_r, -fd - p.overhang_thickness_m))
    nodes.append((shaft_r, -p.depth_m))
    nodes = _subdivide_profile(nodes, step)

    radii = np.array([r for r, _ in nodes])  # (R, n_az)
    z_rows = np.array([z for _, z in nodes])  # (R,)
    z_grid = np.repeat(z_rows[:, None], n_az, axis=1)
    if p.ramp_azimuth_deg is not None:
        # Straight slope from (top, 0) to (foot, -depth); blended in over the sector edges.
        wall_r = np.interp(np.radians(p.ramp_azimuth_deg), np.radians(az_deg[::-1]),
                           shaft_r[::-1], period=2 * np.pi)
        half_deg = np.degrees(p.ramp_width_m / 2.0 / wall_r)
        w_ramp = _sector_weight(az_deg, p.ramp_azimuth_deg, half_deg, max(half_deg, 3.0))
        r_ramp = (shaft_r + p._ramp_run_out_m)[None, :] - p.ramp_run_m * (-z_grid / p.depth_m)
        radii = (1.0 - w_ramp) * radii + w_ramp * r_ramp
    rings = [np.c_[radii[i] * np.cos(phi), radii[i] * np.sin(phi), z_grid[i]]
             for i in range(len(z_rows))]
    surround = _surround_m(p.surround_radius_m, r_top_max)
    mesh = _rings_mesh(rings, floor=p.floor, surround_radius_m=surround, depth_m=p.depth_m,
                       what="ParametricPrior")
    return PitModel(mesh=mesh, rim_xy_m=rings[0][:, :2].copy(), rim_z_m=0.0, depth_m=p.depth_m,
                    surround_radius_m=surround, has_floor=p.floor, source="parametric")


def _subdivide_profile(nodes: list[tuple[np.ndarray, float]],
                       step_m: float) -> list[tuple[np.ndarray, float]]:
    """Insert rows so that no wall segment is much longer than ``step_m``."""
    out = [nodes[0]]
    for (r0, z0), (r1, z1) in zip(nodes[:-1], nodes[1:], strict=True):
        length = float(np.max(np.hypot(r1 - r0, z1 - z0)))
        n = max(1, int(np.ceil(length / step_m)))
        for k in range(1, n + 1):
            f = k / n
            out.append((r0 + f * (r1 - r0), z0 + f * (z1 - z0)))
    return out


def _build_outline(p: OutlinePrior) -> PitModel:
    xy = _clean_outline(p.outline_xy_m, p.source)
    poly = Polygon(xy)
    r_max = float(np.max(np.hypot(xy[:, 0], xy[:, 1])))
    step = _auto_step_m(np.sqrt(poly.area / np.pi), p.mesh_step_m)
    ring_xy = _resample_ring(xy, step)
    surround = _surround_m(p.surround_radius_m, r_max)
    if surround <= r_max:
        raise ValueError(f"{p.source}: surround_radius_m ({surround}) must exceed the outline's "
                         f"largest distance from the pit centre ({r_max:.1f} m)")
    n_rows = max(1, int(np.ceil(p.depth_m / step)))
    rings = [np.c_[ring_xy, np.full(len(ring_xy), -p.depth_m * k / n_rows)]
             for k in range(n_rows + 1)]
    mesh = _rings_mesh(rings, floor=p.floor, surround_radius_m=surround, depth_m=p.depth_m,
                       what=p.source)
    return PitModel(mesh=mesh, rim_xy_m=ring_xy.copy(), rim_z_m=0.0, depth_m=p.depth_m,
                    surround_radius_m=surround, has_floor=p.floor, source=p.source)


def _clean_outline(outline_xy_m: np.ndarray, source: str) -> np.ndarray:
    """A simple, counter-clockwise rim polygon around the origin, or a ``ValueError``."""
    xy = np.asarray(outline_xy_m, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"{source}: outline must be an (M, 2) array of x, y metres, got "
                         f"shape {xy.shape}")
    if len(xy) > 1 and np.allclose(xy[0], xy[-1]):
        xy = xy[:-1]  # a closed ring repeats its first point
    keep = np.r_[True, np.any(np.abs(np.diff(xy, axis=0)) > 1e-9, axis=1)]
    xy = xy[keep]
    if len(xy) < 3:
        raise ValueError(f"{source}: outline has {len(xy)} distinct points, expected at least 3")
    if not np.all(np.isfinite(xy)):
        raise ValueError(f"{source}: outline has non-finite coordinates")
    poly = Polygon(xy)
    if not poly.is_valid or not poly.exterior.is_simple:
        raise ValueError(f"{source}: outline is not a simple polygon "
                         f"({shapely.is_valid_reason(poly)}); expected a rim outline that does "
                         "not cross itself")
    if not poly.contains(shapely.Point(0.0, 0.0)):
        raise ValueError(f"{source}: outline does not contain the pit centre (site origin 0, 0);"
                         " expected the outline in site-frame metres about the pit centre")
    if not poly.exterior.is_ccw:
        xy = xy[::-1].copy()
    return xy


def _resample_ring(xy: np.ndarray, step_m: float) -> np.ndarray:
    """Points along a closed ring every <= ``step_m``, keeping the original corners."""
    out = []
    for p0, p1 in zip(xy, np.roll(xy, -1, axis=0), strict=True):
        n = max(1, int(np.ceil(np.hypot(*(p1 - p0)) / step_m)))
        f = np.arange(n)[:, None] / n
        out.append(p0 + f * (p1 - p0))
    return np.concatenate(out)


# ----- stitching rings into a watertight solid -----------------------------------------------


def _rings_mesh(rings: list[np.ndarray], floor: bool, surround_radius_m: float,
                depth_m: float, what: str) -> trimesh.Trimesh:
    """Wall from stacked CCW rings (top first), surround annulus, skirt and bottom.

    Parameters
    ----------
    rings : list of (M, 3) float
        Counter-clockwise (seen from above) closed rings, the rim first and the floor edge
        last; vertex ``j`` of each ring lies below vertex ``j`` of the ring above.
    """
    m = rings[0].shape[0]
    for name, ring in (("rim", rings[0]), ("floor edge", rings[-1])):
        if not Polygon(ring[:, :2]).is_valid:
            raise ValueError(f"{what}: the {name} ring of the pit mesh crosses itself; check the "
                             "shape parameters (overhang, ramp, funnel)")
    verts = [np.concatenate(rings)]
    faces = []
    j = np.arange(m)
    jn = (j + 1) % m
    for k in range(len(rings) - 1):
        a, b = k * m + j, k * m + jn
        c, d = (k + 1) * m + jn, (k + 1) * m + j
        # CCW ring above ring: (a, b, c) faces the pit axis, i.e. out of the rock.
        faces += [np.c_[a, b, c], np.c_[a, c, d]]
    n_wall = len(rings) * m
    top, bottom = 0, (len(rings) - 1) * m

    r_max = float(np.max(np.hypot(rings[0][:, 0], rings[0][:, 1])))
    n_out = int(np.clip(np.ceil(2 * np.pi * surround_radius_m / (2 * np.pi * r_max / m) / 4),
                        32, 512))
    t = np.linspace(0.0, 2 * np.pi, n_out, endpoint=False)
    circle = surround_radius_m * np.c_[np.cos(t), np.sin(t)]
    z_rim = rings[0][:, 2].max()
    z_base = -depth_m - max(5.0, 0.2 * depth_m) if floor else float(rings[-1][:, 2].min())
    out_top = n_wall
    out_bot = n_wall + n_out
    verts += [np.c_[circle, np.full(n_out, z_rim)], np.c_[circle, np.full(n_out, z_base)]]
    jo, jon = np.arange(n_out), (np.arange(n_out) + 1) % n_out
    # Skirt: faces outward, away from the axis.
    faces += [np.c_[out_top + jo, out_bot + jon, out_top + jon],
              np.c_[out_top + jo, out_bot + jo, out_bot + jon]]

    faces.append(_annulus_faces(circle, rings[0][:, :2], out_top, top, up=True))
    if floor:
        faces.append(_annulus_faces(None, rings[-1][:, :2], -1, bottom, up=True))
        centre = n_wall + 2 * n_out
        verts.append(np.array([[0.0, 0.0, z_base]]))
        faces.append(np.c_[np.full(n_out, centre), out_bot + jon, out_bot + jo])
    else:
        faces.append(_annulus_faces(circle, rings[-1][:, :2], out_bot, bottom, up=False))

    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=True)
    # Coincident profile nodes (e.g. no overhang on a sector) leave zero-area faces.
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-9))
    mesh.remove_unreferenced_vertices()
    return mesh


def _annulus_faces(outer_xy: np.ndarray | None, inner_xy: np.ndarray, outer_start: int,
                   inner_start: int, up: bool) -> np.ndarray:
    """Triangles of the region between ``outer_xy`` and ``inner_xy`` (or inside ``inner_xy``
    when ``outer_xy`` is None), indexed into the mesh's vertices, facing up or down."""
    if outer_xy is None:
        poly = Polygon(inner_xy)
    else:
        poly = Polygon(outer_xy, [inner_xy])
    index = {tuple(p): inner_start + i for i, p in enumerate(inner_xy.tolist())}
    if outer_xy is not None:
        index.update({tuple(p): outer_start + i for i, p in enumerate(outer_xy.tolist())})
    tris = shapely.constrained_delaunay_triangles(poly)
    out = np.empty((len(tris.geoms), 3), dtype=np.int64)
    for n, tri in enumerate(tris.geoms):
        pts = list(tri.exterior.coords)[:3]
        try:
            ids = [index[p] for p in pts]
        except KeyError:  # GEOS added a point: the rings touch or repeat a vertex
            raise ValueError(f"cannot triangulate the region round the ring at {pts[0]}; "
                             "the pit outline repeats or nearly touches itself") from None
        (x0, y0), (x1, y1), (x2, y2) = pts
        ccw = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0) > 0
        out[n] = ids if ccw == up else ids[::-1]
    return out


# ----- small checks -------------------------------------------------------------------------


def _check_positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{owner}: {name} must be a finite number > 0, got {value}")


def _check_non_negative(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{owner}: {name} must be a finite number >= 0, got {value}")


def _check_surround(owner: str, surround_m: float, r_max_m: float) -> None:
    if not np.isfinite(surround_m) or surround_m < 0:
        raise ValueError(f"{owner}: surround_radius_m must be >= 0 (0 = automatic), "
                         f"got {surround_m}")
    if 0 < surround_m <= r_max_m * 1.05:
        raise ValueError(f"{owner}: surround_radius_m ({surround_m}) must exceed the rim radius "
                         f"({r_max_m:.1f} m) by at least 5%")


__all__ = ["CylinderPrior", "ParametricPrior", "OutlinePrior", "MeshPrior", "DemPrior", "Prior",
           "PitModel", "build_pit_model", "find_rim", "load_mesh_prior"]
