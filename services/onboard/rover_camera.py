"""The simulated rover's camera: render each image it takes and judge its patches by the pixels.

With ``--render`` the rover simulator (``services.onboard.rover_sim``) does not draw its image-quality
verdicts at random: it renders the image (``planner.model.render``: the true pit, the sun at
the image's own time, the scenario's camera at the site's mast, pan and tilt) and measures
each patch the image was meant to cover over the patch's footprint in the image:

- **footprint**: the pixels inside the projection of the patch's four (prior) corners; of
  those, the *visible* ones hit the surface within ``plane_tolerance_m`` of the patch's
  plane (a ledge or boulder in front, or a wall that is not where the prior put it, fails).
- **lit share**: a visible pixel is lit when its radiance, recovered from the 8-bit value
  through the camera's own exposure and response, is above a level ``lit_split`` of the way
  (in log radiance) from the radiance expected for the patch in shadow to that expected for it
  lit (the body's photometric law at the patch's prior normal, the sun at the image's time,
  the regolith's mean albedo). ``0.3`` was chosen against the renderer's own shadow mask over
  the footprints of greedy plans' images: it agrees with the mask better than 0.5 (the
  geometric mean), most where grazing sun over a rough wall is ambiguous
  (docs/results/onboard.md, "The rover camera's lit split").
- **contrast**: RMS contrast (standard deviation over mean) of the lit pixels' radiance.
- **features**: SIFT keypoints (OpenCV, once per image, COLMAP's detection threshold) found in
  the visible footprint: what the reconstruction's matcher will have to work with.
- **saturation**: the share of visible pixels at 255.

A patch is rejected for ``occlusion`` when too little of its footprint is visible, for
``exposure`` when too little is lit, too much is saturated or its incidence at the image's time
leaves the instance's thresholds, and for ``blur`` when it has too few features or too little
contrast (nothing a matcher could hold on to). A ``reject_burst`` fault still forces its reason.
The achieved ratings are the planned view angles and the incidence of the sun at the image's
time on the patch's prior normal, rounded to whole degrees as the instance's are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PixelQualityParams:
    """Thresholds of the pixel-based verdict (see the module docstring).

    Attributes
    ----------
    min_visible_share : float
        Share of the footprint's pixels that must see the patch's surface, 0..1.
    min_lit_share : float
        Share of the visible pixels that must be lit, 0..1.
    max_saturated_share : float
        Largest share of visible pixels at 255, 0..1.
    min_contrast : float
        Smallest RMS contrast of the lit pixels.
    min_features : int
        Fewest corners in the visible footprint.
    min_pixels : int
        A footprint smaller than this many pixels cannot be judged: ``occlusion``.
    plane_tolerance_m : float
        How far from the patch's prior plane a hit still belongs to the patch, metres.
    sift_contrast : float
        OpenCV SIFT ``contrastThreshold``. 0.02 is COLMAP's default peak threshold
        (0.02 / 3 octave layers, as OpenCV divides it too): the features the reconstruction
        step will look for.
    render_scale : float
        Rendered size relative to the scenario's camera resolution (0 < scale <= 1); the
        field of view is kept.
    lit_split : float
        Where between the expected shadow (0) and lit (1) levels, in log radiance, a pixel
        starts to count as lit.
    """

    min_visible_share: float = 0.5
    min_lit_share: float = 0.7
    max_saturated_share: float = 0.05
    min_contrast: float = 0.02
    min_features: int = 4
    min_pixels: int = 16
    plane_tolerance_m: float = 3.0
    sift_contrast: float = 0.02
    render_scale: float = 1.0
    lit_split: float = 0.3

    def __post_init__(self) -> None:
        for name in ("min_visible_share", "min_lit_share", "max_saturated_share"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"PixelQualityParams.{name} must be in 0..1, got "
                                 f"{getattr(self, name)}")
        if self.min_contrast < 0 or self.min_features < 0 or self.min_pixels < 1:
            raise ValueError("PixelQualityParams: min_contrast >= 0, min_features >= 0 and "
                             "min_pixels >= 1 needed")
        if not self.plane_tolerance_m > 0:
            raise ValueError(f"PixelQualityParams.plane_tolerance_m must be > 0, got "
                             f"{self.plane_tolerance_m}")
        if not self.sift_contrast > 0:
            raise ValueError(f"PixelQualityParams.sift_contrast must be > 0, got "
                             f"{self.sift_contrast}")
        if not 0 < self.lit_split < 1:
            raise ValueError(f"PixelQualityParams.lit_split must be in (0, 1), got {self.lit_split}")
        if not 0 < self.render_scale <= 1:
            raise ValueError(f"PixelQualityParams.render_scale must be in (0, 1], got "
                             f"{self.render_scale}")


@dataclass(frozen=True)
class PatchMeasure:
    """What the pixels say about one patch in one image."""

    patch: int
    pixels: int  # in the projected footprint
    visible_share: float
    lit_share: float
    saturated_share: float
    contrast: float
    features: int

    def reason(self, p: PixelQualityParams) -> str | None:
        """Why the patch is rejected (``occlusion``, ``exposure``, ``blur``), or None."""
        if self.pixels < p.min_pixels or self.visible_share < p.min_visible_share:
            return "occlusion"
        if self.lit_share < p.min_lit_share or self.saturated_share > p.max_saturated_share:
            return "exposure"
        if self.features < p.min_features or self.contrast < p.min_contrast:
            return "blur"
        return None

    def as_dict(self) -> dict:
        return {"pixels": self.pixels, "visible_share": round(self.visible_share, 4),
                "lit_share": round(self.lit_share, 4),
                "saturated_share": round(self.saturated_share, 4),
                "contrast": round(self.contrast, 4), "features": self.features}


def png_size_B(image: np.ndarray) -> int:
    """Bytes of ``image`` as a PNG (lossless, as the model loop writes its images): what it
    weighs in the rover's storage under a data budget."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.tell()


