"""Tests for planner.imaging: greedy grouping of patches into camera pointings."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.imaging import camera_axes, direction_angles_deg, group_images, in_fov


def wall_patches(radius_m=30.0, depth_m=20.0, size_m=3.0, az_from=100.0, az_to=260.0):
    """Square patches on the inside of a vertical cylinder wall, centre and corners (site frame)."""
    centres, corners = [], []
    dphi = np.degrees(size_m / radius_m)
    for az in np.arange(az_from, az_to, dphi):
        for z in np.arange(-size_m / 2, -depth_m, -size_m):
            a0, a1 = np.radians(az - dphi / 2), np.radians(az + dphi / 2)
            a = np.radians(az)
            centres.append([radius_m * np.sin(a), radius_m * np.cos(a), z])
            corners.append([[radius_m * np.sin(b), radius_m * np.cos(b), z + dz]
                            for b, dz in ((a0, size_m / 2), (a1, size_m / 2),
                                          (a1, -size_m / 2), (a0, -size_m / 2))])
    return np.array(centres), np.array(corners)


def check_cover(camera, corners, groups, fov_h, fov_v):
    for i in range(len(groups)):
        members = np.flatnonzero(groups.image_of == i)
        assert members.size > 0
        assert in_fov(corners[members] - camera, groups.pan_deg[i], groups.tilt_deg[i],
                      fov_h, fov_v).all()


def test_camera_axes_orthonormal_and_north_level():
    """At pan 0, tilt 0 the camera looks north with east to its right and up above."""
    f, r, u = camera_axes(0.0, 0.0)
    assert_allclose(f, [0, 1, 0], atol=1e-12)
    assert_allclose(r, [1, 0, 0], atol=1e-12)
    assert_allclose(u, [0, 0, 1], atol=1e-12)
    f, r, u = camera_axes(123.0, -37.0)
    assert_allclose(np.array([f, r, u]) @ np.array([f, r, u]).T, np.eye(3), atol=1e-12)
    pan, tilt = direction_angles_deg(f)
    assert_allclose([pan, tilt], [123.0, -37.0])


def test_every_patch_served_and_covered():
    """Each patch is in exactly one image and that image covers all four of its corners."""
    centres, corners = wall_patches()
    camera = np.array([0.0, 35.0, 1.5])  # on the north rim looking south-ish across
    groups = group_images(camera, corners, centres, 40.0, 30.0)
    assert (groups.image_of >= 0).all()
    check_cover(camera, corners, groups, 40.0, 30.0)
    # a wide FOV needs no more images than a narrow one
    wide = group_images(camera, corners, centres, 80.0, 60.0)
    check_cover(camera, corners, wide, 80.0, 60.0)
    assert len(wide) <= len(groups) < len(centres)


def test_single_patch_aims_at_its_centre():
    """One patch: one image aimed at (the angular centre of) that patch."""
    centres, corners = wall_patches(az_from=180.0, az_to=181.0, depth_m=3.0)
    camera = np.array([0.0, 35.0, 0.0])
    groups = group_images(camera, corners[:1], centres[:1], 40.0, 30.0)
    assert len(groups) == 1
    pan, tilt = direction_angles_deg(centres[0] - camera)
    assert abs(groups.pan_deg[0] - pan) < 1.0 and abs(groups.tilt_deg[0] - tilt) < 1.0


def test_wrap_around_north():
    """Patches straddling north are grouped across the 0/360 seam and all covered."""
    centres, corners = wall_patches(az_from=-20.0, az_to=20.0, depth_m=6.0)
    camera = np.array([0.0, -35.0, 1.0])
    groups = group_images(camera, corners, centres, 60.0, 45.0)
    check_cover(camera, corners, groups, 60.0, 45.0)
    assert len(groups) == 1


def test_all_round_from_the_axis():
    """From the pit axis patches all around need several images, each fully covering its members."""
    centres, corners = wall_patches(az_from=0.0, az_to=360.0, depth_m=9.0)
    camera = np.array([0.0, 0.0, 0.0])
    groups = group_images(camera, corners, centres, 40.0, 30.0)
    check_cover(camera, corners, groups, 40.0, 30.0)
    assert 9 <= len(groups) <= 40


def test_empty_and_bad_fov():
    """No patches gives no images; a FOV outside (0, 180) is refused."""
    assert len(group_images(np.zeros(3), np.zeros((0, 4, 3)), np.zeros((0, 3)), 40, 30)) == 0
    with pytest.raises(ValueError, match="FOV"):
        group_images(np.zeros(3), np.zeros((0, 4, 3)), np.zeros((0, 3)), 0.0, 30)


@pytest.mark.parametrize("seed", range(10))
def test_random_scenes_always_covered(seed):
    """Random walls, camera spots and FOVs: every image covers all its members' corners."""
    rng = np.random.default_rng(seed)
    centres, corners = wall_patches(radius_m=rng.uniform(15, 60), depth_m=rng.uniform(5, 40),
                                    size_m=rng.uniform(1, 4), az_from=rng.uniform(0, 180),
                                    az_to=rng.uniform(200, 360))
    keep = rng.random(len(centres)) < 0.7
    camera = np.array([*rng.uniform(-10, 10, 2), rng.uniform(-5, 3)])
    fov_h, fov_v = rng.uniform(20, 90), rng.uniform(15, 70)
    groups = group_images(camera, corners[keep], centres[keep], fov_h, fov_v)
    assert (groups.image_of >= 0).all()
    # a patch whose corners cannot fit even aimed at its centre gets an image of its own
    for i in range(len(groups)):
        members = np.flatnonzero(groups.image_of == i)
        ok = in_fov(corners[keep][members] - camera, groups.pan_deg[i], groups.tilt_deg[i],
                    fov_h, fov_v).all(axis=1)
        assert ok.all() or members.size == 1
    assert ((groups.pan_deg >= 0) & (groups.pan_deg < 360)).all()
