"""The model loop's commands as a user runs them: render, reconstruct, evaluate, model; the
[truth] table; the Rerun logging of images and clouds."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from PIL import Image

from ground.model_log import (
    CAMERAS,
    CLOUD,
    TRUTH,
    distance_colors,
    log_camera_images,
    log_model_vs_truth,
)
from ground.sink import MemorySink
from schemas.scenario import ScenarioError, load_scenario, scenario_dict
from services.commands.cli import main
from services.pipeline.errors import UserError

ROOT = Path(__file__).resolve().parents[3]
SCENARIOS = ROOT / "scenarios"
BUILTIN = sorted([*SCENARIOS.glob("*.toml"), *(SCENARIOS / "variants").glob("*.toml")])


@pytest.mark.parametrize("path", BUILTIN, ids=[p.stem for p in BUILTIN])
def test_every_builtin_scenario_has_a_truth(path):
    """Each built-in scenario and variant carries a [truth] table."""
    assert load_scenario(path).truth is not None


def test_truth_is_strict_and_left_out_of_the_instance_hash(tmp_path):
    """An unknown [truth] key is an error naming it; the truth and image size do not change
    the normalised scenario the instance hash is made from."""
    data = tomllib.loads((SCENARIOS / "tiny.toml").read_text())
    base = scenario_dict(load_scenario(SCENARIOS / "tiny.toml"))
    data["truth"]["roughnes_m"] = 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(data))
    with pytest.raises(ScenarioError, match=r"truth\.roughnes_m: unknown key"):
        load_scenario(bad)
    del data["truth"]["roughnes_m"]
    data["truth"]["seed"] = 12345
    data["camera"]["width_px"] = 640
    other = tmp_path / "other.toml"
    other.write_text(tomli_w.dumps(data))
    s = load_scenario(other)
    assert s.camera.width_px == 640 and s.truth.seed == 12345
    assert scenario_dict(s) == base
    data["truth"]["layer_thickness_m"] = [5.0, 1.0]
    other.write_text(tomli_w.dumps(data))
    with pytest.raises(ScenarioError, match="layer_thickness_m"):
        load_scenario(other)


@pytest.fixture(scope="module")
def small_scenario(tmp_path_factory):
    """tiny.toml at 256x192 pixels with a coarse truth, so a render takes a fraction of a second."""
    data = tomllib.loads((SCENARIOS / "tiny.toml").read_text())
    data["camera"].update(width_px=256, height_px=192)
    data["truth"]["mesh_step_m"] = 1.5
    folder = tmp_path_factory.mktemp("scn")
    path = folder / "tiny_small.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_render_writes_images_and_cameras(small_scenario, tmp_path, capsys):
    """skylight render writes one PNG per selected image and cameras.json with poses and sun."""
    cache = tmp_path / "cache"
    plan = tmp_path / "plan.json"
    assert main(["plan", str(small_scenario), "--solver", "greedy", "--out", str(plan),
                 "--cache-dir", str(cache), "--json"]) == 0
    capsys.readouterr()
    out = tmp_path / "img"
    assert main(["render", str(plan), "--scenario", str(small_scenario), "--out", str(out),
                 "--images", "0:2", "--cache-dir", str(cache), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["images"] == 2
    cams = json.loads((out / "cameras.json").read_text())
    assert len(cams["images"]) == 2 and cams["intrinsics"]["width_px"] == 256
    for rec in cams["images"]:
        img = np.asarray(Image.open(out / rec["name"]))
        assert img.shape == (192, 256) and img.dtype == np.uint8
        assert np.isclose(np.linalg.norm(rec["sun_in_site"]), 1.0)
        r = np.asarray(rec["site_from_cam"])
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
    assert len(cams["plan_patch_predicted"]) > 0


@pytest.mark.parametrize("argv, needle", [
    (["render", "missing.json", "--out", "x"], "no such plan file"),
    (["reconstruct", "no_such_folder", "--out", "x"], "no such folder"),
    (["evaluate", "no_such_model", "--truth", str(SCENARIOS / "tiny.toml")],
     "no such reconstruction report"),
])
def test_bad_inputs_are_clear_errors(argv, needle, tmp_path, capsys, monkeypatch):
    """Missing inputs end with exit code 2 and a message naming them, not a traceback."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


