"""The evaluation on a pit overhung all round: the true wall under the lip is measured, the
headline alignment starts from the rover's pose estimates, figures at two voxels, light under
the credited views."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.model.evaluate import EvalParams, evaluate_model, lit_share_under_views, sample_truth
from planner.model.pose_estimate import PoseErrorParams, estimated_poses
from planner.model.truth import WALL_MAX_NZ, TruthParams, build_truth
from planner.patches import PatchParams, make_patches
from planner.terrain import ParametricPrior, build_pit_model

VOXEL = 0.2
RADIUS_M, LIP_M, DEPTH_M = 8.0, 2.0, 6.0


@pytest.fixture(scope="module")
def overhung():
    """A round shaft 16 m wide and 6 m deep under a 2 m lip all round, lightly perturbed."""
    prior = build_pit_model(ParametricPrior(semi_major_m=RADIUS_M, semi_minor_m=RADIUS_M,
                                            depth_m=DEPTH_M, overhang_m=LIP_M,
                                            overhang_thickness_m=1.0))
    truth = build_truth(prior, TruthParams(seed=3, roughness_m=0.1, roughness_scale_m=2.0,
                                           layer_thickness_m=(1.0, 2.0), ledge_m=0.1,
                                           talus_height_m=0.5, boulders=0, mesh_step_m=0.8))
    patches = make_patches(prior, PatchParams(size_m=2.0))
    return truth, patches


def _cameras() -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    return np.c_[12 * np.cos(a), 12 * np.sin(a), np.full(8, 1.5)]


def _wall_points(truth, seed: int) -> np.ndarray:
    """Dense samples (four per voxel) of the pit's whole wall."""
    s = sample_truth(truth.mesh, truth.in_pit, VOXEL / 2, keep_faces=truth.in_pit, seed=seed)
    return s.points_m[s.wall]


def _evaluate(truth, patches, pts, **kw):
    n = len(patches)
    return evaluate_model(pts, _cameras(), _cameras(), truth.mesh, truth.in_pit,
                          patches.centre_m, np.zeros(n), np.ones(n, bool),
                          EvalParams(voxel_m=VOXEL, icp_iterations=0), patch_size_m=2.0, **kw)


def test_the_wall_under_the_lip_is_part_of_the_pit(overhung):
    """The in-pit wall has about the area of the shaft's wall (2 pi r h), most of it outside
    the rim outline, which the lip draws 2 m inside the shaft."""
    truth, _ = overhung
    m = truth.mesh
    c, n, a = m.triangles_center, m.face_normals, m.area_faces
    wall = truth.in_pit & (np.abs(n[:, 2]) < WALL_MAX_NZ)
    shaft = 2 * np.pi * RADIUS_M * DEPTH_M
    assert 0.8 * shaft < a[wall].sum() < 1.5 * shaft
    under_lip = wall & (np.hypot(c[:, 0], c[:, 1]) > RADIUS_M - LIP_M + 1.0)
    assert a[under_lip].sum() > 0.6 * shaft
    # the solid's outer skirt and bottom are not the pit
    assert not truth.in_pit[np.hypot(c[:, 0], c[:, 1]) > RADIUS_M + 5.0].any()


def test_a_model_of_the_whole_wall_covers_it_and_one_of_the_lip_does_not(overhung):
    """Samples of the whole true wall score near 100 % wall coverage; samples of the lip's
    edge alone (the wall a straight look from the rim sees) score low."""
    truth, patches = overhung
    wall = _wall_points(truth, 1)
    ev = _evaluate(truth, patches, wall)
    assert ev.wall_coverage > 0.97
    assert ev.not_in_truth < 0.01
    r = np.hypot(wall[:, 0], wall[:, 1])
    lip = wall[r < RADIUS_M - LIP_M + 0.5]
    assert lip.shape[0] > 100
    ev_lip = _evaluate(truth, patches, lip)
    assert ev_lip.wall_coverage < 0.35


