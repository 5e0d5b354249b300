"""Tests for planner.patches: wall, ramp and floor tiling by ray scans."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.patches import LABELS, PatchParams, make_patches
from planner.terrain import CylinderPrior, ParametricPrior, build_pit_model

WALL, FLOOR, RAMP = (LABELS.index(n) for n in ("wall", "floor", "ramp"))


@pytest.fixture(scope="module")
def cylinder_patches():
    model = build_pit_model(CylinderPrior(radius_m=10.0, depth_m=20.0))
    return model, make_patches(model, PatchParams(size_m=2.0))


def test_cylinder_wall_normals_point_to_the_axis(cylinder_patches):
    """Wall patch centres lie on the wall radius and their normals point at the axis."""
    model, p = cylinder_patches
    w = p.label == WALL
    r = np.hypot(p.centre_m[w, 0], p.centre_m[w, 1])
    assert_allclose(r, 10.0, rtol=1e-3)
    inward = -p.centre_m[w, :2] / r[:, None]
    assert_allclose(p.normal[w, :2], inward, atol=2e-3)
    assert_allclose(p.normal[w, 2], 0.0, atol=1e-6)
    assert_allclose(np.linalg.norm(p.normal, axis=1), 1.0)


def test_cylinder_patch_count_and_size(cylinder_patches):
    """Count ~ perimeter x depth / size^2; every wall patch about size x size, rim to floor."""
    _, p = cylinder_patches
    w = p.label == WALL
    assert w.sum() == 10 * 31  # 10 rows of 2 m; round(2 pi 10 / 2) = 31 cells per row
    # Planar quads on the tangent plane: width 2 R tan(half cell angle), not the arc.
    assert_allclose(p.area_m2[w], 2.0 * 2 * 10.0 * np.tan(np.pi / 31), rtol=1e-3)
    assert_allclose(np.sort(np.unique(np.round(p.depth_m[w], 6))), np.arange(1.0, 20.0, 2.0))
    assert np.all((p.azimuth_deg >= 0) & (p.azimuth_deg < 360))


def test_corners_wind_around_the_normal(cylinder_patches):
    """Corners are planar, in order, counter-clockwise seen from the open side."""
    _, p = cylinder_patches
    c = p.corners_m
    turn = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 1])
    assert np.all(np.einsum("ij,ij->i", turn, p.normal) > 0)
    assert_allclose(np.einsum("pkj,pj->pk", c - p.centre_m[:, None], p.normal), 0.0, atol=1e-6)


def test_floor_patches_face_up_inside_the_rim(cylinder_patches):
    """Floor patches are size^2 squares at the floor depth, normal up, inside the rim."""
    _, p = cylinder_patches
    f = p.label == FLOOR
    assert f.sum() == 52  # 2 m grid cells whose 4 corners all lie at r < 10
    assert_allclose(p.normal[f], np.tile([0.0, 0.0, 1.0], (f.sum(), 1)), atol=1e-9)
    assert_allclose(p.centre_m[f, 2], -20.0)
    assert_allclose(p.area_m2[f], 4.0)
    assert np.all(np.hypot(*p.corners_m[f, :, :2].reshape(-1, 2).T) <= 10.0 + 1e-9)


def test_bottomless_and_depth_limited_walls():
    """No floor patches without a floor; max_depth_m stops the wall rows."""
    model = build_pit_model(CylinderPrior(radius_m=10.0, depth_m=20.0, floor=False))
    p = make_patches(model, PatchParams(size_m=2.0, max_depth_m=6.0))
    assert not np.any(p.label == FLOOR)
    assert p.depth_m.max() < 6.0
    assert len(p) == 3 * 31


def test_ramp_patches_are_labelled():
    """The slope from rim to floor gets ramp patches, on its azimuth, sloped as built."""
    prior = ParametricPrior(semi_major_m=50.0, semi_minor_m=50.0, depth_m=40.0,
                            ramp_azimuth_deg=270.0, ramp_width_m=20.0, ramp_slope_deg=30.0)
    p = make_patches(build_pit_model(prior), PatchParams(size_m=5.0))
    ramp = p.label == RAMP
    assert ramp.sum() >= 10
    assert np.all(np.abs((p.azimuth_deg[ramp] - 270 + 180) % 360 - 180) < 30)
    slope = np.degrees(np.arccos(p.normal[ramp, 2]))
    assert_allclose(np.median(slope), 30.0, atol=1.0)
    # Gentle slopes are tiled from above, steep ones from the side: neither stretches a
    # 5 m patch by more than 1 / cos(45 deg).
    assert p.area_m2.max() <= 25.0 * np.sqrt(2) * 1.05
    assert not np.any(p.label[np.abs((p.azimuth_deg - 90 + 180) % 360 - 180) < 30] == RAMP)


def test_overhang_sector_has_patches_below_the_lip():
    """Under an overhang the wall behind the lip is tiled, and the lip front too."""
    prior = ParametricPrior(semi_major_m=50.0, semi_minor_m=50.0, depth_m=60.0,
                            overhang_m=12.0, overhang_thickness_m=5.0,
                            overhang_azimuths_deg=(90.0,), overhang_sector_width_deg=60.0)
    p = make_patches(build_pit_model(prior), PatchParams(size_m=2.5))
    east = (np.abs(p.azimuth_deg - 90.0) < 20.0) & (p.label == WALL)
    r = np.hypot(p.centre_m[:, 0], p.centre_m[:, 1])
    lip = east & (p.depth_m < 5.0)
    below = east & (p.depth_m > 6.0)
    assert_allclose(r[lip], 38.0, rtol=2e-3)
    assert_allclose(r[below], 50.0, rtol=2e-3)
    west = (np.abs(p.azimuth_deg - 270.0) < 20.0) & (p.label == WALL)
    assert_allclose(r[west], 50.0, rtol=2e-3)


@pytest.mark.parametrize("kwargs, message", [
    ({"size_m": 0.0}, "size_m"),
    ({"max_depth_m": -1.0}, "max_depth_m"),
    ({"floor_max_slope_deg": 70.0}, "floor_max_slope_deg"),
    ({"samples_per_side": 1}, "samples_per_side"),
    ({"split_slope_deg": 10.0}, "split_slope_deg"),
])
def test_bad_patch_params_raise(kwargs, message):
    """PatchParams checks itself."""
    with pytest.raises(ValueError, match=message):
        PatchParams(**kwargs)
