"""Tests of planner.lighting on a cylindrical pit, where shadows can be worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose

from planner.lighting import (
    Lighting,
    LightingParams,
    compute_lighting,
    embree_intersector,
    incidence_of_pairs,
    occluded,
)
from planner.patches import FLOOR, WALL, PatchParams, make_patches
from planner.terrain import CylinderPrior, build_pit_model

RADIUS_M, DEPTH_M = 20.0, 60.0


@pytest.fixture(scope="module")
def pit():
    """A 40 m wide, 60 m deep vertical cylinder with 2 m patches."""
    model = build_pit_model(CylinderPrior(radius_m=RADIUS_M, depth_m=DEPTH_M))
    return model, make_patches(model, PatchParams(size_m=2.0))


def sun_from_south(elevation_deg: float) -> np.ndarray:
    e = np.radians(elevation_deg)
    return np.array([[0.0, -np.cos(e), np.sin(e)]])


def test_backend_is_embree(pit):
    """The ray stages run on Embree, not trimesh's pure-Python fallback."""
    model, _ = pit
    assert type(embree_intersector(model.mesh)).__module__ == "trimesh.ray.ray_pyembree"


def test_occluded_respects_far_limit():
    """A ray toward a box is blocked only if the box lies within the far limit."""
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    origins = np.tile([0.0, 0.0, -5.0], (3, 1))
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    assert occluded(box, origins, up, np.array([3.9, 4.1, np.inf])).tolist() == [False, True, True]
    assert not occluded(box, [[5.0, 5.0, 5.0]], [[0.0, 0.0, 1.0]])[0]


@pytest.mark.parametrize("elevation_deg", [20.0, 30.0, 45.0, 50.0])
def test_shadow_line_depth_is_tan_elevation_times_span(pit, elevation_deg):
    """Golden: on the far (north) wall the shadow line lies tan(elevation) x span below the rim,
    where the span is the chord the sun ray crosses (the diameter straight across)."""
    model, patches = pit
    light = compute_lighting(model.mesh, patches, sun_from_south(elevation_deg))
    wall = patches.label == WALL
    phi = np.radians(patches.azimuth_deg)
    north = wall & (np.cos(phi) > 0.2)
    span_m = 2 * RADIUS_M * np.cos(phi)  # horizontal chord toward the south rim
    line_m = np.tan(np.radians(elevation_deg)) * span_m
    clear = north & (np.abs(patches.depth_m - line_m) > 0.4)  # mesh facets, ray offset
    assert clear.sum() > 100
    assert_allclose(light.lit[0, clear], patches.depth_m[clear] < line_m[clear])
    # straight across, the line sits between the deepest lit and the shallowest dark patch
    across = north & (np.abs(patches.azimuth_deg - 0.0) < 4.0) | (
        north & (np.abs(patches.azimuth_deg - 360.0) < 4.0))
    lit_d = patches.depth_m[across & light.lit[0]]
    dark_d = patches.depth_m[across & ~light.lit[0]]
    expect = np.tan(np.radians(elevation_deg)) * 2 * RADIUS_M
    assert lit_d.max() < expect < dark_d.min()
    assert dark_d.min() - lit_d.max() <= 2.0 + 1e-6  # one row of 2 m patches


def test_walls_facing_away_and_shadowed_floor_are_dark(pit):
    """South-wall patches (sun behind them) and the floor of a deep pit get no light."""
    model, patches = pit
    light = compute_lighting(model.mesh, patches, sun_from_south(30.0))
    south = (patches.label == WALL) & (np.cos(np.radians(patches.azimuth_deg)) < 0)
    assert south.sum() > 100
    assert not light.lit[0, south].any()
    assert not light.lit[0, patches.label == FLOOR].any()
    assert np.all(np.isnan(light.incidence_deg[0, ~light.lit[0]]))


