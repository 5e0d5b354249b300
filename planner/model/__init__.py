"""The loop that checks the model-value estimate: the true pit, the renderer, reconstruction
and evaluation against the truth. See the modules for each step."""

from planner.model.camera import Intrinsics, Pose, pixel_rays, project, site_from_camera
from planner.model.photometry import (
    AlbedoTexture,
    PhotometryParams,
    SensorParams,
    albedo_at,
    reflectance,
)
from planner.model.render import Rendered, RenderScene, render
from planner.model.truth import Truth, TruthMeshFile, TruthParams, build_truth

__all__ = [
    "AlbedoTexture", "Intrinsics", "PhotometryParams", "Pose", "RenderScene", "Rendered",
    "SensorParams", "Truth", "TruthMeshFile", "TruthParams", "albedo_at", "build_truth",
    "pixel_rays", "project", "reflectance", "render", "site_from_camera",
]
