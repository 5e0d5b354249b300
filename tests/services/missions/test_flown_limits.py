"""The hard limits as flown, from a rover log's reports."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from planner.synthetic import random_instance
from schemas.messages import ImageReport, RoverState
from services.missions.flown_limits import hard_limit_breaches


@pytest.fixture(scope="module")
def inst():
    base = random_instance(4, n_sites=5, n_divisions=3, n_patches=10, view_prob=0.6)
    return dataclasses.replace(base, max_total_distance_m=100.0, max_distance_per_division_m=60.0,
                               division_sun_up=np.array([True, True, False]))


def _state(t, odo, mode="idle"):
    return (SimpleNamespace(t_s=t), RoverState(sender="r1", seq=1, t_s=t, site="x",
                                               odometer_m=odo, mode=mode, battery_soc=1.0))


def _image(inst, node, t):
    site = inst.site_names[int(inst.node_site[node])]
    return (SimpleNamespace(t_s=t), ImageReport(sender="r1", seq=2, image_id=f"n{node}-i0",
                                                t_s=t, site=site, pan_deg=0.0, tilt_deg=0.0,
                                                patches=[]))


def test_a_log_inside_every_limit_has_no_breach(inst):
    """Odometer under the budget and the caps, images inside their windows by day: none."""
    n = 0
    ok = [_state(0.0, 0.0), _state(10.0, 50.0), _image(inst, n, float(inst.node_open_s[n]))]
    assert hard_limit_breaches(inst, ok) == []


@pytest.mark.parametrize("what, reports", [
    ("distance", lambda i: [_state(0.0, 0.0), _state(10.0, 55.0),
                            _state(i.division_length_s + 1, 101.0)]),
    ("division 0", lambda i: [_state(0.0, 0.0), _state(10.0, 61.0)]),
    ("night", lambda i: [_state(2.5 * i.division_length_s, 0.0, mode="driving")]),
    ("window", lambda i: [_image(i, 0, float(i.node_close_s[0]) + 100.0)]),
])
def test_each_kind_of_breach_is_named(inst, what, reports):
    """Past the budget, past a division's cap, driving at night, an image out of its window."""
    got = hard_limit_breaches(inst, reports(inst))
    assert any(b.startswith(what) for b in got), got


def test_the_final_odometer_counts_too(inst):
    """The rover's end snapshot past the budget is a breach even with no state saying so."""
    assert hard_limit_breaches(inst, [_state(0.0, 0.0)], final_odometer_m=150.0)
