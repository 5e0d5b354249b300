"""The full view set follows the source's protocol on hand-made outlines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.full_view_set import (
    FullViewSetParams,
    full_view_set,
    pan_sweep,
    rim_ring,
    stations_along,
)


def circle(radius_m: float, n: int, start_deg: float = 0.0) -> np.ndarray:
    """``n`` points clockwise from ``start_deg`` (from north) on a circle about the origin."""
    a = np.radians(start_deg + 360.0 * np.arange(n) / n)
    return np.column_stack([radius_m * np.sin(a), radius_m * np.cos(a)])


def test_stations_are_evenly_spaced_at_about_the_spacing_round_a_closed_ring():
    # 72 sites 5 degrees apart on a 50 m circle: 4.36 m between neighbours, 314 m round;
    # at 20 m, 16 stations (314 / 20 = 15.7), 19.6 m along the ring apart, each the site
    # nearest its point: steps of 4 or 5 sites
    ring = circle(50.0, 72)
    kept = stations_along(ring, 20.0)
    assert kept.size == 16 and kept[0] == 0
    steps = np.diff(np.concatenate([kept, [kept[0] + 72]]))
    assert set(steps.tolist()) <= {4, 5} and steps.sum() == 72
    # the source's layout: 14 stations about 4.5 m apart on a 63 m ring of 0.5 m sites
    ring = circle(63.0 / (2 * np.pi), 126)
    kept = stations_along(ring, 4.5)
    assert kept.size == 14
    assert np.all(np.diff(kept) == 9)


def test_a_ring_shorter_than_the_spacing_has_one_station_and_no_ring_none():
    assert stations_along(circle(1.0, 8), 100.0).tolist() == [0]
    assert stations_along(np.zeros((0, 2)), 5.0).size == 0
    # more stations asked for than there are sites: every site once
    assert stations_along(circle(10.0, 4), 0.1).tolist() == [0, 1, 2, 3]


def test_the_rim_ring_is_the_nearest_ring_in_order_round_the_pit():
    inner, outer = circle(55.0, 12, start_deg=15.0), circle(65.0, 12)
    xy = np.vstack([outer, inner[::-1]])  # the inner ring listed anticlockwise, after the outer
    dist = np.concatenate([np.full(12, 15.0), np.full(12, 5.0) + 0.3 * (np.arange(12) % 2)])
    ring = rim_ring(xy, dist, np.zeros(2), tolerance_m=1.0)
    assert sorted(ring.tolist()) == list(range(12, 24))
    bearings = np.degrees(np.arctan2(xy[ring, 0], xy[ring, 1])) % 360.0
    assert np.all(np.diff(bearings) > 0)  # clockwise from north
    assert bearings[0] == pytest.approx(15.0)


def test_pans_run_from_the_left_most_to_the_right_most_wall_in_half_fov_steps():
    fov = 63.0
    # wall seen from 100 to 260 degrees (a rim station looking south into the pit)
    view = np.linspace(100.0, 260.0, 50)
    pans = pan_sweep(view, fov, fov / 2.0)
    # first image's left edge on 100, last one's right edge on 260: centres 131.5 .. 228.5,
    # 97 degrees in steps of at most 31.5: 4 steps, 5 pans
    assert pans.size == 5
    assert pans[0] == pytest.approx(100.0 + fov / 2)
    assert pans[-1] == pytest.approx(260.0 - fov / 2)
    assert np.all(np.diff(pans) <= fov / 2 + 1e-9)


def test_a_sweep_across_north_is_one_sweep():
    view = np.concatenate([np.linspace(300.0, 359.0, 20), np.linspace(0.0, 60.0, 20)])
    pans = pan_sweep(view, 40.0, 20.0)
    unwrapped = np.unwrap(np.radians(pans))
    assert np.all(np.diff(np.degrees(unwrapped)) > 0)
    assert pans[0] == pytest.approx(320.0)
    assert pans[-1] == pytest.approx(40.0)
    span = 120.0 - 40.0  # centres from 320 to 40 (80 degrees) at most 20 apart: 5 pans
    assert pans.size == math.ceil(span / 20.0) + 1


def test_a_narrow_view_is_one_image_and_no_view_none():
    assert pan_sweep(np.array([10.0, 30.0]), 63.0, 31.5).tolist() == pytest.approx([20.0])
    assert pan_sweep(np.zeros(0), 63.0, 31.5).size == 0


def test_the_set_has_every_tilt_at_every_pan_of_every_station():
    # three stations: one sees 160 degrees of wall (5 pans at 63 / 31.5), one a narrow view
    # (1 pan), one nothing (none)
    view_site = np.array([0] * 50 + [1] * 2 + [5] * 3)
    view_pan = np.concatenate([np.linspace(100.0, 260.0, 50), [10.0, 30.0], [0.0, 1.0, 2.0]])
    params = FullViewSetParams(station_spacing_m=4.5)
    fvs = full_view_set(np.array([0, 1, 2]), view_site, view_pan, 63.0, params)
    assert len(fvs) == (5 + 1 + 0) * 3
    assert fvs.stations.tolist() == [0, 1, 2]
    assert np.bincount(fvs.image_site, minlength=3).tolist() == [15, 3, 0]
    assert sorted(set(fvs.image_tilt_deg.tolist())) == [-45.0, -22.5, 0.0]
    assert 5 not in fvs.image_site  # site 5 is no station


@pytest.mark.parametrize("bad", [
    {"station_spacing_m": 0.0}, {"station_spacing_m": float("nan")},
    {"station_spacing_m": 4.5, "pan_step_deg": 0.0},
    {"station_spacing_m": 4.5, "tilts_deg": ()},
    {"station_spacing_m": 4.5, "tilts_deg": (-100.0,)},
])
def test_bad_settings_are_refused_by_name(bad):
    with pytest.raises(ValueError, match="|".join(k for k in bad)):
        FullViewSetParams(**bad)
