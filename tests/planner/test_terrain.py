"""Tests for planner.terrain: prior models to watertight site-frame meshes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from planner.terrain import (
    CylinderPrior,
    OutlinePrior,
    ParametricPrior,
    build_pit_model,
)


def _down_hit_z(mesh, xy):
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    origins = np.c_[xy, np.full(len(xy), 1000.0)]
    locs, idx, _ = mesh.ray.intersects_location(origins, np.tile([0, 0, -1.0], (len(xy), 1)),
                                                multiple_hits=False)
    z = np.full(len(xy), np.nan)
    z[idx] = locs[:, 2]
    return z


def _horizontal_hit_r(mesh, az_deg, z):
    az = np.radians(az_deg)
    origins = np.array([[0.0, 0.0, z]])
    d = np.array([[np.sin(az), np.cos(az), 0.0]])
    locs, _, _ = mesh.ray.intersects_location(origins, d, multiple_hits=False)
    return float(np.hypot(*locs[0, :2])) if len(locs) else np.nan


@pytest.fixture(scope="module")
def cylinder():
    return build_pit_model(CylinderPrior(radius_m=10.0, depth_m=20.0, mesh_step_m=1.0))


def test_cylinder_mesh_is_a_closed_outward_solid(cylinder):
    """The rock is watertight, consistently wound, with normals out into the air."""
    mesh = cylinder.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert_allclose(mesh.bounds[:, :2], [[-30.0, -30.0], [30.0, 30.0]], atol=1e-9)
    assert_allclose(mesh.bounds[1, 2], 0.0, atol=1e-9)
    assert mesh.bounds[0, 2] < -20.0
    assert cylinder.surround_radius_m == 30.0
    assert_allclose(np.hypot(*cylinder.rim_xy_m.T), 10.0)


def test_cylinder_wall_and_floor_areas(cylinder):
    """Wall area = n-gon perimeter x depth; floor area = n-gon area; wall normals face the axis."""
    mesh = cylinder.mesh
    n = len(cylinder.rim_xy_m)
    centres = mesh.triangles_center
    r = np.hypot(centres[:, 0], centres[:, 1])
    wall = (np.abs(mesh.face_normals[:, 2]) < 1e-6) & (r < 11.0)
    assert_allclose(mesh.area_faces[wall].sum(), 2 * n * 10.0 * np.sin(np.pi / n) * 20.0,
                    rtol=1e-9)
    radial = np.einsum("ij,ij->i", mesh.face_normals[wall, :2], centres[wall, :2]) / r[wall]
    assert_allclose(radial, -1.0, atol=1e-3)
    floor = (mesh.face_normals[:, 2] > 0.99) & np.isclose(centres[:, 2], -20.0)
    assert_allclose(mesh.area_faces[floor].sum(), 0.5 * n * 100.0 * np.sin(2 * np.pi / n),
                    rtol=1e-9)
    assert_allclose(_down_hit_z(mesh, [[0, 0], [9, 0], [15, 0]]), [-20.0, -20.0, 0.0])


def test_bottomless_cylinder_lets_rays_fall_through():
    """Without a floor the shaft is a hole through the (still watertight) solid."""
    mesh = build_pit_model(CylinderPrior(5.0, 10.0, floor=False)).mesh
    assert mesh.is_watertight and mesh.volume > 0
    assert np.isnan(_down_hit_z(mesh, [[0.0, 0.0]])[0])


def test_overhang_only_on_given_sectors():
    """A ray under the lip reaches the back wall; the lip juts in on overhung sectors only."""
    prior = ParametricPrior(semi_major_m=50.0, semi_minor_m=50.0, depth_m=100.0,
                            overhang_m=12.0, overhang_thickness_m=5.0,
                            overhang_azimuths_deg=(90.0, 270.0, 0.0), mesh_step_m=2.0)
    model = build_pit_model(prior)
    assert model.mesh.is_watertight and model.mesh.volume > 0
    assert_allclose(_horizontal_hit_r(model.mesh, 90.0, -2.0), 38.0, rtol=2e-3)  # lip
    assert_allclose(_horizontal_hit_r(model.mesh, 90.0, -10.0), 50.0, rtol=2e-3)  # under it
    assert_allclose(_horizontal_hit_r(model.mesh, 180.0, -2.0), 50.0, rtol=2e-3)  # S: none
    assert_allclose(np.hypot(*model.rim_xy_m.T).min(), 38.0, rtol=1e-6)


def test_funnel_and_ellipse_axes():
    """The rim is the funnel top: semi-axes + funnel width along the rotated axes."""
    prior = ParametricPrior(semi_major_m=40.0, semi_minor_m=20.0, depth_m=50.0,
                            azimuth_deg=90.0, funnel_width_m=10.0, funnel_depth_m=10.0)
    model = build_pit_model(prior)
    assert model.mesh.is_watertight
    x, y = model.rim_xy_m.T
    assert_allclose([x.max(), y.max()], [50.0, 30.0], rtol=1e-3)
    # Half way down the funnel: radius half way between 50 and 40 (east, the major axis).
    assert_allclose(_down_hit_z(model.mesh, [[45.0, 0.0]])[0], -5.0, atol=0.05)
    assert_allclose(_horizontal_hit_r(model.mesh, 90.0, -30.0), 40.0, rtol=2e-3)


def test_ramp_is_a_slope_from_rim_to_floor():
    """On the ramp azimuth the ground descends at ramp_slope_deg from the cut-back rim."""
    prior = ParametricPrior(semi_major_m=50.0, semi_minor_m=50.0, depth_m=40.0,
                            ramp_azimuth_deg=270.0, ramp_width_m=20.0, ramp_slope_deg=30.0,
                            ramp_inward_fraction=0.25)
    model = build_pit_model(prior)
    assert model.mesh.is_watertight and model.mesh.volume > 0
    run = 40.0 / np.tan(np.radians(30.0))
    top = 50.0 + 0.75 * run
    assert_allclose(-model.rim_xy_m[:, 0].min(), top, rtol=1e-3)
    x = np.array([top - 10.0, top - 30.0, 50.0 - 0.25 * run + 1.0])
    z = _down_hit_z(model.mesh, np.c_[-x, np.zeros(3)])
    assert_allclose(z, -(top - x) * np.tan(np.radians(30.0)), atol=0.05)


def test_outline_extrusion():
    """A rectangle outline extruded down: walls = perimeter x depth, rim kept, floor at depth."""
    xy = np.array([[-10.0, -5.0], [10.0, -5.0], [10.0, 5.0], [-10.0, 5.0]])[::-1]  # clockwise
    model = build_pit_model(OutlinePrior(outline_xy_m=xy, depth_m=8.0, mesh_step_m=1.0))
    mesh = model.mesh
    assert mesh.is_watertight and mesh.volume > 0
    r = np.hypot(*mesh.triangles_center[:, :2].T)
    wall = (np.abs(mesh.face_normals[:, 2]) < 1e-6) & (r < 12.0)
    assert_allclose(mesh.area_faces[wall].sum(), 60.0 * 8.0, rtol=1e-9)
    assert_allclose(_down_hit_z(mesh, [[9.5, 4.5], [10.5, 0.0]]), [-8.0, 0.0])
    from shapely.geometry import Polygon

    assert Polygon(model.rim_xy_m).exterior.is_ccw
    assert_allclose(Polygon(model.rim_xy_m).area, 200.0)
    assert model.surround_radius_m == pytest.approx(3 * np.hypot(10, 5))


def test_self_intersecting_outline_is_rejected_naming_its_source():
    """A bow-tie outline is not a simple polygon: the error names the file."""
    bowtie = np.array([[-10.0, -10.0], [10.0, 10.0], [10.0, -10.0], [-10.0, 10.0]])
    with pytest.raises(ValueError, match=r"pit\.kml.*not a simple polygon"):
        build_pit_model(OutlinePrior(outline_xy_m=bowtie, depth_m=5.0, source="pit.kml"))


@pytest.mark.parametrize("xy, message", [
    (np.array([[0.0, 0.0], [1.0, 0.0]]), "at least 3"),
    (np.array([[5.0, 5.0], [9.0, 5.0], [9.0, 9.0]]), "does not contain the pit centre"),
    (np.zeros((3, 3)), r"\(M, 2\)"),
])
def test_bad_outlines_are_rejected(xy, message):
    """Too few points, an outline off the pit centre, or a wrong shape: a clear ValueError."""
    with pytest.raises(ValueError, match=message):
        build_pit_model(OutlinePrior(outline_xy_m=xy, depth_m=5.0))


@pytest.mark.parametrize("make, message", [
    (lambda: CylinderPrior(radius_m=-1.0, depth_m=5.0), "radius_m must be"),
    (lambda: CylinderPrior(radius_m=5.0, depth_m=5.0, surround_radius_m=5.0), "surround_radius"),
    (lambda: ParametricPrior(10.0, 20.0, 5.0), "semi_minor_m"),
    (lambda: ParametricPrior(10.0, 10.0, 5.0, overhang_m=2.0), "overhang_thickness_m"),
    (lambda: ParametricPrior(10.0, 10.0, 5.0, funnel_width_m=2.0), "funnel_depth_m"),
    (lambda: ParametricPrior(10.0, 10.0, 50.0, ramp_azimuth_deg=0.0, ramp_width_m=5.0,
                             ramp_inward_fraction=1.0), "reaches"),
])
def test_bad_prior_parameters_raise(make, message):
    """Parameter dataclasses check themselves and say which field is wrong."""
    with pytest.raises(ValueError, match=message):
        make()


@settings(max_examples=12, deadline=None)
@given(a=st.floats(8.0, 60.0), ratio=st.floats(0.5, 1.0), depth=st.floats(5.0, 80.0),
       az=st.floats(0.0, 360.0), funnel=st.booleans(), over=st.booleans(),
       ramp=st.booleans(), floor=st.booleans())
def test_any_parametric_pit_is_a_closed_outward_solid(a, ratio, depth, az, funnel, over, ramp,
                                                      floor):
    """Whatever the shape parameters, the rock is watertight with normals out of it."""
    b = a * ratio
    kw = {}
    if funnel:
        kw.update(funnel_width_m=0.3 * b, funnel_depth_m=0.2 * depth)
    if over:
        kw.update(overhang_m=0.2 * b, overhang_thickness_m=0.1 * depth,
                  overhang_azimuths_deg=(az,))
    if ramp:
        kw.update(ramp_azimuth_deg=(az + 180.0) % 360.0, ramp_width_m=0.4 * b,
                  ramp_slope_deg=45.0, ramp_inward_fraction=0.0)
    prior = ParametricPrior(semi_major_m=a, semi_minor_m=b, depth_m=depth, azimuth_deg=az,
                            floor=floor, mesh_step_m=a / 8.0, **kw)
    mesh = build_pit_model(prior).mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
