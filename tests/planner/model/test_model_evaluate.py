"""Tests of planner.model.evaluate on a small true pit with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from planner.model.evaluate import (
    EvalParams,
    _point_to_plane_step,
    apply,
    evaluate_model,
    sample_truth,
    spearman,
    trimmed_icp,
)
from planner.model.truth import TruthParams, build_truth
from planner.patches import PatchParams, make_patches
from planner.terrain import CylinderPrior, build_pit_model

VOXEL = 0.2


@pytest.fixture(scope="module")
def pit():
    prior = build_pit_model(CylinderPrior(radius_m=6.0, depth_m=4.0))
    truth = build_truth(prior, TruthParams(seed=2, roughness_m=0.2, roughness_scale_m=2.0,
                                           layer_thickness_m=(1.0, 2.0), ledge_m=0.2,
                                           talus_height_m=0.8, boulders=0, mesh_step_m=1.0))
    patches = make_patches(prior, PatchParams(size_m=2.0))
    return truth, patches


def cameras() -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    return np.c_[9 * np.cos(a), 9 * np.sin(a), np.full(8, 1.5)]


def dense_truth(truth, seed: int) -> np.ndarray:
    """Truth samples four times denser than the voxels, inside the pit."""
    s = sample_truth(truth.mesh, truth.in_pit, VOXEL / 2, keep_faces=truth.in_pit, seed=seed)
    return s.points_m


def run(truth, patches, model_pts, sfm_centres, params=None, predicted=None):
    n = len(patches)
    return evaluate_model(model_pts, sfm_centres, cameras(), truth.mesh, truth.in_pit,
                          patches.centre_m, np.zeros(n) if predicted is None else predicted,
                          np.ones(n, bool), params or EvalParams(voxel_m=VOXEL), patch_size_m=2.0)


def test_a_moved_truth_sample_is_recovered_by_the_alignment(pit):
    """Points and cameras moved by a known similarity come back onto the truth."""
    truth, patches = pit
    pts = dense_truth(truth, 1)
    m = np.eye(4)
    m[:3, :3] = 0.37 * Rotation.from_euler("xyz", [20, -35, 110], degrees=True).as_matrix()
    m[:3, 3] = [4.0, -2.0, 7.0]
    sfm_from_site = m
    ev = run(truth, patches, apply(sfm_from_site, pts), apply(sfm_from_site, cameras()))
    assert_allclose(ev.transform @ sfm_from_site, np.eye(4), atol=0.01)  # 1 cm, 0.6 degree
    assert ev.camera_rms_m < 0.01  # after ICP against the samples
    assert_allclose(ev.scale, 1 / 0.37, rtol=1e-3)  # ICP refits the scale too
    assert ev.coverage > 0.97
    assert ev.not_in_truth < 0.005


def test_a_cloud_from_half_the_truth_covers_half(pit):
    """Samples of the half of the pit east of the axis score 50 % coverage."""
    truth, patches = pit
    pts = dense_truth(truth, 2)
    ev = run(truth, patches, pts[pts[:, 0] > 0], cameras(),
             EvalParams(voxel_m=VOXEL, icp_iterations=0))
    assert abs(ev.coverage - 0.5) < 0.03
    assert ev.not_in_truth < 0.005


def test_points_off_the_surface_are_not_in_truth(pit):
    """A fifth of the points lifted 1 m off the surface count as not in truth; ICP does not
    drag the rest toward them."""
    truth, patches = pit
    s = sample_truth(truth.mesh, truth.in_pit, VOXEL / 2, keep_faces=truth.in_pit, seed=3)
    pts = s.points_m.copy()
    rng = np.random.default_rng(0)
    off = rng.random(len(pts)) < 0.2
    pts[off] += 1.0 * truth.mesh.face_normals[s.face[off]]  # 1 m out into the pit
    ev = run(truth, patches, pts, cameras())
    assert abs(ev.not_in_truth - 0.2) < 0.02
    assert_allclose(ev.transform, np.eye(4), atol=0.02)


def test_per_patch_coverage_ranks_with_the_predicted_score(pit):
    """Patches given score 1 (covered) and 0 (left out) give Spearman 1 and the class means."""
    truth, patches = pit
    pts = dense_truth(truth, 4)
    east = patches.centre_m[:, 0] > 0.5
    west = patches.centre_m[:, 0] < -0.5
    predicted = np.where(east, 1.0, 0.0)
    keep = pts[:, 0] > 0
    ev = run(truth, patches, pts[keep], cameras(), EvalParams(voxel_m=VOXEL, icp_iterations=0),
             predicted=predicted)
    assert ev.class_mean[1.0][1] > 0.9
    assert ev.class_mean[0.0][1] < 0.6
    assert np.nanmean(ev.patch_coverage[west]) < 0.05
    assert ev.spearman > 0.6


@pytest.mark.parametrize("a, b, expected", [([1, 2, 3], [1, 2, 3], 1.0), ([1, 2, 3], [3, 2, 1], -1.0)])
def test_spearman(a, b, expected):
    """Rank correlation of monotone sequences is +-1; constant input gives NaN."""
    assert_allclose(spearman(np.array(a), np.array(b)), expected)
    assert np.isnan(spearman(np.array([1, 1, 1]), np.array([1, 2, 3])))


def test_alignment_needs_three_cameras(pit):
    """Fewer than three registered cameras is a ValueError that says so."""
    truth, patches = pit
    with pytest.raises(ValueError, match="at least 3"):
        evaluate_model(np.zeros((10, 3)), cameras()[:2], cameras()[:2], truth.mesh, truth.in_pit,
                       patches.centre_m, np.zeros(len(patches)), np.ones(len(patches), bool))


def test_point_to_plane_icp_slides_a_model_home_along_the_wall(pit):
    """A model turned 5 degrees about the pit's axis (half a metre along the wall) and 0.3 m
    low comes back within 2 cm in a few point-to-plane rounds; point-to-point pairing, which
    resists sliding along a wall, needs several times as many."""
    truth, _ = pit
    target = sample_truth(truth.mesh, truth.in_pit, VOXEL, keep_faces=truth.in_pit, seed=5)
    tree = cKDTree(target.points_m)
    normals = truth.mesh.face_normals[target.face]
    off = np.eye(4)
    off[:3, :3] = Rotation.from_euler("z", 5, degrees=True).as_matrix()
    off[2, 3] = -0.3
    pts = apply(off, dense_truth(truth, 6))
    params = EvalParams(voxel_m=VOXEL, icp_iterations=200)
    m_plane, rms_plane = trimmed_icp(pts, tree, target.points_m, params, normals)
    m_point, rms_point = trimmed_icp(pts, tree, target.points_m, params)
    probe = dense_truth(truth, 7)
    err = np.linalg.norm(apply(m_plane @ off, probe) - probe, axis=1)
    assert err.max() < 0.02
    assert len(rms_plane) < 20
    assert len(rms_point) > 2 * len(rms_plane)
    assert rms_plane[-1] < rms_plane[0]


def test_a_point_to_plane_step_undoes_a_small_similarity():
    """On points spread over planes of many orientations, one linearised step undoes a small
    rotation, shift and scale to second order, and keeps the scale with ``scale=False`` off."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 3)) * 5.0
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    small = np.eye(4)
    small[:3, :3] = 1.002 * Rotation.from_euler("xyz", [0.3, -0.2, 0.4], degrees=True).as_matrix()
    small[:3, 3] = [0.02, -0.01, 0.03]
    p = apply(small, q)
    step = _point_to_plane_step(p, q, n, scale=True)
    assert np.abs(apply(step, p) - q).max() < 1e-3  # from 7 cm off
    rigid = _point_to_plane_step(p, q, n, scale=False)
    assert_allclose(np.linalg.det(rigid[:3, :3]), 1.0, atol=1e-12)
