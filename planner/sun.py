"""Sun directions per time division, in the site frame (unit ENU vectors).

Two models behind one protocol: ``AnalyticSun`` (the seed's model) and ``SpiceSun``
(real ephemeris, offline kernels from PyPI; a user meta-kernel overrides them). Both take mission
times ``t_s`` (seconds since mission start) and return ``(K, 3)`` unit vectors toward the sun in
the site frame (x east, y north, z up). SPICE ephemeris time, kilometres and inertial frames stay
inside this module (see :mod:`planner.kernels` for the kernel pool).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

#: Mean solar day of each body, seconds: the Moon's synodic month (29.53059 d), one Mars sol,
#: one Earth day.
DAY_LENGTH_S = {
    "moon": 29.53059 * 86400.0,
    "mars": 88775.244,
    "earth": 86400.0,
}


class SunModel(Protocol):
    def directions_in_site(self, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) unit vectors toward the sun at mission times ``t_s`` (seconds), site frame."""
        ...


def sun_elevation_deg(dirs: np.ndarray) -> np.ndarray:
    """Elevation above the local horizontal plane of site-frame directions.

    Parameters
    ----------
    dirs : (..., 3) float
        Directions in the site frame (ENU); need not be unit length.

    Returns
    -------
    (...,) float, degrees in [-90, 90].
    """
    dirs = np.asarray(dirs, dtype=float)
    horizontal = np.hypot(dirs[..., 0], dirs[..., 1])
    return np.degrees(np.arctan2(dirs[..., 2], horizontal))


def sun_azimuth_deg(dirs: np.ndarray) -> np.ndarray:
    """Azimuth of site-frame directions, clockwise from north, in [0, 360) degrees.

    Parameters
    ----------
    dirs : (..., 3) float
        Directions in the site frame (ENU). Straight up gives 0.
    """
    dirs = np.asarray(dirs, dtype=float)
    return np.mod(np.degrees(np.arctan2(dirs[..., 0], dirs[..., 1])), 360.0)


def _as_times(t_s: np.ndarray) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    if t.ndim != 1:
        raise ValueError(f"t_s must be a 1-D array of mission seconds, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_s must be finite mission seconds")
    return t


