"""Tests of ground.scene: what the static scene, plans and coverage log, on a memory sink."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from ground import paths
from ground.geometry import FaultWindow, SceneGeometry
from ground.scene import (
    COVERAGE_COLORS,
    TERRAIN_RADIUS_FACTOR,
    log_coverage,
    log_coverage_mesh,
    log_plan,
    log_prepared,
    log_wire_plan,
    map_xy,
    scene_wall,
)
from ground.sink import MemorySink
from ground.synthetic import cylinder_geometry, synthetic_mission


@pytest.fixture(scope="module")
def geom() -> SceneGeometry:
    return cylinder_geometry(n_around=8, n_down=2, n_sites=8, n_divisions=4)


def _is_edge(geom: SceneGeometry, a: int, b: int) -> bool:
    e = {tuple(sorted(map(int, x))) for x in geom.traverse_edges}
    return tuple(sorted((a, b))) in e


def _site_of(geom: SceneGeometry, xy: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(geom.site_xyz_m[:, :2] - xy[:2], axis=1)))


def test_static_patch_meshes_carry_no_colours(geom):
    """Static patch meshes have no colours (static data would hide every later colour)."""
    s = MemorySink()
    log_prepared(s, geom, rovers=["r1"])
    for path in (paths.LIGHTING, paths.coverage("r1")):
        (static,) = [r for r in s.of("mesh", path) if r.static]
        assert static.data["vertex_colors"] is None and static.data["color"] is None, path
    assert all(not r.static for r in s.of("mesh_colors"))


def test_log_prepared_logs_one_sun_lighting_and_wall_per_division(geom):
    """Sun, map spoke, lighting colours and lighting wall: one row per division start."""
    s = MemorySink()
    log_prepared(s, geom)
    starts = [k * geom.division_length_s for k in range(geom.n_divisions)]
    for kind, path in (("arrows", paths.SUN), ("lines", paths.MAP_SUN),
                       ("mesh_colors", paths.LIGHTING), ("image", paths.WALL_LIGHTING)):
        assert [r.mission_s for r in s.of(kind, path)] == starts, path


def test_sites_are_labelled_on_demand(geom):
    """Site labels are kept (for hovering) but not drawn all at once."""
    s = MemorySink()
    log_prepared(s, geom)
    for path in (paths.SITES, paths.MAP_SITES):
        (r,) = s.of("points", path)
        assert r.data["labels"] == list(geom.site_names) and r.data["show_labels"] is False


def test_terrain_is_cropped_to_the_pit(geom):
    """The terrain drawn stays within a few rim radii of the pit axis."""
    s = MemorySink()
    log_prepared(s, geom)
    (pit,) = s.of("mesh", paths.PIT)
    r = np.linalg.norm(pit.data["vertices_m"][:, :2], axis=1)
    assert r.max() <= TERRAIN_RADIUS_FACTOR * geom.rim_radius_m + 1e-9
    assert len(pit.data["faces"]) > 0


def test_patches_stand_off_the_wall(geom):
    """Patch meshes sit a little out of the rock, along the patch normals (no z-fighting)."""
    s = MemorySink()
    log_prepared(s, geom, rovers=["r1"])
    (cov,) = [r for r in s.of("mesh", paths.coverage("r1")) if r.static]
    v = cov.data["vertices_m"].reshape(-1, 4, 3)
    moved = v - geom.patch_corners_m
    along = np.einsum("pcj,pj->pc", moved, geom.normals())
    assert (along > 0.01).all()


def test_coverage_colours_follow_the_states(geom):
    """The 3-D colours and the wall picture both take each patch's state colour."""
    s = MemorySink()
    state = np.array([0, 1, 2] + [0] * (geom.n_patches - 3))
    log_coverage(s, geom, "r1", state, model_value_pct=12.5)
    colors = s.of("mesh_colors", paths.coverage("r1"))[0].data["vertex_colors"]
    assert_array_equal(colors[8], COVERAGE_COLORS[2])
    picture = s.of("image", paths.wall_coverage("r1"))[0].data["rgb"]
    wall = scene_wall(geom)
    assert_array_equal(picture[wall.label == 2][0], COVERAGE_COLORS[2])
    assert s.of("scalar", paths.value("r1", "achieved"))[0].data["value"] == 12.5


