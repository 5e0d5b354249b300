"""Tests of ground.wall: the unrolled wall raster."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from ground.scene import scene_wall
from ground.synthetic import cylinder_geometry
from ground.wall import cells_from_corners, wall_raster


@pytest.mark.parametrize("n_around, n_down", [(8, 2), (24, 4), (60, 7)])
def test_a_cylinder_wall_leaves_no_gaps(n_around, n_down):
    """Every pixel of a cylinder's unrolled wall belongs to some patch; every patch shows."""
    geom = cylinder_geometry(n_around=n_around, n_down=n_down, n_sites=4, n_divisions=2)
    wall = scene_wall(geom)
    assert (wall.label >= 0).all()
    assert set(np.unique(wall.label)) == set(range(geom.n_patches))


def test_north_is_the_left_edge_and_depth_grows_down():
    """Column 0 is north (azimuth 0), the top row is the rim."""
    geom = cylinder_geometry(n_around=8, n_down=2, n_sites=4, n_divisions=2)
    wall = scene_wall(geom)
    top_left = wall.label[0, 0]
    assert geom.patch_depth_m[top_left] == geom.patch_depth_m.min()
    az = geom.patch_azimuth_deg[top_left]
    assert min(az, 360 - az) <= 360 / 8


def test_paint_uses_the_background_where_there_is_no_wall():
    """Floor patches (off the wall) leave background pixels, painted in its colour."""
    geom = cylinder_geometry(n_around=8, n_down=2, n_sites=4, n_divisions=2)
    on = np.ones(geom.n_patches, bool)
    on[:4] = False
    w, h = cells_from_corners(geom.patch_corners_m)
    wall = wall_raster(geom.patch_azimuth_deg, geom.patch_depth_m, w, h, on)
    assert not np.isin(wall.label, np.arange(4)).any()
    rgb = wall.paint(np.full((geom.n_patches, 3), 200, np.uint8), background=np.zeros(3))
    assert_array_equal(rgb[wall.label < 0], 0)
