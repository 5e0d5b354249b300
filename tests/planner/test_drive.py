"""Interior sites and legs on the prior surface (planner.drive, planner.sites): a ramp pit
reaches the floor, a sheer one does not; a slope above the limit is never on a route (the
directed traverse, every solver's plan and the independent route check)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import sites as ps
from planner.drive import DriveLimits, check_route, interior_candidates, surface_legs
from planner.terrain import ParametricPrior, build_pit_model

#: The small pit of the scenario pair: a 30 deg ramp from the west rim to the floor 10 m down.
_PIT = dict(semi_major_m=20.0, semi_minor_m=18.0, depth_m=10.0, floor=True)


@pytest.fixture(scope="module")
def ramp_model():
    return build_pit_model(ParametricPrior(**_PIT, ramp_azimuth_deg=270.0, ramp_width_m=10.0))


@pytest.fixture(scope="module")
def sheer_model():
    return build_pit_model(ParametricPrior(**_PIT))


_GRAPHS: dict = {}


def _graph(model, limits, spacing_m=4.0, radius_m=16.0):
    """Rim ring + interior sites and their traverse (built once per model and limits)."""
    key = (id(model), limits, spacing_m, radius_m)
    if key not in _GRAPHS:
        _GRAPHS[key] = _build_graph(model, limits, spacing_m, radius_m)
    return _GRAPHS[key]


def _build_graph(model, limits, spacing_m, radius_m):
    src = (ps.RingSites(standoffs_m=(3.0,), spacing_m=15.0),
           ps.InteriorSites(spacing_m=spacing_m, limits=limits))
    sites = ps.make_sites(model, ps.SiteParams(sources=src, min_standoff_m=2.0))
    tr = ps.build_traverse(sites, model, ps.TraverseParams(neighbour_radius_m=radius_m),
                           "R1_01", limits)
    return sites, tr


def _on_floor(sites):
    return sites.interior_mask & (sites.xyz_m[:, 2] < -9.9)


def test_ramp_reaches_the_floor_and_a_sheer_pit_does_not(ramp_model, sheer_model):
    both_ways = DriveLimits(max_slope_up_deg=32.0, max_slope_down_deg=35.0, edge_clearance_m=2.0)
    for model, reaches in ((ramp_model, True), (sheer_model, False)):
        sites, tr = _graph(model, both_ways)
        floor = _on_floor(sites)
        assert floor.sum() > 5, "the floor has interior sites either way"
        reached = np.isfinite(tr.distance_m[tr.start, floor])
        assert reached.any() == reaches
        if not reaches:
            assert not np.isfinite(tr.distance_m[tr.start, sites.interior_mask]).any()
    sites, tr = _graph(ramp_model, both_ways)
    floor = np.flatnonzero(_on_floor(sites))
    # up to the limits both ways: the rover can come back up the ramp
    assert np.isfinite(tr.distance_m[floor, tr.start]).all()


#: A rover that can descend the 30 deg ramp but climb only 12 deg: a climb across the ramp's
#: fall line is gentler than the ramp (25 deg is climbed on a diagonal of this 10 m wide
#: ramp), 12 deg needs a diagonal the ramp is too narrow for.
DOWN_ONLY = DriveLimits(max_slope_up_deg=12.0, max_slope_down_deg=35.0, edge_clearance_m=2.0)


def test_a_ramp_steeper_than_the_climb_limit_is_one_way(ramp_model):
    down_only = DOWN_ONLY
    sites, tr = _graph(ramp_model, down_only)
    floor = np.flatnonzero(_on_floor(sites))
    assert np.isfinite(tr.distance_m[tr.start, floor]).all()
    assert not np.isfinite(tr.distance_m[floor, tr.start]).any()  # never back up a 30 deg ramp
    # no arc climbs more than the limit or descends more than its own
    a, b = tr.arcs[:, 0], tr.arcs[:, 1]
    inner = sites.interior_mask[a] | sites.interior_mask[b]
    legs = surface_legs(ramp_model, sites.xyz_m[a[inner]], sites.xyz_m[b[inner]],
                        DriveLimits(max_slope_up_deg=89.0, max_slope_down_deg=89.0,
                                    edge_clearance_m=2.0))
    assert legs.ok_ab.all()  # the same legs without slope limits: only the slope decided
    steepest = _steepest(ramp_model, sites.xyz_m[a[inner]], sites.xyz_m[b[inner]])
    assert (steepest[:, 0] <= 12.0 + 1e-6).all() and (steepest[:, 1] <= 35.0 + 1e-6).all()
    assert steepest[:, 1].max() > 25.0, "some arc descends the ramp faster than it may climb"


def _steepest(model, a, b, step_m=0.5):
    """(N, 2) steepest climb and descent (deg) along each a -> b, sampled here."""
    out = []
    for p, q in zip(a, b, strict=True):
        n = max(1, math.ceil(np.hypot(*(q[:2] - p[:2])) / step_m))
        xy = p[:2] + np.linspace(0, 1, n + 1)[:, None] * (q[:2] - p[:2])
        z = ps.ground_z_m(model, xy)
        z[0], z[-1] = p[2], q[2]
        ang = np.degrees(np.arctan2(np.diff(z), np.hypot(*(q[:2] - p[:2])) / n))
        out.append((max(ang.max(), 0.0), max(-ang.min(), 0.0)))
    return np.array(out)


def test_a_leg_across_the_pit_falls_off_the_edge(ramp_model):
    limits = DriveLimits(max_slope_up_deg=32.0, max_slope_down_deg=35.0)
    a = np.array([[0.0, 22.0, 0.0]])
    b = np.array([[0.0, -22.0, 0.0]])
    legs = surface_legs(ramp_model, a, b, limits)
    assert not legs.ok_ab[0] and not legs.ok_ba[0]
    # straight down the ramp's axis from its top to the floor: drivable both ways, and longer
    # than the straight line by the slope
    top = np.array([[-20.0 - 0.75 * 10.0 / math.tan(math.radians(30.0)) + 0.5, 0.0]])
    foot = np.array([[-12.0, 0.0]])
    za, zb = ps.ground_z_m(ramp_model, top), ps.ground_z_m(ramp_model, foot)
    legs = surface_legs(ramp_model, np.c_[top, za], np.c_[foot, zb], limits)
    assert legs.ok_ab[0] and legs.ok_ba[0]
    assert legs.length_m[0] > np.hypot(*(foot - top)[0]) * 1.05


def test_interior_sites_keep_off_drops_steep_ground_and_overhangs():
    limits = DriveLimits(max_slope_up_deg=32.0, max_slope_down_deg=35.0, edge_clearance_m=2.0)
    over = build_pit_model(ParametricPrior(**_PIT, overhang_m=4.0, overhang_thickness_m=2.0))
    cand = interior_candidates(over, 3.0, limits)
    assert cand.kept.any()
    # the grid is inside the lip, and nothing above a kept site: the upward ray is clear
    import shapely
    assert shapely.contains_xy(over.rim_polygon, *cand.xy_m.T).all()
    kept = cand.xy_m[cand.kept]
    up = over.mesh.ray.intersects_any(np.c_[kept, cand.z_m[cand.kept] + 0.05],
                                      np.tile([0.0, 0.0, 1.0], (len(kept), 1)))
    assert not up.any()
    # on a lid 1 m above the floor (a bridge of rock over open space) none stand
    import trimesh
    lid = trimesh.creation.box(extents=(60.0, 60.0, 0.2))
    lid.apply_translation((0.0, 0.0, -10.0 + 1.0))
    lidded = type(over)(mesh=trimesh.util.concatenate([over.mesh, lid]), rim_xy_m=over.rim_xy_m,
                        rim_z_m=0.0, depth_m=10.0)
    cand = interior_candidates(lidded, 3.0, limits)
    assert not cand.kept.any() and "overhang" in cand.reason
    bottomless = build_pit_model(ParametricPrior(**{**_PIT, "floor": False}))
    cand = interior_candidates(bottomless, 3.0, limits)
    assert not cand.kept.any() and set(cand.reason) == {"no ground"}


def test_the_route_check_catches_a_leg_the_surface_does_not_allow(ramp_model):
    down_only = DOWN_ONLY
    sites, tr = _graph(ramp_model, down_only)
    floor = int(np.flatnonzero(_on_floor(sites))[0])
    inner = sites.interior_mask
    down = check_route(ramp_model, sites.xyz_m, tr.edges, inner, [tr.start, floor],
                       [tr.distance_m[tr.start, floor]], down_only)
    assert down.ok, down.problems
    assert down.steepest_down_deg > 25.0 and down.steepest_up_deg <= 12.0
    # a plan that claims to drive back up (as if the graph were undirected) fails the check
    back = check_route(ramp_model, sites.xyz_m, tr.edges, inner, [tr.start, floor, tr.start],
                       [tr.distance_m[tr.start, floor]] * 2, down_only)
    assert not back.ok and "no drivable path" in back.problems[0]
    # so does one that charges less than the surface's length
    short = check_route(ramp_model, sites.xyz_m, tr.edges, inner, [tr.start, floor],
                        [0.5 * tr.distance_m[tr.start, floor]], down_only)
    assert not short.ok and "charged" in short.problems[0]
    # and one over the drive budget
    over = check_route(ramp_model, sites.xyz_m, tr.edges, inner, [tr.start, floor],
                       [tr.distance_m[tr.start, floor]], down_only, max_total_m=10.0)
    assert not over.ok and "budget" in over.problems[-1]


def test_rim_only_traverse_is_unchanged_by_drive_limits(sheer_model):
    src = (ps.RingSites(standoffs_m=(3.0, 8.0), spacing_m=10.0),)
    sites = ps.make_sites(sheer_model, ps.SiteParams(sources=src))
    params = ps.TraverseParams(neighbour_radius_m=12.0)
    plain = ps.build_traverse(sites, sheer_model, params, "R1_01")
    limited = ps.build_traverse(sites, sheer_model, params, "R1_01",
                                DriveLimits(max_slope_up_deg=5.0, max_slope_down_deg=5.0))
    np.testing.assert_array_equal(plain.distance_m, limited.distance_m)
    np.testing.assert_allclose(plain.distance_m, plain.distance_m.T, rtol=1e-12)
    assert len(plain.arcs) == 2 * len(plain.edges)
