"""Tests of planner.model.render, camera and photometry on scenes worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose
from scipy.spatial import cKDTree

from planner.model.camera import Intrinsics, Pose, pixel_rays, project, site_from_camera
from planner.model.photometry import (
    AlbedoTexture,
    PhotometryParams,
    SensorParams,
    albedo_at,
    reflectance,
)
from planner.model.render import RenderScene, render

ALBEDO = 0.2
FLAT = AlbedoTexture(albedo=ALBEDO, contrast=0.0)


def plane(half_m: float = 200.0) -> trimesh.Trimesh:
    """A horizontal square at z = 0 facing up (two triangles, all vertex normals up)."""
    h = half_m
    return trimesh.Trimesh([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]],
                           [[0, 1, 2], [0, 2, 3]], process=False)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


INTR = Intrinsics.from_fov(40.0, 30.0, 160, 120)
POSE = Pose.from_aim(np.array([0.0, -20.0, 10.0]), pan_deg=0.0, tilt_deg=-30.0)
NO_NOISE = SensorParams(read_noise_e=0.0, exposure=10000.0)


def test_camera_axes_follow_pan_and_tilt():
    """Pan 90 looks east with x pointing south; tilt -90 looks straight down."""
    r = site_from_camera(90.0, 0.0)
    assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)
    assert_allclose(r[:, 0], [0, -1, 0], atol=1e-12)
    assert_allclose(r[:, 1], [0, 0, -1], atol=1e-12)
    assert_allclose(site_from_camera(0.0, -90.0)[:, 2], [0, 0, -1], atol=1e-12)


def test_pixel_rays_and_project_round_trip():
    """A point along a pixel's ray projects back to that pixel centre."""
    dirs = pixel_rays(INTR, POSE).reshape(INTR.height_px, INTR.width_px, 3)
    uv, depth = project(INTR, POSE, POSE.centre_m + 37.0 * dirs[10, 20])
    assert_allclose(uv[0], [20.5, 10.5], atol=1e-9)
    assert depth[0] > 0


def test_intrinsics_cover_both_fields_of_view():
    """The focal length is the shorter of the two, so both planned FOVs fit in the image."""
    k = Intrinsics.from_fov(40.0, 30.0, 1024, 768)
    assert 2 * np.degrees(np.arctan(512 / k.focal_px)) >= 40.0 - 1e-9
    assert 2 * np.degrees(np.arctan(384 / k.focal_px)) >= 30.0 - 1e-9


@pytest.mark.parametrize("body", ["moon", "mars"])
def test_lit_plane_brightness_follows_the_photometric_law(body):
    """Every pixel of a flat, uniformly grey lit plane has albedo times the body's law."""
    scene = RenderScene.from_mesh(plane(), FLAT)
    sun = unit([0.3, -0.4, 0.8])
    law = PhotometryParams.for_body(body)
    out = render(scene, POSE, INTR, sun, law, NO_NOISE)
    hit = out.face >= 0
    assert hit.mean() > 0.5 and out.lit[hit].all()
    p = out.point_m[hit].astype(float)
    view = unit(POSE.centre_m - p) if p.ndim == 1 else (POSE.centre_m - p) / np.linalg.norm(
        POSE.centre_m - p, axis=1, keepdims=True)
    mu0, mu = sun[2], view[:, 2]
    if body == "moon":
        direct = law.limb_l * 2 * mu0 / (mu0 + mu) + (1 - law.limb_l) * mu0
    else:
        direct = np.full_like(mu, mu0)
    expected = ALBEDO * (direct + law.sky + law.ambient)  # a plane facing up sees all the sky
    assert_allclose(out.radiance[hit], expected, rtol=2e-4)
    # the 8-bit value follows the exposure and gamma (within shot noise and rounding)
    dn = 255 * np.clip(expected * NO_NOISE.exposure / NO_NOISE.full_well_e, 0, 1) ** NO_NOISE.gamma
    assert abs(float(np.mean(out.image[hit]) - np.mean(dn))) < 1.0


