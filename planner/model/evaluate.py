"""A reconstructed model against the true pit: alignment, coverage, points not in the truth.

The source judged its models against a LiDAR truth after ICP at 0.2 m voxels
(coverage, and the share of model points that are not in the ground truth, its Table 1). Here:

1. **Alignment, as a mission could do it.** A similarity transform (scale, rotation,
   translation) from the registered cameras in the SfM frame to the rover's own estimates of
   where they were (``estimated_centres_m`` / ``estimated_rotations``: the true poses with a
   localisation error, :mod:`planner.model.pose_estimate`; rotation from the cameras'
   orientations, scale and translation from their centres; or
   ``trimesh.registration.procrustes`` of the centres alone), then a coarse-to-fine trimmed
   ICP against the truth: repeated closest-point pairing, each round keeping the pairs closer
   than its trim (from ``icp_coarse_trim_m`` halving down to ``icp_trim_voxels`` voxels) and
   than three median residuals (the dense cloud's outliers would otherwise drag the fit), and
   refitting a similarity (``icp_scale``; rigid without it) that moves the points onto the
   planes of the truth's faces they paired with (point-to-plane, ``icp_point_to_plane``; else
   the same procrustes onto the samples). The same alignment started from the true poses is
   reported beside it as an upper bound (``Evaluation.upper_bound``).
2. **Truth samples.** The pit's own surface (``in_pit_faces``: wherever it is, the shaft wall
   under an overhanging lip too, :func:`planner.model.truth._in_pit`) is sampled uniformly by
   area, one point per ``voxel ** 2``: each sample stands for one surface voxel. A sample is
   **wall** when its face is steeper than ``planner.model.truth.WALL_MAX_NZ``.
3. **Coverage**: the share of samples with a model point within one voxel; **wall coverage**
   (the headline: the whole pit's wall, as the source's Table 1 measured the whole model) the
   same over the wall samples; **achievable coverage** over the samples of patches the
   instance can score (best score > 0).
4. **Not in truth**: the share of model points farther than ``not_in_truth_voxels`` voxels
   from the truth surface (nearest sample first; the few in the band the sample spacing leaves
   unsure are settled against the mesh itself). Coverage and not in truth are measured at the
   same voxel, at ``voxel_m`` and at each of ``extra_voxels_m`` (``Evaluation.by_voxel``).
5. **Per patch**: each sample belongs to the nearest prior patch (within one patch size); a
   patch's reconstructed coverage is the covered share of its samples, set beside the plan's
   predicted score (0, 0.5, 1). Spearman's rank correlation of the two and the mean coverage of
   each score class say how honest the prediction is.
6. **Light under the credited views** (:func:`lit_share_under_views`): the share of the true
   surface under each image's credited patches that is lit at the image's own time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

#: Model-point distances to the truth are searched up to this many voxels (inf beyond; at least
#: the not-in-truth limit plus the unsure band).
DISTANCE_CAP_VOXELS = 5.0
#: Threads of the nearest-neighbour queries (the machine the budgets are set for has 2 cores).
QUERY_WORKERS = 2


@dataclass(frozen=True)
class EvalParams:
    """Parameters of the evaluation (see the module docstring).

    Parameters
    ----------
    voxel_m : float
        Voxel size, metres (the source: 0.2 m): the headline figures.
    extra_voxels_m : tuple of float
        Further voxel sizes at which coverage and not in truth are also measured.
    not_in_truth_voxels : float
        Model points farther than this many voxels from the truth count as not in it (1: the
        same voxel as coverage).
    icp_iterations : int
        ICP rounds after the camera-centre similarity at most (0 = none); a converged fit
        stops early. From the rover's estimated poses a fit needs many rounds: with too few a
        reference routing model fell far short of its coverage from the true poses
        (docs/results/model.md, "ICP rounds from the rover's estimated poses").
    icp_trim_voxels : float
        Pairs farther than this many voxels apart are left out of the last ICP fits.
    icp_coarse_trim_m : float
        The first ICP round's trim, metres, halved each round down to ``icp_trim_voxels``
        voxels: an alignment from the rover's estimated poses starts metres off.
    icp_max_points : int
        Model points used by ICP at most (a random subset). 20,000 (from 50,000) took two
        thirds of the evaluation's CPU time on the reference routing model and moved its
        figures by less than another seed of the evaluation does (docs/results/model.md,
        "The loop in under two minutes").
    icp_scale : bool
        ICP refits the scale too: a similarity from the rover's estimated camera centres,
        a metre or so off each, gets the scale wrong by a percent or two, which no rigid
        refinement can undo (half a metre across a 60 m pit).
    icp_point_to_plane : bool
        Each ICP round minimises the distances to the truth's face planes (its sample's face
        normal) rather than to the nearest samples. A model a metre off along a wall slides
        home in about ten rounds, where point-to-point took 100 to 250: with 40 it stopped
        early on nearly every loop, and on the reference routing model 0.62 m off, at 64.9 %
        against 85.7 % from the true poses (docs/results/model.md, "Point-to-plane ICP").
    seed : int
    """

    voxel_m: float = 0.2
    extra_voxels_m: tuple[float, ...] = (0.4,)
    not_in_truth_voxels: float = 1.0
    icp_iterations: int = 40
    icp_trim_voxels: float = 5.0
    icp_coarse_trim_m: float = 4.0
    icp_max_points: int = 20_000
    icp_scale: bool = True
    icp_point_to_plane: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        for v in (self.voxel_m, *self.extra_voxels_m):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"EvalParams: voxel sizes must be > 0 metres, got {v}")
        if self.not_in_truth_voxels <= 0 or self.icp_trim_voxels <= 0:
            raise ValueError("EvalParams: not_in_truth_voxels and icp_trim_voxels must be > 0")
        if not self.icp_coarse_trim_m >= 0:
            raise ValueError("EvalParams: icp_coarse_trim_m must be >= 0")
        if self.icp_iterations < 0 or self.icp_max_points < 10:
            raise ValueError("EvalParams: icp_iterations >= 0 and icp_max_points >= 10 needed")

    @property
    def voxels_m(self) -> tuple[float, ...]:
        """The headline voxel, then the extra ones (each once)."""
        return tuple(dict.fromkeys((self.voxel_m, *self.extra_voxels_m)))


@dataclass(frozen=True, eq=False)
class TruthSamples:
    """Area-uniform samples of the truth surface.

    points_m (S, 3) site frame; in_pit (S,) bool; patch (S,) int nearest prior patch or -1;
    face (S,) int the truth face each sample lies on; wall (S,) bool in the pit and on a face
    steeper than ``planner.model.truth.WALL_MAX_NZ``.
    """

    points_m: np.ndarray
    in_pit: np.ndarray
    patch: np.ndarray
    face: np.ndarray
    wall: np.ndarray


def sample_truth(mesh: trimesh.Trimesh, in_pit_faces: np.ndarray, voxel_m: float,
                 patch_centre_m: np.ndarray | None = None, patch_size_m: float = 5.0,
                 keep_faces: np.ndarray | None = None, seed: int = 0) -> TruthSamples:
    """One sample per ``voxel_m ** 2`` of the faces in ``keep_faces`` (default all).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The truth, site frame.
    in_pit_faces : (F,) bool
        Faces inside the pit (what coverage is measured on).
    patch_centre_m : (P, 3) float, optional
        Prior patch centres: each in-pit sample is given the nearest within ``patch_size_m``.
    keep_faces : (F,) bool, optional
        Faces to sample (e.g. near the model); default all.
    """
    from planner.model.truth import WALL_MAX_NZ

    rng = np.random.default_rng(seed)
    faces = np.nonzero(np.ones(len(mesh.faces), bool) if keep_faces is None else keep_faces)[0]
    area = np.asarray(mesh.area_faces)[faces]
    # a whole number of samples per face: floor of the expected count plus a Bernoulli rest
    expect = area / voxel_m ** 2
    count = np.floor(expect).astype(np.int64)
    count += rng.random(count.size) < (expect - count)
    f = np.repeat(faces, count)
    tri = np.asarray(mesh.triangles)[f]
    r1, r2 = rng.random((2, f.size))
    s = np.sqrt(r1)
    pts = (tri[:, 0] * (1 - s)[:, None] + tri[:, 1] * (s * (1 - r2))[:, None]
           + tri[:, 2] * (s * r2)[:, None])
    in_pit = np.asarray(in_pit_faces, bool)[f]
    wall = in_pit & (np.abs(np.asarray(mesh.face_normals)[f, 2]) < WALL_MAX_NZ)
    patch = np.full(f.size, -1, dtype=np.int64)
    if patch_centre_m is not None and len(patch_centre_m) and in_pit.any():
        d, j = cKDTree(np.asarray(patch_centre_m, float)).query(pts[in_pit],
                                                                 distance_upper_bound=patch_size_m)
        patch[np.nonzero(in_pit)[0]] = np.where(np.isfinite(d), j, -1)
    return TruthSamples(pts, in_pit, patch, f, wall)


def similarity_from_cameras(sfm_centres: np.ndarray, true_centres_m: np.ndarray,
                            sfm_cam_from_world: np.ndarray | None = None,
                            true_cam_from_site: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) similarity mapping the SfM frame onto the site frame from registered cameras.

    With the cameras' rotations (``(C, 3, 3)`` camera-from-frame, both sides) the rotation is
    the chordal mean of ``R_true^T R_sfm`` over the cameras, and scale and translation a least
    squares fit of the centres: this holds when the centres are collinear or few (several images
    from one site share a centre). Without rotations, a least-squares similarity of the centres
    alone (``trimesh.registration.procrustes``).

    Raises ``ValueError`` when the cameras cannot fix the transform (fewer than two distinct
    centres with rotations, fewer than three without).
    """
    a = np.asarray(sfm_centres, float).reshape(-1, 3)
    b = np.asarray(true_centres_m, float).reshape(-1, 3)
    spread_a = np.linalg.norm(a - a.mean(0), axis=1).max() if a.size else 0.0
    spread_b = np.linalg.norm(b - b.mean(0), axis=1).max() if b.size else 0.0
    if a.shape[0] < 2 or spread_a < 1e-9 or spread_b < 1e-9:
        raise ValueError(f"aligning needs at least 3 registered cameras at two or more places, "
                         f"got {a.shape[0]}")
    if sfm_cam_from_world is None or true_cam_from_site is None:
        if a.shape[0] < 3:
            raise ValueError(f"aligning needs at least 3 registered cameras, got {a.shape[0]}")
        matrix, _, _ = trimesh.registration.procrustes(a, b, reflection=False, translation=True,
                                                       scale=True, return_cost=True)
        return np.asarray(matrix, dtype=float)
    rs = np.asarray(sfm_cam_from_world, float).reshape(-1, 3, 3)
    rt = np.asarray(true_cam_from_site, float).reshape(-1, 3, 3)
    # site_from_sfm rotation Q satisfies R_sfm = R_true Q for every camera
    m = np.einsum("kji,kjl->il", rt, rs)  # sum of R_true^T R_sfm
    u, _, vt = np.linalg.svd(m)
    q = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    qa = a @ q.T
    da, db = qa - qa.mean(0), b - b.mean(0)
    scale = float(np.sum(da * db) / np.sum(da * da))
    out = np.eye(4)
    out[:3, :3] = scale * q
    out[:3, 3] = b.mean(0) - scale * qa.mean(0)
    return out


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) through a (4, 4) transform (column by column, no BLAS threads)."""
    p = np.asarray(points, float).reshape(-1, 3)
    m = np.asarray(matrix, float)
    return np.stack([p[:, 0] * m[j, 0] + p[:, 1] * m[j, 1] + p[:, 2] * m[j, 2] + m[j, 3]
                     for j in range(3)], axis=1)


def _point_to_plane_step(p: np.ndarray, q: np.ndarray, n: np.ndarray,
                         scale: bool) -> np.ndarray:
    """(4, 4) least-squares step moving points ``p`` onto the planes through ``q`` with normals
    ``n`` (a similarity with ``scale``, else rigid), linearised about the identity.

    About the points' centroid ``c`` the step is ``x -> c + t + (1 + s) R(w) (x - c)``; to
    first order the residual ``n . (x' - q)`` is linear in ``(w, t, s)``:
    ``n . (p - q) + w . ((p - c) x n) + t . n + s n . (p - c)``. Point-to-plane lets a model
    slide along the walls it lies on, which point-to-point pairing resists (each round moves
    it only by a share of the offset along the wall).
    """
    c = p.mean(axis=0)
    pc = p - c
    cols = [np.cross(pc, n), n] + ([np.sum(n * pc, axis=1)[:, None]] if scale else [])
    a = np.concatenate(cols, axis=1)
    b = np.sum(n * (q - p), axis=1)
    x = np.linalg.lstsq(a, b, rcond=None)[0]
    w, t = x[:3], x[3:6]
    s = 1.0 + (float(x[6]) if scale else 0.0)
    angle = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    r = np.eye(3) if angle == 0.0 else (
        np.eye(3) + np.sin(angle) / angle * k + (1.0 - np.cos(angle)) / angle ** 2 * (k @ k))
    out = np.eye(4)
    out[:3, :3] = s * r
    out[:3, 3] = c + t - s * (r @ c)
    return out


def trimmed_icp(points_m: np.ndarray, target: cKDTree, target_points: np.ndarray,
                params: EvalParams,
                target_normals: np.ndarray | None = None) -> tuple[np.ndarray, list[float]]:
    """(4, 4) refinement of already roughly aligned points (a similarity with ``icp_scale``,
    else rigid), and the RMS per round.

    Round ``k`` pairs points with targets closer than ``max(icp_coarse_trim_m / 2**k,
    icp_trim_voxels * voxel_m)`` (coarse to fine: a start metres off still finds pairs). With
    ``target_normals`` (unit, one per target point) each round is a point-to-plane step
    (:func:`_point_to_plane_step`), else a point-to-point procrustes. It stops at the finest
    trim when a round moves the points by less than a thousandth of a voxel or the residual
    repeats that of two rounds before (the pairing flipping between two sets).
    """
    rng = np.random.default_rng(params.seed)
    p = np.asarray(points_m, float)
    if p.shape[0] > params.icp_max_points:
        p = p[rng.choice(p.shape[0], params.icp_max_points, replace=False)]
    total = np.eye(4)
    rms: list[float] = []
    fine = params.icp_trim_voxels * params.voxel_m
    for k in range(params.icp_iterations):
        trim = max(fine, params.icp_coarse_trim_m / 2.0 ** k)
        moved = apply(total, p)
        d, j = target.query(moved, distance_upper_bound=trim, workers=QUERY_WORKERS)
        ok = np.isfinite(d)
        if ok.sum() < 10:
            break
        # tighten to three median residuals (at least a voxel): far pairs are outliers, and a
        # fixed cut-off would let them pull the fit toward themselves
        ok &= d <= max(params.voxel_m, 3.0 * float(np.median(d[ok])))
        rms.append(float(np.sqrt(np.mean(d[ok] ** 2))))
        if target_normals is None:
            step = np.asarray(trimesh.registration.procrustes(
                moved[ok], target_points[j[ok]], reflection=False, translation=True,
                scale=params.icp_scale, return_cost=True)[0])
        else:
            step = _point_to_plane_step(moved[ok], target_points[j[ok]],
                                        target_normals[j[ok]], params.icp_scale)
        total = step @ total
        shift = float(np.max(np.linalg.norm(apply(step, moved[ok]) - moved[ok], axis=1)))
        # done when a round at the finest trim barely moves the points, or when the pairing
        # flips between two sets (the residual back to that of two rounds before)
        if trim <= fine and (shift < 1e-3 * params.voxel_m or (
                len(rms) >= 3 and abs(rms[-1] - rms[-3]) < 1e-4 * params.voxel_m)):
            break
    return total, rms


@dataclass(frozen=True)
class VoxelFigures:
    """Coverage and not in truth measured at one voxel size (shares in [0, 1]).

    ``coverage`` is the whole pit surface (wall, floor, underside of a lip), ``wall_coverage``
    its wall, ``coverage_achievable`` the achievable patches' surface (NaN if none).
    """

    voxel_m: float
    coverage: float
    wall_coverage: float
    coverage_achievable: float
    not_in_truth: float


@dataclass(frozen=True)
class UpperBound:
    """The same figures with the alignment started from the true camera poses."""

    camera_rms_m: float
    figures: dict[float, VoxelFigures]


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The figures of one model (see the module docstring).

    Attributes
    ----------
    coverage : float
        Share of the pit's whole surface covered (headline voxel).
    wall_coverage : float
        Share of the pit's whole wall covered (headline voxel): the headline figure.
    coverage_achievable : float
        Share of the achievable patches' surface covered (NaN if none are achievable).
    not_in_truth : float
        Share of model points farther than ``not_in_truth_voxels`` voxels from the truth.
    by_voxel : dict
        Voxel size (m) -> :class:`VoxelFigures`, the headline voxel first.
    aligned_from : str
        "rover estimates" or "true poses": what the headline alignment started from.
    upper_bound : UpperBound or None
        The figures of the alignment started from the true poses (None when the headline is).
    n_points : int
        Model points evaluated.
    camera_rms_m : float
        RMS distance of the aligned SfM camera centres from the TRUE ones, metres (over the
        cameras kept by the refit: those within three median residuals, or a metre).
    cameras_used : int
        Cameras the similarity was fitted to.
    scale : float
        Scale of the similarity (metres per SfM unit).
    icp_rms_m : list of float
        Trimmed ICP residual per round, metres.
    patch_coverage : (P,) float
        Covered share of each patch's samples (NaN for a patch with none).
    patch_predicted : (P,) float
        The plan's predicted score of each patch (0, 0.5, 1).
    spearman : float
        Rank correlation of predicted score and coverage over patches with samples (NaN when
        either is constant).
    class_mean : dict
        Predicted score -> (number of patches, mean coverage).
    transform : (4, 4) float
        SfM frame -> site frame.
    distance_m : (N,) float
        Distance of each aligned model point to the truth (nearest sample; exact near the
        threshold), metres; inf beyond ``DISTANCE_CAP_VOXELS`` voxels.
    aligned_m : (N, 3) float
        The aligned model points, site frame.
    samples : TruthSamples
        The headline voxel's truth samples, and ``covered`` (S,) bool which of them the model
        covers.
    """

    coverage: float
    wall_coverage: float
    coverage_achievable: float
    not_in_truth: float
    by_voxel: dict[float, VoxelFigures]
    aligned_from: str
    upper_bound: UpperBound | None
    n_points: int
    camera_rms_m: float
    cameras_used: int
    scale: float
    icp_rms_m: list[float]
    patch_coverage: np.ndarray
    patch_predicted: np.ndarray
    spearman: float
    class_mean: dict[float, tuple[int, float]]
    transform: np.ndarray
    distance_m: np.ndarray = field(repr=False)
    aligned_m: np.ndarray = field(repr=False)
    samples: TruthSamples | None = field(repr=False, default=None)
    covered: np.ndarray | None = field(repr=False, default=None)


@dataclass(frozen=True, eq=False)
class _Truth:
    """The truth sampled at each voxel size, with its trees; ``icp_normals`` the face normal
    of each sample ICP pairs with (those at ``voxel_m``), or None for point-to-point."""

    mesh: trimesh.Trimesh
    samples: dict[float, TruthSamples]
    trees: dict[float, cKDTree]
    achievable: dict[float, np.ndarray]
    icp_normals: np.ndarray | None = None


def _align(points: np.ndarray, sfm_centres: np.ndarray, ref_centres: np.ndarray,
           true_centres: np.ndarray, sfm_rotations: np.ndarray | None,
           ref_rotations: np.ndarray | None, truth: _Truth | None,
           params: EvalParams) -> tuple[np.ndarray, float, int, list[float]]:
    """(transform, camera RMS against the true centres, cameras used, ICP RMS per round)."""
    sim = similarity_from_cameras(sfm_centres, ref_centres, sfm_rotations, ref_rotations)
    res = np.linalg.norm(apply(sim, sfm_centres) - np.asarray(ref_centres, float), axis=1)
    # one refit without the cameras the mapper placed badly (beyond three median residuals
    # and a metre): a single misregistered image otherwise tilts the whole model
    good = res <= max(1.0, 3.0 * float(np.median(res)))
    if 3 <= good.sum() < res.size:
        sim = similarity_from_cameras(
            np.asarray(sfm_centres)[good], np.asarray(ref_centres)[good],
            None if sfm_rotations is None else np.asarray(sfm_rotations)[good],
            None if ref_rotations is None else np.asarray(ref_rotations)[good])
    else:
        good = np.ones(res.size, dtype=bool)
    icp, icp_rms = np.eye(4), list[float]()
    if truth is not None and params.icp_iterations:
        v = params.voxel_m
        icp, icp_rms = trimmed_icp(apply(sim, points), truth.trees[v], truth.samples[v].points_m,
                                   params, truth.icp_normals)
    transform = icp @ sim
    cam_err = (apply(transform, sfm_centres) - np.asarray(true_centres, float))[good]
    return transform, float(np.sqrt(np.mean(np.sum(cam_err ** 2, axis=1)))), int(good.sum()), icp_rms


def _measure(pts: np.ndarray, truth: _Truth, params: EvalParams
             ) -> tuple[dict[float, VoxelFigures], np.ndarray, np.ndarray]:
    """Figures per voxel; and the headline voxel's point distances and covered samples."""
    out: dict[float, VoxelFigures] = {}
    d_head = np.zeros(0)
    covered_head = np.zeros(0, dtype=bool)
    for v in params.voxels_m:
        samples, tree = truth.samples[v], truth.trees[v]
        # distances only searched up to DISTANCE_CAP_VOXELS (inf beyond): what is measured is
        # whether a point is farther than the limit, and a bounded search prunes the far points
        limit = params.not_in_truth_voxels * v
        d, _ = tree.query(pts, distance_upper_bound=max(DISTANCE_CAP_VOXELS * v, limit + 1.5 * v),
                          workers=QUERY_WORKERS)
        unsure = (d > limit) & (d < limit + 1.5 * v)
        if unsure.any():
            d[unsure] = np.minimum(d[unsure], _surface_distance(truth.mesh, samples, tree,
                                                                pts[unsure]))
        covered = np.zeros(samples.points_m.shape[0], dtype=bool)
        if pts.shape[0]:
            dm, _ = cKDTree(pts, balanced_tree=False, compact_nodes=False).query(
                samples.points_m, distance_upper_bound=v, workers=QUERY_WORKERS)
            covered = np.isfinite(dm)

        def share(mask: np.ndarray, cov: np.ndarray = covered) -> float:
            return float(cov[mask].mean()) if mask.any() else float("nan")

        out[v] = VoxelFigures(voxel_m=v, coverage=share(samples.in_pit),
                              wall_coverage=share(samples.wall),
                              coverage_achievable=share(truth.achievable[v]),
                              not_in_truth=float(np.mean(d > limit)) if d.size else float("nan"))
        if v == params.voxel_m:
            d_head, covered_head = d, covered
    return out, d_head, covered_head


def evaluate_model(points: np.ndarray, sfm_centres: np.ndarray, true_centres_m: np.ndarray,
                   mesh: trimesh.Trimesh, in_pit_faces: np.ndarray, patch_centre_m: np.ndarray,
                   patch_predicted: np.ndarray, patch_achievable: np.ndarray,
                   params: EvalParams | None = None, patch_size_m: float = 5.0,
                   sfm_rotations: np.ndarray | None = None,
                   true_rotations: np.ndarray | None = None,
                   estimated_centres_m: np.ndarray | None = None,
                   estimated_rotations: np.ndarray | None = None) -> Evaluation:
    """Align ``points`` (SfM frame) to the truth and measure them.

    Parameters
    ----------
    points : (N, 3) float
        Model points, SfM frame.
    sfm_centres, true_centres_m : (C, 3) float
        The same registered cameras' centres in the SfM frame and (true) in the site frame.
    mesh, in_pit_faces
        The truth and the pit's own surface (see the module docstring).
    patch_centre_m : (P, 3) float
        Prior patch centres.
    patch_predicted : (P,) float
        Predicted score per patch (0, 0.5, 1).
    patch_achievable : (P,) bool
        Patches the instance can score.
    sfm_rotations, true_rotations : (C, 3, 3) float, optional
        The same cameras' camera-from-frame rotations (see :func:`similarity_from_cameras`).
    estimated_centres_m, estimated_rotations : (C, 3), (C, 3, 3) float, optional
        The rover's own estimates of the same cameras' poses: when given, the headline
        alignment starts from them and the true-pose alignment is the ``upper_bound``.
    """
    params = params or EvalParams()
    v = params.voxel_m
    true_c = np.asarray(true_centres_m, float).reshape(-1, 3)
    have_est = estimated_centres_m is not None
    ref_c = np.asarray(estimated_centres_m, float).reshape(-1, 3) if have_est else true_c
    ref_r = estimated_rotations if have_est else true_rotations
    if have_est and ref_r is None and true_rotations is not None:
        raise ValueError("estimated_rotations are needed with estimated_centres_m when the "
                         "true rotations are given")
    # a first similarity places the model, so the truth can be sampled where it could be
    sim0 = similarity_from_cameras(sfm_centres, ref_c, sfm_rotations, ref_r)
    pts0 = apply(sim0, points)
    lo, hi = pts0.min(axis=0) - 10.0, pts0.max(axis=0) + 10.0
    c = np.asarray(mesh.triangles_center)
    near = np.all((c >= lo) & (c <= hi), axis=1) | np.asarray(in_pit_faces, bool)
    ach = np.asarray(patch_achievable, bool)
    samples, trees, achievable = {}, {}, {}
    for vox in params.voxels_m:
        ts = sample_truth(mesh, in_pit_faces, vox, patch_centre_m, patch_size_m,
                          keep_faces=near, seed=params.seed)
        samples[vox] = ts
        # sliding-midpoint trees (not balanced, not compacted) build several times faster on
        # millions of points; queries are exact either way
        trees[vox] = cKDTree(ts.points_m, balanced_tree=False, compact_nodes=False)
        has = ts.patch >= 0
        a = has.copy()
        a[has] = ach[ts.patch[has]]
        achievable[vox] = a
    # gathered once: both alignments (the rover's estimates, the true poses) pair with them
    normals = (np.asarray(mesh.face_normals)[samples[v].face] if params.icp_point_to_plane
               else None)
    truth = _Truth(mesh, samples, trees, achievable, normals)

    transform, cam_rms, used, icp_rms = _align(points, sfm_centres, ref_c, true_c,
                                               sfm_rotations, ref_r, truth, params)
    pts = apply(transform, points)
    figures, d, covered = _measure(pts, truth, params)
    upper = None
    if have_est:
        t_up, rms_up, _, _ = _align(points, sfm_centres, true_c, true_c, sfm_rotations,
                                    true_rotations, truth, params)
        upper = UpperBound(camera_rms_m=rms_up,
                           figures=_measure(apply(t_up, points), truth, params)[0])

    head = truth.samples[v]
    n_p = len(patch_centre_m)
    has = head.patch >= 0
    n_s = np.bincount(head.patch[has], minlength=n_p)
    n_c = np.bincount(head.patch[has], weights=covered[has], minlength=n_p)
    with np.errstate(invalid="ignore", divide="ignore"):
        patch_cov = np.where(n_s > 0, n_c / np.maximum(n_s, 1), np.nan)
    pred = np.asarray(patch_predicted, float)
    rho = spearman(pred[n_s > 0], patch_cov[n_s > 0])
    classes = {}
    for score in sorted(set(np.round(pred[n_s > 0], 6).tolist())):
        sel = (n_s > 0) & (np.abs(pred - score) < 1e-6)
        classes[float(score)] = (int(sel.sum()), float(np.mean(patch_cov[sel])))
    f = figures[v]
    return Evaluation(coverage=f.coverage, wall_coverage=f.wall_coverage,
                      coverage_achievable=f.coverage_achievable, not_in_truth=f.not_in_truth,
                      by_voxel=figures,
                      aligned_from="rover estimates" if have_est else "true poses",
                      upper_bound=upper, n_points=int(pts.shape[0]), camera_rms_m=cam_rms,
                      cameras_used=used, scale=float(np.cbrt(abs(np.linalg.det(transform[:3, :3])))),
                      icp_rms_m=icp_rms, patch_coverage=patch_cov, patch_predicted=pred,
                      spearman=rho, class_mean=classes, transform=transform, distance_m=d,
                      aligned_m=pts, samples=head, covered=covered)


def lit_share_under_views(mesh: trimesh.Trimesh, samples: TruthSamples,
                          image_patches: list[np.ndarray], image_sun_in_site: np.ndarray,
                          max_per_patch: int = 64, seed: int = 0) -> tuple[float, np.ndarray]:
    """The share of the true surface under credited views that is lit at each image's time.

    For each image, the truth samples of the patches it is credited with (at most
    ``max_per_patch`` per patch, a seeded subset) are lit when their face turns toward the
    sun and a shadow ray toward the sun leaves the truth without a hit. The plan credits a
    view as lit on the prior; this says how much of it the true pit really lit.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The truth (its Embree intersector is used).
    samples : TruthSamples
        Truth samples with their patch (e.g. ``Evaluation.samples``).
    image_patches : list of (k,) int
        The credited patches of each image.
    image_sun_in_site : (I, 3) float
        The sun direction at each image's time, site frame.

    Returns
    -------
    (share over every credited sample, (I,) share per image (NaN for an image with none))
    """
    from planner.lighting import occluded

    rng = np.random.default_rng(seed)
    has = samples.patch >= 0
    idx = np.nonzero(has)[0]
    order = np.argsort(samples.patch[idx], kind="stable")
    idx = idx[order]
    pat = samples.patch[idx]
    n_p = int(pat.max(initial=-1)) + 1
    bounds = np.searchsorted(pat, np.arange(n_p + 1))
    normals = np.asarray(mesh.face_normals)
    per_image = np.full(len(image_patches), np.nan)
    lit_total, n_total = 0, 0
    suns = np.asarray(image_sun_in_site, float).reshape(-1, 3)
    for i, (patches, sun) in enumerate(zip(image_patches, suns, strict=True)):
        chosen = []
        for k in np.asarray(patches, dtype=np.int64):
            if 0 <= k < n_p and bounds[k + 1] > bounds[k]:
                mine = idx[bounds[k]:bounds[k + 1]]
                if mine.size > max_per_patch:
                    mine = rng.choice(mine, max_per_patch, replace=False)
                chosen.append(mine)
        if not chosen:
            continue
        s = np.concatenate(chosen)
        unit = sun / np.linalg.norm(sun)
        n = normals[samples.face[s]]
        facing = n @ unit > 0
        lit = facing.copy()
        if facing.any():
            origin = samples.points_m[s[facing]] + 0.02 * n[facing]
            lit[facing] = ~occluded(mesh, origin, np.broadcast_to(unit, origin.shape))
        per_image[i] = float(lit.mean())
        lit_total += int(lit.sum())
        n_total += int(lit.size)
    return (lit_total / n_total if n_total else float("nan")), per_image


def _surface_distance(mesh: trimesh.Trimesh, truth: TruthSamples, tree: cKDTree,
                      points: np.ndarray, k: int = 8) -> np.ndarray:
    """Exact distance to the truth over the faces of each point's ``k`` nearest samples."""
    from planner.model.closest_point import min_distance_to_faces

    _, j = tree.query(points, k=k, workers=QUERY_WORKERS)
    return min_distance_to_faces(points, np.asarray(mesh.triangles), truth.face[j])


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (NaN when either side is constant or too short)."""
    from scipy.stats import spearmanr

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)