def linear_radiance(image: np.ndarray, exposure: float, sensor: Any) -> np.ndarray:
    """Radiance factor recovered from 8-bit values: the inverse of the camera's response.

    Parameters
    ----------
    image : (H, W) uint8
    exposure : float
        Electrons per unit radiance factor the image was taken with.
    sensor : planner.model.photometry.SensorParams
    """
    signal = (np.asarray(image, dtype=np.float64) / 255.0) ** (1.0 / sensor.gamma)
    return signal * sensor.full_well_e / max(exposure, 1e-12)


def footprint_mask(uv_px: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: pixels whose centres lie inside the convex quad ``uv_px`` (4, 2)."""
    import cv2

    mask = np.zeros(shape, dtype=np.uint8)
    if not np.all(np.isfinite(uv_px)):
        return mask.astype(bool)
    # pixel (r, c) has its centre at (c + 0.5, r + 0.5): shift so fillConvexPoly's integer
    # lattice is the pixel centres; 4 bits of sub-pixel precision
    pts = np.round((uv_px - 0.5) * 16.0).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def measure_patches(rendered: Any, radiance: np.ndarray, corners_uv_px: np.ndarray,
                    patches: np.ndarray, centre_m: np.ndarray, normal: np.ndarray,
                    threshold: np.ndarray, params: PixelQualityParams) -> list[PatchMeasure]:
    """Measure patches over their footprints in one rendered image.

    Parameters
    ----------
    rendered : planner.model.render.Rendered
        Uses ``image`` (8-bit pixels) and ``point_m`` (where each pixel's ray met the
        surface: the rover's range image).
    radiance : (H, W) float
        Radiance factor recovered from the pixels (:func:`linear_radiance`).
    corners_uv_px : (M, 4, 2) float
        Projected prior corners of each patch, pixels.
    patches : (M,) int
    centre_m, normal : (M, 3) float
        Prior centre and unit normal of each patch, site frame.
    threshold : (M,) float
        Radiance factor above which a pixel of the patch counts as lit.
    """
    import cv2

    image = np.asarray(rendered.image)
    point = np.asarray(rendered.point_m, dtype=np.float64)
    h, w = image.shape
    masks = [footprint_mask(corners_uv_px[i], (h, w)) for i in range(len(patches))]
    visible = []
    for i, m in enumerate(masks):
        off = np.abs((point[m] - centre_m[i]) @ normal[i])
        vis = np.zeros_like(m)
        vis[m] = np.isfinite(off) & (off <= params.plane_tolerance_m)
        visible.append(vis)
    union = np.zeros((h, w), dtype=np.uint8)
    for vis in visible:
        union |= vis.astype(np.uint8)
    sift = cv2.SIFT_create(contrastThreshold=params.sift_contrast)  # type: ignore[attr-defined]
    found = sift.detect(image, mask=union * 255) if union.any() else ()
    corner_px = np.array([k.pt for k in found], dtype=float).reshape(-1, 2)
    corner_px = np.clip(np.floor(corner_px).astype(np.int64), 0, [w - 1, h - 1])
    out = []
    for i, (m, vis) in enumerate(zip(masks, visible, strict=True)):
        n_px, n_vis = int(m.sum()), int(vis.sum())
        rad = radiance[vis]
        lit = rad >= threshold[i]
        lit_rad = rad[lit]
        contrast = float(lit_rad.std() / lit_rad.mean()) if lit_rad.size > 1 and lit_rad.mean() > 0 else 0.0
        feats = int(vis[corner_px[:, 1], corner_px[:, 0]].sum()) if corner_px.size else 0
        out.append(PatchMeasure(
            patch=int(patches[i]), pixels=n_px,
            visible_share=n_vis / n_px if n_px else 0.0,
            lit_share=float(lit.mean()) if n_vis else 0.0,
            saturated_share=float(np.mean(image[vis] == 255)) if n_vis else 0.0,
            contrast=contrast, features=feats))
    return out


@dataclass(frozen=True, eq=False)
class RoverCamera:
    """Renders the rover's images and judges their patches (see the module docstring).

    Build it with :meth:`from_prepared`; the rover simulator calls :meth:`patch_results`.
    """

    scene: Any  # planner.model.render.RenderScene of the truth
    intrinsics: Any  # planner.model.camera.Intrinsics
    photometry: Any  # planner.model.photometry.PhotometryParams
    sensor: Any  # planner.model.photometry.SensorParams
    sun: Any  # planner.sun.SunModel
    camera_xyz_m: np.ndarray  # (L, 3)
    patch_centre_m: np.ndarray  # (P, 3) prior
    patch_normal: np.ndarray  # (P, 3) prior
    patch_corners_m: np.ndarray  # (P, 4, 3) prior
    albedo_mean: float
    params: PixelQualityParams
    seed: int = 0
    # the last image's PNG bytes (``last_image_B``): what it weighs in a data budget's storage
    measured: dict = field(default_factory=dict, compare=False)

    @classmethod
    def from_prepared(cls, prep: Any, *, params: PixelQualityParams | None = None,
                      cache_dir: Path | None = None, seed: int = 0) -> RoverCamera:
        """The camera of a prepared scenario: its truth (cached), camera, sun and patches."""
        from planner.model.camera import Intrinsics
        from planner.model.photometry import PhotometryParams, SensorParams
        from planner.model.render import RenderScene
        from services.pipeline import convert
        from services.pipeline.model_loop import intrinsics_of, load_truth

        params = params or PixelQualityParams()
        s, path = prep.scenario, prep.scenario_path
        truth = load_truth(s, path, cache_dir)
        full = intrinsics_of(s)
        intr = full if params.render_scale == 1.0 else Intrinsics.from_fov(
            s.camera.fov_h_deg, s.camera.fov_v_deg,
            max(8, round(full.width_px * params.render_scale)),
            max(6, round(full.height_px * params.render_scale)))
        g = prep.geometry
        return cls(scene=RenderScene.from_truth(truth), intrinsics=intr,
                   photometry=PhotometryParams.for_body(s.body), sensor=SensorParams(),
                   sun=convert.sun_of(s, path), camera_xyz_m=np.asarray(g.camera_xyz_m),
                   patch_centre_m=np.asarray(g.patch_centre_m),
                   patch_normal=np.asarray(g.patch_normal),
                   patch_corners_m=np.asarray(g.patch_corners_m),
                   albedo_mean=float(truth.albedo), params=params, seed=seed)

    def take(self, site: int, pan_deg: float, tilt_deg: float, t_s: float,
             image_seed: int) -> tuple[Any, np.ndarray, Any]:
        """Render one image: (Rendered, sun direction (3,), Pose)."""
        from planner.model.camera import Pose
        from planner.model.render import render

        sun = np.asarray(self.sun.directions_in_site(np.array([t_s])), dtype=float)[0]
        pose = Pose.from_aim(self.camera_xyz_m[site], pan_deg, tilt_deg)
        out = render(self.scene, pose, self.intrinsics, sun, self.photometry, self.sensor,
                     seed=image_seed)
        self.measured["last_image_B"] = png_size_B(out.image)
        return out, sun, pose

    def lit_threshold(self, patches: np.ndarray, sun: np.ndarray, camera_m: np.ndarray
                      ) -> np.ndarray:
        """Radiance factor splitting lit from shadowed pixels of each patch: ``lit_split`` of
        the way, in log radiance, from the shadow level the photometric law expects at the
        patch's prior geometry to the lit level."""
        from planner.model.photometry import reflectance

        n = self.patch_normal[patches]
        view = camera_m - self.patch_centre_m[patches]
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        mu0 = n @ sun
        mu = np.einsum("ij,ij->i", n, view)
        lit = reflectance(self.photometry, mu0, mu, np.ones(len(patches), bool), n[:, 2])
        dark = reflectance(self.photometry, mu0, mu, np.zeros(len(patches), bool), n[:, 2])
        lit, dark = np.maximum(lit, 1e-9), np.maximum(dark, 1e-9)
        out = self.albedo_mean * dark * (lit / dark) ** self.params.lit_split
        # the sun below the horizon or behind the patch lights nothing, however the
        # auto-exposure stretches the ambient light
        out[(mu0 <= 0) | (sun[2] <= 0)] = np.inf
        return out

    def measure(self, site: int, pan_deg: float, tilt_deg: float, t_s: float,
                patches: np.ndarray, image_seed: int) -> tuple[list[PatchMeasure], np.ndarray]:
        """Render the image and measure ``patches`` in it; also returns the sun direction."""
        from planner.model.camera import project

        out, sun, pose = self.take(site, pan_deg, tilt_deg, t_s, image_seed)
        radiance = linear_radiance(out.image, out.exposure, self.sensor)
        patches = np.asarray(patches, dtype=np.int64)
        corners = self.patch_corners_m[patches]
        uv, depth = project(self.intrinsics, pose, corners.reshape(-1, 3))
        uv = uv.reshape(-1, 4, 2)
        uv[(depth.reshape(-1, 4) <= 0).any(axis=1)] = np.nan  # behind the camera: no footprint
        measures = measure_patches(out, radiance, uv, patches, self.patch_centre_m[patches],
                                   self.patch_normal[patches],
                                   self.lit_threshold(patches, sun, self.camera_xyz_m[site]),
                                   self.params)
        return measures, sun

    def patch_results(self, inst: Any, views: np.ndarray, image: int, t_s: float,
                      forced: str | None, image_seed: int) -> list[dict]:
        """The ``PatchResult`` fields of each view of ``image`` (an instance image index).

        Parameters
        ----------
        inst : planner.problem.Instance
        views : (M,) int
            The instance views the image serves.
        image : int
        t_s : float
            Start of the exposure, mission seconds.
        forced : str or None
            A fault's forced rejection reason.
        image_seed : int
            Seeds the sensor noise.
        """
        node = int(np.searchsorted(inst.node_image_ptr, image, side="right") - 1)
        site = int(inst.node_site[node])
        patches = inst.view_patch[views]
        measures, sun = self.measure(site, float(inst.image_pan_deg[image]),
                                     float(inst.image_tilt_deg[image]), t_s, patches, image_seed)
        z_inc = inst.rating_names.index("incidence_deg")
        cos_inc = np.clip(self.patch_normal[patches] @ sun, -1.0, 1.0)
        incidence = np.rint(np.degrees(np.arccos(cos_inc)))
        out = []
        for v, m, inc in zip(views, measures, incidence, strict=True):
            ratings = inst.view_ratings_deg[v].astype(float)
            ratings[z_inc] = inc
            reason = forced or m.reason(self.params)
            if reason is None and not (inst.abs_min_deg[z_inc] <= inc <= inst.abs_max_deg[z_inc]):
                reason = "exposure"
            out.append({"patch": int(inst.view_patch[v]), "accepted": reason is None,
                        "reason": reason,
                        "ratings_deg": {name: float(ratings[z])
                                        for z, name in enumerate(inst.rating_names)}})
        return out
