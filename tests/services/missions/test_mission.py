"""The mission runner: `skylight mission` as a user runs it, its report, and its own checks."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from helpers import run_skylight

from planner.feasibility import division_of
from planner.synthetic import random_instance
from services.missions.mission import MissionSettings, demo_settings
from services.missions.mission_audit import without_wall_fields

#: A lockstep mission takes as long as the machine needs: on a host shared at a load of 25
#: the module's missions took over 5 minutes (the suite's default bound).
pytestmark = pytest.mark.timeout(1800)

ROOT = Path(__file__).resolve().parents[3]
TINY = ROOT / "scenarios" / "tiny.toml"
STANDARD = ROOT / "scenarios" / "faults" / "standard.toml"


@pytest.fixture(scope="module")
def standard_mission(tmp_path_factory):
    """`skylight mission tiny --faults standard --compare-fault-free`, run once for this module."""
    out = tmp_path_factory.mktemp("mission")
    proc = run_skylight("mission", str(TINY), "--faults", str(STANDARD), "--compare-fault-free",
                     "--report", str(out), "--solver", "greedy")
    return proc, out


def _hog(n: int):
    """``n`` busy processes (a loaded rover computer); stop them with ``.terminate()``."""
    import multiprocessing as mp

    procs = [mp.get_context("spawn").Process(target=_spin, daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
    return procs


def _spin() -> None:
    while True:
        pass


def test_lockstep_mission_is_the_same_beside_a_cpu_hog(standard_mission, tmp_path):
    """Determinism: the standard faults' mission again, beside three busy processes, gives the
    same report field for field (wall-time columns aside)."""
    proc, out = standard_mission
    assert proc.returncode == 0, proc.stdout + proc.stderr
    hogs = _hog(3)
    try:
        again = run_skylight("mission", str(TINY), "--faults", str(STANDARD), "--report",
                          str(tmp_path), "--solver", "greedy", "--json")
    finally:
        for h in hogs:
            h.terminate()
    assert again.returncode == 0, again.stdout + again.stderr
    first = json.loads((out / "mission.json").read_text())
    second = json.loads((tmp_path / "mission.json").read_text())
    a, b = without_wall_fields(first["run"]), without_wall_fields(second["run"])
    assert a.keys() == b.keys()
    for key in a:
        assert a[key] == b[key], key
    assert without_wall_fields(first["offline"]) == without_wall_fields(second["offline"])
    assert first["run"]["plans_published"] > 5 and first["run"]["scheduler_restarts"] == 1


def test_audit_fails_a_rover_log_whose_odometer_passes_the_budget(standard_mission, tmp_path):
    """A doctored rover log (the last state's odometer past the drive budget) fails the audit:
    a hard-limit breach, and the run is not ok."""
    import dataclasses
    import shutil

    from planner.problem import load_instance
    from services.missions.mission_audit import RunRecord, audit_run

    _, out = standard_mission
    flown = json.loads((out / "mission.json").read_text())["fault_free"]["distance_m"]
    # a budget the honest run keeps (the tiny scenario's own is generous)
    inst = dataclasses.replace(load_instance(out / "instance.npz"),
                               max_total_distance_m=flown + 10.0)
    for name in ("rover.sqlite", "journal.sqlite"):
        shutil.copy(out / "fault_free" / name, tmp_path / name)
    db = sqlite3.connect(tmp_path / "rover.sqlite")
    seq, payload = db.execute("SELECT seq, payload FROM report WHERE kind = 'state' "
                              "ORDER BY seq DESC LIMIT 1").fetchone()
    msg = json.loads(payload)
    msg["odometer_m"] = flown + 25.0
    db.execute("UPDATE report SET payload = ? WHERE seq = ?", (json.dumps(msg).encode(), seq))
    db.commit()
    db.close()
    rec = RunRecord(label="doctored", faults_path=None, faults=[], wall_s=0.0, rate=0.0,
                    finished=True, rover_log=tmp_path / "rover.sqlite",
                    journal=tmp_path / "journal.sqlite", rover="r1")
    run = audit_run(inst, rec)
    assert not run.ok
    assert any(b.startswith("distance:") for b in run.hard_limit_breaches), \
        run.hard_limit_breaches
    honest = audit_run(inst, RunRecord(
        label="as flown", faults_path=None, faults=[], wall_s=0.0, rate=0.0, finished=True,
        rover_log=out / "fault_free" / "rover.sqlite",
        journal=out / "fault_free" / "journal.sqlite", rover="r1"))
    assert honest.hard_limit_breaches == []


def test_cli_mission_under_standard_faults_loses_nothing(standard_mission):
    """The standard script's mission exits 0, loses no accepted image, every plan checks out."""
    proc, out = standard_mission
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rep = json.loads((out / "mission.json").read_text())
    for run in (rep["run"], rep["fault_free"]):
        assert run["finished"] and run["unacked_at_end"] == 0
        assert run["accepted_images_lost"] == 0
        assert run["plans_failing_check"] == 0 and run["plans_published"] >= 1
        assert run["images_taken"] > 0 and run["distance_m"] > 0
        assert run["exit_codes"]["rover"] == [0]
    assert rep["run"]["exit_codes"]["scheduler"] == [-9, 0]  # killed once, then stopped
    assert rep["run"]["scheduler_restarts"] == 1
    # the outage as it was: from the kill to the restarted scheduler's first plan, which has
    # visits (not the empty plans a restart used to send)
    kill = next(f for f in rep["run"]["faults"] if f["kind"] == "scheduler_kill")["effect"]
    assert kill["outage_s"] >= kill["window_asked_s"] > 0 and kill["first_plan_visits"] > 0
    assert rep["run"]["hard_limit_breaches"] == [] and rep["run"]["clock"] == "lockstep"
    assert {"load_s", "first_plan_s"} <= set(rep["run"]["startup_s"])
    assert len(rep["run"]["faults"]) == 11 and all(f["survived"] for f in rep["run"]["faults"])
    idle = [f["what"] for f in rep["run"]["faults"] if not f["took_effect"]]
    assert not idle, f"faults of the standard script that changed nothing: {idle}"
    jump = [f for f in rep["run"]["faults"] if f["kind"] == "clock_jump"]
    assert len(jump) == 1 and jump[0]["caught"], jump  # sim mode's default skew bound
    assert jump[0]["effect"]["reports_caught_clock_skew"] > 0
    # in lockstep every process is at the step's time: the 6 h step is seen less the hops
    # and steps between the report and its journaling, and caught above the 60 s bound
    assert 60.0 < jump[0]["effect"]["max_skew_caught_s"] <= 21600.0
    assert all(f["caught"] is None for f in rep["run"]["faults"] if f["kind"] != "clock_jump")
    assert rep["fault_free"]["faults"] == []
    assert rep["value_ratio_vs_fault_free"] == pytest.approx(
        rep["run"]["value_total"] / rep["fault_free"]["value_total"])
    for run in (rep["run"], rep["fault_free"]):
        # the first plan (made at start, from nothing) is counted apart from the repairs; the
        # restart after the kill recovers the journaled plan and makes no new start plan
        lat = run["replan_latency_s"]
        assert lat["start"]["n"] == 1
        assert lat["all"]["n"] == sum(int(q["n"]) for k, q in lat.items() if k != "all")


def test_cli_mission_prints_the_table(standard_mission):
    """The printed report has the three rows, the ratio, the value over time and the faults."""
    proc, _ = standard_mission
    text = proc.stdout
    for needle in ("offline plan", "fault-free", "value under faults / fault-free",
                   "model value % by division end", "faults injected", "scheduler_kill",
                   "caught by the scheduler"):
        assert needle in text, text


def test_default_mission_flies_the_model_objective_and_reports_its_prediction(standard_mission):
    """With no --objective a pit scenario's mission plans and repairs for the model objective
    (as `skylight plan` does). Its report gives OPTWIND's figures and, beside them, the model
    the objective predicts of the images the ground has: the audit's prediction, made from the
    rover's log, agrees with the one the scheduler published from its own state."""
    import re

    proc, out = standard_mission
    rep = json.loads((out / "mission.json").read_text())
    assert rep["offline"]["objective"] == "model"
    for name in ("run", "fault_free"):
        r = rep[name]
        assert r["objective"] == "model" and 0.0 < r["predicted_pct"] <= 100.0
        assert len(r["predicted_over_time"]) == rep["n_divisions"]
        assert r["predicted_over_time"][-1][1] == pytest.approx(r["predicted_pct"])
        said = [re.search(r"scheduler's last Coverage: model value ([0-9.]+) %", n)
                for n in r["notes"]]
        published = [float(m.group(1)) for m in said if m]
        assert published and published[-1] == pytest.approx(r["predicted_pct"], abs=0.05), \
            (name, published, r["predicted_pct"])
    assert "objective model" in proc.stdout and "predicted %" in proc.stdout
    assert "run pred." in proc.stdout


def test_mission_picture_draws_the_prediction_beside_optwind(standard_mission, tmp_path):
    """`skylight report` on a model-objective mission plots the predicted model of each run
    beside OPTWIND's value: the series are there, end at the report's figures, and their
    lines are drawn (their colours are in value.png's pixels)."""
    import argparse

    import matplotlib.colors as mcolors
    import matplotlib.image as mpimg

    from ground.report import write_report
    from services.commands.report import mission_report

    _, out = standard_mission
    rep = json.loads((out / "mission.json").read_text())
    data = mission_report(argparse.Namespace(scenario=TINY, input=None, rover=None),
                          out / "mission.json")
    names = list(data.value_series)
    predicted = [n for n in names if n.startswith("predicted: ")]
    assert len(names) == 6 and len(predicted) == 3, names
    assert data.value_series[predicted[0]][1][-1] == pytest.approx(rep["run"]["predicted_pct"])
    assert "predicted" in data.value_label
    value_png = next(f for f in write_report(data, tmp_path) if f.name == "value.png")
    img = (mpimg.imread(value_png)[..., :3] * 255).round()
    plot = img[:, : int(0.7 * img.shape[1])]  # the axes; the legend is on the right

    def pixels(area, i):  # matplotlib's colour cycle: series i is drawn in C{i}
        rgb = (np.array(mcolors.to_rgb(f"C{i}")) * 255).round()
        return int((np.abs(area - rgb) <= 3).all(axis=-1).sum())

    for i, name in enumerate(names):
        assert pixels(img, i) > 20, name  # in the legend at least
    # the offline plan's and the fault-free run's predictions differ from every other series
    # early on, so their lines show in the axes (the faulted run's may lie under them)
    for name in ("predicted: fault-free run", "predicted: offline plan"):
        assert pixels(plot, names.index(name)) > 100, name


def test_the_objective_flown_by_default_and_what_is_refused(tiny_instance):
    """One rule for the scheduler and the mission (``objective_name_for``): one rover on an
    instance with view geometry flies the model objective by default; a team, or an instance
    without view geometry, flies OPTWIND. Asking the model objective of either is a clear
    error, and the mission's settings resolve by the same rule."""
    from services.missions.mission import _resolve_objective
    from services.pipeline.errors import UserError
    from services.pipeline.objectives import objective_name_for

    bare = random_instance(3)
    assert tiny_instance.has_view_geometry and not bare.has_view_geometry
    assert objective_name_for(None, tiny_instance) == "model"
    assert objective_name_for(None, tiny_instance, team=True) == "optwind"
    assert objective_name_for(None, bare) == "optwind"
    assert objective_name_for("optwind", tiny_instance) == "optwind"
    with pytest.raises(UserError, match="no view geometry"):
        objective_name_for("model", bare)
    with pytest.raises(UserError, match="team"):
        objective_name_for("model", tiny_instance, team=True)
    resolved, goal = _resolve_objective(MissionSettings(instance_path=Path("x.npz")), bare)
    assert resolved.objective == "optwind" and goal is None
    resolved, goal = _resolve_objective(MissionSettings(instance_path=Path("x.npz")),
                                        tiny_instance)
    assert resolved.objective == "model" and goal.name == "model"


def test_report_value_over_time_never_decreases(standard_mission):
    """Accepted views only accumulate: the model value by division end never drops."""
    _, out = standard_mission
    rep = json.loads((out / "mission.json").read_text())
    for series in (rep["offline"]["value_over_time"], rep["run"]["value_over_time"],
                   rep["fault_free"]["value_over_time"]):
        values = [v for _t, v in series]
        assert len(values) == rep["n_divisions"]
        assert values == sorted(values)
    assert rep["run"]["value_over_time"][-1][1] == pytest.approx(rep["run"]["model_value_pct"])


def test_journal_and_rover_log_agree_on_accepted_images(standard_mission):
    """Counted directly from both SQLite files: every accepted image of the rover is journaled."""
    _, out = standard_mission
    for run in ("run", "fault_free"):
        rover = sqlite3.connect(out / run / "rover.sqlite")
        mine = {s for (s,) in rover.execute(
            "SELECT seq FROM report WHERE kind = 'image' AND n_accepted > 0")}
        journal = sqlite3.connect(out / run / "journal.sqlite")
        theirs = {s for (s,) in journal.execute(
            "SELECT seq FROM messages WHERE kind = 'image' AND status = 'accepted' "
            "AND sender = 'r1'")}
        assert mine and mine <= theirs


@pytest.mark.parametrize("args, message", [
    (["mission"], "SCENARIO"),
    (["mission", "no/such.toml"], "no such file"),
    (["mission", str(TINY), "--faults", "no/such.toml"], "no such file"),
])
def test_cli_bad_input_is_a_clear_error(args, message):
    """Bad arguments end with exit code 2 and one line, no traceback."""
    proc = run_skylight(*args, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr


def test_cli_bad_fault_script_names_file_and_field(tmp_path):
    """A fault script with a bad field is refused before anything starts."""
    bad = tmp_path / "bad.toml"
    bad.write_text('[[fault]]\nkind = "drop"\nat_s = 10.0\nduration_s = 5.0\nprobability = 7\n')
    proc = run_skylight("mission", str(TINY), "--faults", str(bad), timeout=60)
    assert proc.returncode == 2
    assert "bad.toml" in proc.stderr and "probability" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("kw, message", [
    ({}, "exactly one"), ({"scenario": TINY, "rate": 0.0}, "rate"),
    ({"scenario": TINY, "target_wall_s": -1.0}, "target_wall_s"),
])
def test_settings_refuse_bad_values(kw, message):
    """Mission settings refuse what cannot work, saying which setting."""
    with pytest.raises(ValueError, match=message):
        MissionSettings(**kw)


def test_one_rover_and_team_settings_share_the_clock_rules():
    """One rover's mission settings and a team's take their waits and clock checks from one
    place (``mission.RunClock``): the same defaults and the same refusals, but for the wall
    clock's start-up wait (a team's first plans wait for each other)."""
    from services.missions.mission_team import TeamMissionSettings

    for clock, drain_s, one_start_s, team_start_s in (("lockstep", 7200.0, 3600.0, 3600.0),
                                                       ("wall", 30.0, 30.0, 60.0)):
        one = MissionSettings(scenario=TINY, clock=clock)
        team = TeamMissionSettings(scenario=TINY, clock=clock)
        assert (one.drain_s, one.start_s) == (drain_s, one_start_s)
        assert (team.drain_s, team.start_s) == (drain_s, team_start_s)
    given = {"drain_timeout_s": 5.0, "startup_timeout_s": 7.0}
    assert MissionSettings(scenario=TINY, **given).start_s == 7.0
    assert TeamMissionSettings(scenario=TINY, **given).drain_s == 5.0
    for kw, message in [({"rate": 0.0}, "rate"), ({"target_wall_s": -1.0}, "target_wall_s"),
                        ({"clock_hz": 0.0}, "clock_hz"), ({"clock": "sun"}, "clock"),
                        ({"startup_timeout_s": 0.0}, "startup_timeout_s")]:
        for settings in (MissionSettings, TeamMissionSettings):
            with pytest.raises(ValueError, match=message):
                settings(scenario=TINY, **kw)


def test_demo_settings_point_at_built_in_files():
    """The demo mission uses the shipped tiny scenario and standard fault script."""
    s = demo_settings()
    assert s.scenario.is_file() and s.faults.is_file() and s.compare_fault_free


@pytest.mark.slow
def test_soak_reference_scenario_under_standard_faults(tmp_path):
    """The reference scenario (one lunar daylight) under every fault: nothing lost, plans valid."""
    proc = run_skylight("mission", str(ROOT / "scenarios" / "lacus_mortis.toml"), "--faults",
                     str(STANDARD), "--compare-fault-free", "--report", str(tmp_path),
                     "--wall-s", "60", timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rep = json.loads((tmp_path / "mission.json").read_text())
    assert rep["run"]["accepted_images_lost"] == 0 and rep["run"]["plans_failing_check"] == 0
    assert rep["fault_free"]["accepted_images_lost"] == 0


def _with_nights(inst, night: set[int]):
    """``inst`` with the given divisions turned to night: sun down, their nodes removed."""
    import dataclasses

    keep = [n for n in range(inst.n_nodes) if int(inst.node_division[n]) not in night]
    vptr, iptr, vsel, isel, vimg = [0], [0], [], [], []
    for n in keep:
        vs, im = inst.views_of(n), inst.images_of(n)
        remap = {old: len(isel) + j for j, old in enumerate(range(im.start, im.stop))}
        isel.extend(range(im.start, im.stop))
        vsel.extend(range(vs.start, vs.stop))
        vimg.extend(remap[int(i)] for i in inst.view_image[vs])
        vptr.append(len(vsel))
        iptr.append(len(isel))
    keep_a, vsel_a, isel_a = (np.array(x, dtype=np.int64) for x in (keep, vsel, isel))
    sun_up = np.array([k not in night for k in range(inst.n_divisions)])
    return dataclasses.replace(
        inst, name=inst.name + "-sols", division_sun_up=sun_up,
        node_division=inst.node_division[keep_a], node_site=inst.node_site[keep_a],
        node_open_s=inst.node_open_s[keep_a], node_close_s=inst.node_close_s[keep_a],
        node_service_s=inst.node_service_s[keep_a], node_view_ptr=np.array(vptr),
        node_image_ptr=np.array(iptr), view_patch=inst.view_patch[vsel_a],
        view_ratings_deg=inst.view_ratings_deg[vsel_a], view_image=np.array(vimg, dtype=np.int64),
        image_pan_deg=inst.image_pan_deg[isel_a], image_tilt_deg=inst.image_tilt_deg[isel_a],
        input_hash="sols-test")


def test_multi_sol_mission_sleeps_through_the_nights(tmp_path):
    """Over several sols with night gaps the rover sleeps in place at night and images by day."""
    from planner.problem import save_instance
    from services.missions.mission import run_once

    inst = _with_nights(random_instance(8, n_sites=5, n_divisions=6, n_patches=12,
                                        view_prob=0.6), night={1, 3, 5})
    npz = save_instance(inst, tmp_path / "sols.npz")
    settings = MissionSettings(instance_path=npz, target_wall_s=3.0, solver="greedy")
    run = run_once(settings, inst, ["--instance", str(npz)], tmp_path / "run", None, "sols",
                   lambda _m: None)
    assert run.finished and run.accepted_images_lost == 0 and run.plans_failing_check == 0
    assert run.images_taken > 0
    db = sqlite3.connect(tmp_path / "run" / "rover.sqlite")
    rows = [(kind, t, json.loads(p)) for kind, t, p in
            db.execute("SELECT kind, t_s, payload FROM report")]
    division = [division_of(inst, t) for _k, t, _p in rows]
    sleeping = [d for (k, _t, p), d in zip(rows, division, strict=True)
                if k == "state" and p["mode"] == "sleeping"]
    assert sleeping and set(sleeping) <= {1, 3, 5}
    assert all(d not in {1, 3, 5} for (k, _t, _p), d in zip(rows, division, strict=True)
               if k == "image")


@pytest.mark.slow  # ~10 s: a built-in SPICE scenario; the synthetic multi-sol test is the fast one
def test_mars_scenario_over_three_sols_sleeps_at_night(tmp_path):
    """The built-in Mars scenario (SPICE sun, three sols, nights between the days): the mission
    finishes, loses nothing, the rover sleeps in night divisions and images only by daylight."""
    from services.missions.mission import load_mission_instance, run_once

    mars = ROOT / "scenarios" / "mars_arsia.toml"
    inst = load_mission_instance(mars, None)
    night = {t for t in range(inst.n_divisions) if not inst.division_sun_up[t]}
    assert night and len(night) < inst.n_divisions  # days and nights both
    settings = MissionSettings(scenario=mars, target_wall_s=6.0, solver="greedy")
    run = run_once(settings, inst, [str(mars)], tmp_path / "run", None, "mars", lambda _m: None)
    assert run.finished and run.accepted_images_lost == 0 and run.plans_failing_check == 0
    db = sqlite3.connect(tmp_path / "run" / "rover.sqlite")
    rows = [(kind, t, json.loads(p)) for kind, t, p in
            db.execute("SELECT kind, t_s, payload FROM report")]
    division = [division_of(inst, t) for _k, t, _p in rows]
    # the rover looks at the sun once per step (10 ms of wall time, ~100 mission seconds at
    # this rate), so a sleeping report may fall one step into a morning division
    step_s = 0.02 * run.rate
    sleeping = [(d, t - d * inst.division_length_s) for (k, t, p), d in
                zip(rows, division, strict=True) if k == "state" and p["mode"] == "sleeping"]
    assert sleeping
    for d, into_s in sleeping:
        assert d in night or (d - 1 in night and into_s < step_s), (d, into_s)
    # images only with the sun up when they are taken: under the clipped lighting rule
    # (planner.image_time) a division whose centre is at night may hold a dawn or dusk window
    from schemas.scenario import load_scenario
    from services.pipeline.convert import sun_of

    image_t = np.array([p["t_s"] for k, _t, p in rows if k == "image"])
    assert image_t.size
    assert (sun_of(load_scenario(mars), mars).directions_in_site(image_t)[:, 2] > 0).all()

