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


def _fbm_by_arrays(points, wavelength_m, octaves, seed, gain, footprint_m):
    """fbm written out with whole arrays, octave by octave: the formula the kernel must keep."""
    from planner.model.noise import _N, _S, _lattice

    p = np.asarray(points, dtype=np.float32)
    log_fp = np.log2(np.maximum(footprint_m.astype(np.float32), np.float32(1e-9)))
    out = np.zeros(len(p), np.float32)
    total = 0.0
    for k in range(octaves):
        lam, amp = wavelength_m / 2.0 ** k, gain ** k
        table, rot, off = _lattice(seed * 7919 + k)
        x, r = p * np.float32(1.0 / lam), rot.astype(np.float32)
        # column by column, not ``x @ r``: BLAS rounds differently, which at 100 m and a 6 mm
        # octave (about 2e4 cells, where float32 resolves 2e-3 of a cell) shows
        q = np.stack([x[:, 0] * r[0, j] + x[:, 1] * r[1, j] + x[:, 2] * r[2, j]
                      + np.float32(off[j]) for j in range(3)], axis=1)
        base = np.floor(q)
        f = q - base
        f = f * f * f * (f * (f * 6 - 15) + 10)
        i = (base.astype(np.int64) & (_N - 1)) @ np.array([_S * _S, _S, 1])
        c = [table[i + o] for o in (0, 1, _S, _S + 1, _S * _S, _S * _S + 1, _S * _S + _S,
                                    _S * _S + _S + 1)]
        lz = [c[m] + f[:, 2] * (c[m + 1] - c[m]) for m in (0, 2, 4, 6)]
        ly = [lz[m] + f[:, 1] * (lz[m + 1] - lz[m]) for m in (0, 2)]
        w = np.clip(np.float32(np.log2(lam)) - log_fp, 0.0, 1.0)
        out += np.float32(amp) * w * (ly[0] + f[:, 0] * (ly[1] - ly[0]))
        total += amp
    return out / np.float32(total)


def test_compiled_albedo_noise_is_the_array_formula():
    """The compiled fbm gives the array formula's values (float32 rounding) at every footprint."""
    from planner.model.noise import fbm

    rng = np.random.default_rng(4)
    pts = rng.uniform(-120, 120, (20000, 3))
    fp = np.exp(rng.uniform(np.log(0.002), np.log(1.0), len(pts)))
    fast = fbm(pts, 4.0, 11, seed=5, gain=0.85, footprint_m=fp)
    assert_allclose(fast, _fbm_by_arrays(pts, 4.0, 11, 5, 0.85, fp), atol=2e-6)
    assert np.std(fast) > 0.05


def bumpy_ground(seed: int = 2) -> trimesh.Trimesh:
    """A 40 m square heightfield with metre-scale bumps: shading, shadows and texture all vary."""
    n = 60
    x, y = np.meshgrid(np.linspace(-20, 20, n), np.linspace(-20, 20, n))
    rng = np.random.default_rng(seed)
    z = sum(rng.uniform(0.3, 1.0) * np.sin(rng.uniform(0.2, 1.2) * x + rng.uniform(0, 6))
            * np.cos(rng.uniform(0.2, 1.2) * y + rng.uniform(0, 6)) for _ in range(6))
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    return trimesh.Trimesh(v, np.r_[np.c_[a, b, c], np.c_[a, c, d]], process=False)