def test_reconstruct_of_unrelated_images_reports_why(tmp_path, capsys):
    """Images that do not belong together give a report per image and exit code 1."""
    rng = np.random.default_rng(1)
    for k in range(3):
        Image.fromarray(rng.integers(0, 255, (160, 160), dtype=np.uint8)).save(tmp_path / f"n{k}.png")
    est = tmp_path / "est.json"
    est.write_text(json.dumps({f"n{k}.png": [float(k), 0.0, 1.5] for k in range(3)}))
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "rec"), "--no-dense",
                 "--pose-estimates", str(est)]) == 1
    out = capsys.readouterr().out
    assert "registered 0 of 3" in out and "not in the model: n0.png" in out
    report = json.loads((tmp_path / "rec" / "reconstruction.json").read_text())
    assert report["problems"] and all(s["reason"] for s in report["image_status"])
    assert report["prior_rms_m"] is None and report["remapped"] is False  # no model to judge


@pytest.mark.parametrize("content, needle", [
    ("", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ("{}", "expected a JSON object"),
    ('{"n0.png": [0, 0]}', "'n0.png': expected [x, y, z]"),
    ('{"n0.png": [0, 0, NaN]}', "'n0.png': expected [x, y, z]"),
    ('{"n0.png": [0, true, 1]}', "'n0.png': expected [x, y, z]"),
])
def test_bad_pose_estimates_are_refused_by_entry(content, needle, tmp_path, capsys):
    """``reconstruct --pose-estimates`` names the file and the entry that is wrong, before any
    work is done."""
    Image.fromarray(np.zeros((64, 64), np.uint8)).save(tmp_path / "n0.png")
    bad = tmp_path / "est.json"
    bad.write_text(content)
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "rec"),
                 "--pose-estimates", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and needle in err
    assert not (tmp_path / "rec").exists()
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "rec"),
                 "--pose-estimates", str(tmp_path / "missing.json")]) == 2
    assert "cannot read it" in capsys.readouterr().err


def test_images_are_logged_under_their_cameras_and_cloud_by_distance():
    """Each image goes under its camera with its pose; the cloud is coloured by distance."""
    sink = MemorySink()
    cams = [{"name": "img0001_R1_01_i3.png", "t_s": 12.0, "centre_m": [1.0, 2.0, 3.0],
             "site_from_cam": np.eye(3).tolist()}]
    n = log_camera_images(sink, cams, [np.zeros((4, 6), np.uint8)], focal_px=100.0)
    assert n == 1
    (rec,) = sink.of("camera_image", CAMERAS)
    assert rec.mission_s == 12.0 and rec.data["image"].shape == (4, 6)
    np.testing.assert_allclose(rec.data["position_m"], [1, 2, 3])
    log_model_vs_truth(sink, np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((3, 3)),
                       np.array([0.0, 0.2, 5.0]), voxel_m=0.2)
    assert sink.of("mesh", TRUTH)
    colors = sink.of("points", CLOUD)[0].data["colors"]
    np.testing.assert_array_equal(colors[0], [0, 255, 0])  # on the surface: green
    np.testing.assert_array_equal(colors[2], [255, 0, 0])  # far: red
    np.testing.assert_array_equal(distance_colors(np.array([0.2]), 0.4)[0], [255, 255, 0])


