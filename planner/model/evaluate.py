"""A reconstructed model against the true pit: alignment, coverage, points not in the truth.

Owner: model. The source judged its models against a LiDAR truth after ICP at 0.2 m voxels
(coverage, and the share of model points that are not in the ground truth, its Table 1). Here:

1. **Alignment.** A similarity transform (scale, rotation, translation) from the registered
   cameras in the SfM frame to the true ones (rotation from the cameras' orientations, scale
   and translation from their centres; or ``trimesh.registration.procrustes`` of the centres
   alone), then
   a trimmed ICP: repeated closest-point pairing with the truth, each round keeping the pairs
   closer than ``icp_trim_voxels`` voxels and than three median residuals (the dense cloud's
   outliers would otherwise drag the fit) and refitting a rigid transform with the same
   procrustes.
2. **Truth samples.** The truth surface inside the pit is sampled uniformly by area, one point
   per ``voxel_m ** 2``: each sample stands for one surface voxel.
3. **Coverage**: the share of samples with a model point within ``voxel_m``; **achievable
   coverage**: the same over the samples of patches the instance can score (best score > 0).
4. **Not in truth**: the share of model points farther than two voxels from the truth surface
   (nearest sample first; the few in the band the sample spacing leaves unsure are settled
   against the mesh itself).
5. **Per patch**: each sample belongs to the nearest prior patch (within one patch size); a
   patch's reconstructed coverage is the covered share of its samples, set beside the plan's
   predicted score (0, 0.5, 1). Spearman's rank correlation of the two and the mean coverage of
   each score class say how honest the prediction is.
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
        Voxel size, metres (the source: 0.2 m).
    not_in_truth_voxels : float
        Model points farther than this many voxels from the truth count as not in it.
    icp_iterations : int
        ICP rounds after the camera-centre similarity (0 = none).
    icp_trim_voxels : float
        Pairs farther than this many voxels apart are left out of each ICP fit.
    icp_max_points : int
        Model points used by ICP at most (a random subset).
    seed : int
    """

    voxel_m: float = 0.2
    not_in_truth_voxels: float = 2.0
    icp_iterations: int = 15
    icp_trim_voxels: float = 5.0
    icp_max_points: int = 50_000
    seed: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.voxel_m) and self.voxel_m > 0):
            raise ValueError(f"EvalParams.voxel_m must be > 0 metres, got {self.voxel_m}")
        if self.not_in_truth_voxels <= 0 or self.icp_trim_voxels <= 0:
            raise ValueError("EvalParams: not_in_truth_voxels and icp_trim_voxels must be > 0")
        if self.icp_iterations < 0 or self.icp_max_points < 10:
            raise ValueError("EvalParams: icp_iterations >= 0 and icp_max_points >= 10 needed")


@dataclass(frozen=True, eq=False)
class TruthSamples:
    """Area-uniform samples of the truth surface.

    points_m (S, 3) site frame; in_pit (S,) bool; patch (S,) int nearest prior patch or -1;
    face (S,) int the truth face each sample lies on.
    """

    points_m: np.ndarray
    in_pit: np.ndarray
    patch: np.ndarray
    face: np.ndarray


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
    patch = np.full(f.size, -1, dtype=np.int64)
    if patch_centre_m is not None and len(patch_centre_m) and in_pit.any():
        d, j = cKDTree(np.asarray(patch_centre_m, float)).query(pts[in_pit],
                                                                 distance_upper_bound=patch_size_m)
        patch[np.nonzero(in_pit)[0]] = np.where(np.isfinite(d), j, -1)
    return TruthSamples(pts, in_pit, patch, f)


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


