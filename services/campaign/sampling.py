"""The points of a campaign: every combination of the axes' values (grid), the axes zipped
(list), or ``n`` seeded random draws (random: a value of each listed axis, or uniform between
an axis's ``low`` and ``high``). The order is fixed by the file, so a point's index names the
same point on every engine and after every resume."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from services.campaign.spec import Axis, Campaign


def _draw(axis: Axis, rng: np.random.Generator) -> Any:
    if axis.values:
        return axis.values[int(rng.integers(len(axis.values)))]
    assert axis.low is not None and axis.high is not None
    if axis.integer:
        return int(rng.integers(int(axis.low), int(axis.high) + 1))
    return float(rng.uniform(axis.low, axis.high))


def points(campaign: Campaign) -> list[dict[str, Any]]:
    """The campaign's points in table order, each ``{axis path: value}``."""
    axes = campaign.axes
    if campaign.method == "grid":
        return [dict(zip(campaign.axis_paths, combo, strict=True))
                for combo in itertools.product(*(a.values for a in axes))]
    if campaign.method == "list":
        return [dict(zip(campaign.axis_paths, combo, strict=True))
                for combo in zip(*(a.values for a in axes), strict=True)]
    assert campaign.n is not None
    # one generator per axis: adding an axis does not change the others' draws
    rngs = [np.random.default_rng([campaign.sampling_seed, i]) for i in range(len(axes))]
    return [{a.path: _draw(a, rng) for a, rng in zip(axes, rngs, strict=True)}
            for _ in range(campaign.n)]