@pytest.mark.slow
def test_whole_loop_on_the_reference_scenario(tmp_path, capsys):
    """The benchmark: routing on lacus_mortis, rendered, reconstructed and evaluated (minutes)."""
    out = tmp_path / "model"
    assert main(["model", str(SCENARIOS / "lacus_mortis.toml"), "--solvers", "routing",
                 "--references", "none", "--time-limit", "10", "--out", str(out), "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    assert row["registered"] >= 0.9 * row["images"]
    assert row["coverage_achievable_pct"] >= 50.0  # measured ~70 %; the target is 80 %
    means = {k: v["mean_coverage"] for k, v in row["class_mean_coverage"].items()}
    assert means["1"] > means["0.5"] > means["0"]


def test_reference_plans(tmp_path):
    """'all' takes every image of the instance, 'random' whole nodes up to the count, and a
    capped 'all' is labelled a sample; predicted scores come from the scoring function."""
    from services.pipeline.model_table import reference_plan
    from services.pipeline.prepare import prepare

    prep = prepare(SCENARIOS / "tiny.toml", cache_dir=tmp_path)
    inst = prep.instance
    every = reference_plan(prep, "all", 0)
    assert every.label == "all" and len(every.images) == inst.n_images
    assert sorted(img.image for _, img in every.images) == list(range(inst.n_images))
    rnd = reference_plan(prep, "random", 5, seed=3)
    assert 5 <= len(rnd.images) < inst.n_images
    assert set(np.unique(rnd.predicted)) <= {0.0, 0.5, 1.0}
    assert rnd.model_value_pct <= every.model_value_pct + 1e-9
    capped = reference_plan(prep, "all", 0, all_max_images=5)
    assert capped.label == "all-sample" and len(capped.images) < inst.n_images
    with pytest.raises(Exception, match="unknown reference"):
        reference_plan(prep, "best", 5)


def test_model_command_writes_table_and_wall(small_scenario, tmp_path, capsys):
    """skylight model runs the loop for a solver and a reference and writes Table 1 and the
    wall picture; every stage is timed. The solver plans for the default objective (the
    predicted model), which labels its row and ranks the plans by prediction."""
    out = tmp_path / "cmp"
    code = main(["model", str(small_scenario), "--solvers", "greedy", "--references", "random",
                 "--time-limit", "2", "--no-dense", "--out", str(out),
                 "--cache-dir", str(tmp_path / "cache"), "--json"])
    assert code == 0
    table = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["plan"] for r in table["rows"]] == ["greedy-model", "random"]
    assert table["rows"][0]["objective"] == "model"
    for row in table["rows"]:
        assert {"plan", "render", "features", "matching", "mapping"} <= set(row["stage_s"])
        assert row["images"] > 0 and "registered" in row
        assert 0.0 <= row["model_predicted_pct"] <= 100.0
    assert (out / "table1.md").read_text().startswith(
        "| plan | images | objective | OPTWIND % | predicted vs reconstructed %")
    assert (out / "greedy-model" / "images" / "cameras.json").exists()
    assert Path(table["ranking"]["png"]).stat().st_size > 0
    # the rover's pose estimates judged each mapping
    for row in table["rows"]:
        rec = json.loads((out / row["plan"] / "model" / "reconstruction.json").read_text())
        assert isinstance(rec["remapped"], bool)
        if row["registered"] >= 3:
            assert rec["prior_rms_m"] >= 0.0


def test_reconstruction_problems_are_printed_under_the_table():
    """Each plan's problems (a split model, a mapping done again) get a line under Table 1;
    a table without any gets no section."""
    from services.commands.model import format_problems

    rows = [{"plan": "routing-model", "problems": [
                "2 disconnected models (125, 6 images): the image set falls apart",
                "the fast mapping's model had its cameras 17.2 m RMS from the rover's pose "
                "estimates; mapped again with the default options (kept: 0.9 m)"]},
            {"plan": "random", "problems": []}, {"plan": "greedy-model"}]
    text = format_problems(rows)
    assert text.splitlines()[0] == "reconstruction problems:"
    assert text.splitlines()[1].startswith("  routing-model: 2 disconnected models")
    assert "mapped again" in text.splitlines()[2] and len(text.splitlines()) == 3
    assert format_problems([{"plan": "random", "problems": []}]) == ""


def _with_full_view_set(src: Path, folder: Path, **spec: Any) -> Path:
    data = tomllib.loads(src.read_text())
    data["full_view_set"] = spec
    path = folder / f"{src.stem}_fullview.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_the_full_view_reference_follows_the_protocol(small_scenario, tmp_path):
    """fullview: stations evenly spaced along the rim ring (every other one of tiny's six rim
    sites at 60 m), each station's pans from its left-most to its right-most view of wall in
    half-FOV steps, all three tilts at every pan; its images are the set's own and credit no
    patch, so it has no OPTWIND value."""
    from planner.full_view_set import pan_sweep
    from services.pipeline.model_table import full_view_plan
    from services.pipeline.prepare import prepare

    path = _with_full_view_set(small_scenario, tmp_path, station_spacing_m=60.0)
    prep = prepare(path, cache_dir=tmp_path / "cache")
    geo = prep.geometry
    plan = full_view_plan(prep)
    assert plan.label == "fullview" and not np.isfinite(plan.model_value_pct)
    sites = list(dict.fromkeys(img.site for _, img in plan.images))
    assert len(sites) == 3 and len(geo.site_names) == 6
    fov = prep.scenario.camera.fov_h_deg
    for name in sites:
        k = list(geo.site_names).index(name)
        mine = [img for _, img in plan.images if img.site == name]
        pans = pan_sweep(np.asarray(geo.vis_pan_deg)[np.asarray(geo.vis_site) == k], fov, fov / 2)
        assert len(pans) >= 2  # a rim station sees more wall than one image holds
        assert len(mine) == 3 * len(pans)
        assert sorted({img.tilt_deg for img in mine}) == [-45.0, -22.5, 0.0]
    assert [img.image for _, img in plan.images] == list(range(len(plan.images)))
    assert all(img.patches == () for _, img in plan.images)
    times = [img.t_s for _, img in plan.images]
    assert times == sorted(times)  # one session, one image after another

    (tmp_path / "named").mkdir(exist_ok=True)
    named = _with_full_view_set(small_scenario, tmp_path / "named", station_spacing_m=5.0,
                                stations=list(geo.site_names[:2]), tilts_deg=[-30.0])
    plan = full_view_plan(prepare(named, cache_dir=tmp_path / "cache"))
    assert list(dict.fromkeys(img.site for _, img in plan.images)) == list(geo.site_names[:2])
    assert {img.tilt_deg for _, img in plan.images} == {-30.0}


def test_the_full_view_reference_runs_the_loop_and_weighs_its_images(small_scenario, tmp_path,
                                                                     capsys):
    path = _with_full_view_set(small_scenario, tmp_path, station_spacing_m=60.0)
    out = tmp_path / "cmp"
    assert main(["model", str(path), "--solvers", "greedy", "--references", "fullview",
                 "--time-limit", "2", "--no-dense", "--out", str(out),
                 "--cache-dir", str(tmp_path / "cache"), "--json"]) == 0
    table = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = {r["plan"]: r for r in table["rows"]}
    assert set(rows) == {"greedy-model", "fullview"}
    # the full view set's images are its own instance's: predicted all the same, and ranked
    fv = rows["fullview"]
    assert 0.0 <= fv["model_predicted_pct"] <= 100.0
    assert 0 <= fv["model_predicted_registered"] <= fv["images"]
    assert "ranking" in table
    for r in rows.values():  # the rendered images' bytes, as written
        pngs = sorted((out / r["plan"] / "images").glob("img*.png"))
        assert len(pngs) == r["images"] > 0
        assert r["image_bytes"] == sum(p.stat().st_size for p in pngs)
    assert rows["fullview"]["images"] > rows["greedy-model"]["images"]
    line = [ln for ln in (out / "table1.md").read_text().splitlines()
            if ln.startswith("| fullview |")][0]
    assert line.split("|")[3].strip() == "-"  # no OPTWIND value for images of its own
    assert "nan" not in line  # nor a light share or rank correlation under planned views
    # the loop's outcome of the full view set reads back for a calibration, on its own instance
    from services.pipeline.loop_outcomes import read_outcomes

    skipped: list[str] = []
    outs = {o.label: o for o in read_outcomes([out], on_skip=skipped.append)}
    assert set(outs) == {"greedy-model", "fullview"}, skipped
    assert outs["fullview"].instance.n_images == rows["fullview"]["images"]
    assert outs["fullview"].instance.n_views == 0
    assert not np.isfinite(outs["fullview"].optwind_pct)


def test_the_full_view_sets_own_instance_holds_its_images_as_the_instance_would(
        small_scenario, tmp_path):
    """An image set's own instance (what the full view set is predicted on) gives an image the
    footprint and sun the prepared instance gives its own image of the same aim, site and
    division; the full view set is one node per image in one session, and the predictor
    scores it through that instance."""
    from planner.recon.params import ReconParams
    from planner.recon.predict import predict
    from schemas.plan import PlannedImage
    from services.pipeline.model_table import full_view_plan, images_instance, predict_plan
    from services.pipeline.prepare import prepare

    # lit at the division's centre, the rule the set's footprints follow (the default rule
    # lights a node at the sample nearest its window's middle, which prepare does not keep)
    data = tomllib.loads(small_scenario.read_text())
    data["sun"]["lighting_rule"] = "centre"
    centre = tmp_path / "centre.toml"
    centre.write_text(tomli_w.dumps(data))
    path = _with_full_view_set(centre, tmp_path, station_spacing_m=60.0)
    prep = prepare(path, cache_dir=tmp_path / "cache")
    inst = prep.instance
    # the instance's own images, taken again as a set of their own
    ptr = inst.node_image_ptr
    picked = [(n, i) for n in range(0, inst.n_nodes, 2) for i in range(ptr[n], ptr[n + 1])]
    assert len(picked) > 5
    # at the middle of the node's window, where the instance takes its node's sun
    middle = (inst.node_open_s + inst.node_close_s + inst.node_service_s) / 2.0
    images = [PlannedImage(image=j, t_s=float(middle[n]),
                           time_utc="2025-01-01T00:00:00Z",
                           site=inst.site_names[int(inst.node_site[n])],
                           pan_deg=float(inst.image_pan_deg[i]),
                           tilt_deg=float(inst.image_tilt_deg[i]), patches=(), ratings_deg=())
              for j, (n, i) in enumerate(picked)]
    own = images_instance(prep, images)
    assert own.n_images == own.n_nodes == len(picked) and own.n_views == 0
    for j, (n, i) in enumerate(picked):
        assert own.node_division[j] == inst.node_division[n]
        np.testing.assert_array_equal(
            own.image_foot_patch[own.image_foot_ptr[j]:own.image_foot_ptr[j + 1]],
            inst.image_foot_patch[inst.image_foot_ptr[i]:inst.image_foot_ptr[i + 1]])
        assert float(own.node_sun_in_site[j] @ inst.node_sun_in_site[n]) > 1.0 - 1e-9

    bad = images[0].model_copy(update={"site": "NOPE"})
    with pytest.raises(UserError, match="NOPE, which are not sites"):
        images_instance(prep, [bad])

    plan = full_view_plan(prep)
    fv = plan.instance
    assert fv.n_images == fv.n_nodes == len(plan.images) > 0
    assert [fv.site_names[s] for s in fv.node_site] == [img.site for _, img in plan.images]
    assert len(set(fv.node_division.tolist())) == 1  # one session
    params = ReconParams.from_file(SCENARIOS / "params" / "reconstructability.toml")
    mp = predict_plan(prep, plan, params)
    direct = predict(fv, [img.image for _, img in plan.images], params)
    assert mp.coverage_pct == direct.coverage_pct and mp.registered == direct.n_registered


@pytest.mark.parametrize("spec, needle", [
    (None, "no [full_view_set] table"),
    ({"station_spacing_m": 10.0, "stations": ["NOPE"]}, "full_view_set.stations"),
])
def test_a_full_view_reference_it_cannot_make_is_a_clear_error(spec, needle, small_scenario,
                                                                tmp_path, capsys):
    path = small_scenario if spec is None else _with_full_view_set(small_scenario, tmp_path,
                                                                    **spec)
    code = main(["model", str(path), "--solvers", "greedy", "--references", "fullview",
                 "--time-limit", "1", "--out", str(tmp_path / "o"),
                 "--cache-dir", str(tmp_path / "cache")])
    assert code != 0
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_bad_full_view_set_tables_are_refused_by_field(tmp_path):
    for spec, field in [({"station_spacing_m": 0}, "station_spacing_m"),
                        ({"station_spacing_m": 5, "tilts_deg": [-120.0]}, "tilts_deg"),
                        ({"station_spacing_m": 5, "pan_step": 10}, "pan_step")]:
        path = _with_full_view_set(SCENARIOS / "tiny.toml", tmp_path, **spec)
        with pytest.raises(ScenarioError, match=field):
            load_scenario(path)


def test_the_full_view_set_is_left_out_of_the_instance_hash(tmp_path):
    """A [full_view_set] table changes no plan: the instance hash stays the scenario's own."""
    path = _with_full_view_set(SCENARIOS / "tiny.toml", tmp_path, station_spacing_m=20.0)
    assert scenario_dict(load_scenario(path)) == scenario_dict(load_scenario(SCENARIOS /
                                                                             "tiny.toml"))
