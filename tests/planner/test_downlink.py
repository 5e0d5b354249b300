"""The downlink queue model (planner.downlink): FIFO arrival, storage, windows, degraded links."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.downlink import Link, Queue, degraded, downlink_of
from planner.plan import Visit


def _link(*windows):
    s, e, r = zip(*windows, strict=True) if windows else ((), (), ())
    return Link.of(np.array(s, dtype=float), np.array(e, dtype=float), np.array(r, dtype=float))


def _budget(inst, size_B, storage_B, windows):
    """``inst`` with every image ``size_B`` bytes, a storage and ``(start, end, B/s)`` windows."""
    from dataclasses import replace

    s, e, r = (np.array(x, dtype=float) for x in (zip(*windows, strict=True) if windows
                                                  else ((), (), ())))
    return replace(inst, image_size_B=np.full(inst.n_images, float(size_B)),
                   storage_B=float(storage_B), downlink_start_s=s, downlink_end_s=e,
                   downlink_rate_B_per_s=r, downlink_via=np.zeros(s.size, dtype=np.int64))


def test_capacity_is_piecewise_linear_and_its_inverse_is_the_first_moment():
    """C(t) grows at each window's rate and stays flat between; C^-1 gives the first moment."""
    link = _link((10.0, 20.0, 2.0), (30.0, 40.0, 1.0))
    assert link.total_B == pytest.approx(30.0)
    assert [link.capacity_B(t) for t in (0, 10, 15, 20, 25, 35, 50)] == \
        pytest.approx([0, 0, 10, 20, 20, 25, 30])
    assert link.time_of_capacity_s(20.0) == pytest.approx(20.0)  # the end, not the next start
    assert link.time_of_capacity_s(25.0) == pytest.approx(35.0)
    assert link.time_of_capacity_s(30.5) == math.inf


def test_fifo_arrival_waits_for_everything_ahead():
    """Two 10 B images stored at 0 and 5 over a 1 B/s window from 10 s: the first arrives at
    20 s, the second at 30 s, whatever order they were stored within the queue."""
    link = _link((10.0, 100.0, 1.0))
    q = Queue(0.0, 0.0).add(link, 0.0, 10.0)
    assert q.arrival_s(link) == pytest.approx(20.0)
    q = q.add(link, 5.0, 10.0)
    assert q.backlog_B == pytest.approx(20.0)
    assert q.arrival_s(link) == pytest.approx(30.0)
    # during the window the backlog drains at its rate
    assert q.at(link, 15.0).backlog_B == pytest.approx(15.0)


def test_no_window_means_nothing_arrives():
    """Without windows (or after the last one) an image never arrives."""
    assert Queue(0.0, 0.0).add(_link(), 1.0, 5.0).arrival_s(_link()) == math.inf
    link = _link((0.0, 10.0, 1.0))
    assert Queue(0.0, 0.0).add(link, 20.0, 1.0).arrival_s(link) == math.inf


def test_downlink_of_a_plan_marks_the_first_overflow_and_the_arrivals(hand_instance):
    """Three 4 B images with 8 B of storage and no window before the third: the third
    overflows; with a window sending the first image in time, none does."""
    inst = _budget(hand_instance, 4.0, 8.0, [(200.0, 210.0, 1.0)])
    visits = [Visit(0, 10.0, 10.0, 20.0), Visit(1, 40.0, 40.0, 50.0)]  # images 0 | 1, 2
    dl = downlink_of(inst, visits)
    np.testing.assert_array_equal(dl.image, [0, 1, 2])
    np.testing.assert_allclose(dl.stored_s, [20.0, 45.0, 50.0])
    assert dl.overflow == 2
    np.testing.assert_allclose(dl.storage_B, [4.0, 8.0, 12.0])
    # the 10 B window sends the first two images; the third never gets home
    np.testing.assert_allclose(dl.arrive_s, [204.0, 208.0, math.inf])
    roomy = _budget(hand_instance, 4.0, 8.0, [(21.0, 25.0, 1.0), (200.0, 210.0, 1.0)])
    assert downlink_of(roomy, visits).overflow == -1


def test_degraded_link_loses_what_the_fault_covers():
    """A lost span removes its capacity; a rate factor scales it; outside nothing changes."""
    link = _link((0.0, 10.0, 2.0), (20.0, 30.0, 2.0))
    lost = degraded(link, [(18.0, 35.0, 0.0)])
    assert lost.total_B == pytest.approx(20.0)
    half = degraded(link, [(5.0, 25.0, 0.5)])
    assert half.total_B == pytest.approx(10 + 5 + 5 + 10)
    assert degraded(link, []).total_B == pytest.approx(link.total_B)


@pytest.mark.parametrize(("windows", "says"), [
    ([(10.0, 5.0, 1.0)], "must be after start"),
    ([(0.0, 5.0, -1.0)], "must be > 0"),
    ([(0.0, 5.0, 1.0), (4.0, 8.0, 1.0)], "disjoint"),
])
def test_bad_windows_are_refused_with_the_reason(windows, says):
    """A window ending before it starts, a non-positive rate, overlapping windows: errors."""
    with pytest.raises(ValueError, match=says):
        _link(*windows)


def test_instance_validates_its_budget(hand_instance):
    """An instance refuses sizes of the wrong shape and a storage of zero bytes."""
    from dataclasses import replace

    with pytest.raises(ValueError, match="image_size_B has shape"):
        replace(hand_instance, image_size_B=np.ones(2), storage_B=10.0)
    with pytest.raises(ValueError, match="storage_B must be > 0"):
        _budget(hand_instance, 1.0, 0.0, [])


def test_budget_survives_the_npz_round_trip(hand_instance, tmp_path):
    """save_instance / load_instance keep the data budget; an old file has none."""
    from planner.problem import load_instance, save_instance

    inst = _budget(hand_instance, 4.0, 8.0, [(200.0, 210.0, 1.0)])
    back = load_instance(save_instance(inst, tmp_path / "i.npz"))
    assert back.has_data_budget and back.storage_B == 8.0
    np.testing.assert_array_equal(back.downlink_end_s, [210.0])
    plain = load_instance(save_instance(hand_instance, tmp_path / "p.npz"))
    assert not plain.has_data_budget and plain.storage_B == math.inf


