"""Tests of planner.visibility: a flat wall worked by hand, and a cylindrical pit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose

from planner.patches import WALL, Patches, PatchParams, make_patches
from planner.terrain import CylinderPrior, build_pit_model
from planner.visibility import (
    CameraParams,
    Visibility,
    compute_visibility,
    grid_size,
    sample_points,
)

# ----- a flat wall: one 4 m patch at (0, 0, 5) facing south ----------------------------------

HALF_M = 2.0


@pytest.fixture(scope="module")
def wall():
    """A slab whose south face is the plane y = 0, and one patch on it facing -y (south)."""
    slab = trimesh.creation.box(extents=(100.0, 1.0, 70.0))
    slab.apply_translation([0.0, 0.5, 25.0])
    centre = np.array([[0.0, 0.0, 5.0]])
    # counter-clockwise seen from the south (from -y): x to the west is to the right
    corners = np.array([[[HALF_M, 0, 5 - HALF_M], [-HALF_M, 0, 5 - HALF_M],
                         [-HALF_M, 0, 5 + HALF_M], [HALF_M, 0, 5 + HALF_M]]])
    patch = Patches(centre_m=centre, normal=np.array([[0.0, -1.0, 0.0]]), corners_m=corners,
                    area_m2=np.array([16.0]), label=np.array([WALL]),
                    azimuth_deg=np.array([0.0]), depth_m=np.array([0.0]))
    return slab, patch


def site_for_camera(cam_xyz, camera: CameraParams) -> np.ndarray:
    return np.array([cam_xyz]) - [0.0, 0.0, camera.mast_height_m]


def test_straight_across_view_angles_are_zero(wall):
    """Golden: a patch seen straight across from the camera's height has both view angles 0,
    pan toward it (north) and no tilt."""
    mesh, patch = wall
    cam = CameraParams()
    vis = compute_visibility(mesh, patch, site_for_camera([0.0, -20.0, 5.0], cam), cam)
    assert isinstance(vis, Visibility) and len(vis) == 1
    assert_allclose([vis.view_h_deg[0], vis.view_v_deg[0], vis.tilt_deg[0]], 0.0, atol=1e-9)
    assert_allclose(vis.pan_deg[0] % 360.0, 0.0, atol=1e-9)
    assert_allclose(vis.range_m, [20.0])
    assert vis.n_rays == vis.samples_per_patch[0]


def test_signed_view_angles_on_either_side_differ_by_the_sum(wall):
    """Cameras 30 deg east and 20 deg west of the normal: -30 and +20, 50 apart; a camera
    raised 10 m on a 20 m baseline sees the patch at view_v = atan(10/20), tilting down."""
    mesh, patch = wall
    cam = CameraParams()
    east = [20 * math.sin(math.radians(30)), -20 * math.cos(math.radians(30)), 5.0]
    west = [-20 * math.sin(math.radians(20)), -20 * math.cos(math.radians(20)), 5.0]
    high = [0.0, -20.0, 15.0]
    sites = np.vstack([site_for_camera(p, cam) for p in (east, west, high)])
    vis = compute_visibility(mesh, patch, sites, cam)
    assert vis.site.tolist() == [0, 1, 2]
    assert_allclose(vis.view_h_deg[:2], [-30.0, 20.0], atol=1e-9)
    assert_allclose(vis.view_h_deg[1] - vis.view_h_deg[0], 50.0, atol=1e-9)
    assert_allclose(vis.view_v_deg, [0.0, 0.0, math.degrees(math.atan2(10, 20))], atol=1e-9)
    assert_allclose(vis.tilt_deg[2], -math.degrees(math.atan2(10, 20)), atol=1e-9)
    # pan: camera east of the patch looks north-west, west camera looks north-east
    assert_allclose(vis.pan_deg[:2], [330.0, 20.0], atol=1e-9)


def test_patch_behind_the_camera_side_is_invisible(wall):
    """From behind the wall (the patch's back) nothing is seen; a pan range that looks south
    only excludes a patch to the north, a range wrapping through north includes it."""
    mesh, patch = wall
    cam = CameraParams()
    behind = compute_visibility(mesh, patch, site_for_camera([0.0, 20.0, 5.0], cam), cam)
    assert len(behind) == 0 and behind.n_rays == 0
    front = site_for_camera([0.0, -20.0, 5.0], cam)
    south_only = CameraParams(pan_min_deg=90.0, pan_max_deg=270.0)
    assert len(compute_visibility(mesh, patch, front, south_only)) == 0
    through_north = CameraParams(pan_min_deg=270.0, pan_max_deg=90.0)
    assert len(compute_visibility(mesh, patch, front, through_north)) == 1


@pytest.mark.parametrize("fov_h, fov_v, ok", [
    (63.0, 45.0, True),
    (12.0, 45.0, True),   # the patch spans 2 atan(2/20) = 11.42 deg each way
    (11.0, 45.0, False),  # corners outside horizontally
    (63.0, 11.0, False),  # corners outside vertically
    (11.5, 11.5, True),
])
def test_corners_must_be_inside_the_field_of_view(wall, fov_h, fov_v, ok):
    """A pair counts only if all four corners fit in the frame aimed at the centre."""
    mesh, patch = wall
    cam = CameraParams(fov_h_deg=fov_h, fov_v_deg=fov_v)
    vis = compute_visibility(mesh, patch, site_for_camera([0.0, -20.0, 5.0], cam), cam)
    assert (len(vis) == 1) is ok


@pytest.mark.parametrize("min_r, max_r, ok", [
    (2.0, 250.0, True), (2.0, 20.1, True), (2.0, 19.9, False), (20.1, 250.0, False),
])
def test_range_limits(wall, min_r, max_r, ok):
    """The centre's range must lie in [min_range_m, max_range_m]."""
    mesh, patch = wall
    cam = CameraParams(min_range_m=min_r, max_range_m=max_r)
    vis = compute_visibility(mesh, patch, site_for_camera([0.0, -20.0, 5.0], cam), cam)
    assert (len(vis) == 1) is ok


def test_tilt_limits(wall):
    """A camera 20 m above the centre at 20 m looks down 45 deg: refused if -40 is the limit."""
    mesh, patch = wall
    site = site_for_camera([0.0, -20.0, 25.0], CameraParams())
    assert len(compute_visibility(mesh, patch, site, CameraParams())) == 1
    assert len(compute_visibility(mesh, patch, site, CameraParams(tilt_min_deg=-40.0))) == 0


def test_occluder_hiding_one_corner_blocks_the_view(wall):
    """A post in front of one corner (centre still clear) makes the pair invalid."""
    mesh, patch = wall
    post = trimesh.creation.box(extents=(0.6, 0.6, 0.6))
    post.apply_translation([HALF_M * 0.98 * 0.5, -10.0, 5 - HALF_M * 0.98 * 0.5])
    scene = trimesh.util.concatenate([mesh, post])
    cam = CameraParams()
    site = site_for_camera([0.0, -20.0, 5.0], cam)
    assert len(compute_visibility(mesh, patch, site, cam)) == 1
    assert len(compute_visibility(scene, patch, site, cam)) == 0
    # the post behind the camera does not matter
    behind = trimesh.creation.box(extents=(0.6, 0.6, 0.6))
    behind.apply_translation([0.0, -25.0, 5.0])
    assert len(compute_visibility(trimesh.util.concatenate([mesh, behind]), patch, site,
                                  cam)) == 1


def test_sample_grid_follows_patch_size_and_spread(wall):
    """n = ceil(side / (max_range * spread)): 4 m at 250 m x 1 deg (4.36 m) -> centre + corners;
    at 0.5 deg (2.18 m) -> n = 2, a 3 x 3 grid; at 0.2 deg (0.87 m) -> n = 5 -> 6 -> 7 x 7."""
    _, patch = wall
    for spread, n, count in ((1.0, 0, 5), (0.5, 2, 9), (0.2, 6, 49)):
        cam = CameraParams(ray_spread_deg=spread)
        assert grid_size(patch, cam).tolist() == [n]
        points, ptr = sample_points(patch, cam)
        assert ptr.tolist() == [0, count]
        # every sample lies on the patch (lifted by offset_m), centre included
        assert_allclose(points[:, 1], -cam.offset_m)
        assert np.all(np.abs(points[:, 0]) <= HALF_M) and np.all(np.abs(points[:, 2] - 5) <= 2)
        assert np.any(np.all(np.isclose(points, [0.0, -cam.offset_m, 5.0]), axis=1))


def test_floor_patch_view_angles_use_north_as_reference():
    """A horizontal patch seen from the south-east at 45 deg elevation: view_h is the camera's
    azimuth from the patch (135), view_v the elevation minus 90 (-45)."""
    ground = trimesh.creation.box(extents=(100.0, 100.0, 1.0))
    ground.apply_translation([0.0, 0.0, -0.5])
    h = 1.0
    corners = np.array([[[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]]], dtype=float)
    patch = Patches(centre_m=np.zeros((1, 3)), normal=np.array([[0.0, 0.0, 1.0]]),
                    corners_m=corners, area_m2=np.array([4.0]), label=np.array([1]),
                    azimuth_deg=np.array([0.0]), depth_m=np.array([0.0]))
    cam = CameraParams(mast_height_m=0.0)
    d = 10.0
    site = np.array([[d / math.sqrt(2), -d / math.sqrt(2), d]])
    vis = compute_visibility(ground, patch, site, cam)
    assert len(vis) == 1
    assert_allclose([vis.view_h_deg[0], vis.view_v_deg[0]], [135.0, -45.0], atol=1e-9)


@pytest.mark.parametrize("kwargs, word", [
    ({"fov_h_deg": 0.0}, "fov_h_deg"),
    ({"fov_v_deg": 180.0}, "fov_v_deg"),
    ({"mast_height_m": -1.0}, "mast_height_m"),
    ({"min_range_m": -1.0}, "min_range_m"),
    ({"min_range_m": 50.0, "max_range_m": 40.0}, "max_range_m"),
    ({"pan_min_deg": 10.0}, "pan_min_deg"),
    ({"tilt_min_deg": -95.0}, "tilt_min_deg"),
    ({"tilt_min_deg": 10.0, "tilt_max_deg": 0.0}, "tilt_min_deg"),
    ({"imaging_time_s": 0.0}, "imaging_time_s"),
    ({"ray_spread_deg": 0.0}, "ray_spread_deg"),
    ({"offset_m": 0.0}, "offset_m"),
])
def test_camera_params_reject_bad_values(kwargs, word):
    """Each invalid camera parameter raises ValueError naming it."""
    with pytest.raises(ValueError, match=word):
        CameraParams(**kwargs)


# ----- a cylindrical pit ---------------------------------------------------------------------

RADIUS_M, DEPTH_M, GAP_M = 50.0, 40.0, 5.0


@pytest.fixture(scope="module")
def pit():
    """A 100 m wide, 40 m deep vertical cylinder, 5 m patches, 12 sites 5 m outside the rim."""
    model = build_pit_model(CylinderPrior(radius_m=RADIUS_M, depth_m=DEPTH_M))
    patches = make_patches(model, PatchParams(size_m=5.0))
    az = np.radians(np.arange(0.0, 360.0, 30.0))
    sites = np.c_[(RADIUS_M + GAP_M) * np.sin(az), (RADIUS_M + GAP_M) * np.cos(az),
                  np.zeros(az.size)]
    return model, patches, sites


def test_site_sees_nothing_on_its_own_side(pit):
    """Golden: from outside the rim of a vertical-walled pit, no patch of the wall below the site
    (within 45 deg of its azimuth: the rim hides it) and no floor patch on its own half is
    visible; the far wall is. (Farther round, the top row shows: its lines of sight cross the
    rim plane inside the circle.)"""
    model, patches, sites = pit
    cam = CameraParams(fov_h_deg=170.0, fov_v_deg=170.0)
    vis = compute_visibility(model.mesh, patches, sites, cam)
    site_az = np.degrees(np.arctan2(sites[:, 0], sites[:, 1]))[vis.site]
    dphi = np.abs((patches.azimuth_deg[vis.patch] - site_az + 180.0) % 360.0 - 180.0)
    wall = patches.label[vis.patch] == WALL
    assert np.all(dphi[wall] > 45.0)
    floor_own_half = (~wall) & (np.einsum("vk,vk->v", patches.centre_m[vis.patch][:, :2],
                                          sites[vis.site, :2]) > 0)
    assert not floor_own_half.any()
    assert np.any(wall & (dphi > 170.0))


def test_cylinder_matches_the_rim_crossing_oracle(pit):
    """In a vertical cylinder a sample is seen iff its line of sight crosses the rim plane
    inside the rim circle; pairs clear of that boundary must agree with the ray casts."""
    model, patches, sites = pit
    cam = CameraParams(fov_h_deg=179.0, fov_v_deg=179.0, min_range_m=0.0, max_range_m=500.0)
    vis = compute_visibility(model.mesh, patches, sites, cam)
    got = np.zeros((len(sites), len(patches)), dtype=bool)
    got[vis.site, vis.patch] = True

    points, ptr = sample_points(patches, cam)
    camera = sites + [0.0, 0.0, cam.mast_height_m]
    facing = np.einsum("lpk,pk->lp", camera[:, None] - patches.centre_m[None],
                       patches.normal) > 0
    expect = np.zeros_like(got)
    decided = np.zeros_like(got)
    for p in np.flatnonzero(patches.label == WALL):
        pts = points[ptr[p]:ptr[p + 1]]  # (S, 3), all below the rim plane z = 0
        t = camera[:, None, 2] / (camera[:, None, 2] - pts[None, :, 2])  # (L, S)
        cross = camera[:, None, :2] + t[..., None] * (pts[None, :, :2] - camera[:, None, :2])
        r = np.hypot(cross[..., 0], cross[..., 1])
        inside = r < RADIUS_M
        expect[:, p] = facing[:, p] & inside.all(axis=1)
        decided[:, p] = ~facing[:, p] | np.all(np.abs(r - RADIUS_M) > 0.3, axis=1)
    wall = patches.label == WALL
    check = decided & wall[None, :]
    assert check.sum() > 0.75 * wall.sum() * len(sites)
    assert expect[check].sum() > 200  # the oracle sees plenty, so this is no empty agreement
    assert np.array_equal(got[check], expect[check])


def test_field_of_view_agrees_with_brute_force_projection(wall):
    """Random camera positions and fields of view in front of the wall: a pair is valid iff
    every corner projects inside the frame (checked here directly), near or far."""
    mesh, patch = wall
    rng = np.random.default_rng(7)
    c = patch.centre_m[0]
    outcomes = []
    for _ in range(60):
        dist = rng.uniform(3.0, 120.0)
        az = np.radians(rng.uniform(-60.0, 60.0))
        el = np.radians(rng.uniform(-30.0, 30.0))
        cam_xyz = c + dist * np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el),
                                       np.sin(el)])
        fov_h, fov_v = rng.uniform(2.0, 40.0, size=2)
        cam = CameraParams(fov_h_deg=fov_h, fov_v_deg=fov_v, min_range_m=1.0)
        vis = compute_visibility(mesh, patch, site_for_camera(cam_xyz, cam), cam)
        aim = (c - cam_xyz) / np.linalg.norm(c - cam_xyz)
        right = np.cross(aim, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, aim)
        v = patch.corners_m[0] - cam_xyz
        h = np.degrees(np.arctan2(v @ right, v @ aim))
        w = np.degrees(np.arctan2(v @ up, v @ aim))
        expect = bool(np.all(np.abs(h) <= fov_h / 2) and np.all(np.abs(w) <= fov_v / 2))
        assert (len(vis) == 1) is expect, (dist, fov_h, fov_v)
        outcomes.append(expect)
    assert 10 < sum(outcomes) < 50  # both outcomes are exercised


def test_small_curved_pit_far_wall_is_visible():
    """On a 10 m radius cylinder with 4 m patches the flat patches' corners lie ~0.2 m behind
    the curved wall; the far wall must still be seen from the rim (it was hidden by its own
    surface before the own-surface allowance), and the near wall still not."""
    model = build_pit_model(CylinderPrior(radius_m=10.0, depth_m=12.0))
    patches = make_patches(model, PatchParams(size_m=4.0, include_floor=False))
    cam = CameraParams(fov_h_deg=60.0, fov_v_deg=45.0, min_range_m=2.0, max_range_m=60.0,
                       tilt_min_deg=-89.0, tilt_max_deg=10.0)
    site = np.array([[0.0, -13.0, 0.0]])  # 3 m south of the rim
    vis = compute_visibility(model.mesh, patches, site, cam)
    assert vis.patch.size > 0
    north = patches.centre_m[vis.patch, 1] > 0
    assert north.all(), "only the far (north) wall may be visible from the south rim"
