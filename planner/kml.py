"""KML files -> rim outlines and named rover positions in site-frame metres.

Reads with fastkml 1.x (``KML.parse`` and ``utils.find_all`` over
``Placemark`` features; each placemark's ``geometry`` is a pygeoif shape with (lon, lat[, alt])
coordinates). Latitude/longitude become local east/north metres about the scenario's site
(the pit centre) on a sphere of the body's mean radius: the points are placed on the sphere
and rotated into the site's east-north-up frame; the up component (a few millimetres over a
pit-sized area) is dropped, which projects the outline vertically onto the site's plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import shapely
from shapely.geometry import Polygon

#: Mean radii in metres. Moon: 1737.4 km and Mars: 3389.5 km (volumetric mean), from the NASA
#: planetary fact sheets; Earth: 6371.0 km, the IUGG mean radius.
BODY_RADIUS_M = {"moon": 1_737_400.0, "mars": 3_389_500.0, "earth": 6_371_000.0}


def body_radius_m(body: str) -> float:
    """Mean radius (m) of ``body`` ("moon", "mars", "earth"; any case)."""
    try:
        return BODY_RADIUS_M[body.lower()]
    except KeyError:
        raise ValueError(f"unknown body {body!r}; expected one of "
                         f"{', '.join(sorted(BODY_RADIUS_M))}") from None


def latlon_to_local_m(lat_deg: np.ndarray, lon_deg: np.ndarray, origin_lat_deg: float,
                      origin_lon_deg: float, radius_m: float) -> np.ndarray:
    """(N, 2) east, north metres of points on a sphere, about the origin's tangent plane.

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float
        Planetocentric latitude and east longitude of the points, degrees.
    origin_lat_deg, origin_lon_deg : float
        The site (pit centre), degrees.
    radius_m : float
        Sphere radius, metres.
    """
    lat, lon = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
    lat0, lon0 = np.radians(origin_lat_deg), np.radians(origin_lon_deg)
    dlon = lon - lon0
    east = radius_m * np.cos(lat) * np.sin(dlon)
    north = radius_m * (np.sin(lat) * np.cos(lat0) - np.cos(lat) * np.sin(lat0) * np.cos(dlon))
    return np.c_[east, north]


@dataclass(frozen=True, eq=False)
class KmlContent:
    """What a KML file holds for skylight, in degrees.

    outline_latlon_deg (M, 2) latitude, longitude of the first polygon's outer ring (None if
    the file has no polygon); outline_name its placemark name; point_names (K,) and
    point_latlon_deg (K, 2) the point placemarks in file order.
    """

    path: Path
    outline_latlon_deg: np.ndarray | None
    outline_name: str
    n_polygons: int
    point_names: tuple[str, ...]
    point_latlon_deg: np.ndarray


def read_kml(path: str | Path) -> KmlContent:
    """Parse ``path``; errors name the file."""
    import pygeoif.geometry as geo
    from fastkml import KML
    from fastkml.features import Placemark
    from fastkml.utils import find_all

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: KML file not found")
    # fastkml parses with lxml in recover mode when lxml is installed, which reads a truncated
    # file without complaint; a strict well-formedness pass first keeps a broken file an error.
    import xml.etree.ElementTree as ElementTree

    try:
        ElementTree.parse(path)
    except ElementTree.ParseError as exc:
        raise ValueError(f"{path}: not a readable KML file (line {exc.position[0]}: {exc})") from exc
    try:
        doc = KML.parse(path, strict=False)
    except Exception as exc:  # fastkml/ElementTree raise several types for a broken file
        raise ValueError(f"{path}: not a readable KML file ({exc})") from exc
    polygons: list[tuple[str, np.ndarray]] = []
    names: list[str] = []
    points: list[tuple[float, float]] = []
    marks = cast("list[Placemark]", list(find_all(doc, of_type=Placemark)))
    for n, mark in enumerate(marks):
        name = (mark.name or "").strip()
        for geom in _flatten(mark.geometry):
            if isinstance(geom, geo.Point):
                lon, lat = geom.x, geom.y
                names.append(name or f"P{n + 1}")
                points.append((lat, lon))
            elif isinstance(geom, geo.Polygon):
                ring = np.array([c[:2] for c in geom.exterior.coords], dtype=float)
                polygons.append((name, ring[:, ::-1]))
    outline = polygons[0][1] if polygons else None
    return KmlContent(path=path, outline_latlon_deg=outline,
                      outline_name=polygons[0][0] if polygons else "",
                      n_polygons=len(polygons), point_names=tuple(names),
                      point_latlon_deg=np.array(points, dtype=float).reshape(-1, 2))


def _flatten(geom: object) -> list[object]:
    """The simple shapes of a placemark's geometry (multi-geometries opened up)."""
    import pygeoif.geometry as geo

    if geom is None:
        return []
    if isinstance(geom, geo.MultiPoint | geo.MultiPolygon | geo.GeometryCollection):
        return [g for part in geom.geoms for g in _flatten(part)]
    return [geom]


