"""The rendered camera stands on the true ground (planner.model.stand): on a site the truth
raises (a talus apron, a boulder lying on the floor), the camera rises with it; where the truth
is the prior, or has nothing, the prior's height is kept."""

from __future__ import annotations

import numpy as np
import trimesh

from planner.model.stand import true_ground_z_m


def _scene() -> trimesh.Trimesh:
    floor = trimesh.creation.box(extents=(40.0, 40.0, 1.0))
    floor.apply_translation((0.0, 0.0, -10.5))  # top at z = -10
    apron = trimesh.creation.box(extents=(5.0, 40.0, 3.0))
    apron.apply_translation((15.0, 0.0, -9.0))  # top at z = -7.5 round x = 15
    boulder = trimesh.creation.icosphere(radius=1.0)
    boulder.apply_translation((-10.0, 0.0, -10.0 + 0.4))  # sunk in the floor, top at -8.6
    return trimesh.util.concatenate([floor, apron, boulder])


def test_the_camera_stands_on_the_true_ground():
    mesh = _scene()
    xy = np.array([[0.0, 0.0], [15.0, 0.0], [-10.0, 0.0], [30.0, 30.0]])
    prior = np.array([-10.0, -10.0, -10.0, -10.0])
    z = true_ground_z_m(mesh, xy, prior)
    np.testing.assert_allclose(z[:3], [-10.0, -7.5, -8.6], atol=1e-6)
    assert z[3] == -10.0  # nothing there: the prior's height is kept
