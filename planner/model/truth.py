"""The true pit: a seeded perturbation of the prior at the scales a satellite prior misses.

Plans are made on the prior; images are rendered from the truth and models are
judged against it, as the source did with an orbital prior and a LiDAR truth. The truth adds,
in this order, to a copy of the prior's mesh refined to ``mesh_step_m``:

1. **Layering with ledges** (walls): the wall is cut into horizontal beds of random thickness;
   each bed juts out by its own resistance times ``ledge_m`` at its top and recedes toward its
   base, so resistant beds form overhanging ledges over weaker ones (lunar pit walls, e.g.
   Mare Tranquillitatis, show such layered mare basalt).
2. **Roughness** (walls): fractal value noise (:mod:`planner.model.noise`) of RMS
   ``roughness_m`` with its coarsest wavelength ``roughness_scale_m``, along the surface normal.
3. **Talus apron** (wall foot): a scree slope at ``talus_slope_deg`` (the angle of repose) up
   to ``talus_height_m`` on the wall; floor points are raised to the slope and wall points below
   it are pushed out onto it. The slope is measured from the floor: ground higher up (a funnel
   under the rim, a ramp) is never raised above it.
4. **Boulders** (floor): ``boulders`` irregular blocks, radii between the two
   ``boulder_radius_m`` bounds with a power-law (many small, few large), half sunk.

Refinement is conforming (edges longer than the step are split, and both faces sharing an edge
split it the same way), so displacement opens no cracks that light could leak through.
Everything is seeded: the same spec gives the same truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from planner.mesh_file import read_mesh_file
from planner.model.noise import fbm
from planner.terrain import PitModel

#: Vertices whose normal is within this of horizontal (|n_z| below it) count as wall.
WALL_MAX_NZ = 0.7
#: The pit's surface reaches at most this far outside the rim outline (overhangs, metres).
IN_PIT_REACH_M = 40.0
#: ... and at most this far below the prior's floor (scree and boulders only raise it).
IN_PIT_BELOW_FLOOR_M = 2.0


@dataclass(frozen=True)
class TruthParams:
    """A seeded perturbation of the prior (see the module docstring for each term).

    Parameters
    ----------
    seed : int
    roughness_m : float
        RMS of the wall roughness, metres (0 = smooth walls).
    roughness_scale_m : float
        Wavelength of the roughness's coarsest octave, metres; octaves halve down to the mesh.
    layer_thickness_m : (float, float)
        Bed thickness range, metres.
    ledge_m : float
        How far the most resistant bed juts out, metres (0 = no layering).
    talus_height_m : float
        Height of the scree apron on the wall above the floor, metres (0 = none).
    talus_slope_deg : float
        Slope of the apron, degrees (angle of repose, about 30-37 for regolith and scree).
    boulders : int
        Number of boulders on the floor.
    boulder_radius_m : (float, float)
        Smallest and largest boulder radius, metres.
    mesh_step_m : float
        Longest edge of the refined mesh inside the pit, metres.
    albedo : float
        Mean albedo of the surface (normal albedo; Moon mare about 0.1, Mars about 0.25).
    albedo_contrast : float
        Relative spread of the albedo texture (its fractal noise times this).
    albedo_scale_m : float
        Coarsest wavelength of the albedo texture, metres.
    """

    seed: int = 0
    roughness_m: float = 0.5
    roughness_scale_m: float = 6.0
    layer_thickness_m: tuple[float, float] = (3.0, 8.0)
    ledge_m: float = 1.0
    talus_height_m: float = 8.0
    talus_slope_deg: float = 34.0
    boulders: int = 40
    boulder_radius_m: tuple[float, float] = (0.4, 2.5)
    mesh_step_m: float = 0.8
    albedo: float = 0.12
    albedo_contrast: float = 0.35
    albedo_scale_m: float = 4.0

    def __post_init__(self) -> None:
        for name in ("roughness_m", "ledge_m", "talus_height_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"TruthParams.{name} must be >= 0 metres, got {v}")
        for name in ("roughness_scale_m", "mesh_step_m", "albedo_scale_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"TruthParams.{name} must be > 0 metres, got {v}")
        lo, hi = self.layer_thickness_m
        if not 0 < lo <= hi:
            raise ValueError(f"TruthParams.layer_thickness_m must be 0 < min <= max, got "
                             f"{self.layer_thickness_m}")
        lo, hi = self.boulder_radius_m
        if not 0 < lo <= hi:
            raise ValueError(f"TruthParams.boulder_radius_m must be 0 < min <= max, got "
                             f"{self.boulder_radius_m}")
        if self.boulders < 0:
            raise ValueError(f"TruthParams.boulders must be >= 0, got {self.boulders}")
        if not 5.0 <= self.talus_slope_deg <= 60.0:
            raise ValueError(f"TruthParams.talus_slope_deg must be in [5, 60], got "
                             f"{self.talus_slope_deg}")
        if not 0 < self.albedo < 1:
            raise ValueError(f"TruthParams.albedo must be in (0, 1), got {self.albedo}")
        if not 0 <= self.albedo_contrast < 1:
            raise ValueError(f"TruthParams.albedo_contrast must be in [0, 1), got "
                             f"{self.albedo_contrast}")


@dataclass(frozen=True)
class TruthMeshFile:
    """A user's truth mesh (site frame after ``scale`` and ``offset_m``), with its albedo."""

    path: Path
    scale: float = 1.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0
    albedo: float = 0.12
    albedo_contrast: float = 0.35
    albedo_scale_m: float = 4.0

    def __post_init__(self) -> None:
        if not self.scale > 0:
            raise ValueError(f"TruthMeshFile {self.path}: scale must be > 0, got {self.scale}")


