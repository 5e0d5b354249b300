"""Tests of ground.sink (memory and null sinks) and the scene helpers that feed them."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from ground import paths
from ground.scene import (
    COVERAGE_COLORS,
    NO_VIEW,
    SINGLE_VIEW,
    STEREO_PAIR,
    MissionLogger,
    SceneGeometry,
    camera_axes,
    coverage_states,
    log_coverage,
    log_mission_messages,
    log_plan,
    log_prepared,
    patch_mesh,
)
from ground.sink import MemorySink, NullSink, TelemetrySink
from ground.synthetic import cylinder_geometry, synthetic_mission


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


def test_log_prepared_logs_static_scene_and_one_sun_per_division(geom):
    """Pit and sites are static; sun and lighting have one row per division."""
    s = MemorySink()
    log_prepared(s, geom)
    assert s.of("mesh", paths.PIT)[0].static
    assert s.of("points", paths.SITES)[0].data["labels"] == list(geom.site_names)
    suns = s.of("arrows", paths.SUN)
    assert [r.mission_s for r in suns] == [k * geom.division_length_s for k in range(4)]
    assert len(s.of("mesh_colors", paths.LIGHTING)) == geom.n_divisions


def test_log_coverage_and_plan(geom):
    """Coverage colours follow the states; a plan draws its route from the given start."""
    s = MemorySink()
    state = np.array([0, 1, 2] + [0] * (geom.n_patches - 3))
    log_coverage(s, "r1", state, model_value_pct=12.5)
    colors = s.of("mesh_colors", paths.coverage("r1"))[0].data["vertex_colors"]
    assert_array_equal(colors[8], COVERAGE_COLORS[2])
    assert s.of("scalar", paths.metric("r1", "model_value/now"))[0].data["value"] == 12.5
    log_plan(s, geom, "r1", 3, [1, 2], [100.0, 200.0], from_site=0)
    route = s.of("lines", paths.plan("r1"))[0]
    assert route.plan_version == 3
    assert_allclose(route.data["strips_m"][0][:, :2], geom.site_xyz_m[[0, 1, 2], :2])


def test_mission_logger_counts_match_the_messages(geom):
    """One frustum per accepted image, one plan row per plan, one colour row per coverage."""
    msgs = synthetic_mission(geom, n_visits=12, reject_prob=0.6, replan_every=4, seed=3)
    s = MemorySink()
    logger = log_mission_messages(s, geom, msgs)
    accepted = sum(1 for _, k, m in msgs if k == "image" and any(p.accepted for p in m.patches))
    rejected = sum(1 for _, k, m in msgs if k == "image") - accepted
    assert logger.images("r1") == (accepted, rejected)
    assert rejected > 0  # the seed makes some images fail entirely
    assert len(s.of("camera", paths.IMAGES)) == accepted
    assert len(s.of("lines", paths.plan("r1"))) == sum(1 for _, k, _ in msgs if k == "plan")
    assert len(s.of("mesh_colors", paths.coverage("r1"))) == sum(
        1 for _, k, _ in msgs if k == "coverage")
    latencies = s.of("scalar", paths.metric("r1", "replan_latency_s"))
    assert len(latencies) == sum(1 for _, k, m in msgs if k == "event" and m.kind == "replan")
    # time never runs backwards for the rover's own messages
    times = [r.mission_s for r in s.of("points", paths.position("r1"))]
    assert times == sorted(times)


def test_mission_logger_warns_on_unknown_site(geom):
    """A state naming a site the scene does not have becomes a warning, not a crash."""
    s = MemorySink()
    logger = MissionLogger(s, geom, log_scene=False)
    logger.handle("r1", "state", {"t_s": 5.0, "site": "nowhere", "mode": "idle"})
    assert s.of("text", paths.events("r1"))[0].data["level"] == "WARN"


def test_mission_logger_drops_duplicates(geom):
    """A re-sent report (same sender and seq) is counted once: one frustum per image."""
    msgs = synthetic_mission(geom, n_visits=4, reject_prob=0.0, seed=7)
    images = [t for t in msgs if t[1] == "image"]
    s = MemorySink()
    logger = log_mission_messages(s, geom, msgs + images)  # every image report arrives twice
    assert logger.duplicates == len(images)
    assert len(s.of("camera", paths.IMAGES)) == len(images)


def test_log_wire_plan_draws_route_images_and_coverage(geom):
    """A plan recording: one route row, one planned frustum per image, coverage per visit."""
    from ground.scene import log_wire_plan

    plan = next(m for _, k, m in synthetic_mission(geom, n_visits=3, seed=8) if k == "plan")
    s = MemorySink()
    states = [(np.full(geom.n_patches, i % 3), 10.0 * i) for i in range(len(plan.visits))]
    log_wire_plan(s, geom, plan, coverage_after_visit=states)
    assert len(s.of("lines", paths.plan("r1"))) == 1
    n_images = sum(len(v.images) for v in plan.visits)
    assert n_images > 0
    assert len(s.of("camera", f"{paths.ROVERS}/r1/planned_camera")) == n_images
    colour_rows = s.of("mesh_colors", paths.coverage("r1"))
    assert len(colour_rows) == len(plan.visits)
    assert [r.mission_s for r in colour_rows] == [v.depart_s for v in plan.visits]
