"""Tests of planner.sun: the analytic model against hand-computed directions, SPICE checks."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.sun import (
    DAY_LENGTH_S,
    AnalyticSun,
    SpiceSun,
    sun_azimuth_deg,
    sun_elevation_deg,
)

TRANQUILLITATIS = (8.3355, 33.222)


# ----- helpers -------------------------------------------------------------------------------

def test_elevation_and_azimuth_of_axes():
    """East, north, up and south-west-down give the textbook azimuth and elevation."""
    dirs = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, -1, -np.sqrt(2)]], dtype=float)
    assert_allclose(sun_elevation_deg(dirs), [0, 0, 90, -45], atol=1e-12)
    assert_allclose(sun_azimuth_deg(dirs[[0, 1, 3]]), [90, 0, 225], atol=1e-12)


# ----- analytic ------------------------------------------------------------------------------

@pytest.mark.parametrize("lat", [0.0, 8.3355, 44.962, -30.0, 89.0])
def test_analytic_noon_elevation_and_azimuth(lat):
    """At noon the sun stands 90 - |lat| high, due south (north in the southern hemisphere)."""
    sun = AnalyticSun.for_body("moon", lat, noon_t_s=1000.0)
    d = sun.directions_in_site(np.array([1000.0]))
    assert_allclose(sun_elevation_deg(d), [90.0 - abs(lat)], atol=1e-9)
    if lat > 0:
        assert_allclose(sun_azimuth_deg(d), [180.0], atol=1e-9)
    elif lat < 0:
        assert_allclose(sun_azimuth_deg(d), [0.0], atol=1e-9)


@pytest.mark.parametrize("body", sorted(DAY_LENGTH_S))
def test_analytic_horizon_a_quarter_day_from_noon(body):
    """A quarter day before noon the sun rises due east; a quarter day after it sets due west."""
    sun = AnalyticSun.for_body(body, 35.0, noon_t_s=0.0)
    q = DAY_LENGTH_S[body] / 4
    d = sun.directions_in_site(np.array([-q, q]))
    assert_allclose(d, [[1, 0, 0], [-1, 0, 0]], atol=1e-12)


def test_analytic_hand_computed_direction():
    """Hour angle 60 deg at latitude 30: east -sin60, north -sin30 cos60, up cos30 cos60."""
    sun = AnalyticSun(latitude_deg=30.0, day_length_s=360.0)
    d = sun.directions_in_site(np.array([60.0, 60.0 + 360.0]))
    expect = [-np.sin(np.pi / 3), -0.5 * 0.5, np.cos(np.pi / 6) * 0.5]
    assert_allclose(d, [expect, expect], atol=1e-12)
    assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def test_analytic_declination_raises_noon_sun():
    """A declination toward the site's hemisphere raises the noon sun by that much."""
    sun = AnalyticSun(latitude_deg=40.0, day_length_s=86400.0, declination_deg=10.0)
    assert_allclose(sun_elevation_deg(sun.directions_in_site([0.0])), [60.0], atol=1e-9)


def test_analytic_midnight_below_horizon():
    """Half a day from noon (lower culmination, no declination) the sun is 90 - |lat| below."""
    sun = AnalyticSun(latitude_deg=20.0, day_length_s=100.0)
    el = sun_elevation_deg(sun.directions_in_site([50.0]))
    assert_allclose(el, [-70.0], atol=1e-9)


@pytest.mark.parametrize("kwargs, word", [
    ({"latitude_deg": 91.0, "day_length_s": 1.0}, "latitude_deg"),
    ({"latitude_deg": 0.0, "day_length_s": 0.0}, "day_length_s"),
    ({"latitude_deg": 0.0, "day_length_s": 1.0, "noon_t_s": float("nan")}, "noon_t_s"),
    ({"latitude_deg": 0.0, "day_length_s": 1.0, "declination_deg": -100.0}, "declination_deg"),
])
def test_analytic_rejects_bad_parameters(kwargs, word):
    """Invalid parameters raise ValueError naming the field."""
    with pytest.raises(ValueError, match=word):
        AnalyticSun(**kwargs)


def test_analytic_unknown_body():
    """An unknown body is named in the error."""
    with pytest.raises(ValueError, match="pluto"):
        AnalyticSun.for_body("pluto", 0.0)


# ----- SPICE ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tranquillitatis_2025():
    """Hourly sun elevation at the Mare Tranquillitatis pit through 2025."""
    sun = SpiceSun("moon", *TRANQUILLITATIS, "2025-01-01T00:00:00Z")
    t_s = np.arange(0.0, 365 * 86400.0, 3600.0)
    return t_s, sun_elevation_deg(sun.directions_in_site(t_s))


