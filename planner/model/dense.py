"""The CPU dense step: rectified image pairs, semi-global matching, fused depth points.

See :mod:`planner.model.reconstruct` (step 4) for the method and why: pycolmap's
PatchMatch stereo needs CUDA, and OpenCV's StereoSGBM on rectified pairs is the standard CPU
alternative. Frames: everything is in the SfM frame of the pycolmap reconstruction.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

#: Widest disparity search (pixels at the dense scale): the time of SGBM grows with it.
MAX_DISPARITY_SPAN_PX = 192
#: Darker rectified pixels are not matched: shadow and sky carry only sensor noise.
DARK_LEVEL = 12
#: Disparities this close (pixels) to either end of a pair's search range are dropped: most
#: of the points there are off the truth, many times the share overall; dropping a wider band
#: as well cost coverage (docs/results/model.md, "Untrusted disparities").
RANGE_EDGE_PX = 8
#: Pixels whose disparity gradient (|Sobel x| + |Sobel y|, unmatched pixels counted at the
#: range's low end) exceeds this are dropped: depth edges and the rims of unmatched areas,
#: where a larger share of the points is off the truth than overall (the same page).
MAX_DISPARITY_STEP = 16.0
#: Fewest shared sparse points that make two images a dense pair.
MIN_SHARED_POINTS = 20


def _pose(im: Any) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(im.cam_from_world().matrix(), dtype=float)
    return m[:, :3], m[:, 3]


def choose_pairs(rec: Any, params: Any) -> list[tuple[int, int, np.ndarray]]:
    """Dense pairs (image id a, image id b, shared point ids) of a pycolmap reconstruction."""
    ims = {i: im for i, im in rec.images.items() if im.has_pose}
    centre = {i: np.asarray(im.projection_center(), dtype=float) for i, im in ims.items()}
    axis = {i: _pose(im)[0][2] for i, im in ims.items()}
    shared: dict[tuple[int, int], list[int]] = defaultdict(list)
    for pid, p in rec.points3D.items():
        ids = sorted({el.image_id for el in p.track.elements if el.image_id in ims})
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                shared[(ids[a], ids[b])].append(pid)
    xyz = {pid: np.asarray(p.xyz, dtype=float) for pid, p in rec.points3D.items()}
    scored: dict[int, list[tuple[int, int, int]]] = defaultdict(list)
    lo, hi = np.radians(params.min_pair_angle_deg), np.radians(params.max_pair_angle_deg)
    cos_axis = np.cos(np.radians(params.max_axis_angle_deg))
    for (a, b), pids in shared.items():
        if len(pids) < MIN_SHARED_POINTS or float(axis[a] @ axis[b]) < cos_axis:
            continue
        x = np.array([xyz[p] for p in pids])
        ra, rb = x - centre[a], x - centre[b]
        cos = np.sum(ra * rb, axis=1) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
        ang = float(np.median(np.arccos(np.clip(cos, -1.0, 1.0))))
        if lo <= ang <= hi:
            scored[a].append((len(pids), a, b))
            scored[b].append((len(pids), a, b))
    chosen: dict[tuple[int, int], None] = {}
    for i in sorted(scored):
        for _, a, b in sorted(scored[i], reverse=True)[:params.pairs_per_image]:
            chosen[(a, b)] = None
    return [(a, b, np.asarray(shared[(a, b)])) for a, b in chosen]


def _rectified_pair(rec: Any, a: int, b: int, pids: np.ndarray, image_dir: Path,
                    params: Any, grey: dict[str, np.ndarray | None] | None = None,
                    xyz: dict[int, np.ndarray] | None = None
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """Points (N, 3) SfM frame and grey values (N,) of one rectified SGBM pair, or None.

    ``grey`` holds the images already read (name -> grey image, None = unreadable), ``xyz``
    the sparse points' coordinates by id; what is missing is read from ``rec`` and the disk.
    """
    import cv2

    ia, ib = rec.images[a], rec.images[b]
    cam = rec.cameras[ia.camera_id]
    f, cx, cy = (float(v) for v in cam.params[:3])
    k1 = float(cam.params[3]) if len(cam.params) > 3 else 0.0
    w, h = int(cam.width), int(cam.height)
    kmat = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    dist = np.array([k1, 0.0, 0.0, 0.0, 0.0])
    ra, ta = _pose(ia)
    rb, tb = _pose(ib)
    r_rel = rb @ ra.T
    t_rel = tb - r_rel @ ta
    size = (max(16, int(round(w * params.dense_scale))), max(16, int(round(h * params.dense_scale))))
    r1, r2, p1, p2, _, _, _ = cv2.stereoRectify(kmat, dist, kmat, dist, (w, h), r_rel, t_rel,
                                                flags=0, alpha=0.5,
                                                newImageSize=size)
    if abs(p2[1, 3]) > abs(p2[0, 3]):
        return None  # a vertical baseline: SGBM searches along rows only
    # where the pair's sparse points land in the rectified views; each view's principal point
    # is then moved so that they sit in the middle of it (convergent views otherwise leave the
    # shared part of the scene hundreds of pixels apart, or outside one of the images)
    # (P2 projects points given in the rectified frame of view a, not of view b)
    x = np.array([xyz[int(p)] if xyz is not None else rec.points3D[int(p)].xyz
                  for p in pids], dtype=float)
    xa = (r1 @ (ra @ x.T + ta[:, None])).T
    ok = xa[:, 2] > 0
    if ok.sum() < MIN_SHARED_POINTS:
        return None
    xa = xa[ok]
    fr = float(p1[0, 0])
    ua = fr * xa[:, 0] / xa[:, 2]
    ub = (fr * xa[:, 0] + p2[0, 3]) / xa[:, 2]
    p1, p2 = p1.copy(), p2.copy()
    p1[0, 2] = size[0] / 2.0 - float(np.median(ua))
    p2[0, 2] = size[0] / 2.0 - float(np.median(ub))
    disp = (ua + p1[0, 2]) - (ub + p2[0, 2])
    # the middle of the sparse disparities, widened, at most MAX_DISPARITY_SPAN_PX: the near
    # ground under the mast spans hundreds of pixels of disparity and is not what is modelled
    d_lo, d_med, d_hi = np.percentile(disp, [10, 50, 90])
    margin = 0.25 * (d_hi - d_lo) + 16
    d_lo = max(d_lo - margin, d_med - MAX_DISPARITY_SPAN_PX / 2)
    d_hi = min(d_hi + margin, d_med + MAX_DISPARITY_SPAN_PX / 2)
    d_min = int(np.floor(d_lo))
    n_disp = int(np.ceil((d_hi - d_min) / 16.0)) * 16
    if abs(d_min) + n_disp >= size[0] - 2 * 5:
        return None
    img_a, img_b = ((grey[n] if grey is not None and n in grey else _read_grey(image_dir / n))
                    for n in (ia.name, ib.name))
    if img_a is None or img_b is None:
        return None
    maps = [cv2.initUndistortRectifyMap(kmat, dist, r, p, size, cv2.CV_32FC1) for r, p in
            ((r1, p1), (r2, p2))]
    rect_a = cv2.remap(img_a, maps[0][0], maps[0][1], cv2.INTER_LINEAR)
    rect_b = cv2.remap(img_b, maps[1][0], maps[1][1], cv2.INTER_LINEAR)
    block = 5
    sgbm = cv2.StereoSGBM.create(minDisparity=d_min, numDisparities=n_disp, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = sgbm.compute(rect_a, rect_b).astype(np.float32) / 16.0
    valid = trusted_disparity(d, d_min, n_disp) & (rect_a > DARK_LEVEL)
    if not valid.any():
        return None
    # triangulate in the rectified frame of view a: d = ua - ub = -f Tx / Z + (cx1 - cx2)
    vv, uu = np.nonzero(valid)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = -p2[0, 3] / (d[valid].astype(np.float64) - (p1[0, 2] - p2[0, 2]))
    pts = np.c_[(uu - p1[0, 2]) * z / fr, (vv - p1[1, 2]) * z / fr, z]
    grey = rect_a[valid]
    med = float(np.median(xa[:, 2]))
    depth_ok = np.isfinite(z) & (z > 0.05 * med) & (z < 5.0 * med)
    pts, grey = pts[depth_ok], grey[depth_ok]
    cam_pts = pts @ r1  # rectified -> camera a (R1 maps camera a to rectified)
    world = (cam_pts - ta) @ ra  # camera a -> SfM frame: R^T (x - t)
    return world, grey


def trusted_disparity(d: np.ndarray, d_min: int, n_disp: int) -> np.ndarray:
    """Pixels of an SGBM disparity image (float pixels; ``<= d_min`` unmatched) to triangulate.

    Dropped: unmatched pixels; depth edges and the rims of unmatched areas (the disparity's
    Sobel gradient above ``MAX_DISPARITY_STEP``, unmatched pixels counted at the range's low
    end); disparities within ``RANGE_EDGE_PX`` of either end of the search range, where the
    true one often lies outside it and the match is clamped to the end.
    """
    import cv2

    found = d > d_min
    filled = np.where(found, d, np.float32(d_min)).astype(np.float32)
    step = (np.abs(cv2.Sobel(filled, cv2.CV_32F, 1, 0, ksize=3))
            + np.abs(cv2.Sobel(filled, cv2.CV_32F, 0, 1, ksize=3)))
    return (found & (step <= MAX_DISPARITY_STEP) & (d >= d_min + RANGE_EDGE_PX)
            & (d <= d_min + n_disp - RANGE_EDGE_PX))


def _read_grey(path: Path) -> np.ndarray | None:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def dense_cloud(rec: Any, image_dir: Path, params: Any,
                on_progress: Any) -> tuple[np.ndarray, np.ndarray, int]:
    """Fused dense points (N, 3), grey values (N,) uint8 and the number of pairs used.

    Each image is read once (an image is in several pairs: reading it per pair was a fifth of
    the step), and the pairs run on ``params.num_threads`` threads (OpenCV and the array code
    release the GIL); the pairs' points are fused in pair order, so the cloud does not depend
    on the thread count.
    """
    from concurrent.futures import ThreadPoolExecutor

    pairs = choose_pairs(rec, params)
    xyz = {int(pid): np.asarray(p.xyz, dtype=float) for pid, p in rec.points3D.items()}
    names = sorted({rec.images[i].name for a, b, _ in pairs for i in (a, b)})
    clouds, greys, tags = [], [], []
    with ThreadPoolExecutor(max_workers=max(1, int(params.num_threads))) as pool:
        read = dict(zip(names, pool.map(lambda n: _read_grey(image_dir / n), names),
                        strict=True))
        outs = pool.map(lambda pair: _rectified_pair(rec, pair[0], pair[1], pair[2], image_dir,
                                                     params, read, xyz), pairs)
        for k, out in enumerate(outs):
            on_progress("dense", k, len(pairs))
            if out is not None and out[0].shape[0]:
                clouds.append(out[0])
                greys.append(out[1])
                tags.append(np.full(out[0].shape[0], k, dtype=np.int64))
    on_progress("dense", len(pairs), len(pairs))
    if not clouds:
        return np.zeros((0, 3)), np.zeros(0, np.uint8), 0
    pts, grey, tag = np.concatenate(clouds), np.concatenate(greys), np.concatenate(tags)
    footprint = _footprint(rec, params)
    keep = _supported(pts, tag, params.support_px * footprint)
    pts, grey = pts[keep], grey[keep]
    if pts.shape[0] == 0:  # one pair alone (or none agreeing) supports no point
        return np.zeros((0, 3)), np.zeros(0, np.uint8), len(clouds)
    # one point per pixel footprint (at the median depth): the pairs overlap many times over
    _, first = np.unique(_voxel_key(pts, footprint), return_index=True)
    return pts[first], grey[first].astype(np.uint8), len(clouds)


def _footprint(rec: Any, params: Any) -> float:
    """A pixel's footprint at the dense scale and the median depth of the sparse points."""
    depths = []
    for im in rec.images.values():
        if not im.has_pose:
            continue
        r, t = _pose(im)
        ids = [p.point3D_id for p in im.points2D if p.has_point3D()]
        if ids:
            x = np.array([rec.points3D[i].xyz for i in ids[:200]])
            depths.append(np.median((x @ r.T + t)[:, 2]))
    cam = next(iter(rec.cameras.values()))
    f = float(cam.params[0]) * params.dense_scale
    return float(np.median(depths)) / f


def _supported(pts: np.ndarray, tag: np.ndarray, voxel: float) -> np.ndarray:
    """Points whose voxel holds points of at least two pairs."""
    _, vox = np.unique(_voxel_key(pts, voxel), return_inverse=True)
    vox = vox.ravel()
    n_tags = int(tag.max()) + 1
    pair_in_vox = np.unique(vox * n_tags + tag) // n_tags
    n_pairs = np.bincount(pair_in_vox, minlength=int(vox.max()) + 1)
    return n_pairs[vox] >= 2


def _voxel_key(pts: np.ndarray, voxel: float) -> np.ndarray:
    """One int64 per point naming its voxel, ordered as the (x, y, z) voxel indices are.

    Sorting one integer is many times faster than ``np.unique(..., axis=0)`` on rows, which
    took most of the dense step's time on millions of points.
    """
    idx = np.floor(pts / voxel).astype(np.int64)
    idx -= idx.min(axis=0)
    span = idx.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0 ** 62:
        raise ValueError(f"dense fusion: {span.tolist()} voxels of {voxel:g} do not fit one key")
    return (idx[:, 0] * span[1] + idx[:, 1]) * span[2] + idx[:, 2]
