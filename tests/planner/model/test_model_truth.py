"""Tests of planner.model.truth: conforming refinement and the seeded perturbation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose

from planner.model.truth import TruthParams, build_truth, refine
from planner.terrain import CylinderPrior, ParametricPrior, build_pit_model

PARAMS = TruthParams(seed=4, roughness_m=0.3, roughness_scale_m=3.0, layer_thickness_m=(1.0, 2.0),
                     ledge_m=0.4, talus_height_m=1.5, talus_slope_deg=34.0, boulders=6,
                     boulder_radius_m=(0.2, 0.6), mesh_step_m=1.0)


@pytest.fixture(scope="module")
def prior():
    return build_pit_model(CylinderPrior(radius_m=8.0, depth_m=5.0))


@pytest.fixture(scope="module")
def truth(prior):
    return build_truth(prior, PARAMS)


def test_refine_is_conforming_and_short():
    """A refined closed box stays watertight and every edge is at most the step."""
    box = trimesh.creation.box(extents=(10.0, 4.0, 3.0))
    fine = refine(box, 0.7)
    assert fine.is_watertight and fine.is_winding_consistent
    assert fine.edges_unique_length.max() <= 0.7 + 1e-9
    assert_allclose(fine.area, box.area)


def test_refine_only_inside_the_region():
    """Edges outside the region box are left long."""
    box = trimesh.creation.box(extents=(10.0, 4.0, 3.0))
    fine = refine(box, 0.5, np.array([[-5.1, -2.1, -1.6], [0.0, 2.1, 1.6]]))
    assert fine.is_watertight
    c = fine.triangles_center
    assert fine.edges_unique_length.max() > 0.5
    left = fine.edges_unique_length[np.all(fine.vertices[fine.edges_unique][:, :, 0] < -0.1, axis=1)]
    assert left.max() <= 0.5 + 1e-9
    assert c.shape[0] > box.faces.shape[0]


def test_same_seed_same_truth_other_seed_other_truth(prior, truth):
    """The truth is a pure function of its spec."""
    again = build_truth(prior, PARAMS)
    assert_allclose(again.mesh.vertices, truth.mesh.vertices)
    other = build_truth(prior, TruthParams(**{**PARAMS.__dict__, "seed": 5}))
    assert not np.allclose(other.mesh.vertices[:1000], truth.mesh.vertices[:1000])


def test_walls_are_rough_at_the_requested_scale(prior, truth):
    """Wall points move off the prior cylinder by about the roughness plus the ledges."""
    v = truth.mesh.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    wall = (v[:, 2] < -2.0) & (v[:, 2] > -3.0) & (r < 9.0) & (r > 6.0)
    dev = 8.0 - r[wall]  # positive = out of the rock into the pit
    assert 0.15 < np.std(dev) < 1.0
    assert np.abs(dev).max() < 3.0


def test_talus_raises_the_floor_at_the_wall_foot(truth):
    """Floor points next to the wall sit higher than at the centre, not above the apron."""
    v = truth.mesh.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    floor = v[:, 2] < -3.0
    foot = floor & (r > 6.5) & (r < 7.8)
    centre = floor & (r < 3.0) & (v[:, 2] < -4.5)
    assert v[foot, 2].mean() > v[centre, 2].mean() + 0.3
    assert v[floor, 2].max() <= -5.0 + PARAMS.talus_height_m + PARAMS.ledge_m + 1.5


def test_the_apron_never_raises_ground_high_above_the_floor():
    """A funnel under the rim lies, seen from above, within the apron's reach of the wall foot
    (the shaft is vertical); the apron stands on the floor, so the funnel keeps the prior's
    height and nothing of the truth rises above the rim plane (a berm there hid the whole pit
    from the rim sites of generated pits with funnels)."""
    prior = build_pit_model(ParametricPrior(semi_major_m=12.0, semi_minor_m=10.0, depth_m=20.0,
                                            funnel_width_m=4.0, funnel_depth_m=3.0))
    params = TruthParams(**{**PARAMS.__dict__, "talus_height_m": 4.0, "roughness_m": 0.0,
                            "ledge_m": 0.0})
    truth = build_truth(prior, params)
    v = truth.mesh.vertices
    assert v[:, 2].max() <= prior.rim_z_m + 1e-6
    # the funnel's ground (between the shaft lip and the surface) against the prior's cone
    r = np.hypot(v[:, 0] / 12.0, v[:, 1] / 10.0)
    funnel = (v[:, 2] > -3.0 + 0.2) & (v[:, 2] < -0.2) & (r > 1.0)
    assert funnel.any()
    assert v[funnel, 2].max() < -0.2 and v[funnel, 2].min() > -3.0
    # and the floor at the wall foot is still raised by the apron
    assert truth.floor_z_m == pytest.approx(-20.0)
    floor = (v[:, 2] > -20.0 - 1e-6) & (v[:, 2] < -20.0 + params.talus_height_m + 0.5) & (r < 1.0)
    assert v[floor, 2].max() > -20.0 + 1.0


def test_boulders_sit_on_the_floor_in_the_pit(truth):
    """Each boulder adds a closed blob of faces marked in the pit."""
    parts = truth.mesh.split(only_watertight=False)
    assert len(parts) >= PARAMS.boulders
    assert truth.in_pit.shape[0] == len(truth.mesh.faces)
    assert 0.1 < truth.in_pit.mean() < 1.0


def test_invalid_params_are_refused():
    """Out-of-range parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match="layer_thickness_m"):
        TruthParams(layer_thickness_m=(3.0, 1.0))
    with pytest.raises(ValueError, match="mesh_step_m"):
        TruthParams(mesh_step_m=0.0)
