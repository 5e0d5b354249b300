"""The scheduler under the model objective: the images it counts, and repairs that use it."""

from __future__ import annotations

from dataclasses import replace

import helpers
import numpy as np
import pytest

from planner.feasibility import check_plan
from planner.objective import objective_of
from planner.plan import Plan
from planner.recon.params import ReconParams
from planner.replan import planning_state, reoptimise, repair
from schemas import messages as m
from services.onboard.clock import SimClock
from services.onboard.journal import Journal
from services.onboard.scheduler_state import CoreSettings, SchedulerCore

R = "skylight/r1/"


@pytest.fixture(scope="module")
def model():
    return objective_of("model", ReconParams.from_file(
        helpers.SCENARIOS / "params" / "reconstructability.toml"))


@pytest.fixture
def core(tiny_instance, tmp_path, model):
    clock = SimClock()
    j = Journal(tmp_path / "j.sqlite", scenario=tiny_instance.name, instance_hash="h")
    c = SchedulerCore(tiny_instance, j, CoreSettings(objective=model), clock.now_s,
                      observe_t=clock.observe)
    c.recover()
    assert c.replan("start") is not None
    yield c
    j.close()


def _image_msg(inst, seq, node, image, t_s, *, accept: bool):
    """The report of instance image ``image`` of ``node``: every patch accepted or rejected."""
    views = np.flatnonzero(inst.view_image == image)
    patches = [m.PatchResult(patch=int(inst.view_patch[v]), accepted=accept,
                             reason=None if accept else "blur",
                             ratings_deg=dict(zip(inst.rating_names,
                                                  map(float, inst.view_ratings_deg[v]),
                                                  strict=True)) if accept else {})
               for v in views]
    site = inst.site_names[int(inst.node_site[node])]
    return m.encode(m.ImageReport(sender="r1", seq=seq, image_id=f"img-{seq}", t_s=t_s,
                                  site=site, pan_deg=float(inst.image_pan_deg[image]),
                                  tilt_deg=float(inst.image_tilt_deg[image]), patches=patches))


def test_the_first_plan_is_made_for_the_model_objective(core, tiny_instance):
    """The scheduler's plans are repaired under its objective and pass the checker."""
    assert core.current.plan.info["score"]["objective"] == "model"
    assert check_plan(tiny_instance, core.current.plan, core.mission_state()) == []


def test_coverage_says_which_objective_its_figures_are_by(core, tiny_instance, tmp_path):
    """The Coverage message names the model objective, so the ground's legend can; a scheduler
    flying OPTWIND names OPTWIND."""
    fields = core.coverage_fields()
    assert fields["objective"] == "model"
    assert m.Coverage(sender="r1", seq=1, **fields).objective == "model"
    clock = SimClock()
    j = Journal(tmp_path / "o.sqlite", scenario=tiny_instance.name, instance_hash="h")
    other = SchedulerCore(tiny_instance, j, CoreSettings(), clock.now_s, observe_t=clock.observe)
    other.recover()
    other.replan("start")
    assert other.coverage_fields()["objective"] == "optwind"
    j.close()


def test_taken_images_count_and_a_rejected_image_does_not(core, tiny_instance, model):
    """An image with an accepted patch joins the state's images; one whose every patch was
    rejected does not: it adds no edge to the view graph and nothing to the value."""
    inst = tiny_instance
    v = core.current.plan.visits[0]
    imgs = list(range(*inst.images_of(v.node).indices(inst.n_images)))
    out = core.ingest([(R + "image", _image_msg(inst, 30 + i, v.node, img, v.start_s + 1,
                                                accept=True))
                       for i, img in enumerate(imgs)])
    assert out is not None
    assert core.images_taken == imgs
    state = core.mission_state()
    np.testing.assert_array_equal(state.images_taken, imgs)
    kept = model.score(inst, [], state).total
    w = core.current.plan.visits[1]
    other = list(range(*inst.images_of(w.node).indices(inst.n_images)))
    core.ingest([(R + "image", _image_msg(inst, 60, w.node, other[0], w.start_s + 1,
                                          accept=False))])
    assert core.images_taken == imgs  # the rejected image is not counted
    assert model.score(inst, [], core.mission_state()).total == pytest.approx(kept)
    scorer = model.scorer(inst, core.mission_state())
    assert other[0] not in scorer.g.adj and scorer.g.comp[other[0]] < 0
    pub = core.replan("image rejected")
    assert check_plan(inst, pub.plan, planning_state(core.mission_state(), core.forbidden)) == []