def read_outline_m(path: str | Path, origin_lat_deg: float, origin_lon_deg: float,
                   body: str) -> np.ndarray:
    """The rim outline of a KML file as (M, 2) site-frame metres (first point not repeated).

    Raises ``ValueError`` naming the file if it is missing, has no polygon or more than one,
    has fewer than 3 distinct points, or its outline crosses itself.
    """
    content = read_kml(path)
    p = content.path
    if content.outline_latlon_deg is None:
        raise ValueError(f"{p}: no Polygon placemark; expected one placemark whose Polygon is "
                         "the rim outline")
    if content.n_polygons > 1:
        raise ValueError(f"{p}: {content.n_polygons} Polygon placemarks; expected exactly one "
                         "(the rim outline)")
    latlon = content.outline_latlon_deg
    xy = latlon_to_local_m(latlon[:, 0], latlon[:, 1], origin_lat_deg, origin_lon_deg,
                           body_radius_m(body))
    if len(xy) > 1 and np.allclose(xy[0], xy[-1]):
        xy = xy[:-1]
    distinct = np.unique(np.round(xy, 6), axis=0)
    if len(distinct) < 3:
        raise ValueError(f"{p}: the outline polygon has {len(distinct)} distinct points; "
                         "expected at least 3")
    poly = Polygon(xy)
    if not poly.is_valid or not poly.exterior.is_simple:
        raise ValueError(f"{p}: the outline polygon {content.outline_name!r} is not simple "
                         f"({shapely.is_valid_reason(poly)}); expected a rim outline that does "
                         "not cross itself")
    return xy


def read_points_m(path: str | Path, origin_lat_deg: float, origin_lon_deg: float,
                  body: str) -> tuple[tuple[str, ...], np.ndarray]:
    """Point placemarks of a KML file: names and (K, 2) site-frame metres.

    Raises ``ValueError`` naming the file if it has no point placemarks or repeats a name.
    """
    content = read_kml(path)
    if not content.point_names:
        raise ValueError(f"{content.path}: no Point placemarks; expected named rover "
                         "positions")
    seen: set[str] = set()
    for name in content.point_names:
        if name in seen:
            raise ValueError(f"{content.path}: placemark name {name!r} is used twice; site "
                             "names must be unique")
        seen.add(name)
    ll = content.point_latlon_deg
    xy = latlon_to_local_m(ll[:, 0], ll[:, 1], origin_lat_deg, origin_lon_deg,
                           body_radius_m(body))
    return content.point_names, xy


def local_m_to_latlon(xy_m: np.ndarray, origin_lat_deg: float, origin_lon_deg: float,
                      radius_m: float) -> np.ndarray:
    """(N, 2) latitude, longitude (deg) of tangent-plane points: the inverse of
    :func:`latlon_to_local_m` (points projected back vertically onto the sphere)."""
    xy = np.atleast_2d(np.asarray(xy_m, float))
    lat0, lon0 = np.radians(origin_lat_deg), np.radians(origin_lon_deg)
    e, n = xy[:, 0] / radius_m, xy[:, 1] / radius_m
    u = np.sqrt(np.clip(1.0 - e**2 - n**2, 0.0, None))
    # ENU unit-sphere components back to body-fixed x, y, z.
    x = -np.sin(lon0) * e - np.sin(lat0) * np.cos(lon0) * n + np.cos(lat0) * np.cos(lon0) * u
    y = np.cos(lon0) * e - np.sin(lat0) * np.sin(lon0) * n + np.cos(lat0) * np.sin(lon0) * u
    z = np.cos(lat0) * n + np.sin(lat0) * u
    return np.c_[np.degrees(np.arcsin(z)), np.degrees(np.arctan2(y, x))]
