"""Tests for services.pipeline.prepare: stages, cache, content hash, geometry, unreachable sites."""

import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from schemas.scenario import load_scenario
from services.pipeline.errors import UserError
from services.pipeline.prepare import STAGES, prepare, scenario_hash

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


def tiny_data() -> dict:
    return tomllib.loads((SCENARIOS / "tiny.toml").read_text())


def write(tmp_path, data, name="s.toml"):
    p = tmp_path / name
    p.write_text(tomli_w.dumps(data))
    return p


def test_stages_run_in_order_and_cache_hits(tmp_path):
    """A cold run reports every stage in order; the second run comes from the cache, same instance."""
    events = []
    cold = prepare(SCENARIOS / "tiny.toml", cache_dir=tmp_path, on_stage=events.append)
    assert not cold.from_cache
    assert [e.stage for e in events if e.status == "done"] == list(STAGES)
    assert set(cold.stage_s) == set(STAGES)
    warm = prepare(SCENARIOS / "tiny.toml", cache_dir=tmp_path, on_stage=events.append)
    # loaded, not recomputed: one cache event and no stage ran again (the speed is a benchmark,
    # `skylight bench prepare`, not a timed test)
    assert warm.from_cache
    assert [e.status for e in events[-1:]] == ["cache"]
    assert sum(e.status == "done" for e in events) == len(STAGES)
    assert warm.instance.input_hash == cold.instance.input_hash
    np.testing.assert_array_equal(warm.instance.view_ratings_deg, cold.instance.view_ratings_deg)
    np.testing.assert_array_equal(warm.geometry.mesh_faces, cold.geometry.mesh_faces)
    assert warm.summary["nodes"] == cold.summary["nodes"]
    again = prepare(SCENARIOS / "tiny.toml", cache_dir=tmp_path, use_cache=False)
    assert not again.from_cache


def test_hash_follows_content(tmp_path):
    """Changing a value changes the hash; moving whitespace or comments does not."""
    d = tiny_data()
    a = scenario_hash(load_scenario(write(tmp_path, d, "a.toml")))
    b = scenario_hash(load_scenario(SCENARIOS / "tiny.toml"))
    assert a == b
    d["camera"]["imaging_time_s"] = 61.0
    assert scenario_hash(load_scenario(write(tmp_path, d, "c.toml"))) != a


def test_hash_includes_referenced_file_bytes(tmp_path):
    """Editing a referenced file (here a meta-kernel) changes the hash."""
    mk = tmp_path / "k.tm"
    mk.write_text("KPL/MK\n")
    d = tiny_data()
    d["sun"] = {"model": "spice", "meta_kernel": "k.tm"}
    path = write(tmp_path, d)
    h1 = scenario_hash(load_scenario(path))
    mk.write_text("KPL/MK\n\\begindata\n")
    assert scenario_hash(load_scenario(path)) != h1


def test_hash_does_not_depend_on_where_the_checkout_lies(tmp_path):
    """The same scenario and referenced file in two folders hash alike (a plan made in one
    checkout is accepted in another); renaming the file still changes the hash."""
    hashes = []
    for folder, kernel in (("one", "k.tm"), ("two/deeper", "k.tm"), ("three", "other.tm")):
        where = tmp_path / folder
        where.mkdir(parents=True)
        (where / kernel).write_text("KPL/MK\n")
        d = tiny_data()
        d["sun"] = {"model": "spice", "meta_kernel": kernel}
        hashes.append(scenario_hash(load_scenario(write(where, d))))
    assert hashes[0] == hashes[1] != hashes[2]


def test_geometry_is_consistent_with_instance(tiny_prepared):
    """The geometry arrays match the instance's sizes (patches, sites, divisions)."""
    g, inst = tiny_prepared.geometry, tiny_prepared.instance
    p, l_, k = inst.n_patches, inst.n_sites, inst.n_divisions
    assert g.patch_centre_m.shape == (p, 3) and g.patch_corners_m.shape == (p, 4, 3)
    assert g.incidence_deg.shape == (k, p) and g.sun_in_site.shape == (k, 3)
    assert g.site_xyz_m.shape == (l_, 3) and g.site_names == inst.site_names
    np.testing.assert_allclose(np.linalg.norm(g.sun_in_site, axis=1), 1.0)
    assert g.mesh_faces.max() < g.mesh_vertices_m.shape[0]
    # every qualifying view is a visible pair
    vis = set(zip(g.vis_site.tolist(), g.vis_patch.tolist(), strict=True))
    for n in range(inst.n_nodes):
        for v in range(*inst.views_of(n).indices(inst.n_views)):
            assert (int(inst.node_site[n]), int(inst.view_patch[v])) in vis


def test_unreachable_site_is_reported(tmp_path):
    """A site with no traverse edge to the start is a warning and gets no node."""
    d = tiny_data()
    d["sites"] = {"kind": "list", "sites": [
        {"name": "A", "x_m": 0.0, "y_m": 31.0}, {"name": "B", "x_m": 15.0, "y_m": 28.0},
        {"name": "FAR", "x_m": 0.0, "y_m": -31.0}]}
    d["rover"]["start_site"] = "A"
    d["traverse"] = {"neighbour_radius_m": 20.0}
    events = []
    prep = prepare(write(tmp_path, d), cache_dir=tmp_path / "c", on_stage=events.append)
    assert prep.summary["sites"]["unreachable"] == ["FAR"]
    assert any(e.status == "warning" and "FAR" in e.message for e in events)
    far = prep.instance.site_names.index("FAR")
    assert far not in prep.instance.node_site
    # the warning is repeated from the cache
    events.clear()
    again = prepare(write(tmp_path, d), cache_dir=tmp_path / "c", on_stage=events.append)
    assert again.from_cache and any(e.status == "warning" and "FAR" in e.message for e in events)


