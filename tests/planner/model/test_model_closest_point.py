"""The compiled point-to-triangle distance against trimesh's array version."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planner.model.closest_point import min_distance_to_faces


def test_the_least_distance_is_trimesh_s_to_the_bit():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(300, 3, 3))
    tri[:10, 1] = tri[:10, 0]  # first two corners coincide: the segment AC
    tri[10:20, 2] = tri[10:20, 1]  # last two coincide
    tri[20:25] = tri[20:25, :1]  # a point
    points = rng.normal(size=(4000, 3)) * 2.0
    faces = rng.integers(0, tri.shape[0], size=(points.shape[0], 6))
    closest = trimesh.triangles.closest_point(tri[faces.ravel()], np.repeat(points, 6, axis=0))
    want = np.linalg.norm(closest - np.repeat(points, 6, axis=0), axis=1).reshape(-1, 6).min(1)
    got = min_distance_to_faces(points, tri, faces)
    assert np.array_equal(got, want)


def test_a_point_above_a_face_is_its_height_and_beside_it_the_edge_distance():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    pts = np.array([[0.2, 0.2, 0.5], [0.5, -2.0, 0.0], [-3.0, -4.0, 0.0]])
    got = min_distance_to_faces(pts, tri, np.zeros((3, 1), np.int64))
    np.testing.assert_allclose(got, [0.5, 2.0, 5.0])


def test_a_face_index_out_of_range_is_an_error():
    with pytest.raises(ValueError, match="face indices"):
        min_distance_to_faces(np.zeros((1, 3)), np.zeros((2, 3, 3)), np.array([[2]]))