def test_coverage_mesh_starts_grey_at_time_zero(geom):
    """A rover's coverage starts as 'no view' colours on the timeline, at mission time 0."""
    s = MemorySink()
    log_coverage_mesh(s, geom, "r1")
    (first,) = s.of("mesh_colors", paths.coverage("r1"))
    assert first.mission_s == 0.0
    assert_array_equal(np.unique(first.data["vertex_colors"], axis=0), COVERAGE_COLORS[:1])


def test_plan_route_follows_the_traverse_graph(geom):
    """A plan's route joins sites by traverse edges only, never a chord across the pit."""
    s = MemorySink()
    log_plan(s, geom, "r1", 3, [4, 2], [100.0, 200.0], from_site=0)
    (route,) = s.of("lines", paths.plan("r1"))
    assert route.plan_version == 3
    sites = [_site_of(geom, p) for p in route.data["strips_m"][0]]
    assert sites[0] == 0 and sites[-1] == 2 and 4 in sites
    assert all(_is_edge(geom, a, b) for a, b in zip(sites, sites[1:], strict=False))
    (on_map,) = s.of("lines", paths.map_plan("r1"))
    assert_array_equal(on_map.data["strips_m"][0], map_xy(route.data["strips_m"][0]))


def test_map_has_north_up():
    """On the map, north is up: site-frame north becomes negative image y."""
    assert_array_equal(map_xy(np.array([[3.0, 5.0, 1.0]])), [[3.0, -5.0]])


def test_plan_recording_has_no_plan_version_and_rays_beside_the_camera(geom):
    """A plan recording: no plan_version stamps; rays never under the pinhole entity."""
    plan = next(m for _, k, m in synthetic_mission(geom, n_visits=3, seed=8) if k == "plan")
    s = MemorySink()
    states = [(np.full(geom.n_patches, i % 3), 10.0 * i) for i in range(len(plan.visits))]
    log_wire_plan(s, geom, plan, coverage_after_visit=states)
    assert all(r.plan_version is None for r in s.records)
    cam = paths.planned_camera("r1")
    assert len(s.of("camera", cam)) == sum(len(v.images) for v in plan.visits) > 0
    assert not any(r.path.startswith(cam + "/") for r in s.records)
    assert s.of("lines", paths.planned_rays("r1"))
    colour_rows = s.of("mesh_colors", paths.coverage("r1"))
    assert [r.mission_s for r in colour_rows] == [0.0] + [v.depart_s for v in plan.visits]


def test_wire_plan_with_unknown_sites_is_refused(geom):
    """A plan naming a site the scene lacks is an error naming the site."""
    plan = next(m for _, k, m in synthetic_mission(geom, n_visits=2, seed=8) if k == "plan")
    visits = tuple(v.model_copy(update={"site": "nowhere"}) for v in plan.visits)
    with pytest.raises(ValueError, match="nowhere"):
        log_wire_plan(MemorySink(), geom, plan.model_copy(update={"visits": visits}))


def test_fault_windows_become_track_states(geom):
    """Fault windows are states on one track, overlapping ones named together."""
    s = MemorySink()
    faults = [FaultWindow("blackout", 100.0, 900.0), FaultWindow("rover_slow", 500.0, 1500.0)]
    log_prepared(s, geom, rovers=["r1"], faults=faults)
    rows = s.of("state", paths.track("r1", "faults"))
    assert [(r.mission_s, r.data["state"]) for r in rows] == [
        (100.0, "blackout"), (500.0, "blackout+rover_slow"), (900.0, "rover_slow"),
        (1500.0, "")]