def test_render_matches_a_ray_by_ray_reference():
    """Hits, shadows, albedo and radiance equal a reference built from trimesh's ray API and
    the photometry functions, on a bumpy lit scene."""
    from planner.lighting import occluded
    from planner.model.render import SHADOW_LIFT_PER_M

    texture = AlbedoTexture(albedo=0.15, contrast=0.4, scale_m=3.0, seed=8)
    mesh = bumpy_ground()
    scene = RenderScene.from_mesh(mesh, texture)
    sun = unit([0.5, -0.3, 0.35])  # low sun: many shadows
    pose = Pose.from_aim(np.array([0.0, -30.0, 12.0]), pan_deg=5.0, tilt_deg=-25.0)
    law = PhotometryParams.for_body("moon")
    out = render(scene, pose, INTR, sun, law, NO_NOISE, threads=1)

    dirs = pixel_rays(INTR, pose)
    loc, ray, tri = mesh.ray.intersects_location(np.broadcast_to(pose.centre_m, dirs.shape),
                                                 dirs, multiple_hits=False)
    face = np.full(len(dirs), -1)
    face[ray] = tri
    assert np.mean(out.face.ravel() == face) > 0.999
    same = np.nonzero((out.face.ravel() == face) & (face >= 0))[0]
    assert len(same) > 0.3 * len(dirs)
    where = {r: k for k, r in enumerate(ray)}
    p = loc[[where[r] for r in same]]
    assert_allclose(out.point_m.reshape(-1, 3)[same], p, atol=2e-4)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[face[same]], p)
    normal = np.einsum("ni,nij->nj", bary, mesh.vertex_normals[mesh.faces[face[same]]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    mu0, mu = normal @ sun, np.sum(normal * -dirs[same], axis=1)
    facing = (mu0 > 0) & (mesh.face_normals[face[same]] @ sun > 0)
    dist = np.linalg.norm(p - pose.centre_m, axis=1)
    lift = np.maximum(0.01, SHADOW_LIFT_PER_M * dist)[:, None] * mesh.face_normals[face[same]]
    lit = facing & ~occluded(mesh, p + lift, np.broadcast_to(sun, p.shape))
    assert 0.1 < lit.mean() < 0.9, "the scene must have both lit and shadowed ground"
    assert np.mean(out.lit.ravel()[same] == lit) > 0.998
    fp = dist * INTR.pixel_angle_rad / np.maximum(np.abs(mu), 0.25)
    alb = texture.albedo * np.exp(texture.contrast * _fbm_by_arrays(
        p, texture.scale_m, texture.octaves, texture.seed, texture.gain, fp) * (
        (texture.gain ** np.arange(texture.octaves)).sum()
        / np.sqrt((texture.gain ** (2 * np.arange(texture.octaves))).sum()) / 0.40))
    alb = np.clip(alb, 0.01, 0.95)
    assert_allclose(out.albedo.ravel()[same], alb, rtol=2e-3)
    ok = out.lit.ravel()[same] == lit
    expected = alb * reflectance(law, mu0, mu, lit, normal[:, 2])
    assert_allclose(out.radiance.ravel()[same][ok], expected[ok], rtol=2e-3)


def test_render_does_not_depend_on_the_thread_count():
    """Blocks of rows traced on several threads give the single-thread image exactly."""
    texture = AlbedoTexture(albedo=0.15, contrast=0.4, scale_m=3.0, seed=8)
    scene = RenderScene.from_mesh(bumpy_ground(), texture)
    pose = Pose.from_aim(np.array([0.0, -30.0, 12.0]), pan_deg=5.0, tilt_deg=-25.0)
    args = (scene, pose, INTR, unit([0.5, -0.3, 0.35]), PhotometryParams.for_body("moon"),
            SensorParams(), 3)
    one, three = render(*args, threads=1), render(*args, threads=3)
    for name in ("image", "radiance", "albedo", "face", "lit", "point_m", "footprint_m"):
        np.testing.assert_array_equal(getattr(one, name), getattr(three, name), err_msg=name)
    assert one.n_rays == three.n_rays


@pytest.mark.parametrize("mean_e", [30.0, 1000.0])
def test_sensor_noise_is_shot_plus_read_noise(mean_e):
    """A uniform scene's pixels spread by sqrt(mean + read**2) electrons, in Poisson's and in
    Gaussian's regime alike."""
    from planner.model.photometry import expose

    sensor = SensorParams(full_well_e=2550.0, read_noise_e=8.0, exposure=mean_e / 0.1,
                          gamma=1.0)  # 1 DN = 10 electrons, linear
    rad = np.full((400, 500), 0.1, np.float32)
    image, _ = expose(rad, np.ones(rad.shape, bool), sensor, np.random.default_rng(0))
    dn = image.astype(float)
    assert abs(dn.mean() - mean_e / 10) < 0.05
    expected = np.sqrt((mean_e + 64.0) / 100.0 + 1 / 12)  # + rounding to whole DN
    assert abs(dn.std() / expected - 1) < 0.03