def test_figures_are_given_at_both_voxels_with_not_in_truth_at_the_same_voxel(overhung):
    """0.2 and 0.4 m figures; points 0.3 m off the wall are out of the truth at 0.2 m and in
    it at 0.4 m."""
    truth, patches = overhung
    s = sample_truth(truth.mesh, truth.in_pit, VOXEL / 2, keep_faces=truth.in_pit, seed=5)
    pts = s.points_m[s.wall] + 0.3 * truth.mesh.face_normals[s.face[s.wall]]
    ev = _evaluate(truth, patches, pts)
    assert set(ev.by_voxel) == {0.2, 0.4}
    assert ev.by_voxel[0.2].not_in_truth > 0.9
    assert ev.by_voxel[0.4].not_in_truth < 0.1
    assert ev.by_voxel[0.4].wall_coverage > ev.by_voxel[0.2].wall_coverage


def test_the_headline_alignment_starts_from_the_rover_estimates(overhung):
    """With no pose error the rover-estimate alignment equals the true-pose upper bound; with
    an error of metres and degrees and no ICP it covers less than the upper bound."""
    truth, patches = overhung
    wall = _wall_points(truth, 2)
    cams = _cameras()
    rot = np.repeat(np.eye(3)[None], len(cams), axis=0)
    sites = np.arange(len(cams))
    zero = PoseErrorParams(position_error_m=0, vertical_error_m=0, heading_error_deg=0,
                           tilt_error_deg=0, pointing_error_deg=0)
    c0, r0 = estimated_poses(cams, rot, sites, zero)
    ev0 = _evaluate(truth, patches, wall, sfm_rotations=rot, true_rotations=rot,
                    estimated_centres_m=c0, estimated_rotations=r0)
    assert ev0.aligned_from == "rover estimates"
    assert ev0.upper_bound is not None
    assert_allclose(ev0.wall_coverage, ev0.upper_bound.figures[0.2].wall_coverage, atol=1e-9)
    c1, r1 = estimated_poses(cams, rot, sites, PoseErrorParams(position_error_m=0.5,
                                                               heading_error_deg=3.0, seed=4))
    ev1 = _evaluate(truth, patches, wall, sfm_rotations=rot, true_rotations=rot,
                    estimated_centres_m=c1, estimated_rotations=r1)
    assert ev1.wall_coverage < ev1.upper_bound.figures[0.2].wall_coverage - 0.2
    assert ev1.camera_rms_m > 0.1


def test_pose_errors_are_shared_by_the_images_of_one_site():
    """Images of one site move together; a zero error leaves the poses alone."""
    cams = np.zeros((4, 3))
    rot = np.repeat(np.eye(3)[None], 4, axis=0)
    c, r = estimated_poses(cams, rot, np.array(["a", "a", "b", "b"]),
                           PoseErrorParams(pointing_error_deg=0.0, seed=1))
    assert_allclose(c[0], c[1])
    assert not np.allclose(c[0], c[2])
    assert_allclose(r[0], r[1])
    with pytest.raises(ValueError, match="heading_error_deg"):
        PoseErrorParams(heading_error_deg=-1.0)


def test_the_light_under_views_sees_the_shadow_of_the_lip(overhung):
    """Under a sun from straight above, the floor's middle is lit and the wall under the lip
    is not (the lip shades it); a sun from below the horizon lights nothing."""
    truth, patches = overhung
    s = sample_truth(truth.mesh, truth.in_pit, VOXEL, patches.centre_m, 2.0,
                     keep_faces=truth.in_pit, seed=6)
    c = patches.centre_m
    floor_mid = np.nonzero((np.hypot(c[:, 0], c[:, 1]) < 2.0) & (c[:, 2] < -DEPTH_M + 0.5))[0]
    deep_wall = np.nonzero((np.hypot(c[:, 0], c[:, 1]) > RADIUS_M - 1.0)
                           & (c[:, 2] < -2.0) & (c[:, 2] > -DEPTH_M + 1.5))[0]
    assert floor_mid.size and deep_wall.size
    up = np.array([[0.05, 0.0, 1.0], [0.05, 0.0, 1.0], [0.0, 1.0, -0.2]])
    total, per = lit_share_under_views(truth.mesh, s, [floor_mid, deep_wall, floor_mid], up)
    assert per[0] > 0.9
    assert per[1] < 0.2
    assert per[2] == 0.0
    assert 0.0 < total < 1.0
