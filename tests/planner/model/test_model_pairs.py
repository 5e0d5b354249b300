"""Which images to match: footprints on the prior, and the pairs whose footprints overlap."""

from __future__ import annotations

import numpy as np
import pytest

from planner.model.camera import Intrinsics
from planner.model.pairs import PairParams, image_footprints, overlapping_pairs


def _fp(*xs):
    return [np.asarray(x, dtype=np.int64) for x in xs]


def test_disjoint_footprints_are_never_matched():
    """Images of disjoint wall from different sites make no pair; overlapping ones do."""
    feet = _fp([0, 1, 2, 3], [10, 11, 12], [2, 3, 4, 5])
    pairs = overlapping_pairs(feet, np.array([0, 1, 2]))
    assert pairs == [(0, 2)]


def test_a_small_overlap_share_is_not_enough_across_sites_but_is_within_one():
    """One shared patch of twenty is below a 10 % share between sites; within one site's
    pan/tilt grid any shared patch keeps the pair."""
    a, b = list(range(20)), list(range(19, 39))
    assert overlapping_pairs(_fp(a, b), np.array([0, 1])) == []
    assert overlapping_pairs(_fp(a, b), np.array([3, 3])) == [(0, 1)]
    assert overlapping_pairs(_fp(a, b), np.array([0, 1]), PairParams(min_share=0.0)) == [(0, 1)]


def test_a_chain_of_overlaps_gives_its_links_only():
    """A strip of images each overlapping the next by half gives the chain, not all pairs."""
    feet = _fp(*[list(range(4 * k, 4 * k + 8)) for k in range(6)])
    pairs = overlapping_pairs(feet, np.arange(6))
    assert pairs == [(k, k + 1) for k in range(5)]


@pytest.mark.parametrize("bad", [dict(min_shared=0), dict(min_share=1.5), dict(margin_px=-1.0)])
def test_bad_pair_params_are_refused(bad):
    """Out-of-range parameters are a ValueError."""
    with pytest.raises(ValueError):
        PairParams(**bad)


def test_a_footprint_holds_what_the_camera_points_at():
    """A camera at the origin aimed north (pan 0, level) sees the patch 20 m north of it and
    not the one 20 m south, nor one north that faces away, nor one out of range."""
    intr = Intrinsics.from_fov(40.0, 30.0, 320, 240)
    centres = np.array([[0.0, 20.0, 0.0], [0.0, -20.0, 0.0], [2.0, 20.0, 0.0],
                        [0.0, 90.0, 0.0]])
    normals = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    feet = image_footprints(np.zeros((1, 3)), np.array([0.0]), np.array([0.0]), np.array([0]),
                            intr, centres, normals, np.zeros(4, np.int64), np.arange(4),
                            max_range_m=60.0)
    assert feet[0].tolist() == [0]
    # a site that sees nothing on the prior has an empty footprint
    none = image_footprints(np.zeros((1, 3)), np.array([0.0]), np.array([0.0]), np.array([1]),
                            intr, centres, normals, np.zeros(4, np.int64), np.arange(4), 60.0)
    assert none[0].size == 0