@dataclass(frozen=True, eq=False)
class Truth:
    """The true pit.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Site frame, metres; face normals out of the rock.
    in_pit : (F,) bool
        The pit's own surface, wherever it is (below the rim level and joined to the pit's
        opening: the shaft wall under an overhanging lip too; see :func:`_in_pit`): the
        surface coverage is measured on.
    rim_z_m, floor_z_m : float
        Rim level and the prior's floor level, metres.
    seed, albedo, albedo_contrast, albedo_scale_m
        The albedo texture (see :func:`planner.model.photometry.albedo_at`).
    """

    mesh: trimesh.Trimesh
    in_pit: np.ndarray
    rim_z_m: float
    floor_z_m: float
    seed: int
    albedo: float
    albedo_contrast: float
    albedo_scale_m: float


def refine(mesh: trimesh.Trimesh, max_edge_m: float, region: np.ndarray | None = None,
           max_rounds: int = 24) -> trimesh.Trimesh:
    """Split every edge longer than ``max_edge_m`` (inside ``region``) until none is left.

    Each round marks edges, adds their midpoints and splits every face by how many of its edges
    are marked (1 -> 2, 2 -> 3, 3 -> 4 faces). Both faces of an edge see the same mark, so the
    result is conforming (no T-junctions). Orientation is kept.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    max_edge_m : float
    region : (2, 3) float, optional
        An axis-aligned box ``[[x0, y0, z0], [x1, y1, z1]]`` that the midpoints of split edges
        lie in; None refines everywhere.
    """
    verts = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    for _ in range(max_rounds):
        e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        key = np.sort(e, axis=1)
        flat = key[:, 0] * np.int64(verts.shape[0]) + key[:, 1]
        ukey, inv = np.unique(flat, return_inverse=True)
        uniq = np.c_[ukey // verts.shape[0], ukey % verts.shape[0]]
        inv = inv.reshape(-1, 3)
        length = np.linalg.norm(verts[uniq[:, 0]] - verts[uniq[:, 1]], axis=1)
        mid = 0.5 * (verts[uniq[:, 0]] + verts[uniq[:, 1]])
        marked = length > max_edge_m
        if region is not None:
            marked &= np.all((mid >= region[0]) & (mid <= region[1]), axis=1)
        if not marked.any():
            break
        mid_id = np.full(uniq.shape[0], -1, dtype=np.int64)
        mid_id[marked] = verts.shape[0] + np.arange(int(marked.sum()))
        verts = np.concatenate([verts, mid[marked]])
        m = mid_id[inv]  # (F, 3): midpoint of edge (v0v1, v1v2, v2v0) or -1
        mk = m >= 0
        count = mk.sum(axis=1)
        out = [faces[count == 0]]
        sel = count == 3
        if sel.any():
            v, mm = faces[sel], m[sel]
            out += [np.c_[v[:, 0], mm[:, 0], mm[:, 2]], np.c_[mm[:, 0], v[:, 1], mm[:, 1]],
                    np.c_[mm[:, 2], mm[:, 1], v[:, 2]], np.c_[mm[:, 0], mm[:, 1], mm[:, 2]]]
        for n_marked in (1, 2):
            sel = np.nonzero(count == n_marked)[0]
            if sel.size == 0:
                continue
            if n_marked == 1:
                r = np.argmax(mk[sel], axis=1)  # rotate the marked edge to position 0
            else:
                r = (np.argmin(mk[sel], axis=1) + 1) % 3  # rotate the unmarked edge to 2
            idx = (r[:, None] + np.arange(3)) % 3
            v = np.take_along_axis(faces[sel], idx, axis=1)
            mm = np.take_along_axis(m[sel], idx, axis=1)
            if n_marked == 1:
                out += [np.c_[v[:, 0], mm[:, 0], v[:, 2]], np.c_[mm[:, 0], v[:, 1], v[:, 2]]]
            else:
                out += [np.c_[mm[:, 0], v[:, 1], mm[:, 1]], np.c_[v[:, 0], mm[:, 0], mm[:, 1]],
                        np.c_[v[:, 0], mm[:, 1], v[:, 2]]]
        faces = np.concatenate(out)
    return trimesh.Trimesh(verts, faces, process=False)


def _layer_offset_m(z_m: np.ndarray, rim_z_m: float, params: TruthParams,
                    rng: np.random.Generator) -> np.ndarray:
    """Outward offset of the wall at heights ``z_m`` from the beds (a sawtooth per bed)."""
    depth = rim_z_m - z_m
    lo, hi = params.layer_thickness_m
    span = float(max(depth.max(initial=0.0), 0.0)) + hi
    tops = [0.0]
    while tops[-1] < span:
        tops.append(tops[-1] + rng.uniform(lo, hi))
    tops_a = np.asarray(tops)
    resistance = rng.uniform(0.0, 1.0, tops_a.size)
    k = np.clip(np.searchsorted(tops_a, depth, side="right") - 1, 0, tops_a.size - 2)
    s = (depth - tops_a[k]) / (tops_a[k + 1] - tops_a[k])  # 0 at the bed's top, 1 at its base
    return params.ledge_m * resistance[k] * (1.0 - 0.7 * s)


def perturb_prior(model: PitModel, params: TruthParams) -> Truth:
    """The true pit of ``params`` built on the prior ``model`` (see the module docstring)."""
    rng = np.random.default_rng(params.seed)
    rim_z = float(model.rim_z_m)
    floor_z = rim_z - float(model.depth_m)
    rim_r = float(np.max(np.hypot(model.rim_xy_m[:, 0], model.rim_xy_m[:, 1])))
    reach = rim_r + 10.0
    box = np.array([[-reach, -reach, floor_z - 5.0], [reach, reach, rim_z + 1.0]])
    mesh = refine(model.mesh, params.mesh_step_m, box)
    verts = np.asarray(mesh.vertices, dtype=float).copy()
    normal = np.asarray(mesh.vertex_normals, dtype=float)
    import shapely

    grown = shapely.buffer(shapely.Polygon(model.rim_xy_m), 2.0)
    # the pit's own surface: not the solid's outer skirt or bottom
    below_rim = ((verts[:, 2] < rim_z - 1e-6) & (verts[:, 2] > floor_z - 2.0)
                 & shapely.contains_xy(grown, verts[:, 0], verts[:, 1]))
    wall = below_rim & (np.abs(normal[:, 2]) < WALL_MAX_NZ)
    ground = below_rim & ~wall & (normal[:, 2] > 0)

    # 1-2. beds and roughness along the normal of the wall, faded to zero at the rim edge so
    # the rim line stays where the prior put it
    if wall.any():
        zw = verts[wall, 2]
        fade = np.clip((rim_z - zw) / 2.0, 0.0, 1.0)
        offset = _layer_offset_m(zw, rim_z, params, rng)
        octaves = max(1, int(np.floor(np.log2(params.roughness_scale_m / params.mesh_step_m))) + 1)
        rough = fbm(verts[wall], params.roughness_scale_m, octaves, seed=params.seed + 101)
        std = float(np.std(rough)) or 1.0
        offset = offset + params.roughness_m * rough / std
        horiz = normal[wall].copy()
        horiz[:, 2] = 0.0
        horiz /= np.maximum(np.linalg.norm(horiz, axis=1, keepdims=True), 1e-9)
        verts[wall] += (fade * offset)[:, None] * horiz

    # 3. talus apron: pushed out from the wall foot and raised on the floor near it
    if params.talus_height_m > 0 and wall.any() and ground.any():
        tan_slope = np.tan(np.radians(params.talus_slope_deg))
        foot = wall & (verts[:, 2] < floor_z + params.talus_height_m + params.mesh_step_m)
        if foot.any():
            tree = cKDTree(verts[foot, :2])
            # wall below the apron's top: out along the horizontal normal to meet the slope
            low = wall & (verts[:, 2] < floor_z + params.talus_height_m)
            h = verts[low, 2] - floor_z
            run = (params.talus_height_m - h) / tan_slope
            horiz = normal[low].copy()
            horiz[:, 2] = 0.0
            horiz /= np.maximum(np.linalg.norm(horiz, axis=1, keepdims=True), 1e-9)
            verts[low] += run[:, None] * horiz
            # floor within the apron's reach: up to the slope from the wall foot
            d, _ = tree.query(verts[ground, :2], distance_upper_bound=params.talus_height_m
                              / tan_slope + 1.0)
            # the apron's surface stands at most talus_height_m above the floor: ground that is
            # already higher (a funnel or a ramp above the wall foot, which a horizontal
            # distance alone puts "near" it) is raised only to that surface, if at all
            above_floor = np.maximum(0.0, verts[ground, 2] - floor_z)
            rise = np.where(np.isfinite(d), np.maximum(
                0.0, params.talus_height_m - np.nan_to_num(d, posinf=1e9) * tan_slope
                - above_floor), 0.0)
            lumps = 0.15 * params.talus_height_m * fbm(verts[ground], 3.0, 3, seed=params.seed + 202)
            verts[ground, 2] += np.where(rise > 0, np.maximum(rise + lumps * (rise > 0.5), 0.0), 0.0)

    body = trimesh.Trimesh(verts, np.asarray(mesh.faces), process=False)
    parts = [body]
    in_pit = [_in_pit(body, model, rim_z)]

    # 4. boulders on the floor (not on the apron's steep part)
    if params.boulders > 0 and ground.any():
        flat = ground & (np.asarray(body.vertex_normals)[:, 2] > 0.95)
        cand = np.nonzero(flat)[0]
        if cand.size:
            picks = rng.choice(cand, size=params.boulders, replace=True)
            lo, hi = params.boulder_radius_m
            u = rng.uniform(0.0, 1.0, params.boulders)
            radius = lo * (hi / lo) ** (u ** 2.0)  # a steep power law: mostly small blocks
            for i, (vid, r) in enumerate(zip(picks, radius, strict=True)):
                rock = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
                rv = np.asarray(rock.vertices)
                bumpy = 1.0 + 0.25 * fbm(rv * 1.3, 1.0, 2, seed=params.seed + 1000 + i)
                squash = np.array([rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2), rng.uniform(0.5, 0.8)])
                centre = verts[vid] + [0.0, 0.0, 0.35 * r]
                rock = trimesh.Trimesh(rv * bumpy[:, None] * squash * r + centre,
                                       np.asarray(rock.faces), process=False)
                parts.append(rock)
                in_pit.append(np.ones(len(rock.faces), dtype=bool))
    out = trimesh.util.concatenate(parts) if len(parts) > 1 else body
    assert isinstance(out, trimesh.Trimesh)
    return Truth(mesh=out, in_pit=np.concatenate(in_pit), rim_z_m=rim_z, floor_z_m=floor_z,
                 seed=params.seed, albedo=params.albedo, albedo_contrast=params.albedo_contrast,
                 albedo_scale_m=params.albedo_scale_m)


