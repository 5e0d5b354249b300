"""Tests of ground.sink (memory and null sinks) and the scene helpers that feed them."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from ground.geometry import SceneGeometry
from ground.scene import (
    NO_VIEW,
    SINGLE_VIEW,
    STEREO_PAIR,
    camera_axes,
    coverage_states,
    patch_mesh,
)
from ground.sink import MemorySink, NullSink, TelemetrySink
from ground.synthetic import cylinder_geometry


@pytest.fixture(scope="module")
def geom() -> SceneGeometry:
    return cylinder_geometry(n_around=8, n_down=2, n_sites=4, n_divisions=4)


def _protocol_methods() -> dict[str, inspect.Signature]:
    return {name: inspect.signature(getattr(TelemetrySink, name)) for name in dir(TelemetrySink)
            if not name.startswith("_") and callable(getattr(TelemetrySink, name))}


@pytest.mark.parametrize("sink_type", [MemorySink, NullSink])
def test_sinks_satisfy_the_protocol(sink_type):
    """Each sink is a TelemetrySink, and every protocol method takes the protocol's arguments
    under the same names (or swallows them with ``*args, **kwargs``)."""
    sink = sink_type()
    assert isinstance(sink, TelemetrySink)
    methods = _protocol_methods()
    assert {"set_time", "log_mesh", "log_points", "log_camera", "close"} <= set(methods)
    for name, proto in methods.items():
        impl = inspect.signature(getattr(sink, name)).parameters
        kinds = {p.kind for p in impl.values()}
        for param in list(proto.parameters.values())[1:]:  # past self
            if param.kind is param.KEYWORD_ONLY:
                assert param.name in impl or param.VAR_KEYWORD in kinds, (name, param.name)
            else:
                assert param.name in impl or param.VAR_POSITIONAL in kinds, (name, param.name)


def test_memory_sink_stamps_records_with_the_latest_time():
    """Non-static records carry the time set before them; static ones carry none."""
    s = MemorySink()
    s.log_points("a", np.zeros((1, 3)), static=True)
    s.set_time(mission_s=10.0, plan_version=2)
    s.log_scalar("b", 1.0)
    s.set_time(mission_s=20.0)
    s.log_text("c", "hello", level="WARN")
    a, b, c = s.records
    assert a.static and a.mission_s is None
    assert (b.mission_s, b.plan_version) == (10.0, 2)
    assert (c.mission_s, c.plan_version, c.data["level"]) == (20.0, 2, "WARN")
    assert s.of("scalar", "b")[0].data["value"] == 1.0


def test_null_sink_accepts_everything_and_keeps_nothing():
    """A NullSink takes every call the protocol has, returns None and holds no state, where a
    MemorySink given the same calls records them."""
    calls = [("set_time", (), {"mission_s": 1.0}),
             ("log_camera", ("x", np.zeros(3), np.eye(3)),
              {"fov_h_deg": 60, "fov_v_deg": 40, "frustum_m": 1}),
             ("log_mesh_colors", ("x", np.zeros((4, 3), np.uint8)), {}),
             ("log_points", ("p", np.zeros((2, 3))), {}),
             ("log_scalar", ("s", 1.0), {}),
             ("log_text", ("t", "hello"), {}),
             ("flush", (), {}), ("close", (), {})]
    null, memory = NullSink(), MemorySink()
    for name, args, kw in calls:
        assert getattr(null, name)(*args, **kw) is None
        getattr(memory, name)(*args, **kw)
    assert vars(null) == {}
    assert {r.kind for r in memory.records} >= {"camera", "scalar", "text", "points"}


def test_patch_mesh_gives_each_patch_four_vertices_and_two_triangles():
    """Patch k owns vertices 4k..4k+3 and triangles 2k, 2k+1."""
    corners = np.arange(2 * 4 * 3, dtype=float).reshape(2, 4, 3)
    v, f = patch_mesh(corners)
    assert v.shape == (8, 3) and f.shape == (4, 3)
    assert_array_equal(f[2:], [[4, 5, 6], [4, 6, 7]])
    assert_allclose(v[4:], corners[1])


@pytest.mark.parametrize("pan, tilt, forward", [
    (0, 0, [0, 1, 0]), (90, 0, [1, 0, 0]), (180, -90, [0, 0, -1]), (270, 0, [-1, 0, 0])])
def test_camera_axes_point_forward_and_are_a_rotation(pan, tilt, forward):
    """The third column is the viewing direction; the matrix is a proper rotation."""
    m = camera_axes(pan, tilt)
    assert_allclose(m[:, 2], forward, atol=1e-12)
    assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)


def test_coverage_states_from_scores():
    """Score 0 -> no view, single score -> one view, above it -> stereo pair."""
    state = coverage_states(5, [0, 1, 3], [1, 3, 0], [0.5, 1.0, 0.0])
    assert_array_equal(state, [SINGLE_VIEW, STEREO_PAIR, NO_VIEW, NO_VIEW, NO_VIEW])


def test_coverage_states_reject_unknown_patches():
    """A patch index beyond the scene is an error that says so."""
    with pytest.raises(ValueError, match="patch 7"):
        coverage_states(5, [7], [1], [0.5])


def test_scene_geometry_checks_shapes(geom):
    """A malformed geometry names the offending field."""
    with pytest.raises(ValueError, match="site_xyz_m"):
        SceneGeometry(**{**geom.__dict__, "site_xyz_m": np.zeros((2, 3))})
