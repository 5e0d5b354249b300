"""Images alone -> a 3D model: pycolmap structure from motion, then a CPU dense step.

Steps (each reported through ``on_progress``):

1. **Features**: SIFT (pycolmap, CPU), one shared SIMPLE_RADIAL camera whose focal length the
   mapper refines (the images carry no EXIF; all come from the one mast camera), starting from
   the camera's calibrated focal length when given (never its poses).
2. **Matching**: exhaustive up to ``exhaustive_max_images`` images; beyond that sequential
   matching over the image order (the plan's order: neighbouring images share a site or a
   visit) with ``sequential_overlap`` neighbours (quadratic overlap adds the 2nd, 4th, 8th ...
   neighbour). Both with geometric verification. Sequential matching loses images whose
   neighbours in that order are not their neighbours on the wall (a reference plan not in
   route order falls apart into several models), so image sets up to 200 are matched
   exhaustively. ``skylight model --matching footprint`` (:mod:`planner.model.pairs`) matches
   only the pairs whose planned footprints overlap.
3. **Incremental mapping**: pycolmap's incremental pipeline; every model it finds is kept and
   reported, and the largest one is used. Given the rover's own estimates of where each image
   was taken (``prior_centres_m``; never the true poses), the largest model's camera centres
   are fitted to them by a similarity; where ``mapping="fast"`` (fewer, shorter global bundle
   adjustments) built a model more than ``max_prior_rms_m`` off, the mapping is run again with
   pycolmap's own options and the model that fits the estimates better is kept. (On gen100_moon
   the fast mapper twice built a model of 103-125 images whose cameras were 25-49 m RMS from
   where they were taken, covering 0-1 % of the wall; mapped again with the default options
   the same matches gave cameras 0.6 m off and 66 % of the achievable wall:
   docs/results/model.md, "A broken model, caught by the rover's own poses".)
4. **Dense** (pycolmap's PatchMatch needs CUDA): each registered image is paired with the
   ``pairs_per_image`` registered images it shares most sparse points with, at a triangulation
   angle in
   ``[min_pair_angle_deg, max_pair_angle_deg]``; each pair is undistorted and rectified
   (OpenCV), matched with semi-global block matching over the disparity range its shared sparse
   points span, and triangulated, less the disparities it cannot trust (at depth edges, on the
   rims of unmatched areas, at either end of the search range:
   :func:`planner.model.dense.trusted_disparity`). The depth points of all pairs are fused: a
   point is kept when another pair put a point in the same voxel (``support_px`` pixel
   footprints at the median sparse depth), which removes the isolated mismatches a single pair
   makes.

Four partners per image, dropping disparities within 8 px of the range ends, is the default:
of the variants measured on the reference plans it covered the most of the achievable wall
for the fewest points not in the truth (the measurements: docs/results/model.md, "Dense step
variants").

Nothing here reads the true poses: coordinates are the SfM frame's (arbitrary scale and pose);
:mod:`planner.model.evaluate` aligns them to the truth. The pose estimates only judge a model,
they never place a camera.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Incremental mapper options of ``mapping = "fast"``: a global bundle adjustment only after
#: the model grew by 40 % (pycolmap: 10 %), at most two refinements of at most 30 iterations,
#: local adjustments of at most 15: about 0.6 of the default mapper's CPU time for the same
#: registered images and points on the reference plans (docs/results/model.md, "Fast mapping").
FAST_MAPPING = {"ba_global_frames_ratio": 1.4, "ba_global_points_ratio": 1.4,
                "ba_global_max_refinements": 2, "ba_global_max_num_iterations": 30,
                "ba_local_max_num_iterations": 15}

#: Called with (stage, done, total) as a long step advances.
OnProgress = Callable[[str, int, int], None]


def _noop(stage: str, done: int, total: int) -> None:
    pass


@dataclass(frozen=True)
class ReconstructParams:
    """How images become a model (see the module docstring).

    Parameters
    ----------
    max_features : int
        SIFT features per image at most.
    first_octave : int
        SIFT's first octave: -1 upsamples the image twice (more small features, about 3x the
        time), 0 starts at full resolution.
    exhaustive_max_images : int
        Exhaustive matching up to this many images, sequential beyond.
    sequential_overlap : int
        Sequential matching: each image is matched to this many next images.
    dense : bool
        Run the dense step (else the model is the sparse cloud).
    dense_scale : float
        Rectified pairs are matched at this share of the image size.
    min_pair_angle_deg, max_pair_angle_deg : float
        Triangulation angles (median over the shared sparse points) a dense pair may have.
    max_axis_angle_deg : float
        Largest angle between the two optical axes of a dense pair (rectification of views
        turned further apart than this warps the images too much).
    pairs_per_image : int
        Dense partners of each image at most.
    support_px : float
        Fusion voxel, in pixel footprints (at the dense scale and the median sparse depth): a
        point is kept when another pair put a point in its voxel. One point per footprint is
        written.
    focal_px : float or None
        The mast camera's calibrated focal length, as the starting value the mapper refines;
        None starts from COLMAP's default guess (1.2 x the image width), which wide lenses are
        far from (a 60 degree FOV is 0.87 x) and which then converges to a wrong model.
    mapping : str
        "fast" (:data:`FAST_MAPPING`: fewer and shorter global bundle adjustments) or
        "default" (pycolmap's incremental mapper as it comes).
    max_prior_rms_m : float
        With pose estimates given (``reconstruct(prior_centres_m=...)``) and ``mapping="fast"``:
        a model whose camera centres are further than this RMS from the estimates, after a
        similarity fit, is mapped again with the default options (module docstring, step 3).
        Good models sit at 0.1-1.6 m from the true centres and the estimates are about 1 m off
        (:class:`planner.model.pose_estimate.PoseErrorParams`); the broken ones were 25-49 m.
    num_threads : int
    """

    max_features: int = 4096
    first_octave: int = 0
    exhaustive_max_images: int = 200
    sequential_overlap: int = 20
    dense: bool = True
    dense_scale: float = 0.5
    min_pair_angle_deg: float = 2.0
    max_pair_angle_deg: float = 40.0
    max_axis_angle_deg: float = 40.0
    pairs_per_image: int = 4
    support_px: float = 3.0
    focal_px: float | None = None
    mapping: str = "fast"
    max_prior_rms_m: float = 5.0
    num_threads: int = 2

    def __post_init__(self) -> None:
        if self.max_features < 64:
            raise ValueError(f"ReconstructParams.max_features must be >= 64, got {self.max_features}")
        if self.first_octave not in (-1, 0, 1):
            raise ValueError(f"ReconstructParams.first_octave must be -1, 0 or 1, got "
                             f"{self.first_octave}")
        if not 0.1 <= self.dense_scale <= 1.0:
            raise ValueError(f"ReconstructParams.dense_scale must be in [0.1, 1], got "
                             f"{self.dense_scale}")
        if not 0 < self.min_pair_angle_deg < self.max_pair_angle_deg < 90:
            raise ValueError("ReconstructParams: need 0 < min_pair_angle_deg < "
                             "max_pair_angle_deg < 90")
        if self.mapping not in ("fast", "default"):
            raise ValueError(f"ReconstructParams.mapping must be 'fast' or 'default', got "
                             f"{self.mapping!r}")
        if not self.max_prior_rms_m > 0:
            raise ValueError(f"ReconstructParams.max_prior_rms_m must be > 0, got "
                             f"{self.max_prior_rms_m}")
        if self.sequential_overlap < 1 or self.exhaustive_max_images < 2 or self.pairs_per_image < 1:
            raise ValueError("ReconstructParams: sequential_overlap >= 1, exhaustive_max_images "
                             ">= 2 and pairs_per_image >= 1 needed")


@dataclass(frozen=True)
class ImageStatus:
    """What happened to one image.

    ``reason`` is empty for an image registered in the model used; otherwise it says why not.
    """

    name: str
    keypoints: int
    verified_pairs: int
    best_inliers: int
    model: int  # index of the model that registered it, -1 = none
    reason: str


@dataclass(frozen=True, eq=False)
class SfmResult:
    """The outcome of :func:`reconstruct`.

    Attributes
    ----------
    points : (N, 3) float
        The fused dense cloud (or the sparse one), SfM frame.
    colors : (N,) uint8
        Grey value of each point.
    sparse_points : (M, 3) float
    cameras : dict name -> (centre (3,), cam_from_world (3, 4)) of the registered images,
        SfM frame.
    images : list of ImageStatus, one per input image, in name order.
    models : list of int
        Registered images of every model the mapper found (largest first).
    focal_px : float
        Refined focal length of the shared camera (NaN with no model).
    matcher : str
        "exhaustive", "sequential" or "pairs" (a given pair list).
    timing_s : dict
        Seconds per stage.
    dense_pairs : int
    prior_rms_m : float
        RMS distance of the model's camera centres from the pose estimates after a similarity
        fit (NaN without estimates, or with fewer than three registered at two places).
    remapped : bool
        The fast mapping's model was too far from the estimates and the mapping was run again
        (``prior_rms_m`` is then the kept model's; ``first_prior_rms_m`` the first's).
    first_prior_rms_m : float
    """

    points: np.ndarray
    colors: np.ndarray
    sparse_points: np.ndarray
    cameras: dict[str, tuple[np.ndarray, np.ndarray]]
    images: list[ImageStatus]
    models: list[int]
    focal_px: float
    matcher: str
    timing_s: dict[str, float] = field(default_factory=dict)
    dense_pairs: int = 0
    prior_rms_m: float = float("nan")
    remapped: bool = False
    first_prior_rms_m: float = float("nan")

    @property
    def n_registered(self) -> int:
        return sum(1 for s in self.images if s.model == 0)


def _image_names(image_dir: Path) -> list[str]:
    return sorted(p.name for p in image_dir.iterdir()
                  if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff"))


def reconstruct(image_dir: str | Path, work_dir: str | Path, params: ReconstructParams | None = None,
                on_progress: OnProgress = _noop,
                pairs: Sequence[tuple[str, str]] | None = None,
                prior_centres_m: Mapping[str, np.ndarray] | None = None) -> SfmResult:
    """Structure from motion and a dense step from the images in ``image_dir`` alone.

    ``work_dir`` receives the COLMAP database and sparse models (replaced if present).
    ``pairs`` (image file names) restricts matching to those pairs (``pycolmap.
    match_image_pairs``, e.g. the footprint overlaps of :mod:`planner.model.pairs`); None
    matches exhaustively or sequentially (see the module docstring). ``prior_centres_m`` (image
    name -> the rover's estimate of the camera centre, any metric frame) judges the mapping
    (step 3 of the module docstring). Raises ``ValueError`` when the folder holds fewer than
    two images or a pair names an image not in it.
    """
    import pycolmap

    params = params or ReconstructParams()
    image_dir, work_dir = Path(image_dir), Path(work_dir)
    if not image_dir.is_dir():
        raise ValueError(f"{image_dir}: not a folder of images")
    names = _image_names(image_dir)
    if len(names) < 2:
        raise ValueError(f"{image_dir}: {len(names)} image(s) found (PNG/JPEG/TIFF); structure "
                         "from motion needs at least two")
    if work_dir.exists():
        shutil.rmtree(work_dir)
    work_dir.mkdir(parents=True)
    db_path = work_dir / "database.db"
    timing: dict[str, float] = {}
    pycolmap.logging.minloglevel = 2  # keep COLMAP's INFO lines off the user's terminal

    t0 = time.perf_counter()
    on_progress("features", 0, len(names))
    ext = pycolmap.FeatureExtractionOptions()
    ext.sift.max_num_features = params.max_features
    ext.sift.first_octave = params.first_octave
    ext.num_threads = params.num_threads
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    if params.focal_px is not None:
        from PIL import Image

        with Image.open(image_dir / names[0]) as first:
            w, h = first.size
        reader.camera_params = f"{params.focal_px},{w / 2.0},{h / 2.0},0.0"
    pycolmap.extract_features(db_path, image_dir, image_names=names,
                              camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=ext, device=pycolmap.Device.cpu)
    timing["features"] = time.perf_counter() - t0
    on_progress("features", len(names), len(names))

    t1 = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = params.num_threads
    if pairs is not None:
        known = set(names)
        bad = sorted({n for p in pairs for n in p if n not in known})
        if bad:
            raise ValueError(f"{image_dir}: the pair list names images not in the folder: "
                             f"{bad[:5]}")
        matcher = "pairs"
        pair_file = work_dir / "pairs.txt"
        pair_file.write_text("".join(f"{a} {b}\n" for a, b in pairs if a != b))
        on_progress("matching (pairs)", 0, 1)
        imported = pycolmap.ImportedPairingOptions()
        imported.match_list_path = str(pair_file)
        pycolmap.match_image_pairs(db_path, matching_options=matching, pairing_options=imported,
                                   device=pycolmap.Device.cpu)
    elif len(names) <= params.exhaustive_max_images:
        matcher = "exhaustive"
        on_progress("matching (exhaustive)", 0, 1)
        pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        matcher = "sequential"
        on_progress("matching (sequential)", 0, 1)
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = params.sequential_overlap
        pairing.quadratic_overlap = True
        pycolmap.match_sequential(db_path, matching_options=matching, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
    timing["matching"] = time.perf_counter() - t1
    on_progress(f"matching ({matcher})", 1, 1)

    t2 = time.perf_counter()
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = params.num_threads
    if params.mapping == "fast":
        for name, value in FAST_MAPPING.items():
            setattr(opts, name, value)
    done = [0]

    def next_image() -> None:
        done[0] += 1
        on_progress("mapping", done[0], len(names))

    on_progress("mapping", 0, len(names))
    recs = pycolmap.incremental_mapping(db_path, image_dir, work_dir / "sparse", opts,
                                        next_image_callback=next_image)
    models = sorted(recs.values(), key=lambda r: r.num_reg_images(), reverse=True)
    rms = first_rms = _prior_rms(models, prior_centres_m)
    remapped = False
    if params.mapping == "fast" and rms > params.max_prior_rms_m:
        done[0] = 0
        on_progress("mapping (again, default options)", 0, len(names))
        again = pycolmap.IncrementalPipelineOptions()
        again.num_threads = params.num_threads
        recs2 = pycolmap.incremental_mapping(db_path, image_dir, work_dir / "sparse_default",
                                             again, next_image_callback=next_image)
        models2 = sorted(recs2.values(), key=lambda r: r.num_reg_images(), reverse=True)
        rms2 = _prior_rms(models2, prior_centres_m)
        remapped = True
        if rms2 < rms or (models2 and not models):
            models, rms = models2, rms2
    timing["mapping"] = time.perf_counter() - t2
    statuses = _image_statuses(db_path, names, models)

    if not models:
        return SfmResult(np.zeros((0, 3)), np.zeros(0, np.uint8), np.zeros((0, 3)), {}, statuses,
                         [], float("nan"), matcher, timing, remapped=remapped)
    rec = models[0]
    cameras = {}
    for im in rec.images.values():
        if im.has_pose:
            m = np.asarray(im.cam_from_world().matrix(), dtype=float)
            cameras[im.name] = (np.asarray(im.projection_center(), dtype=float), m)
    sparse = np.array([p.xyz for p in rec.points3D.values()], dtype=float).reshape(-1, 3)
    sparse_col = np.array([np.mean(p.color) for p in rec.points3D.values()]).astype(np.uint8)
    cam = next(iter(rec.cameras.values()))
    focal = float(cam.params[0])
    points, colors, n_pairs = sparse, sparse_col, 0
    if params.dense:
        t3 = time.perf_counter()
        from planner.model.dense import dense_cloud

        points, colors, n_pairs = dense_cloud(rec, image_dir, params, on_progress)
        timing["dense"] = time.perf_counter() - t3
        if points.shape[0] == 0:  # no usable pair: fall back to the sparse cloud
            points, colors = sparse, sparse_col
    return SfmResult(points, colors, sparse, cameras, statuses,
                     [r.num_reg_images() for r in models], focal, matcher, timing, n_pairs,
                     prior_rms_m=rms, remapped=remapped, first_prior_rms_m=first_rms)


def _prior_rms(models: list[Any], prior_centres_m: Mapping[str, np.ndarray] | None) -> float:
    """RMS distance, metres, of the largest model's camera centres from the pose estimates
    after the least-squares similarity between them (NaN where it cannot be fitted)."""
    if prior_centres_m is None or not models:
        return float("nan")
    from planner.model.evaluate import apply, similarity_from_cameras

    pairs = [(np.asarray(im.projection_center(), float), np.asarray(prior_centres_m[im.name], float))
             for im in models[0].images.values() if im.has_pose and im.name in prior_centres_m]
    if len(pairs) < 3:
        return float("nan")
    sfm, est = (np.array(x).reshape(-1, 3) for x in zip(*pairs, strict=True))
    try:
        m = similarity_from_cameras(sfm, est)
    except ValueError:  # too few distinct places to fix a similarity
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((apply(m, sfm) - est) ** 2, axis=1))))


def _image_statuses(db_path: Path, names: list[str], models: list[Any]) -> list[ImageStatus]:
    """Per image: keypoints, verified pairs, and why it is not in the model used."""
    import pycolmap

    in_model: dict[str, int] = {}
    for k, rec in enumerate(models):
        for im in rec.images.values():
            if im.has_pose and im.name not in in_model:
                in_model[im.name] = k
    with pycolmap.Database.open(db_path) as db:
        by_id = {im.image_id: im.name for im in db.read_all_images()}
        keypoints = {by_id[i]: db.num_keypoints_for_image(i) for i in by_id}
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
    pairs = {n: 0 for n in names}
    best = {n: 0 for n in names}
    for pid, n_in in zip(pair_ids, inliers, strict=True):
        a, b = pycolmap.pair_id_to_image_pair(pid)
        for i in (a, b):
            name = by_id.get(i)
            if name is not None and n_in > 0:
                pairs[name] += 1
                best[name] = max(best[name], int(n_in))
    out = []
    for n in names:
        k = in_model.get(n, -1)
        kp = int(keypoints.get(n, 0))
        if k == 0:
            reason = ""
        elif k > 0:
            reason = (f"registered in a separate model #{k} ({models[k].num_reg_images()} images) "
                      "that shares too few matches with the main one")
        elif kp < 50:
            reason = f"only {kp} features: the image is dark (shadow, night) or featureless"
        elif pairs[n] == 0:
            reason = (f"{kp} features but no geometrically verified match with any other image "
                      "(no overlap, or lighting too different)")
        else:
            reason = (f"{pairs[n]} verified pair(s), best {best[n]} inliers, but the mapper "
                      "could not place it (too few matches to 3D points of the model)")
        out.append(ImageStatus(n, kp, pairs[n], best[n], k, reason))
    return out
