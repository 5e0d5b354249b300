"""Tests of ground.blueprint: the default layout frames the pit and builds for every use."""

from __future__ import annotations

import numpy as np
import pytest

from ground import paths
from ground.blueprint import default_blueprint, eye_controls, map_bounds
from ground.synthetic import cylinder_geometry


@pytest.fixture(scope="module")
def geom():
    return cylinder_geometry(radius_m=40.0, depth_m=30.0, n_sites=6, n_divisions=4)


def test_the_eye_is_above_the_rim_looking_into_the_pit(geom):
    """The 3-D camera starts above the rim, within a few pit radii, aimed below the rim."""
    e = eye_controls(geom)
    (eye,) = np.array(e.position.as_arrow_array().to_pylist())
    (target,) = np.array(e.look_target.as_arrow_array().to_pylist())
    assert eye[2] > geom.rim_radius_m / 2 and target[2] < 0
    assert np.linalg.norm(eye - target) < 4 * geom.rim_radius_m


def test_the_map_is_framed_on_the_rim(geom):
    """The map's bounds hold the rim with a margin for the sun spokes, not a kilometre."""
    (b,) = map_bounds(geom).range.as_arrow_array().to_pylist()
    half = (b["x_range"][1] - b["x_range"][0]) / 2
    assert geom.rim_radius_m < half < 2 * geom.rim_radius_m


@pytest.mark.parametrize("kind, live", [("mission", False), ("mission", True), ("plan", False)])
def test_default_blueprint_builds(geom, kind, live):
    """Mission, live and plan layouts build (and without a geometry too)."""
    assert default_blueprint(geom, kind=kind, live=live) is not None
    assert default_blueprint(None, kind=kind) is not None


def _time_series_origins(node) -> list[str]:
    import rerun.blueprint as rrb

    if isinstance(node, rrb.TimeSeriesView):
        return [str(node.origin)]
    return [o for child in getattr(node, "contents", None) or [] if not isinstance(child, str)
            for o in _time_series_origins(child)]


def test_the_storage_plot_comes_with_a_data_budget_only(geom):
    """A scenario with a [data] table gets the plot of the bytes stored on board; without
    one the layout has no empty plot for it."""
    with_budget = _time_series_origins(default_blueprint(geom, data_budget=True).root_container)
    without = _time_series_origins(default_blueprint(geom).root_container)
    assert paths.STORAGE in with_budget and paths.DISTANCE in with_budget
    assert paths.STORAGE not in without and paths.DISTANCE in without
