"""Tests for planner.kml and scenarios/kings_bowl.kml: outlines and placemarks to site metres."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from shapely.geometry import Point, Polygon

from planner.kml import (
    BODY_RADIUS_M,
    body_radius_m,
    latlon_to_local_m,
    local_m_to_latlon,
    read_kml,
    read_outline_m,
    read_points_m,
)
from planner.sites import KmlSites, SiteParams, make_sites
from planner.terrain import OutlinePrior, build_pit_model

KINGS_BOWL = Path(__file__).resolve().parents[2] / "scenarios" / "kings_bowl.kml"
KB_LAT, KB_LON = 43.0, -113.2


def _kml(tmp_path: Path, body: str, name: str = "t.kml") -> Path:
    path = tmp_path / name
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                    '<kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
                    f"{body}</Document></kml>\n")
    return path


def _polygon(coords: str, name: str = "rim") -> str:
    return (f"<Placemark><name>{name}</name><Polygon><outerBoundaryIs><LinearRing><coordinates>"
            f"{coords}</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>")


def _point(name: str, lon: float, lat: float) -> str:
    return (f"<Placemark><name>{name}</name><Point><coordinates>{lon},{lat},0</coordinates>"
            "</Point></Placemark>")


def test_one_degree_of_latitude_on_each_body():
    """1 degree north lands at R sin(1 deg) on the tangent plane; east scales with cos(lat)."""
    for body, radius in BODY_RADIUS_M.items():
        xy = latlon_to_local_m(np.array([1.0]), np.array([0.0]), 0.0, 0.0, body_radius_m(body))
        assert_allclose(xy, [[0.0, radius * np.sin(np.radians(1.0))]], rtol=1e-12)
    small = latlon_to_local_m(np.array([60.0]), np.array([1e-4]), 60.0, 0.0, 1_737_400.0)
    assert_allclose(small[0, 0], 1_737_400.0 * np.radians(1e-4) * 0.5, rtol=1e-6)
    assert body_radius_m("Moon") == 1_737_400.0


def test_local_metres_round_trip():
    """Tangent-plane metres back to latitude/longitude and forth again are unchanged."""
    xy = np.array([[0.0, 0.0], [30.0, -40.0], [-120.0, 75.5]])
    ll = local_m_to_latlon(xy, KB_LAT, KB_LON, 6_371_000.0)
    assert_allclose(latlon_to_local_m(ll[:, 0], ll[:, 1], KB_LAT, KB_LON, 6_371_000.0), xy,
                    atol=1e-6)


def test_outline_and_points_to_metres(tmp_path):
    """A 0.0002-degree square about the origin becomes a square of the expected size."""
    d = 1e-4
    ring = " ".join(f"{lon},{lat}" for lon, lat in
                    [(-d, -d), (d, -d), (d, d), (-d, d), (-d, -d)])
    path = _kml(tmp_path, _polygon(ring) + "<Folder>" + _point("E1", 2 * d, 0.0) + "</Folder>")
    xy = read_outline_m(path, 0.0, 0.0, "moon")
    half = 1_737_400.0 * np.radians(d)
    assert_allclose(np.abs(xy), half, rtol=1e-6)
    assert len(xy) == 4
    names, pts = read_points_m(path, 0.0, 0.0, "moon")
    assert names == ("E1",)
    assert_allclose(pts, [[2 * half, 0.0]], rtol=1e-6, atol=1e-9)


def test_missing_file_is_named(tmp_path):
    """A missing file: ValueError naming it."""
    with pytest.raises(ValueError, match=r"nope\.kml: KML file not found"):
        read_outline_m(tmp_path / "nope.kml", 0, 0, "moon")


def test_file_without_polygon_is_rejected(tmp_path):
    """Only points, no outline: the message names the file and what was expected."""
    path = _kml(tmp_path, _point("E1", 0.0, 0.0), name="points.kml")
    with pytest.raises(ValueError, match=r"points\.kml: no Polygon placemark"):
        read_outline_m(path, 0, 0, "moon")


def test_self_intersecting_outline_is_rejected(tmp_path):
    """A bow-tie outline is not a simple polygon; the message names the file."""
    d = 1e-4
    ring = f"{-d},{-d} {d},{d} {d},{-d} {-d},{d} {-d},{-d}"
    path = _kml(tmp_path, _polygon(ring), name="bowtie.kml")
    with pytest.raises(ValueError, match=r"bowtie\.kml: the outline polygon 'rim' is not simple"):
        read_outline_m(path, 0, 0, "moon")


def test_too_few_points_and_broken_file(tmp_path):
    """A degenerate ring and a file that is not KML both name the file."""
    path = _kml(tmp_path, _polygon("0,0 0.0001,0 0,0"), name="two.kml")
    with pytest.raises(ValueError, match=r"two\.kml: the outline polygon has 2 distinct points; "
                                         r"expected at least 3"):
        read_outline_m(path, 0, 0, "moon")
    broken = tmp_path / "broken.kml"
    broken.write_text("<kml><Document>")
    with pytest.raises(ValueError, match=r"broken\.kml: not a readable KML file"):
        read_kml(broken)


def test_unknown_body_is_rejected():
    """Only bodies with a known mean radius are accepted."""
    with pytest.raises(ValueError, match="unknown body 'venus'"):
        body_radius_m("venus")


def test_kings_bowl_outline_matches_published_size():
    """The hand-made King's Bowl outline is simple, ~76 m N-S by ~30 m E-W, around the centre."""
    xy = read_outline_m(KINGS_BOWL, KB_LAT, KB_LON, "earth")
    poly = Polygon(xy)
    assert poly.is_valid and poly.contains(Point(0.0, 0.0))
    x0, y0, x1, y1 = poly.bounds
    assert 70.0 < y1 - y0 < 82.0
    assert 26.0 < x1 - x0 < 36.0
    assert "hand-made approximation" in read_kml(KINGS_BOWL).path.read_text()


def test_kings_bowl_sites_every_8_m_outside_the_rim():
    """E/W rover positions are named E1.. and W1.., ~8 m apart, a few metres outside the rim."""
    names, xy = read_points_m(KINGS_BOWL, KB_LAT, KB_LON, "earth")
    east = [n for n in names if n.startswith("E")]
    west = [n for n in names if n.startswith("W")]
    assert east[0] == "E1" and west[0] == "W1" and len(east) + len(west) == len(names)
    assert len(east) >= 8 and len(west) >= 8
    rim = Polygon(read_outline_m(KINGS_BOWL, KB_LAT, KB_LON, "earth"))
    d = np.array([rim.exterior.distance(Point(p)) for p in xy])
    assert np.all((d > 3.0) & (d < 6.0)) and not any(rim.contains(Point(p)) for p in xy)
    e = xy[[names.index(n) for n in east]]
    assert np.all(e[:, 0] > 0)
    assert_allclose(np.diff(e[:, 1]), 8.0, atol=0.05)


def test_kings_bowl_builds_a_model_with_all_sites():
    """Outline extruded to 30 m; every placemark site survives a 2 m minimum standoff."""
    xy = read_outline_m(KINGS_BOWL, KB_LAT, KB_LON, "earth")
    model = build_pit_model(OutlinePrior(outline_xy_m=xy, depth_m=30.0, source=str(KINGS_BOWL)))
    assert model.mesh.is_watertight
    sites = make_sites(model, SiteParams((KmlSites(KINGS_BOWL, KB_LAT, KB_LON, "earth"),)))
    assert sites.n_dropped == 0 and len(sites) == 18
    assert_allclose(sites.xyz_m[:, 2], 0.0)
