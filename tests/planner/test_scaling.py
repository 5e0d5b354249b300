"""Integer tick scaling: round trips, rounding directions, exactness on benchmark distances."""


import numpy as np
import pytest

from planner.optw import read_optw
from planner.scaling import UNBOUNDED_TICKS, TickScale, scale_for, to_ticks
from planner.synthetic import random_instance


def test_round_trip_of_tick_multiples_is_exact():
    """Values that are whole ticks map to exactly those ticks and back."""
    ticks = np.arange(0, 100_000, 7, dtype=np.int64)
    scale = TickScale(ticks_per_s=10.0, ticks_per_m=100.0)
    for rounding in ("up", "down", "nearest"):
        np.testing.assert_array_equal(scale.time_ticks(scale.seconds(ticks), rounding), ticks)
        np.testing.assert_array_equal(scale.distance_ticks(scale.metres(ticks), rounding), ticks)


@pytest.mark.parametrize("value, up, down", [(1.25, 13, 12), (1.21, 13, 12), (0.0, 0, 0),
                                             (12.3, 123, 123), (-0.05, 0, -1)])
def test_rounding_directions(value, up, down):
    """Durations round up, closes round down, float noise does not add a tick."""
    assert to_ticks(value, 10.0, "up") == up
    assert to_ticks(value, 10.0, "down") == down


def test_infinite_values_become_the_unbounded_sentinel():
    """inf is a huge but safe integer, so sums cannot overflow int64."""
    assert to_ticks(np.inf, 100.0, "down") == UNBOUNDED_TICKS
    assert UNBOUNDED_TICKS * 1000 < np.iinfo(np.int64).max


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, np.nan])
def test_invalid_scale_is_rejected(bad):
    """A scale must be a finite positive number."""
    with pytest.raises(ValueError, match="ticks_per"):
        TickScale(ticks_per_s=bad, ticks_per_m=1.0)


def test_nan_and_bad_rounding_are_rejected():
    """NaN cannot be scaled; an unknown rounding mode is named."""
    with pytest.raises(ValueError, match="NaN"):
        to_ticks(np.nan, 10.0, "up")
    with pytest.raises(ValueError, match="rounding"):
        to_ticks(1.0, 10.0, "sideways")  # type: ignore[arg-type]


@pytest.mark.parametrize("rel", ["solomon_100/rc101.txt", "cordeau_pr01_10/pr01.txt"])
def test_truncated_benchmark_distances_stay_exact(optw_dir, rel):
    """Benchmark distances (k / 10**decimals) scale to the integers k in either direction."""
    inst = read_optw(optw_dir / rel)
    scale = scale_for(inst)
    assert scale.ticks_per_m == 10 ** inst.meta["distance_decimals"]
    up = scale.distance_ticks(inst.distance_m, "up")
    down = scale.distance_ticks(inst.distance_m, "down")
    np.testing.assert_array_equal(up, down)
    np.testing.assert_allclose(scale.metres(up), inst.distance_m, rtol=0, atol=1e-9)
    # windows and service times are integers in these files: exact too
    for arr in (inst.node_open_s, inst.node_close_s, inst.node_service_s):
        np.testing.assert_array_equal(scale.time_ticks(arr, "up"), scale.time_ticks(arr, "down"))


def test_default_scale_for_a_geometric_instance():
    """Non-benchmark instances get centisecond and centimetre ticks."""
    scale = scale_for(random_instance(0))
    assert (scale.ticks_per_s, scale.ticks_per_m) == (100.0, 100.0)