def test_reflectance_is_one_at_normal_incidence_and_emission():
    """Lunar-Lambert is normalised: I/F over albedo is 1 with sun and camera overhead."""
    law = PhotometryParams("lunar_lambert", limb_l=0.7, ambient=0.0)
    r = reflectance(law, np.array([1.0]), np.array([1.0]), np.array([True]), np.array([1.0]))
    assert_allclose(r, [1.0])


def test_point_behind_an_occluder_is_dark():
    """A plate above the plane shadows the point below it along the sun; a far point is lit."""
    plate = trimesh.creation.box(extents=(4.0, 4.0, 0.2))
    sun = unit([0.0, -1.0, 1.0])  # 45 degrees from the south
    shadow_centre = np.array([0.0, 0.0, 0.0])
    plate.apply_translation(shadow_centre + 6.0 * sun)  # 6 m up the sun line
    scene = RenderScene.from_mesh(trimesh.util.concatenate([plane(), plate]), FLAT)
    pose = Pose.from_aim(np.array([0.0, 20.0, 12.0]), pan_deg=180.0, tilt_deg=-35.0)
    law = PhotometryParams.for_body("moon")
    out = render(scene, pose, INTR, sun, law, NO_NOISE)
    uv, _ = project(INTR, pose, np.array([shadow_centre, [8.0, 8.0, 0.0]]))
    (u0, v0), (u1, v1) = np.floor(uv).astype(int)
    assert abs(out.point_m[v0, u0, 2]) < 1e-3, "the ray must reach the plane, not the plate"
    assert not out.lit[v0, u0]
    assert_allclose(out.radiance[v0, u0], ALBEDO * law.ambient, rtol=1e-4)
    assert out.lit[v1, u1]
    assert out.radiance[v1, u1] > 20 * out.radiance[v0, u0]


def test_same_surface_point_has_the_same_albedo_from_two_views():
    """The albedo texture is fixed to the surface: two views of the same ground agree."""
    texture = AlbedoTexture(albedo=0.15, contrast=0.5, scale_m=2.0, seed=3)
    scene = RenderScene.from_mesh(plane(), texture)
    intr = Intrinsics.from_fov(30.0, 30.0, 200, 200)
    target = np.array([1.0, 2.0, 0.0])
    views = []
    for az in (0.0, 70.0):  # same range and elevation, different azimuth
        a = np.radians(az)
        centre = target + 15.0 * np.array([np.sin(a) * np.cos(0.8), np.cos(a) * np.cos(0.8),
                                           np.sin(0.8)])
        aim = target - centre
        pan = np.degrees(np.arctan2(aim[0], aim[1]))
        tilt = np.degrees(np.arcsin(aim[2] / np.linalg.norm(aim)))
        views.append(render(scene, Pose.from_aim(centre, pan, tilt), intr, unit([0, 0, 1]),
                            PhotometryParams.for_body("moon"), NO_NOISE))
    a, b = views
    ha, hb = a.face >= 0, b.face >= 0
    d, j = cKDTree(b.point_m[hb].astype(float)).query(a.point_m[ha].astype(float))
    close = d < 0.002  # the same spot, to within a twentieth of a pixel footprint
    alb_a, alb_b = a.albedo[ha][close], b.albedo[hb][j[close]]
    fp_a, fp_b = a.footprint_m[ha][close], b.footprint_m[hb][j[close]]
    assert close.sum() > 100
    assert np.std(alb_a) > 0.01, "the texture must vary for the check to mean anything"
    assert np.corrcoef(alb_a, alb_b)[0, 1] > 0.95
    # where the two views filter it at the same footprint, the albedo is the same value
    same = np.abs(fp_a / fp_b - 1) < 0.01
    assert same.sum() > 10
    assert_allclose(alb_a[same], alb_b[same], rtol=0.02)


def test_albedo_detail_fades_with_the_footprint():
    """Octaves finer than the footprint are filtered out: a far view sees less variance."""
    texture = AlbedoTexture(albedo=0.15, contrast=0.5, scale_m=2.0, seed=1)
    pts = np.random.default_rng(0).uniform(0, 20, (20000, 3))
    near = albedo_at(texture, pts, np.full(len(pts), 0.005))
    far = albedo_at(texture, pts, np.full(len(pts), 0.5))
    assert np.std(np.log(far)) < np.std(np.log(near))