def test_incidence_of_sun_along_the_normal_is_zero(pit):
    """With the sun overhead (along the floor normal) the floor is lit at incidence 0 and the
    vertical walls, edge-on to the sun, are dark."""
    model, patches = pit
    light = compute_lighting(model.mesh, patches, np.array([[0.0, 0.0, 1.0]]))
    floor = patches.label == FLOOR
    assert floor.sum() > 20 and light.lit[0, floor].all()
    assert_allclose(light.incidence_deg[0, floor], 0.0, atol=0.5)
    assert not light.lit[0, patches.label == WALL].any()


def test_incidence_matches_hand_computed_angle(pit):
    """A lit north-wall patch at azimuth phi, sun at elevation e from the south: the incidence
    is arccos(cos(phi) cos(e)) (ideal cylinder normal; the mesh is a fine polygon)."""
    model, patches = pit
    e = 25.0
    light = compute_lighting(model.mesh, patches, sun_from_south(e))
    lit = light.lit[0]
    phi = np.radians(patches.azimuth_deg[lit])
    expect = np.degrees(np.arccos(np.cos(phi) * np.cos(np.radians(e))))
    assert lit.sum() > 50
    assert_allclose(light.incidence_deg[0, lit], expect, atol=1.0)


def test_sun_below_horizon_lights_nothing_and_casts_no_rays(pit):
    """Night: nothing is lit, and no ray is spent finding that out."""
    model, patches = pit
    light = compute_lighting(model.mesh, patches, np.array([[0.0, -1.0, -0.1], [1.0, 0.0, 0.0]]))
    assert isinstance(light, Lighting)
    assert light.lit.shape == (2, len(patches)) and not light.lit.any()
    assert light.n_rays == 0


def test_several_divisions_in_one_call(pit):
    """Each row of a multi-division call equals the single-division result."""
    model, patches = pit
    suns = np.vstack([sun_from_south(20.0), [[0.0, 0.0, 1.0]], sun_from_south(50.0)])
    many = compute_lighting(model.mesh, patches, suns)
    for k in range(3):
        one = compute_lighting(model.mesh, patches, suns[k:k + 1])
        assert np.array_equal(many.lit[k], one.lit[0])
    assert many.n_rays == int(((suns[:, 2:3] > 0) & (suns @ patches.normal.T > 1e-9)).sum())


def test_corner_samples_give_partial_light_on_the_shadow_line(pit):
    """With corners sampled, patches the shadow line crosses are partly lit; patches well above
    it are fully lit; ``lit`` still follows the centre."""
    model, patches = pit
    e = 30.0
    plain = compute_lighting(model.mesh, patches, sun_from_south(e))
    light = compute_lighting(model.mesh, patches, sun_from_south(e),
                             LightingParams(corner_samples=True))
    assert light.n_rays == 5 * plain.n_rays
    assert np.array_equal(light.lit, plain.lit)
    # each corner against the shadow line at its own azimuth
    c = patches.corners_m
    with np.errstate(invalid="ignore", divide="ignore"):  # floor corners on the axis
        cos_phi = c[..., 1] / np.hypot(c[..., 0], c[..., 1])
    line_m = np.tan(np.radians(e)) * 2 * RADIUS_M * cos_phi  # (P, 4)
    margin = line_m - (-c[..., 2])  # > 0: corner above the line
    north = (patches.label == WALL) & (cos_phi.min(axis=1) > 0.5)
    crossed = north & (margin.max(axis=1) > 0.3) & (margin.min(axis=1) < -0.3)
    above = north & (margin.min(axis=1) > 0.3)
    assert crossed.sum() > 5 and above.sum() > 50
    f = light.lit_fraction[0]
    assert np.all((f[crossed] > 0) & (f[crossed] < 1))
    assert_allclose(f[above], 1.0)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_params_reject_bad_offset(bad):
    """A non-positive offset is refused, naming the field."""
    with pytest.raises(ValueError, match="offset_m"):
        LightingParams(offset_m=bad)


