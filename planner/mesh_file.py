"""A user's mesh file as a pit prior: load it, check it, mend what can be mended.

Photogrammetry and CAD exports arrive in any orientation and with small defects. A file is
loaded into the site frame (``scale``, then ``offset_m``), faces wound against their
neighbours are flipped to agree (:func:`_fix_winding`), the whole surface is turned so that
normals point up out of the ground (:func:`_orient_up`), the pit's rim, surround level and
depth are found from radial height profiles (:func:`find_rim`, shared with :mod:`planner.dem`),
and a file with holes in the pit region is refused (light and lines of sight would leak
through the rock). Every refusal is a ``ValueError`` naming the file and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
import trimesh
from shapely.geometry import Polygon

from planner.pit_model import PitModel


@dataclass(frozen=True)
class MeshPrior:
    """A surface mesh file (PLY, OBJ, STL, GLB), scaled by ``scale`` and then moved by
    ``offset_m`` into the site frame."""

    path: Path
    scale: float = 1.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # added after scaling

    def __post_init__(self) -> None:
        if not self.scale > 0:
            raise ValueError(f"MeshPrior {self.path}: scale must be > 0, got {self.scale}")


def read_mesh_file(path: Path, scale: float, offset_m) -> trimesh.Trimesh:
    """The triangles of a PLY/OBJ/STL/GLB file, scaled then offset (m) into the site frame.

    Shared by the prior (:func:`load_mesh_prior`) and a user's true pit
    (:func:`planner.model.truth.load_truth_mesh`), so both refuse a bad file alike:
    ``ValueError`` naming the file when it is unreadable or holds no triangles.
    """
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ValueError(f"{path}: not a readable mesh file ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles found; expected a PLY/OBJ/STL/GLB surface mesh")
    return trimesh.Trimesh(np.asarray(mesh.vertices) * scale + np.asarray(offset_m, float),
                           np.asarray(mesh.faces), process=True)


def load_mesh_prior(prior: MeshPrior) -> PitModel:
    """Load a PLY/OBJ/STL/GLB mesh (site frame after ``scale`` and ``offset_m``).

    The pit axis is the vertical through the site origin. The file is rejected (``ValueError``
    naming it) if it cannot be read, has no faces, cannot be consistently wound, has no pit at
    the origin, or has open edges (holes) in the pit region, where light and lines of sight
    would leak through the rock. Open edges farther out (the edge of a terrain tile) are fine.
    Faces wound against their neighbours are flipped to agree, and then all of them if needed
    so that normals point up out of the ground.
    """
    path = Path(prior.path)
    if not path.is_file():
        raise ValueError(f"{path}: mesh file not found")
    mesh = read_mesh_file(path, prior.scale, prior.offset_m)
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-9))
    mesh.remove_unreferenced_vertices()
    if not mesh.is_winding_consistent:
        # exports from photogrammetry and CAD tools often carry a few flipped faces; mend
        # them (the orientation as a whole is set by _orient_up below) rather than refuse
        _fix_winding(mesh)
    if not mesh.is_winding_consistent:
        raise ValueError(f"{path}: faces are not consistently wound and cannot be made so "
                         "(an edge shared by three or more faces, or a one-sided surface); "
                         "expected an oriented surface with normals out of the rock")
    (x0, y0, _), (x1, y1, _) = mesh.bounds
    extent = float(min(-x0, x1, -y0, y1))
    if extent <= 0:
        raise ValueError(f"{path}: the site origin (0, 0) is outside the mesh's x/y extent "
                         f"{mesh.bounds[:, :2].tolist()}; set offset_m so the pit centre is at 0, 0")
    _orient_up(mesh, extent)
    rim = find_rim(mesh, extent, str(path))
    _reject_holes_in_pit(mesh, rim, str(path))
    return rim


def _fix_winding(mesh: trimesh.Trimesh) -> int:
    """Flip faces so that neighbours agree (a shared edge runs opposite ways in the two);
    returns how many were flipped.

    A breadth-first walk over face adjacency from one face of each connected piece orients
    every face like the face it was reached from. The same walk as
    ``trimesh.repair.fix_winding``, on scipy's graph routines rather than networkx (not a
    dependency). Each piece keeps the orientation of its first face; on a non-orientable or
    non-manifold surface the result is still inconsistent, which the caller checks.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    n = len(mesh.faces)
    adj = mesh.face_adjacency
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(n, n)).tocsr()
    _, piece = connected_components(graph, directed=False)
    _, roots = np.unique(piece, return_index=True)
    faces = mesh.faces.copy()
    flipped = 0
    for root in roots:
        order, pred = breadth_first_order(graph, int(root), directed=False,
                                          return_predecessors=True)
        for f in order[1:]:
            a, b = faces[pred[f]], faces[f]
            directed = {(a[0], a[1]), (a[1], a[2]), (a[2], a[0])}
            if directed & {(b[0], b[1]), (b[1], b[2]), (b[2], b[0])}:
                faces[f] = b[::-1]  # the shared edge runs the same way: b is flipped
                flipped += 1
    if flipped:
        mesh.faces = faces
    return flipped