def trimmed_icp(points_m: np.ndarray, target: cKDTree, target_points: np.ndarray,
                params: EvalParams) -> tuple[np.ndarray, list[float]]:
    """(4, 4) rigid refinement of already roughly aligned points, and the RMS per round."""
    rng = np.random.default_rng(params.seed)
    p = np.asarray(points_m, float)
    if p.shape[0] > params.icp_max_points:
        p = p[rng.choice(p.shape[0], params.icp_max_points, replace=False)]
    total = np.eye(4)
    rms: list[float] = []
    trim = params.icp_trim_voxels * params.voxel_m
    for _ in range(params.icp_iterations):
        moved = apply(total, p)
        d, j = target.query(moved, distance_upper_bound=trim)
        ok = np.isfinite(d)
        if ok.sum() < 10:
            break
        # tighten to three median residuals (at least a voxel): far pairs are outliers, and a
        # fixed cut-off would let them pull the fit toward themselves
        ok &= d <= max(params.voxel_m, 3.0 * float(np.median(d[ok])))
        rms.append(float(np.sqrt(np.mean(d[ok] ** 2))))
        step, _, _ = trimesh.registration.procrustes(moved[ok], target_points[j[ok]],
                                                     reflection=False, translation=True,
                                                     scale=False, return_cost=True)
        total = np.asarray(step) @ total
        if np.linalg.norm(np.asarray(step)[:3, 3]) < 1e-4 * params.voxel_m:
            break
    return total, rms


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The figures of one model (see the module docstring).

    Attributes
    ----------
    coverage : float
        Share of the in-pit truth surface covered.
    coverage_achievable : float
        Share of the achievable patches' surface covered (NaN if none are achievable).
    not_in_truth : float
        Share of model points farther than ``not_in_truth_voxels`` voxels from the truth.
    n_points : int
        Model points evaluated.
    camera_rms_m : float
        RMS distance of the aligned SfM camera centres from the true ones, metres (over the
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
    """

    coverage: float
    coverage_achievable: float
    not_in_truth: float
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


def evaluate_model(points: np.ndarray, sfm_centres: np.ndarray, true_centres_m: np.ndarray,
                   mesh: trimesh.Trimesh, in_pit_faces: np.ndarray, patch_centre_m: np.ndarray,
                   patch_predicted: np.ndarray, patch_achievable: np.ndarray,
                   params: EvalParams | None = None, patch_size_m: float = 5.0,
                   sfm_rotations: np.ndarray | None = None,
                   true_rotations: np.ndarray | None = None) -> Evaluation:
    """Align ``points`` (SfM frame) to the truth and measure them.

    Parameters
    ----------
    points : (N, 3) float
        Model points, SfM frame.
    sfm_centres, true_centres_m : (C, 3) float
        The same registered cameras' centres in the SfM frame and (true) in the site frame.
    mesh, in_pit_faces
        The truth and its in-pit faces.
    patch_centre_m : (P, 3) float
        Prior patch centres.
    patch_predicted : (P,) float
        Predicted score per patch (0, 0.5, 1).
    patch_achievable : (P,) bool
        Patches the instance can score.
    sfm_rotations, true_rotations : (C, 3, 3) float, optional
        The same cameras' camera-from-frame rotations (see :func:`similarity_from_cameras`).
    """
    params = params or EvalParams()
    v = params.voxel_m
    sim = similarity_from_cameras(sfm_centres, true_centres_m, sfm_rotations, true_rotations)
    cam_err = apply(sim, sfm_centres) - np.asarray(true_centres_m, float)
    # one refit without the cameras the mapper placed badly (beyond three median residuals
    # and a metre): a single misregistered image otherwise tilts the whole model
    res = np.linalg.norm(cam_err, axis=1)
    good = res <= max(1.0, 3.0 * float(np.median(res)))
    if 3 <= good.sum() < res.size:
        sim = similarity_from_cameras(
            np.asarray(sfm_centres)[good], np.asarray(true_centres_m)[good],
            None if sfm_rotations is None else np.asarray(sfm_rotations)[good],
            None if true_rotations is None else np.asarray(true_rotations)[good])
        cam_err = (apply(sim, sfm_centres) - np.asarray(true_centres_m, float))[good]
    pts = apply(sim, points)
    # sample the truth where the model could be: the pit, and whatever the model reaches
    lo, hi = pts.min(axis=0) - 5.0, pts.max(axis=0) + 5.0
    c = np.asarray(mesh.triangles_center)
    near = np.all((c >= lo) & (c <= hi), axis=1) | np.asarray(in_pit_faces, bool)
    truth = sample_truth(mesh, in_pit_faces, v, patch_centre_m, patch_size_m, keep_faces=near,
                         seed=params.seed)
    # sliding-midpoint trees (not balanced, not compacted) build several times faster on
    # millions of points; queries are exact either way
    tree = cKDTree(truth.points_m, balanced_tree=False, compact_nodes=False)
    icp, icp_rms = (trimmed_icp(pts, tree, truth.points_m, params) if params.icp_iterations
                    else (np.eye(4), []))
    pts = apply(icp, pts)
    transform = icp @ sim

    # distance of model points to the truth; settle the unsure band against the mesh.
    # Distances are only searched up to DISTANCE_CAP_VOXELS (inf beyond): what is measured is
    # whether a point is farther than the limit, and a bounded search prunes the far points
    limit = params.not_in_truth_voxels * v
    d, _ = tree.query(pts, distance_upper_bound=max(DISTANCE_CAP_VOXELS * v, limit + 1.5 * v),
                      workers=QUERY_WORKERS)
    unsure = (d > limit) & (d < limit + 1.5 * v)
    if unsure.any():
        d[unsure] = np.minimum(d[unsure], _surface_distance(mesh, truth, tree, pts[unsure]))
    not_in = float(np.mean(d > limit)) if d.size else float("nan")

    # coverage of truth samples by model points within one voxel
    covered = np.zeros(truth.points_m.shape[0], dtype=bool)
    if pts.shape[0]:
        dm, _ = cKDTree(pts, balanced_tree=False, compact_nodes=False).query(
            truth.points_m, distance_upper_bound=v, workers=QUERY_WORKERS)
        covered = np.isfinite(dm)
    pit = truth.in_pit
    coverage = float(covered[pit].mean()) if pit.any() else float("nan")
    n_p = len(patch_centre_m)
    has = truth.patch >= 0
    n_s = np.bincount(truth.patch[has], minlength=n_p)
    n_c = np.bincount(truth.patch[has], weights=covered[has], minlength=n_p)
    with np.errstate(invalid="ignore", divide="ignore"):
        patch_cov = np.where(n_s > 0, n_c / np.maximum(n_s, 1), np.nan)
    ach = np.asarray(patch_achievable, bool)
    ach_samples = has.copy()
    ach_samples[has] = ach[truth.patch[has]]
    cov_ach = float(covered[ach_samples].mean()) if ach_samples.any() else float("nan")
    pred = np.asarray(patch_predicted, float)
    rho = spearman(pred[n_s > 0], patch_cov[n_s > 0])
    classes = {}
    for score in sorted(set(np.round(pred[n_s > 0], 6).tolist())):
        sel = (n_s > 0) & (np.abs(pred - score) < 1e-6)
        classes[float(score)] = (int(sel.sum()), float(np.mean(patch_cov[sel])))
    return Evaluation(coverage=coverage, coverage_achievable=cov_ach, not_in_truth=not_in,
                      n_points=int(pts.shape[0]),
                      camera_rms_m=float(np.sqrt(np.mean(np.sum(cam_err ** 2, axis=1)))),
                      cameras_used=int(cam_err.shape[0]),
                      scale=float(np.cbrt(abs(np.linalg.det(sim[:3, :3])))), icp_rms_m=icp_rms,
                      patch_coverage=patch_cov, patch_predicted=pred, spearman=rho,
                      class_mean=classes, transform=transform, distance_m=d, aligned_m=pts)


def _surface_distance(mesh: trimesh.Trimesh, truth: TruthSamples, tree: cKDTree,
                      points: np.ndarray, k: int = 8) -> np.ndarray:
    """Exact distance to the truth over the faces of each point's ``k`` nearest samples."""
    _, j = tree.query(points, k=k)
    faces = truth.face[j]  # (N, k)
    tri = np.asarray(mesh.triangles)[faces.ravel()]
    closest = trimesh.triangles.closest_point(tri, np.repeat(points, k, axis=0))
    dist = np.linalg.norm(closest - np.repeat(points, k, axis=0), axis=1).reshape(-1, k)
    return dist.min(axis=1)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (NaN when either side is constant or too short)."""
    from scipy.stats import spearmanr

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)