def test_rejects_zero_sun_vector(pit):
    """A zero sun direction is a clear error, not NaNs."""
    model, patches = pit
    with pytest.raises(ValueError, match="sun_in_site"):
        compute_lighting(model.mesh, patches, np.zeros((1, 3)))


def _tilted_patch():
    """A 45-degree slope facing south (normal (0, -1, 1)/sqrt 2) with one 2 m patch on it."""
    slab = trimesh.creation.box(extents=(40.0, 40.0, 2.0))
    slab.apply_translation([0.0, 0.0, -1.0])  # top face z = 0, normal +z
    slab.apply_transform(trimesh.transformations.rotation_matrix(np.radians(45), [1, 0, 0]))
    n = np.array([0.0, -1.0, 1.0]) / np.sqrt(2.0)
    along = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)  # up the slope
    east = np.array([1.0, 0.0, 0.0])
    corners = np.array([[-east - along, east - along, east + along, -east + along]])
    from planner.patches import Patches

    patch = Patches(centre_m=np.zeros((1, 3)), normal=n[None], corners_m=corners,
                    area_m2=np.array([4.0]), label=np.array([2]), azimuth_deg=np.array([180.0]),
                    depth_m=np.array([0.0]))
    return slab, patch, n


def test_sun_along_a_sloped_normal_gives_zero_incidence():
    """Sun along the normal of a 45-degree slope: lit at incidence 0; 30 degrees off the normal
    within the same vertical plane: incidence 30."""
    slab, patch, n = _tilted_patch()
    assert_allclose(slab.face_normals[np.argmax(slab.face_normals @ n)], n, atol=1e-12)
    off = np.array([0.0, -np.cos(np.radians(75)), np.sin(np.radians(75))])  # elevation 75
    light = compute_lighting(slab, patch, np.vstack([n, off]))
    assert light.lit[:, 0].tolist() == [True, True]
    assert_allclose(light.incidence_deg[:, 0], [0.0, 30.0], atol=1e-9)


def test_an_occluder_between_patch_and_sun_casts_a_shadow():
    """A block hung in the sun's path over the patch shadows it; moved aside it does not."""
    slab, patch, n = _tilted_patch()
    block = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    shade = trimesh.util.concatenate([slab, block.copy().apply_translation(10.0 * n)])
    aside = trimesh.util.concatenate([slab, block.copy().apply_translation(10.0 * n
                                                                           + [5.0, 0, 0])])
    assert not compute_lighting(shade, patch, n[None]).lit[0, 0]
    assert compute_lighting(aside, patch, n[None]).lit[0, 0]


def test_pairs_equal_the_grid(pit):
    """incidence_of_pairs on every (division, patch) pair gives compute_lighting's grid."""
    model, patches = pit
    sun = np.array([sun_from_south(e)[0] for e in (-5.0, 20.0, 45.0, 80.0)])
    sun[1] = [0.6, -0.5, 0.62]  # a sun off the meridian too
    grid = compute_lighting(model.mesh, patches, sun)
    k, p = np.meshgrid(np.arange(sun.shape[0]), np.arange(len(patches)), indexing="ij")
    pairs = incidence_of_pairs(model.mesh, patches.centre_m[p.ravel()],
                               patches.normal[p.ravel()], sun[k.ravel()])
    assert_allclose(pairs.reshape(grid.incidence_deg.shape), grid.incidence_deg, equal_nan=True)
    assert np.isfinite(pairs).sum() == grid.lit.sum() > 0


def test_pairs_refuse_mismatched_shapes(pit):
    """Pairs need one sun per patch centre."""
    model, patches = pit
    with pytest.raises(ValueError, match="centre_m, normal and sun_in_site"):
        incidence_of_pairs(model.mesh, patches.centre_m[:3], patches.normal[:3],
                           sun_from_south(30.0))