def _in_pit(mesh: trimesh.Trimesh, model: PitModel, rim_z_m: float,
            reach_m: float = IN_PIT_REACH_M) -> np.ndarray:
    """The pit's own surface: faces below the rim level connected to the pit's opening.

    Only faces between the rim level and ``IN_PIT_BELOW_FLOOR_M`` below the prior's floor are
    considered (the prior is a closed solid whose bottom lies under the floor). Seeds are the
    faces among them inside the rim outline grown by a metre (the shaft seen from above:
    floor, the walls a straight shaft has); every face below the rim that is
    joined to a seed through shared edges of faces below the rim belongs to the pit too (the
    wall under an overhanging lip, which lies outside the rim outline; the lip's underside).
    The solid's outer skirt and bottom meet the pit only at rim level, so they stay out; a
    face farther than ``reach_m`` outside the rim outline never counts (a leak through a
    user's mesh). Whole separate parts (boulders) count when one of their faces is a seed.
    """
    import shapely
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    outline = shapely.Polygon(model.rim_xy_m)
    c = np.asarray(mesh.triangles_center)
    floor_z = rim_z_m - float(model.depth_m)
    below = (c[:, 2] < rim_z_m - 0.05) & (c[:, 2] > floor_z - IN_PIT_BELOW_FLOOR_M)
    seed = below & shapely.contains_xy(shapely.buffer(outline, 1.0), c[:, 0], c[:, 1])
    near = below & shapely.contains_xy(shapely.buffer(outline, reach_m), c[:, 0], c[:, 1])
    adj = np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)
    keep = near[adj[:, 0]] & near[adj[:, 1]]
    adj = adj[keep]
    n = len(mesh.faces)
    graph = coo_matrix((np.ones(adj.shape[0], dtype=np.int8), (adj[:, 0], adj[:, 1])),
                       shape=(n, n))
    _, label = connected_components(graph, directed=False)
    seeded = np.zeros(int(label.max(initial=-1)) + 1, dtype=bool)
    seeded[label[seed]] = True
    return near & seeded[label]


def load_truth_mesh(spec: TruthMeshFile, model: PitModel) -> Truth:
    """A user's truth mesh; ``ValueError`` naming the file if it is unreadable or empty."""
    path = Path(spec.path)
    mesh = read_mesh_file(path, spec.scale, spec.offset_m)
    rim_z = float(model.rim_z_m)
    return Truth(mesh=mesh, in_pit=_in_pit(mesh, model, rim_z), rim_z_m=rim_z,
                 floor_z_m=rim_z - float(model.depth_m), seed=spec.seed, albedo=spec.albedo,
                 albedo_contrast=spec.albedo_contrast, albedo_scale_m=spec.albedo_scale_m)


def build_truth(model: PitModel, spec: TruthParams | TruthMeshFile) -> Truth:
    """The true pit of a spec: a perturbation of the prior ``model`` or a user's mesh."""
    if isinstance(spec, TruthMeshFile):
        return load_truth_mesh(spec, model)
    return perturb_prior(model, spec)