def _crossings_s(t_s, el, rising):
    up = el > 0
    idx = np.flatnonzero(~up[:-1] & up[1:]) if rising else np.flatnonzero(up[:-1] & ~up[1:])
    frac = el[idx] / (el[idx] - el[idx + 1])  # linear interpolation to the zero
    return t_s[idx] + frac * (t_s[idx + 1] - t_s[idx])


def test_spice_two_horizon_crossings_per_lunation(tranquillitatis_2025):
    """Sunrises and sunsets alternate, one each per lunation (12-13 of each in a year)."""
    t_s, el = tranquillitatis_2025
    rise, sett = _crossings_s(t_s, el, True), _crossings_s(t_s, el, False)
    assert len(rise) in (12, 13) and len(sett) in (12, 13)
    events = sorted([(t, 1) for t in rise] + [(t, -1) for t in sett])
    kinds = [k for _, k in events]
    assert all(a != b for a, b in zip(kinds, kinds[1:], strict=False))


def test_spice_sunrise_intervals_are_synodic(tranquillitatis_2025):
    """Sunrise-to-sunrise averages 29.53 d and stays within the synodic range 29.18-29.93 d."""
    t_s, el = tranquillitatis_2025
    days = np.diff(_crossings_s(t_s, el, True)) / 86400.0
    assert abs(days.mean() - 29.53059) < 0.05
    assert days.min() > 29.18 and days.max() < 29.93


def test_spice_noon_elevation_within_lunar_tilt(tranquillitatis_2025):
    """Each lunar day's highest sun is 90 - |lat| within the 1.54 degree equator tilt, and due
    south; over a year it swings by more than a degree."""
    t_s, el = tranquillitatis_2025
    rise, sett = _crossings_s(t_s, el, True), _crossings_s(t_s, el, False)
    peaks = []
    for r in rise:
        later = sett[sett > r]
        if later.size:
            peaks.append(el[(t_s > r) & (t_s < later[0])].max())
    peaks = np.array(peaks)
    expect = 90.0 - TRANQUILLITATIS[0]
    assert len(peaks) >= 11
    assert np.all(np.abs(peaks - expect) < 1.543 + 0.05)
    assert peaks.max() - peaks.min() > 1.0


def test_spice_noon_sun_is_due_south():
    """At the northern-hemisphere pit the highest sun of a lunar day has azimuth 180."""
    sun = SpiceSun("moon", *TRANQUILLITATIS, "2025-01-01T00:00:00")
    t_s = np.arange(0.0, 30 * 86400.0, 600.0)
    d = sun.directions_in_site(t_s)
    i = int(np.argmax(sun_elevation_deg(d)))
    assert abs(sun_azimuth_deg(d[i]) - 180.0) < 3.0  # 10-minute sampling = 0.08 deg of arc


def test_spice_earth_noon_at_greenwich_solstice():
    """Greenwich, June solstice 2025: noon sun 90 - 51.4769 + 23.44 = 61.96 deg (by hand)."""
    sun = SpiceSun("earth", 51.4769, -0.0005, "2025-06-21T11:00:00")
    t_s = np.arange(0.0, 7200.0, 10.0)
    el = sun_elevation_deg(sun.directions_in_site(t_s))
    assert abs(el.max() - (90.0 - 51.4769 + 23.44)) < 0.1
    # solar noon 12:01:47 UTC (equation of time -1.8 min on 21 June); IAU_EARTH is good to
    # about 0.1 deg of rotation, some 25 s
    assert abs(t_s[np.argmax(el)] - 3600.0 - 107.0) < 60.0


def test_spice_mars_sol_and_noon_height():
    """At the Martian equator noon follows noon by one sol (88,775 s, give or take the equation
    of time's drift) and the noon sun is never lower than 90 - 25.19 (the obliquity)."""
    sun = SpiceSun("mars", 0.0, 0.0, "2026-01-01T00:00:00")
    sol = DAY_LENGTH_S["mars"]
    coarse = np.arange(0.0, sol, 300.0)
    first = coarse[np.argmax(sun_elevation_deg(sun.directions_in_site(coarse)))]
    noons, heights = [], []
    for n in range(8):
        t_s = first + n * sol + np.arange(-1800.0, 1800.0, 20.0)
        el = sun_elevation_deg(sun.directions_in_site(t_s))
        noons.append(t_s[np.argmax(el)])
        heights.append(el.max())
    assert abs(np.mean(np.diff(noons)) - sol) < 60.0
    assert min(heights) > 90.0 - 25.19 - 0.5


