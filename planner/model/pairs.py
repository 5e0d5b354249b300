"""Which images to match: pairs whose footprints overlap on the prior, from the plan alone.

Exhaustive matching compares every pair of images, ``n (n - 1) / 2`` of them, and
was most of the loop's time; most of those pairs see disjoint wall and cannot match. The rover
knows roughly where each image was taken and where it pointed (the planned site, pan and tilt),
and the ground has the prior model, so the pairs worth matching are known before any feature
is extracted:

1. **Footprint** of an image: the prior patches visible from its site whose centres project
   inside the image (with a margin of ``margin_px``) at a range within the camera's, from the
   planned pose (:class:`planner.model.camera.Pose`); a patch must face the camera.
2. **Pairs**: two images are matched when their footprints share at least ``min_shared``
   patches and at least ``min_share`` of the smaller footprint. Images of one site (one
   visit's pan/tilt grid) that share a patch are always kept: they are the chains a model
   grows along.

Nothing here reads the true pit or the true poses; only the plan and the prior. With a rover's
pose error of a few metres and degrees the footprints move by less than a patch, which the
margin absorbs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.model.camera import Intrinsics, Pose, project


@dataclass(frozen=True)
class PairParams:
    """Which footprint overlaps make a pair (see the module docstring).

    Parameters
    ----------
    min_shared : int
        Patches two footprints must share at least.
    min_share : float
        Share of the smaller footprint they must share at least, in [0, 1]. 0.3 (from 0.1)
        matches 0.69 of the pairs on the reference routing plan (1005 of 1454) for the same
        model and coverage within run-to-run noise (docs/results/model.md, "The loop in under
        two minutes").
    margin_px : float
        A patch centre this far outside the image still counts (pose error, patch extent).
    """

    min_shared: int = 1
    min_share: float = 0.3
    margin_px: float = 40.0

    def __post_init__(self) -> None:
        if self.min_shared < 1:
            raise ValueError(f"PairParams.min_shared must be >= 1, got {self.min_shared}")
        if not 0.0 <= self.min_share <= 1.0:
            raise ValueError(f"PairParams.min_share must be in [0, 1], got {self.min_share}")
        if not self.margin_px >= 0:
            raise ValueError(f"PairParams.margin_px must be >= 0, got {self.margin_px}")


def image_footprints(centres_m: np.ndarray, pan_deg: np.ndarray, tilt_deg: np.ndarray,
                     image_site: np.ndarray, intr: Intrinsics, patch_centre_m: np.ndarray,
                     patch_normal: np.ndarray, vis_site: np.ndarray, vis_patch: np.ndarray,
                     max_range_m: float, margin_px: float = 40.0) -> list[np.ndarray]:
    """The prior patches in each image's view (sorted patch indices, one array per image).

    Parameters
    ----------
    centres_m : (I, 3) float
        Planned camera centres, site frame.
    pan_deg, tilt_deg : (I,) float
        Planned aim of each image.
    image_site : (I,) int
        Site index of each image (into the ``vis_site`` numbering).
    intr : Intrinsics
    patch_centre_m, patch_normal : (P, 3) float
        The prior's patches.
    vis_site, vis_patch : (W,) int
        Every visible (site, patch) pair on the prior.
    max_range_m : float
    """
    centres = np.asarray(centres_m, float).reshape(-1, 3)
    vis_site = np.asarray(vis_site, np.int64)
    vis_patch = np.asarray(vis_patch, np.int64)
    order = np.argsort(vis_site, kind="stable")
    bounds = np.searchsorted(vis_site[order], np.arange(int(vis_site.max(initial=-1)) + 2))
    out: list[np.ndarray] = []
    for c, pan, tilt, site in zip(centres, pan_deg, tilt_deg, image_site, strict=True):
        s = int(site)
        if s < 0 or s + 1 >= bounds.size:
            out.append(np.zeros(0, np.int64))
            continue
        cand = vis_patch[order[bounds[s]:bounds[s + 1]]]
        pose = Pose.from_aim(c, float(pan), float(tilt))
        pts = np.asarray(patch_centre_m, float)[cand]
        uv, z = project(intr, pose, pts)
        towards = np.einsum("ij,ij->i", np.asarray(patch_normal, float)[cand], c - pts) > 0
        ok = ((z > 0) & (z <= max_range_m) & towards
              & (uv[:, 0] >= -margin_px) & (uv[:, 0] <= intr.width_px + margin_px)
              & (uv[:, 1] >= -margin_px) & (uv[:, 1] <= intr.height_px + margin_px))
        out.append(np.unique(cand[ok]))
    return out


def overlapping_pairs(footprints: list[np.ndarray], image_site: np.ndarray,
                      params: PairParams | None = None) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)``, ``i < j``, of images whose footprints overlap enough.

    Sparse: images are grouped by the patches they see, so the work is the number of
    (image, image) pairs that share a patch, never ``I ** 2`` when few do.
    """
    params = params or PairParams()
    n = len(footprints)
    img = np.repeat(np.arange(n), [f.size for f in footprints])
    pat = np.concatenate(footprints) if n else np.zeros(0, np.int64)
    if pat.size == 0:
        return []
    order = np.argsort(pat, kind="stable")
    img, pat = img[order], pat[order]
    shared: dict[tuple[int, int], int] = {}
    starts = np.flatnonzero(np.r_[True, pat[1:] != pat[:-1]])
    ends = np.r_[starts[1:], pat.size]
    for a, b in zip(starts, ends, strict=True):
        group = img[a:b]
        for x in range(group.size):
            for y in range(x + 1, group.size):
                key = (int(group[x]), int(group[y]))
                shared[key] = shared.get(key, 0) + 1
    size = np.array([f.size for f in footprints])
    site = np.asarray(image_site)
    pairs = []
    for (i, j), k in shared.items():
        same_site = site[i] == site[j]
        if same_site or (k >= params.min_shared
                         and k >= params.min_share * min(size[i], size[j])):
            pairs.append((i, j))
    return sorted(pairs)