def _orient_up(mesh: trimesh.Trimesh, extent_m: float) -> None:
    """Flip all faces if the ground seen from above faces down (inside-out file)."""
    t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    xy = 0.9 * extent_m * np.c_[np.cos(t), np.sin(t)]
    top = mesh.bounds[1, 2] + 10.0
    _, _, tri = mesh.ray.intersects_location(np.c_[xy, np.full(32, top)],
                                             np.tile([0, 0, -1.0], (32, 1)),
                                             multiple_hits=False)
    if len(tri) and np.median(mesh.face_normals[tri, 2]) < 0:
        mesh.invert()


def find_rim(mesh: trimesh.Trimesh, extent_m: float, source: str,
             n_azimuths: int = 360) -> PitModel:
    """The pit of a site-frame mesh: rim outline, surround level and depth, from radial
    height profiles (downward rays) about the origin.

    The surround level is the median height of the outer fifth of the profiles; each
    azimuth's rim is the first point outward whose height comes within 10 % of the pit's depth
    of that level.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Site frame, the pit axis through the origin.
    extent_m : float
        Radius about the origin that the mesh covers.
    """
    radii = np.linspace(0.0, 0.98 * extent_m, 256)
    phi = np.linspace(0.0, 2 * np.pi, n_azimuths, endpoint=False)
    rr, pp = np.meshgrid(radii, phi)  # (A, R)
    xy = np.c_[(rr * np.cos(pp)).ravel(), (rr * np.sin(pp)).ravel()]
    top = mesh.bounds[1, 2] + 10.0
    locs, idx, _ = mesh.ray.intersects_location(np.c_[xy, np.full(len(xy), top)],
                                                np.tile([0, 0, -1.0], (len(xy), 1)),
                                                multiple_hits=False)
    h = np.full(len(xy), np.nan)
    h[idx] = locs[:, 2]
    h = h.reshape(rr.shape)
    outer = radii >= 0.8 * radii[-1]
    if np.all(np.isnan(h[:, outer])):
        raise ValueError(f"{source}: no surface found round the pit; expected the mesh to "
                         "model the surrounding ground")
    level = float(np.nanmedian(h[:, outer]))
    centre = h[:, radii <= max(radii[1], 0.02 * extent_m)]
    h_centre = float(np.nanmin(centre)) if np.any(np.isfinite(centre)) else float(
        mesh.bounds[0, 2])
    drop = level - h_centre
    if not drop > 0.5:
        raise ValueError(f"{source}: no pit at the site origin (the ground there is only "
                         f"{drop:.2f} m below the surrounding level {level:.2f} m); expected the "
                         "pit centre at x, y = 0, 0 (set offset_m or centre_xy_m)")
    up = np.nan_to_num(h, nan=-np.inf) >= level - 0.1 * drop
    up[:, 0] = False
    if not np.all(up.any(axis=1)):
        raise ValueError(f"{source}: the pit reaches the edge of the modelled surface on some "
                         "azimuths; expected ground all round the pit")
    r_rim = radii[np.argmax(up, axis=1)]
    rim_xy = np.c_[r_rim * np.cos(phi), r_rim * np.sin(phi)]
    poly = Polygon(rim_xy)
    if not poly.is_valid:
        raise ValueError(f"{source}: the rim found from the mesh crosses itself "
                         f"({shapely.is_valid_reason(poly)})")
    inside = rr < r_rim[:, None]
    floor_h = h[inside & np.isfinite(h)]
    lowest = float(floor_h.min()) if floor_h.size else float(mesh.bounds[0, 2])
    has_floor = bool(np.isfinite(h[:, 0]).any())
    return PitModel(mesh=mesh, rim_xy_m=rim_xy, rim_z_m=level, depth_m=level - lowest,
                    surround_radius_m=extent_m, has_floor=has_floor, source=source)


def _reject_holes_in_pit(mesh: trimesh.Trimesh, model: PitModel, source: str) -> None:
    from trimesh.grouping import group_rows

    open_edges = mesh.edges_sorted[group_rows(mesh.edges_sorted, require_count=1)]
    if not len(open_edges):
        return
    mid = mesh.vertices[open_edges].mean(axis=1)
    r_pit = 1.5 * float(np.hypot(*model.rim_xy_m.T).max())
    near = np.hypot(mid[:, 0], mid[:, 1]) < r_pit
    if near.any():
        x, y, z = mid[near][0]
        raise ValueError(f"{source}: the mesh has {int(near.sum())} open (boundary) edges in the "
                         f"pit region (within {r_pit:.1f} m of the pit axis), e.g. near "
                         f"({x:.1f}, {y:.1f}, {z:.1f}); light and lines of sight would leak "
                         "through. Expected a closed surface over the pit and its rim (fill the "
                         "holes)")
