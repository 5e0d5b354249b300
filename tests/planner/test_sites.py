"""Tests for planner.sites: candidate sites, the pit-avoiding traverse graph, Dijkstra."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from shapely.geometry import Point, Polygon

from planner.sites import (
    ExplicitSites,
    RingSites,
    SiteParams,
    TraverseParams,
    build_traverse,
    make_sites,
)
from planner.terrain import CylinderPrior, ParametricPrior, build_pit_model


@pytest.fixture(scope="module")
def pit():
    return build_pit_model(CylinderPrior(radius_m=10.0, depth_m=20.0, surround_radius_m=100.0))


def _ring(n, radius, centre=(0.0, 0.0)):
    t = 2 * np.pi * np.arange(n) / n
    return np.c_[centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)]


def test_dijkstra_equals_straight_lines_on_a_convex_ring(pit):
    """Full graph on a convex ring clear of the pit: every path is the straight line."""
    xy = _ring(12, 15.0, centre=(45.0, 0.0))
    sites = make_sites(pit, SiteParams((ExplicitSites(tuple(f"S{k}" for k in range(12)), xy),)))
    assert_allclose(sites.xyz_m[:, 2], 0.0)
    trav = build_traverse(sites, pit, TraverseParams(neighbour_radius_m=100.0), "S0")
    straight = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    assert_allclose(trav.distance_m, straight, atol=1e-9)
    assert len(trav.edges) == 66 and trav.unreachable == ()


def test_dijkstra_sums_chords_when_only_neighbours_connect(pit):
    """Ring with edges to adjacent sites only: distance = chord x steps along the shorter arc."""
    n, radius = 16, 30.0
    xy = _ring(n, radius)
    chord = 2 * radius * np.sin(np.pi / n)
    sites = make_sites(pit, SiteParams((ExplicitSites(tuple(f"S{k}" for k in range(n)), xy),)))
    trav = build_traverse(sites, pit, TraverseParams(neighbour_radius_m=chord * 1.01), "S0")
    k = np.arange(n)
    steps = np.minimum(np.abs(k[:, None] - k[None]), n - np.abs(k[:, None] - k[None]))
    assert_allclose(trav.distance_m, chord * steps, rtol=1e-9)


def test_edge_across_the_pit_is_left_out(pit):
    """E-W crosses the pit: no such edge, and the path round (via N) beats nothing shorter."""
    names = ("E", "N", "W", "S")
    xy = np.array([[15.0, 0.0], [0.0, 15.0], [-15.0, 0.0], [0.0, -15.0]])
    sites = make_sites(pit, SiteParams((ExplicitSites(names, xy),)))
    trav = build_traverse(sites, pit, TraverseParams(neighbour_radius_m=100.0), "E")
    pairs = {tuple(sorted((names[a], names[b]))) for a, b in trav.edges}
    assert ("E", "W") not in pairs and ("N", "S") not in pairs
    assert {tuple(sorted((names[a], names[b]))) for a, b in trav.rejected_edges} == {
        ("E", "W"), ("N", "S")}
    assert_allclose(trav.distance_m[0, 2], 2 * 15.0 * np.sqrt(2))
    assert trav.distance_m[0, 2] > 30.0


def test_explicit_edge_across_the_pit_raises(pit):
    """A named edge through the pit is a user error that names the edge."""
    sites = make_sites(pit, SiteParams((ExplicitSites(("E", "W"),
                                                      np.array([[15.0, 0], [-15.0, 0]])),)))
    with pytest.raises(ValueError, match="'E'-'W' crosses the pit"):
        build_traverse(sites, pit, TraverseParams(neighbour_radius_m=0, edges=(("E", "W"),)),
                       "E")


def test_explicit_edges_with_lengths(pit):
    """Explicit edges use the given drivable length; no neighbour edges when radius is 0."""
    names = ("A", "B", "C")
    xy = np.array([[20.0, 0.0], [20.0, 10.0], [20.0, 20.0]])
    sites = make_sites(pit, SiteParams((ExplicitSites(names, xy),)))
    params = TraverseParams(neighbour_radius_m=0.0, edges=(("A", "B"), ("B", "C")),
                            edge_lengths_m=(12.0, 13.0))
    trav = build_traverse(sites, pit, params, "A")
    assert_allclose(trav.distance_m[0], [0.0, 12.0, 25.0])


def test_unreachable_site_is_reported(pit):
    """A site beyond the neighbour radius of all others is unreachable, at infinite distance."""
    names = ("A", "B", "FAR")
    xy = np.array([[20.0, 0.0], [25.0, 0.0], [-25.0, 20.0]])
    sites = make_sites(pit, SiteParams((ExplicitSites(names, xy),)))
    trav = build_traverse(sites, pit, TraverseParams(neighbour_radius_m=10.0), "A")
    assert trav.unreachable == ("FAR",)
    assert np.isinf(trav.distance_m[0, 2]) and trav.distance_m[0, 1] == 5.0


def test_missing_start_site_lists_valid_names(pit):
    """A start site that does not exist: ValueError naming it and listing the valid ones."""
    sites = make_sites(pit, SiteParams((ExplicitSites(("A", "B"),
                                                      np.array([[20.0, 0], [25.0, 0]])),)))
    with pytest.raises(ValueError, match=r"'Z'.*valid sites: A, B"):
        build_traverse(sites, pit, TraverseParams(), "Z")


def test_min_standoff_drops_sites(pit):
    """Sites inside the rim or nearer than the minimum standoff are dropped and counted."""
    names = ("IN", "NEAR", "OK")
    xy = np.array([[5.0, 0.0], [11.0, 0.0], [13.0, 0.0]])
    sites = make_sites(pit, SiteParams((ExplicitSites(names, xy),), min_standoff_m=2.5))
    assert sites.names == ("OK",) and sites.dropped == ("IN", "NEAR") and sites.n_dropped == 2


def test_ring_sites_keep_their_standoff_and_spacing(pit):
    """Ring sites sit at the standoff outside the rim, about spacing apart, on the surface."""
    sites = make_sites(pit, SiteParams((RingSites(standoffs_m=(5.0, 10.0), spacing_m=8.0),)))
    r = np.hypot(*sites.xyz_m[:, :2].T)
    first = np.array([n.startswith("R1_") for n in sites.names])
    assert_allclose(r[first], 15.0, rtol=2e-3)
    assert_allclose(r[~first], 20.0, rtol=2e-3)
    assert first.sum() == round(2 * np.pi * 15 / 8)
    assert sites.names[0] == "R1_01" and sites.n_dropped == 0
    az = np.degrees(np.arctan2(sites.xyz_m[first, 0], sites.xyz_m[first, 1])) % 360
    assert np.all(np.diff(az) > 0)  # numbered clockwise from north
    assert_allclose(sites.xyz_m[:, 2], 0.0)


def test_ring_round_a_ramp_follows_the_cut_back_rim():
    """Ring sites stay outside an irregular rim (the ramp's notch) by the standoff."""
    model = build_pit_model(ParametricPrior(30.0, 30.0, 20.0, ramp_azimuth_deg=90.0,
                                            ramp_width_m=10.0))
    sites = make_sites(model, SiteParams((RingSites(standoffs_m=(4.0,), spacing_m=6.0),)))
    rim = Polygon(model.rim_xy_m)
    d = np.array([rim.exterior.distance(Point(p)) for p in sites.xyz_m[:, :2]])
    assert_allclose(d, 4.0, rtol=1e-2)
    assert sites.xyz_m[:, 0].max() > 30.0 + 4.0 + 5.0


def test_site_outside_the_surface_and_duplicate_names_raise(pit):
    """Sites beyond the mesh and repeated names are rejected with the name in the message."""
    with pytest.raises(ValueError, match="FAR at"):
        make_sites(pit, SiteParams((ExplicitSites(("FAR",), np.array([[500.0, 0.0]])),)))
    with pytest.raises(ValueError, match="repeated: A"):
        make_sites(pit, SiteParams((ExplicitSites(("A", "A"),
                                                  np.array([[20.0, 0], [25.0, 0]])),)))