def test_spice_span_outside_coverage_is_named():
    """A mission past 2053 is refused, naming the span and the de421 coverage."""
    sun = SpiceSun("moon", *TRANQUILLITATIS, "2053-10-01T00:00:00")
    with pytest.raises(ValueError, match=r"2053-10-01.*outside.*1899-07-2\d.*2053-10-0\d"):
        sun.directions_in_site(np.array([0.0, 30 * 86400.0]))


def test_spice_missing_meta_kernel_is_named(tmp_path):
    """A meta-kernel path that does not exist raises ValueError naming it."""
    missing = tmp_path / "nope.tm"
    with pytest.raises(ValueError, match="nope.tm"):
        SpiceSun("moon", 0.0, 0.0, "2025-01-01T00:00:00", meta_kernel=missing)


def test_spice_user_meta_kernel_replaces_defaults(tmp_path):
    """A user meta-kernel (here listing the same de421 + leapseconds files) gives the same sun,
    with the built-in rotation constants filling the bodies it does not define."""
    from planner import kernels

    spk, lsk = kernels.default_kernel_paths()
    mk = tmp_path / "mine.tm"
    # SPICE strings stop at 80 characters and kernel lines at 132: one path symbol per line
    mk.write_text("\\begindata\n"
                  f"PATH_VALUES = ( '{spk.parent}'\n '{lsk.parent}' )\n"
                  "PATH_SYMBOLS = ( 'A' 'B' )\n"
                  f"KERNELS_TO_LOAD = ( '$A/{spk.name}' '$B/{lsk.name}' )\n\\begintext\n")
    t_s = np.array([0.0, 5 * 86400.0])
    mine = SpiceSun("moon", *TRANQUILLITATIS, "2025-01-01T00:00:00", meta_kernel=mk)
    d_mine = mine.directions_in_site(t_s)
    default = SpiceSun("moon", *TRANQUILLITATIS, "2025-01-01T00:00:00")
    assert_allclose(d_mine, default.directions_in_site(t_s), atol=1e-12)


def test_spice_bad_inputs():
    """Unknown body, bad latitude and unreadable start time raise ValueError naming them."""
    with pytest.raises(ValueError, match="venus"):
        SpiceSun("venus", 0.0, 0.0, "2025-01-01T00:00:00")
    with pytest.raises(ValueError, match="latitude_deg"):
        SpiceSun("moon", 95.0, 0.0, "2025-01-01T00:00:00")
    with pytest.raises(ValueError, match="not-a-time"):
        SpiceSun("moon", 0.0, 0.0, "not-a-time")


def test_spice_and_analytic_agree_roughly_on_the_moon():
    """Aligned at one noon, the analytic model tracks the real lunar sun within a few degrees
    over the following lunar day (the seed's model is good to its tilt and the orbit's
    eccentricity)."""
    spice = SpiceSun("moon", *TRANQUILLITATIS, "2025-01-01T00:00:00")
    t_s = np.arange(0.0, 30 * 86400.0, 1800.0)
    el = sun_elevation_deg(spice.directions_in_site(t_s))
    noon = t_s[np.argmax(el)]
    analytic = AnalyticSun.for_body("moon", TRANQUILLITATIS[0], noon_t_s=noon)
    window = np.abs(t_s - noon) < 6 * 86400.0
    a = analytic.directions_in_site(t_s[window])
    s = spice.directions_in_site(t_s[window])
    angle_deg = np.degrees(np.arccos(np.clip(np.sum(a * s, axis=1), -1, 1)))
    assert angle_deg.max() < 5.0


def test_spice_meta_kernel_without_leapseconds_says_so(tmp_path):
    """A meta-kernel that lists only the SPK cannot convert UTC: the error says why."""
    from planner import kernels

    spk, _ = kernels.default_kernel_paths()
    mk = tmp_path / "spk_only.tm"
    mk.write_text(f"\\begindata\nPATH_VALUES = ( '{spk.parent}' )\nPATH_SYMBOLS = ( 'A' )\n"
                  f"KERNELS_TO_LOAD = ( '$A/{spk.name}' )\n\\begintext\n")
    with pytest.raises(ValueError, match="leapseconds"):
        SpiceSun("moon", 0.0, 0.0, "2025-01-01T00:00:00", meta_kernel=mk)
