"""The full view set: what a team images without a planner (the source's baseline protocol).

Stations stand evenly spaced along the rim; at each, the camera pans from the left-most to the
right-most view of wall in steps of about half the horizontal field of view, and takes an image
at each of a few tilts (the source: 0, -22.5 and -45 degrees) at every pan. Nothing is chosen
for light, view angle or stereo: it is the yardstick a plan must beat with fewer images.

Here the stations are candidate rover sites, so that every image has a site the renderer and
the footprint model know: along the rim ring (the sites nearest the rim outline, in order round
it), the stations are the sites nearest points evenly spaced about ``station_spacing_m`` apart. A scenario that lists its stations (the source's own layout) passes them
as they are.

Angles: pan is the azimuth from north, clockwise, degrees in [0, 360); tilt is the elevation,
negative down. Positions are site-frame metres (east, north, up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The source's tilts, degrees.
SOURCE_TILTS_DEG = (0.0, -22.5, -45.0)


@dataclass(frozen=True)
class FullViewSetParams:
    """The protocol's settings.

    Attributes
    ----------
    station_spacing_m : float
        Distance along the rim ring between two stations, metres.
    pan_step_deg : float or None
        Largest step between two pans, degrees; None: half the horizontal field of view.
    tilts_deg : tuple of float
        The tilts taken at every pan, degrees (negative down).
    ring_tolerance_m : float
        Sites within this distance of the nearest site's distance to the rim outline form the
        rim ring, metres.
    """

    station_spacing_m: float
    pan_step_deg: float | None = None
    tilts_deg: tuple[float, ...] = SOURCE_TILTS_DEG
    ring_tolerance_m: float = 1.0

    def __post_init__(self) -> None:
        if not (self.station_spacing_m > 0 and math.isfinite(self.station_spacing_m)):
            raise ValueError("station_spacing_m must be a positive number of metres, got "
                             f"{self.station_spacing_m}")
        if self.pan_step_deg is not None and not 0 < self.pan_step_deg <= 180:
            raise ValueError(f"pan_step_deg must be in (0, 180] degrees, got {self.pan_step_deg}")
        if not self.tilts_deg or any(not -90 <= t <= 90 for t in self.tilts_deg):
            raise ValueError(f"tilts_deg must be one or more tilts in [-90, 90] degrees, got "
                             f"{self.tilts_deg}")
        if not self.ring_tolerance_m >= 0:
            raise ValueError(f"ring_tolerance_m must be >= 0 metres, got {self.ring_tolerance_m}")


@dataclass(frozen=True, eq=False)
class FullViewSet:
    """The stations and every image of the set, in the order a team would take them.

    Attributes
    ----------
    stations : (S,) int
        Site indices of the stations, in order round the rim.
    image_site : (N,) int
        Site index of each image.
    image_pan_deg, image_tilt_deg : (N,) float
        Each image's aim, degrees.
    """

    stations: np.ndarray
    image_site: np.ndarray
    image_pan_deg: np.ndarray
    image_tilt_deg: np.ndarray

    def __len__(self) -> int:
        return int(self.image_site.shape[0])


def rim_ring(site_xy_m: np.ndarray, distance_to_rim_m: np.ndarray, rim_centre_xy_m: np.ndarray,
             tolerance_m: float) -> np.ndarray:
    """The sites of the rim ring (those within ``tolerance_m`` of the smallest distance to the
    rim outline), ordered clockwise from north round ``rim_centre_xy_m``."""
    d = np.asarray(distance_to_rim_m, dtype=float)
    if d.size == 0:
        return np.zeros(0, dtype=np.int64)
    ring = np.flatnonzero(d <= d.min() + tolerance_m)
    rel = np.asarray(site_xy_m, dtype=float)[ring] - np.asarray(rim_centre_xy_m, dtype=float)
    bearing = np.degrees(np.arctan2(rel[:, 0], rel[:, 1])) % 360.0
    return ring[np.argsort(bearing, kind="stable")]


def stations_along(ring_xy_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """Positions in ``ring_xy_m`` (an ordered closed ring, (L, 2)) kept as stations: as many as
    the ring's length divided by ``spacing_m`` (rounded, at least one), each the ring position
    nearest one of that many points evenly spaced along the ring from its first position."""
    xy = np.asarray(ring_xy_m, dtype=float)
    n = xy.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    closed = np.vstack([xy, xy[:1]])
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    length = float(along[-1])
    count = max(1, min(n, int(round(length / spacing_m))))
    targets = np.arange(count) * (length / count)
    # nearest ring position to each target, going round: along[n] is the first one again
    nearest = np.abs(along[None, :] - targets[:, None]).argmin(axis=1) % n
    return np.asarray(list(dict.fromkeys(nearest.tolist())), dtype=np.int64)


def pan_sweep(view_pan_deg: np.ndarray, fov_h_deg: float, step_deg: float) -> np.ndarray:
    """Pans from the left-most to the right-most of ``view_pan_deg`` (the directions of wall a
    station sees), at most ``step_deg`` apart: the first image's left edge on the left-most
    wall, the last one's right edge on the right-most. The view is the circle less its widest
    gap, so a sweep across north is one sweep. Empty when the station sees no wall."""
    pans = np.sort(np.asarray(view_pan_deg, dtype=float) % 360.0)
    if pans.size == 0:
        return np.zeros(0)
    gaps = np.diff(np.concatenate([pans, [pans[0] + 360.0]]))
    widest = int(np.argmax(gaps))
    left = pans[(widest + 1) % pans.size]  # the view starts after the widest gap
    span = 360.0 - float(gaps[widest])
    if span <= fov_h_deg:  # one image holds it all
        return np.array([(left + span / 2.0) % 360.0])
    first, last = left + fov_h_deg / 2.0, left + span - fov_h_deg / 2.0
    n = int(math.ceil((last - first) / step_deg - 1e-9)) + 1
    return np.linspace(first, last, n) % 360.0


def full_view_set(stations: np.ndarray, view_site: np.ndarray, view_pan_deg: np.ndarray,
                  fov_h_deg: float, params: FullViewSetParams) -> FullViewSet:
    """Every image of the full view set at ``stations`` (site indices, in order).

    ``view_site`` and ``view_pan_deg`` list every (site, visible wall patch) pair by the pan
    from the site's camera to the patch (``Geometry.vis_site`` / ``vis_pan_deg``).
    """
    if not 0 < fov_h_deg < 180:
        raise ValueError(f"fov_h_deg must be in (0, 180) degrees, got {fov_h_deg}")
    step = params.pan_step_deg if params.pan_step_deg is not None else fov_h_deg / 2.0
    view_site = np.asarray(view_site, dtype=np.int64)
    view_pan = np.asarray(view_pan_deg, dtype=float)
    sites, pans, tilts = [], [], []
    for s in np.asarray(stations, dtype=np.int64):
        for pan in pan_sweep(view_pan[view_site == s], fov_h_deg, step):
            for tilt in params.tilts_deg:
                sites.append(int(s))
                pans.append(float(pan))
                tilts.append(float(tilt))
    return FullViewSet(stations=np.asarray(stations, dtype=np.int64),
                       image_site=np.asarray(sites, dtype=np.int64),
                       image_pan_deg=np.asarray(pans, dtype=float),
                       image_tilt_deg=np.asarray(tilts, dtype=float))
