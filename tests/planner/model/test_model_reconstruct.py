"""Tests of planner.model.reconstruct (pycolmap + dense) on a small rendered scene."""

from __future__ import annotations

import time

import numpy as np
import pytest
from PIL import Image

from planner.model.camera import Intrinsics, Pose
from planner.model.evaluate import similarity_from_cameras
from planner.model.photometry import PhotometryParams, SensorParams
from planner.model.reconstruct import ReconstructParams, reconstruct
from planner.model.render import RenderScene, render
from planner.model.truth import TruthParams, build_truth
from planner.terrain import CylinderPrior, build_pit_model


def camera_centres() -> np.ndarray:
    return np.c_[np.linspace(-5, 5, 9), np.full(9, -14.0), np.full(9, 1.5)]


@pytest.fixture(scope="module")
def scene_images(tmp_path_factory):
    """Nine 400x300 views along the rim of a 24 m wide textured pit, at its far wall."""
    model = build_pit_model(CylinderPrior(radius_m=12.0, depth_m=8.0))
    truth = build_truth(model, TruthParams(seed=1, roughness_m=0.3, roughness_scale_m=3.0,
                                           layer_thickness_m=(1.0, 2.0), ledge_m=0.3,
                                           talus_height_m=1.0, boulders=5,
                                           boulder_radius_m=(0.2, 0.5), mesh_step_m=1.0))
    scene = RenderScene.from_truth(truth)
    folder = tmp_path_factory.mktemp("images")
    intr = Intrinsics.from_fov(50.0, 40.0, 400, 300)
    sun = np.array([0.0, -0.6, 0.8]) / 1.0
    for k, c in enumerate(camera_centres()):
        aim = np.array([0.0, 12.0, -4.0]) - c
        pan = np.degrees(np.arctan2(aim[0], aim[1]))
        tilt = np.degrees(np.arcsin(aim[2] / np.linalg.norm(aim)))
        out = render(scene, Pose.from_aim(c, pan, tilt), intr, sun / np.linalg.norm(sun),
                     PhotometryParams.for_body("moon"), SensorParams(), seed=k)
        Image.fromarray(out.image).save(folder / f"v{k:02d}.png")
    return folder


def test_a_small_textured_scene_registers_fully_in_seconds(scene_images, tmp_path):
    """All nine images register in one model, the poses match the truth up to a similarity,
    and the dense step adds points."""
    t0 = time.perf_counter()
    # one thread: nothing in matching and mapping depends on how threads are scheduled (with
    # two, a fresh-clone CI run beside its other test worker once gave a stray second model)
    r = reconstruct(scene_images, tmp_path / "rec",
                    ReconstructParams(dense_scale=0.5, num_threads=1))
    elapsed = time.perf_counter() - t0
    assert r.models == [9] and r.n_registered == 9
    assert all(s.reason == "" for s in r.images)
    names = sorted(r.cameras)
    sfm = np.array([r.cameras[n][0] for n in names])
    true = camera_centres()[[int(n[1:3]) for n in names]]
    sim = similarity_from_cameras(sfm, true)
    moved = sfm @ sim[:3, :3].T + sim[:3, 3]
    assert np.sqrt(np.mean(np.sum((moved - true) ** 2, axis=1))) < 0.1  # metres
    assert r.dense_pairs >= 4 and r.points.shape[0] > 5 * r.sparse_points.shape[0]
    assert elapsed < 120, f"took {elapsed:.0f} s"  # seconds on an idle machine; a loose bound
    # the dense step's pairs run on threads; the fused cloud must not depend on how many
    import pycolmap

    from planner.model.dense import dense_cloud

    rec = pycolmap.Reconstruction(str(tmp_path / "rec" / "sparse" / "0"))
    one, two = (dense_cloud(rec, scene_images, ReconstructParams(dense_scale=0.5, num_threads=n),
                            lambda *a: None) for n in (1, 2))
    assert one[2] == two[2] and np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])
    assert one[0].shape == r.points.shape


def test_too_few_images_is_a_clear_error(tmp_path):
    """One image is refused with a message, not a traceback from COLMAP."""
    Image.fromarray(np.zeros((64, 64), np.uint8)).save(tmp_path / "only.png")
    with pytest.raises(ValueError, match="at least two"):
        reconstruct(tmp_path, tmp_path / "rec")


def test_unrelated_images_are_reported_not_registered(tmp_path):
    """Black and independent noise images give no model and a reason for each image."""
    rng = np.random.default_rng(0)
    Image.fromarray(np.zeros((200, 200), np.uint8)).save(tmp_path / "a_black.png")
    for k in range(2):
        Image.fromarray(rng.integers(0, 255, (200, 200), dtype=np.uint8)).save(tmp_path / f"n{k}.png")
    r = reconstruct(tmp_path, tmp_path / "rec", ReconstructParams(dense=False))
    assert r.models == [] and r.n_registered == 0
    reasons = {s.name: s.reason for s in r.images}
    assert "dark" in reasons["a_black.png"]
    assert all(reasons.values())


