"""The rover's camera: rendered images judged by their pixels (services.onboard.rover_camera)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import run_skylight
from numpy.testing import assert_allclose

from planner.image_time import judge_plan
from planner.model.photometry import SensorParams, expose
from planner.solvers import get_solver, solve_checked
from schemas.messages import ImageReport
from services.onboard.rover_camera import (
    PatchMeasure,
    PixelQualityParams,
    RoverCamera,
    footprint_mask,
    linear_radiance,
)
from services.onboard.rover_sim import DriveModel, RoverSimulator
from services.pipeline.prepare import light_scene, prepare

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """tiny prepared, a greedy plan, and a quarter-resolution camera on its truth."""
    cache = tmp_path_factory.mktemp("cache")
    prep = prepare(SCENARIOS / "tiny.toml", cache_dir=cache)
    plan, _ = solve_checked(get_solver("greedy"), prep.instance, time_limit_s=5, seed=0)
    cam = RoverCamera.from_prepared(prep, params=PixelQualityParams(render_scale=0.25),
                                    cache_dir=cache)
    return prep, plan, cam


@pytest.mark.parametrize("kw", [{"min_lit_share": 1.5}, {"min_visible_share": -0.1},
                                {"max_saturated_share": 2.0}, {"min_pixels": 0},
                                {"plane_tolerance_m": 0.0}, {"sift_contrast": 0.0},
                                {"render_scale": 0.0}, {"render_scale": 1.5},
                                {"lit_split": 1.0}, {"min_features": -1}])
def test_params_refuse_bad_values(kw):
    """Each bad threshold is refused, naming it."""
    with pytest.raises(ValueError, match=next(iter(kw)).split("_")[0]):
        PixelQualityParams(**kw)


def test_footprint_of_a_square_is_its_area():
    """A 20 x 10 pixel rectangle covers 200 pixel centres (to within its edge pixels);
    off-image or NaN covers none."""
    quad = np.array([[10.0, 5.0], [30.0, 5.0], [30.0, 15.0], [10.0, 15.0]])
    assert footprint_mask(quad, (40, 60)).sum() == pytest.approx(200, abs=32)
    assert footprint_mask(quad + 500.0, (40, 60)).sum() == 0
    assert footprint_mask(np.full((4, 2), np.nan), (40, 60)).sum() == 0


def test_linear_radiance_inverts_the_sensor():
    """Radiance recovered from 8 bits matches what was exposed (shot noise and quantisation
    aside) at the gain the exposure used."""
    rng = np.random.default_rng(0)
    radiance = rng.uniform(0.02, 0.2, (64, 64))
    sensor = SensorParams(read_noise_e=0.0, full_well_e=1e6)
    image, gain = expose(radiance, np.ones_like(radiance, dtype=bool), sensor, rng)
    back = linear_radiance(image, gain, sensor)
    assert_allclose(np.median(back / radiance), 1.0, atol=0.02)


@pytest.mark.parametrize("m, reason", [
    (PatchMeasure(0, 10, 1.0, 1.0, 0.0, 0.3, 20), "occlusion"),
    (PatchMeasure(0, 500, 0.3, 1.0, 0.0, 0.3, 20), "occlusion"),
    (PatchMeasure(0, 500, 1.0, 0.5, 0.0, 0.3, 20), "exposure"),
    (PatchMeasure(0, 500, 1.0, 1.0, 0.2, 0.3, 20), "exposure"),
    (PatchMeasure(0, 500, 1.0, 1.0, 0.0, 0.3, 1), "blur"),
    (PatchMeasure(0, 500, 1.0, 1.0, 0.0, 0.001, 20), "blur"),
    (PatchMeasure(0, 500, 1.0, 1.0, 0.0, 0.3, 20), None),
])
def test_verdict_rules(m, reason):
    """Too little seen: occlusion; too dark or burnt out: exposure; nothing to match: blur."""
    assert m.reason(PixelQualityParams()) == reason


def _first_image(prep, plan):
    inst = prep.instance
    v = plan.visits[0]
    image = inst.images_of(v.node).start
    vs = inst.views_of(v.node)
    views = np.flatnonzero(inst.view_image[vs] == image) + vs.start
    return inst, v, image, views


def test_planned_image_at_its_time_sees_its_patches_lit(tiny):
    """A plan's first image, rendered at its scheduled time, shows its patches lit (as the
    judge says, on the prior) and textured; most are accepted."""
    prep, plan, cam = tiny
    inst, v, image, views = _first_image(prep, plan)
    assert judge_plan(inst, plan, light_scene(prep)).share_valid == 1.0
    site = int(inst.node_site[v.node])
    ms, _ = cam.measure(site, float(inst.image_pan_deg[image]), float(inst.image_tilt_deg[image]),
                        v.start_s, inst.view_patch[views], image_seed=1)
    assert np.mean([m.visible_share for m in ms]) > 0.9
    assert np.mean([m.lit_share for m in ms]) > 0.8
    assert np.mean([m.reason(cam.params) is None for m in ms]) > 0.5


def test_the_same_image_at_night_or_facing_away_is_rejected(tiny):
    """At night nothing is lit (exposure); turned away from the wall no patch is in the frame
    (occlusion)."""
    prep, plan, cam = tiny
    inst, v, image, views = _first_image(prep, plan)
    site = int(inst.node_site[v.node])
    pan, tilt = float(inst.image_pan_deg[image]), float(inst.image_tilt_deg[image])
    midnight = cam.sun.noon_t_s + cam.sun.day_length_s / 2
    ms, sun = cam.measure(site, pan, tilt, midnight, inst.view_patch[views], image_seed=1)
    assert sun[2] < 0 and {m.reason(cam.params) for m in ms} == {"exposure"}
    ms, _ = cam.measure(site, (pan + 180.0) % 360.0, tilt, v.start_s, inst.view_patch[views],
                        image_seed=1)
    assert {m.reason(cam.params) for m in ms} == {"occlusion"}


def test_rover_with_a_camera_reports_pixel_verdicts(tiny):
    """The simulated rover with a camera flies the plan and reports, per patch, the pixels'
    verdict and the incidence at the image's time; the reports are valid wire messages and
    the same seed gives the same reports."""
    prep, plan, cam = tiny
    inst = prep.instance

    def fly(seed):
        sim = RoverSimulator(inst, seed=seed, drive=DriveModel(state_period_s=1e9), camera=cam)
        sim.set_plan(plan.visits, 1)
        return [r for r in sim.advance(float(inst.n_divisions * inst.division_length_s))
                if r.kind == "image"]

    images = fly(0)
    n_images = sum(inst.images_of(v.node).stop - inst.images_of(v.node).start for v in plan.visits)
    assert len(images) == n_images
    sun = cam.sun
    for r in images:
        msg = ImageReport(sender="r1", seq=1, **r.fields)
        assert msg.patches
        inc = np.degrees(np.arccos(cam.patch_normal[[p.patch for p in msg.patches]]
                                   @ sun.directions_in_site(np.array([r.t_s]))[0]))
        assert_allclose([p.ratings_deg["incidence_deg"] for p in msg.patches], np.rint(inc))
        for p in msg.patches:
            assert p.accepted == (p.reason is None)
    assert 0 < sum(r.n_accepted for r in images) <= sum(r.n_patches for r in images)
    again = fly(0)
    assert [r.fields for r in again] == [r.fields for r in images]


def _mission(out: Path, scenario: Path, *extra: str, timeout: float = 300.0):
    """A rendering mission with greedy plans, reported into ``out``."""
    return run_skylight("mission", str(scenario), "--render", "--report", str(out), "--solver",
                        "greedy", *extra, timeout=timeout)


def _check_flown_reports(out: Path, prep, cam) -> tuple[int, int]:
    """Every image report in the rover's log is what the camera sees re-rendering that image
    (same time, same noise seed); returns (patches, accepted)."""
    import json
    import sqlite3

    inst = prep.instance
    db = sqlite3.connect(out / "run" / "rover.sqlite")
    rows = [json.loads(p) for (p,) in
            db.execute("SELECT payload FROM report WHERE kind = 'image' ORDER BY seq")]
    assert rows
    n_patches = n_ok = 0
    for r in rows:
        node, local = (int(x[1:]) for x in r["image_id"].split("-"))
        image = inst.images_of(node).start + local
        vs = inst.views_of(node)
        views = np.flatnonzero(inst.view_image[vs] == image) + vs.start
        seed = int(np.random.default_rng([0, node, local]).integers(2**31))
        again = cam.patch_results(inst, views, image, r["t_s"], None, image_seed=seed)
        assert [(p["patch"], p["accepted"], p["reason"]) for p in r["patches"]] == \
            [(p["patch"], p["accepted"], p["reason"]) for p in again]
        n_patches += len(again)
        n_ok += sum(p["accepted"] for p in again)
    return n_patches, n_ok


def test_cli_mission_with_render_flies_on_pixel_verdicts(tmp_path, tiny):
    """`skylight mission tiny --render`: the rover renders what it images, its verdicts are the
    pixels' (re-rendering each reported image gives the same verdicts), the scheduler replans
    on them, nothing accepted is lost and every plan checks out."""
    import json

    prep, _, _ = tiny
    proc = _mission(tmp_path, SCENARIOS / "tiny.toml", "--render-scale", "0.25", "--wall-s", "5")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = json.loads((tmp_path / "mission.json").read_text())["run"]
    assert run["finished"] and run["accepted_images_lost"] == 0
    assert run["plans_failing_check"] == 0 and run["images_taken"] > 0
    assert run["plans_published"] >= 2  # replanned on the reports
    assert "rendering images from the true pit" in (tmp_path / "run" / "rover.log").read_text()
    cam = RoverCamera.from_prepared(prep, params=PixelQualityParams(render_scale=0.25))
    n_patches, n_ok = _check_flown_reports(tmp_path, prep, cam)
    assert run["patch_views_accepted"] == n_ok
    assert run["patch_views_accepted"] + run["patch_views_rejected"] == n_patches


def test_mission_render_needs_a_scenario(tmp_path, tiny, capsys):
    """--render with an --instance is refused with a clear message, not a traceback."""
    from planner.problem import save_instance
    from services.commands.cli import main

    npz = save_instance(tiny[0].instance, tmp_path / "x.npz")
    assert main(["mission", "--instance", str(npz), "--render"]) == 2
    assert "--render needs a SCENARIO" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_reference_scenario_mission_with_render(tmp_path):
    """Benchmark: the reference scenario (lacus_mortis) flown with rendered images at half
    resolution; its reports are the pixels' and the mission loses nothing. The rate leaves the
    rover time to render (about 0.5 s an image on the 1M-face truth): a rover that renders
    slower than the clock runs is still taking images when the mission is drained."""
    import json

    proc = _mission(tmp_path, SCENARIOS / "lacus_mortis.toml", "--wall-s", "150",
                    "--render-scale", "0.5", timeout=1800.0)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = json.loads((tmp_path / "mission.json").read_text())["run"]
    assert run["finished"] and run["accepted_images_lost"] == 0
    assert run["plans_failing_check"] == 0 and run["images_taken"] > 0
    prep = prepare(SCENARIOS / "lacus_mortis.toml", cache_dir=tmp_path / "cache")
    cam = RoverCamera.from_prepared(prep, params=PixelQualityParams(render_scale=0.5),
                                    cache_dir=tmp_path / "cache")
    n_patches, n_ok = _check_flown_reports(tmp_path, prep, cam)
    assert run["patch_views_accepted"] == n_ok > 0