def test_errors_are_user_errors(tmp_path):
    """A bad scenario raises UserError (not a pydantic or planner exception)."""
    d = tiny_data()
    d["rover"]["start_site"] = "nope"
    with pytest.raises(UserError, match="rover.start_site"):
        prepare(write(tmp_path, d), cache_dir=tmp_path)


@pytest.mark.slow
@pytest.mark.timed
@pytest.mark.parametrize("name", ["lacus_mortis.toml", "tranquillitatis.toml"])
def test_reference_prepares_fast(tmp_path, name):
    """The reference scenario prepares cold in under 5 s and from cache in under 0.5 s."""
    t0 = time.perf_counter()
    prep = prepare(SCENARIOS / name, cache_dir=tmp_path)
    assert time.perf_counter() - t0 < 5.0
    assert 1000 <= prep.instance.n_patches <= 2500 and prep.instance.n_nodes > 0
    t0 = time.perf_counter()
    assert prepare(SCENARIOS / name, cache_dir=tmp_path).from_cache
    assert time.perf_counter() - t0 < 0.5


def test_vertical_view_rating_and_label_weights(tmp_path, tiny_instance):
    """view_v_deg thresholds add a third rating; a label weight scales that label's scores."""
    base = tiny_instance
    d = tiny_data()
    d["thresholds"]["view_v_deg"] = {"abs_deg": [-90.0, 90.0], "rel_deg": [0.0, 180.0]}
    d["scores"]["label_weights"] = {"wall": 2.0}
    inst = prepare(write(tmp_path, d), cache_dir=tmp_path).instance
    assert inst.rating_names == ("view_h_deg", "incidence_deg", "view_v_deg")
    assert inst.view_ratings_deg.shape == (inst.n_views, 3)
    # thresholds that let every vertical angle through keep the same views, at twice the score
    assert inst.n_views == base.n_views
    np.testing.assert_allclose(inst.best_score, 2.0 * base.best_score)


def _prepare_with(tmp_path, **tables):
    d = tiny_data()
    d.update(tables)
    return prepare(write(tmp_path, d), cache_dir=tmp_path / "c")


def test_explicit_sites_and_edges(tmp_path):
    """Named sites with explicit edges and lengths give Dijkstra sums of those lengths."""
    sites = {"kind": "list", "sites": [{"name": "A", "x_m": 0.0, "y_m": 31.0},
                                       {"name": "B", "x_m": 22.0, "y_m": 22.0},
                                       {"name": "C", "x_m": 31.0, "y_m": 0.0}]}
    rover = dict(tiny_data()["rover"], start_site="A")
    traverse = {"edges": [["A", "B"], ["B", "C"]], "edge_lengths_m": [30.0, 40.0]}
    inst = _prepare_with(tmp_path, sites=sites, rover=rover, traverse=traverse).instance
    a, b, c = (inst.site_names.index(n) for n in "ABC")
    assert inst.distance_m[a, b] == pytest.approx(30.0)
    assert inst.distance_m[a, c] == pytest.approx(70.0)
    assert inst.start_site == a


def test_outline_prior_in_local_metres(tmp_path):
    """An outline in site metres (an octagon of radius 25 m) extrudes and prepares."""
    ang = np.radians(np.arange(0, 360, 45) + 22.5)
    outline = [[25.0 * np.sin(t), 25.0 * np.cos(t)] for t in ang]
    prep = _prepare_with(tmp_path, prior={"kind": "outline", "outline_xy_m": outline,
                                           "depth_m": 10.0, "floor": False})
    assert prep.instance.n_patches > 0 and prep.instance.n_nodes > 0
    np.testing.assert_allclose(np.hypot(*prep.geometry.rim_xy_m.T).max(), 25.0, rtol=0.02)


def test_dem_prior(tmp_path):
    """A GeoTIFF heightfield pit (written here with tifffile) prepares to an instance."""
    import tifffile

    n, pixel = 81, 1.0
    x = (np.arange(n) + 0.5) * pixel
    gx, gy = np.meshgrid(x, x)
    height = np.where(np.hypot(gx - n / 2, gy - n / 2) < 25.0, 1490.0, 1500.0).astype(np.float32)
    tifffile.imwrite(tmp_path / "pit.tif", height, extratags=[
        (33550, "d", 3, (pixel, pixel, 0.0), True),
        (33922, "d", 6, (0.0, 0.0, 0.0, 500_000.0, 4_760_000.0, 0.0), True)])
    prep = _prepare_with(tmp_path, prior={"kind": "dem", "file": "pit.tif"},
                         patches={"size_m": 4.0, "include_floor": True})
    assert prep.instance.n_patches > 0
    assert prep.geometry.patch_depth_m.max() == pytest.approx(10.0, abs=0.5)  # the floor


@pytest.mark.parametrize("update", [{"lighting_rule": "centre"}, {"lighting_rule": "whole"},
                                    {"lighting_step_deg": 2.0}, {"lighting_keep_share": 0.9}])
def test_lighting_rule_is_part_of_the_hash(tmp_path, update):
    """Another lighting rule (or sampling) is another instance: the cache key changes, and the
    instance says which rule made it."""
    path = SCENARIOS / "tiny.toml"
    s = load_scenario(path)
    other = s.model_copy(update={"sun": s.sun.model_copy(update=update)})
    assert scenario_hash(other) != scenario_hash(s)
    a = prepare(path, cache_dir=tmp_path)
    b = prepare(path, cache_dir=tmp_path, scenario=other)
    assert not b.from_cache and a.instance.input_hash != b.instance.input_hash
    assert a.instance.meta["image_time_rule"] == "clipped"
    assert b.instance.meta["image_time_rule"] == update.get("lighting_rule", "clipped")