@dataclass(frozen=True)
class AnalyticSun:
    """The seed's sun: a full turn per day in a plane tilted ``latitude_deg`` from vertical.

    The sun moves on the celestial equator (declination ``declination_deg``, default 0) of a
    body rotating uniformly once per ``day_length_s``. The hour angle is
    ``H = 360 (t_s - noon_t_s) / day_length_s`` degrees, and with latitude ``phi`` and
    declination ``delta`` the site-frame direction is

        east  = -cos(delta) sin(H)
        north =  cos(phi) sin(delta) - sin(phi) cos(delta) cos(H)
        up    =  sin(phi) sin(delta) + cos(phi) cos(delta) cos(H)

    so at ``noon_t_s`` the sun crosses the meridian at elevation ``90 - |phi - delta|``
    (azimuth 180 in the northern hemisphere, 0 in the southern), rises in the east a quarter day
    earlier and sets in the west a quarter day later (for ``delta = 0``).

    Parameters
    ----------
    latitude_deg : float
        Site latitude, degrees, in [-90, 90].
    day_length_s : float
        Length of one solar day of the body, seconds (see :data:`DAY_LENGTH_S`).
    noon_t_s : float
        Mission time of a local noon (meridian crossing), seconds.
    declination_deg : float
        Sun declination relative to the body's equator, degrees (seasons; 0 = equinox).
    """

    latitude_deg: float
    day_length_s: float
    noon_t_s: float = 0.0
    declination_deg: float = 0.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.latitude_deg <= 90.0:
            raise ValueError(f"latitude_deg must be in [-90, 90], got {self.latitude_deg}")
        if not (np.isfinite(self.day_length_s) and self.day_length_s > 0):
            raise ValueError(f"day_length_s must be > 0, got {self.day_length_s}")
        if not np.isfinite(self.noon_t_s):
            raise ValueError(f"noon_t_s must be finite, got {self.noon_t_s}")
        if not -90.0 <= self.declination_deg <= 90.0:
            raise ValueError(f"declination_deg must be in [-90, 90], got {self.declination_deg}")

    @classmethod
    def for_body(cls, body: str, latitude_deg: float, noon_t_s: float = 0.0,
                 declination_deg: float = 0.0) -> AnalyticSun:
        """The analytic sun of ``body`` ('moon', 'mars' or 'earth') with its mean solar day."""
        key = body.lower()
        if key not in DAY_LENGTH_S:
            raise ValueError(f"unknown body {body!r}; expected one of {sorted(DAY_LENGTH_S)}")
        return cls(latitude_deg, DAY_LENGTH_S[key], noon_t_s, declination_deg)

    def directions_in_site(self, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) unit vectors toward the sun at mission times ``t_s`` (seconds), site frame."""
        t = _as_times(t_s)
        hour_rad = 2.0 * np.pi * (t - self.noon_t_s) / self.day_length_s
        phi, delta = np.radians(self.latitude_deg), np.radians(self.declination_deg)
        east = -np.cos(delta) * np.sin(hour_rad)
        north = np.cos(phi) * np.sin(delta) - np.sin(phi) * np.cos(delta) * np.cos(hour_rad)
        up = np.sin(phi) * np.sin(delta) + np.cos(phi) * np.cos(delta) * np.cos(hour_rad)
        return np.column_stack([east, north, up])


class SpiceSun:
    """Sun directions from SPICE ephemerides, offline by default.

    The apparent sun (aberration correction ``LT+S``: light time and stellar aberration, about
    24 arcseconds on the Moon) is taken from the body centre in the body-fixed frame, the site's
    position on the reference ellipsoid is subtracted (parallax, under 0.003 degrees), and the
    result is rotated into the local east-north-up frame.

    Latitude convention: planetocentric for the Moon and Mars (their cartographic standard, east
    longitude), geodetic on the ``BODY399_RADII`` ellipsoid for the Earth (as GPS gives it).

    Parameters
    ----------
    body : str
        'moon', 'mars' or 'earth'.
    latitude_deg, longitude_deg : float
        Site location, degrees (longitude east-positive; any range).
    start_utc : str
        UTC of mission time 0, ISO-8601 (``2025-01-01T00:00:00``; a trailing ``Z`` is allowed).
    meta_kernel : str or Path, optional
        A SPICE meta-kernel that replaces the built-in kernels (de421 + leapseconds + IAU
        rotation constants). Constants for bodies it does not define are still supplied.
    body_frame : str, optional
        Body-fixed frame; default ``IAU_MOON`` / ``IAU_MARS`` / ``IAU_EARTH``. A meta-kernel
        that defines, e.g., ``MOON_ME`` may name it here.

    Raises
    ------
    ValueError
        Unknown body, latitude out of range, unreadable time, missing meta-kernel path, or (at
        :meth:`directions_in_site`) a time span outside the loaded ephemeris coverage.
    """

    def __init__(self, body: str, latitude_deg: float, longitude_deg: float, start_utc: str,
                 meta_kernel: str | Path | None = None, body_frame: str | None = None) -> None:
        from planner import kernels  # spiceypy only when the SPICE model is used

        key = body.lower()
        if key not in kernels.BODY_IDS:
            raise ValueError(f"unknown body {body!r}; expected one of {sorted(kernels.BODY_IDS)}")
        if not -90.0 <= latitude_deg <= 90.0:
            raise ValueError(f"latitude_deg must be in [-90, 90], got {latitude_deg}")
        if not np.isfinite(longitude_deg):
            raise ValueError(f"longitude_deg must be finite, got {longitude_deg}")
        self.body = key
        self.latitude_deg = float(latitude_deg)
        self.longitude_deg = float(longitude_deg)
        self.start_utc = str(start_utc)
        self.body_frame = body_frame or f"IAU_{key.upper()}"
        self._meta_kernel = meta_kernel
        kernels.ensure_loaded(meta_kernel)
        self._kernels = kernels
        self._et0 = kernels.utc_to_et(self.start_utc)
        self._site_km, self._enu_from_body = kernels.site_on_body(
            key, self.latitude_deg, self.longitude_deg)

    def directions_in_site(self, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) unit vectors toward the apparent sun at mission times ``t_s``, site frame."""
        t = _as_times(t_s)
        et = self._et0 + t
        self._kernels.ensure_loaded(self._meta_kernel)  # another SpiceSun may have swapped sets
        self._kernels.check_coverage(self.body, float(et.min()), float(et.max()))
        sun_in_body_km = self._kernels.sun_from_body_km(self.body, et, self.body_frame)
        sun_from_site_km = sun_in_body_km - self._site_km
        sun_in_site = sun_from_site_km @ self._enu_from_body.T
        return sun_in_site / np.linalg.norm(sun_in_site, axis=1, keepdims=True)
