"""Tests for services.onboard.mission_state: the one builder of planner MissionStates in services."""

from __future__ import annotations

import numpy as np
import pytest

from services.onboard.mission_state import build_mission_state


def test_empty_state_has_the_instance_rating_columns():
    """No views still means a (0, Z) int32 ratings array and a (0,) int64 patch array."""
    st = build_mission_state(3, site=2)
    assert st.views_patch.shape == (0,) and st.views_patch.dtype == np.int64
    assert st.views_ratings_deg.shape == (0, 3) and st.views_ratings_deg.dtype == np.int32
    assert (st.t_s, st.site, st.visited_nodes) == (0.0, 2, frozenset())


def test_float_ratings_are_rounded_to_whole_degrees():
    """Ratings from JSON (floats) become whole degrees, rounded as the scheduler rounds them."""
    ratings = [[10.4, 10.6], [2.5, 3.5], [-0.6, 0.0]]
    st = build_mission_state(2, site=0, views_patch=[1, 2, 3], views_ratings_deg=ratings)
    expected = [[int(round(x)) for x in row] for row in ratings]
    assert st.views_ratings_deg.tolist() == expected
    assert st.views_patch.tolist() == [1, 2, 3]


def test_integer_arrays_are_shared_not_copied():
    """The scheduler's cached read-only arrays pass through without a copy."""
    patch = np.array([0, 1], dtype=np.int64)
    ratings = np.array([[1, 2], [3, 4]], dtype=np.int32)
    patch.flags.writeable = ratings.flags.writeable = False
    st = build_mission_state(2, site=0, views_patch=patch, views_ratings_deg=ratings)
    assert np.shares_memory(st.views_patch, patch)
    assert np.shares_memory(st.views_ratings_deg, ratings)


def test_scalars_and_nodes_are_plain_types():
    """numpy scalars and node ids of any integer type become float, int and a frozenset."""
    st = build_mission_state(1, site=np.int64(4), t_s=np.float32(12.5),
                             distance_travelled_m=np.float64(3.0), distance_in_division_m=1,
                             visited_nodes=[np.int32(7), 7, 8])
    assert type(st.site) is int and type(st.t_s) is float
    assert st.visited_nodes == frozenset({7, 8})
    assert all(type(n) is int for n in st.visited_nodes)


@pytest.mark.parametrize("patch, ratings, message", [
    ([1, 2], [[1.0, 2.0, 3.0]], "columns"),
    ([1], [[1.0, 2.0], [3.0, 4.0]], "differ in length"),
    ([1], [[1.0]], "columns"),
])
def test_mismatched_views_are_refused(patch, ratings, message):
    """Ratings without one column per rating name, or patches and ratings of different
    lengths, are refused with a ValueError that says which."""
    with pytest.raises(ValueError, match=message):
        build_mission_state(2, site=0, views_patch=patch, views_ratings_deg=ratings)


def test_negative_time_is_refused_by_the_planner_type():
    """The planner's own checks still apply to what the builder makes."""
    with pytest.raises(ValueError, match="t_s"):
        build_mission_state(2, site=0, t_s=-1.0)