def test_sequential_matching_beyond_the_exhaustive_limit(scene_images, tmp_path):
    """Past ``exhaustive_max_images`` the images are matched in sequence and still register
    (the views are in route order along the rim)."""
    r = reconstruct(scene_images, tmp_path / "rec",
                    ReconstructParams(exhaustive_max_images=4, sequential_overlap=3, dense=False))
    assert r.matcher == "sequential"
    assert r.n_registered == 9


def test_fusion_keeps_points_two_pairs_agree_on_and_one_per_voxel():
    """A voxel seen by two pairs keeps its points, one seen by one pair loses them; the voxel
    key orders voxels as their (x, y, z) indices do."""
    from planner.model.dense import _supported, _voxel_key

    pts = np.array([[0.01, 0.01, 0.01], [0.02, 0.03, 0.04], [0.05, 0.05, 0.05],  # voxel 0,0,0
                    [1.01, 0.0, 0.0], [1.02, 0.0, 0.0],                          # 1,0,0: pair 2 only
                    [-0.5, 2.2, 0.1], [-0.6, 2.1, 0.2]])                          # -1,2,0
    tag = np.array([0, 1, 1, 2, 2, 0, 3])
    assert _supported(pts, tag, 1.0).tolist() == [True, True, True, False, False, True, True]
    rng = np.random.default_rng(1)
    many = rng.normal(0, 3, (5000, 3))
    key = _voxel_key(many, 0.5)
    rows = np.floor(many / 0.5).astype(np.int64)
    _, first_rows = np.unique(rows, axis=0, return_index=True)
    _, first_keys = np.unique(key, return_index=True)
    np.testing.assert_array_equal(first_rows, first_keys)


def test_disparities_at_depth_edges_and_range_ends_are_not_trusted():
    """A smooth ramp is kept; its step edge, the rim of a hole and values at either end of
    the search range are dropped."""
    from planner.model.dense import RANGE_EDGE_PX, trusted_disparity

    d_min, n_disp = 0, 96
    d = np.tile(np.linspace(30.0, 60.0, 80, dtype=np.float32), (60, 1))  # smooth ramp
    d[:, 60:] += 25.0                                                       # a depth step
    d[20:30, 20:30] = -1.0                                                  # unmatched hole
    d[45:50, 5:10] = n_disp - RANGE_EDGE_PX / 2                             # clamped near end
    d[45:50, 30:35] = RANGE_EDGE_PX / 2                                     # clamped far end
    ok = trusted_disparity(d, d_min, n_disp)
    assert ok[5:15, 5:55].all()                  # the ramp away from everything
    assert not ok[:, 59:61].any()                # the step
    assert not ok[20:30, 20:30].any() and not ok[19, 25] and not ok[30, 25]  # hole and rim
    assert not ok[46:49, 6:9].any() and not ok[46:49, 31:34].any()


def test_pose_estimates_judge_the_fast_mapping(scene_images, tmp_path):
    """Estimates near the true centres pass the fast mapping's model; estimates it cannot be
    fitted to (the views' places shuffled, 20 times apart) make it map again with the default
    options, and the report says so. The default mapping is never run twice."""
    true = {f"v{k:02d}.png": c for k, c in enumerate(camera_centres())}
    fast = ReconstructParams(dense=False, num_threads=1)
    good = reconstruct(scene_images, tmp_path / "good", fast, prior_centres_m=true)
    assert good.prior_rms_m < 0.2 and not good.remapped and good.models == [9]
    order = [4, 8, 0, 6, 2, 7, 1, 5, 3]
    wrong = {n: 20.0 * camera_centres()[order[k]] for k, n in enumerate(sorted(true))}
    bad = reconstruct(scene_images, tmp_path / "bad", fast, prior_centres_m=wrong)
    assert bad.remapped and bad.first_prior_rms_m > fast.max_prior_rms_m
    assert bad.prior_rms_m <= bad.first_prior_rms_m and bad.n_registered == 9
    plain = reconstruct(scene_images, tmp_path / "plain",
                        ReconstructParams(dense=False, num_threads=1, mapping="default"),
                        prior_centres_m=wrong)
    assert not plain.remapped and plain.prior_rms_m > fast.max_prior_rms_m
    none = reconstruct(scene_images, tmp_path / "none", fast)
    assert np.isnan(none.prior_rms_m) and not none.remapped
    with pytest.raises(ValueError, match="max_prior_rms_m"):
        ReconstructParams(max_prior_rms_m=0.0)