def test_repair_and_reoptimise_take_the_objective(tiny_instance, model):
    """repair and reoptimise return checked plans whose value is the model objective's."""
    from planner.plan import Plan
    from planner.state import initial_state

    inst = tiny_instance
    state = initial_state(inst.start_site, inst.n_ratings)
    fixed = repair(inst, Plan(visits=()), state, objective=model)
    assert fixed.info["score"]["objective"] == "model"
    best = reoptimise(inst, state, fixed, time_limit_s=2.0, objective=model)
    assert check_plan(inst, best, state) == []
    assert best.info["score"]["objective"] == "model"
    assert best.info["score"]["total"] >= fixed.info["score"]["total"] - 1e-9


def test_the_ground_tunes_the_match_rule_and_a_restart_keeps_it(tiny_instance, tmp_path, model):
    """tune_match moves the objective's intercept from the file's (not from the last shift),
    asks for a re-optimisation, and is journaled: a scheduler recovered from the journal
    plans with the moved rule. The same command to an OPTWIND scheduler is refused, naming
    why, and changes nothing."""
    clock = SimClock()
    path = tmp_path / "j.sqlite"
    j = Journal(path, scenario=tiny_instance.name, instance_hash="h")
    core = SchedulerCore(tiny_instance, j, CoreSettings(objective=model), clock.now_s,
                         observe_t=clock.observe)
    core.recover()
    base = model.params.match.intercept
    for seq, shift in ((1, 0.8), (2, -0.4)):
        out = core.ingest([(R + "cmd", m.encode(m.Command(sender="ground", seq=seq,
                                                          action="tune_match",
                                                          match_shift=shift)))])
        assert out.reoptimise and any("match rule tuned" in r for r in out.replan_reasons)
        assert core.objective.params.match.intercept == pytest.approx(base + shift)
        assert core.match_params().intercept == pytest.approx(base + shift)
    assert core.objective.params.dense == model.params.dense
    out = core.ingest([(R + "cmd", m.encode(m.Command(
        sender="ground", seq=3, action="tune_match", match_shift=-0.4,
        match_view_angle_scale_deg=26.0)))])
    assert any("view-angle scale 26 deg" in r for r in out.replan_reasons)
    assert core.objective.params.match.view_angle_scale_deg == 26.0
    assert core.match_params().view_angle_scale_deg == 26.0
    out = core.ingest([(R + "cmd", m.encode(m.Command(sender="ground", seq=4,
                                                      action="tune_match", match_shift=-0.4)))])
    # each command replaces the last: without a scale the file's comes back
    assert core.objective.params.match.view_angle_scale_deg == \
        model.params.match.view_angle_scale_deg
    j.close()
    j2 = Journal(path, scenario=tiny_instance.name, instance_hash="h")
    again = SchedulerCore(tiny_instance, j2, CoreSettings(objective=model), clock.now_s,
                          observe_t=clock.observe)
    again.recover()
    assert again.objective.params.match.intercept == pytest.approx(base - 0.4)
    j2.close()

    j3 = Journal(tmp_path / "o.sqlite", scenario=tiny_instance.name, instance_hash="h")
    optwind = SchedulerCore(tiny_instance, j3, CoreSettings(), clock.now_s,
                            observe_t=clock.observe)
    optwind.recover()
    out = optwind.ingest([(R + "cmd", m.encode(m.Command(sender="ground", seq=1,
                                                         action="tune_match",
                                                         match_shift=0.5)))])
    assert not out.reoptimise and optwind.match_params() is None
    assert any("tune_match moves the model objective" in e["text"] for e in out.events)
    j3.close()


def test_a_reoptimisation_job_plans_with_the_rule_it_carries(tiny_instance, model):
    """The re-optimisation process holds the file's objective; a job carrying a moved match
    rule is planned and scored under the moved one."""
    import queue

    from planner.state import initial_state
    from services.onboard.scheduler import worker_loop

    state = initial_state(tiny_instance.start_site, tiny_instance.n_ratings)
    caps = {"max_total_distance_m": tiny_instance.max_total_distance_m,
            "max_distance_per_division_m": tiny_instance.max_distance_per_division_m}
    moved = model.with_match(replace(model.params.match,
                                     intercept=model.params.match.intercept - 2.0))
    got = {}
    for name, match in (("file", None), ("moved", moved.params.match)):
        requests, results = queue.Queue(), queue.Queue()
        requests.put((caps, state, Plan(visits=()), frozenset(), 60.0, "greedy", 5, match))
        requests.put(None)
        worker_loop(tiny_instance, requests, results, model)
        plan, _, error = results.get_nowait()
        assert error is None
        got[name] = plan
    judge = {"file": model, "moved": moved}
    for name, plan in got.items():
        want = judge[name].score(tiny_instance, plan.nodes, state).summary()
        assert plan.info["score"]["total"] == pytest.approx(want["total"])
    # the moved rule expects e^-2 of the matches: its plan's value is not the file's
    assert got["moved"].info["score"]["total"] != pytest.approx(got["file"].info["score"]["total"])
