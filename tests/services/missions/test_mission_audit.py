"""Tests for services.missions.mission_audit: the report of a run, from its rover log, journal and wire."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from planner.feasibility import schedule
from planner.synthetic import random_instance
from services.missions.mission_audit import (
    JournalRecord,
    RoverLog,
    RunRecord,
    accepted_views,
    audit_run,
    check_journal_plans,
    check_wire_plans,
    lost_accepted_images,
    offline_plan,
    value_of_views,
)
from services.onboard.journal import Journal, MessageRow, PlanRow, read_messages
from services.onboard.rover_outbox import RoverOutbox, read_reports


def test_check_journal_plans_accepts_good_and_flags_bad_plans():
    """The runner's plan check passes a scheduled route and flags an impossible time line."""
    inst = random_instance(2, n_sites=4, n_divisions=3)
    nodes = [n for n in range(inst.n_nodes) if inst.node_site[n] != inst.start_site][:1]
    nodes += [n for n in range(inst.n_nodes) if inst.node_division[n] == 2][:1]
    plan = schedule(inst, nodes)
    assert plan is not None
    rows = [[v.node, v.arrive_s, v.start_s, v.depart_s] for v in plan.visits]
    good = [PlanRow(1, 0.0, "repair", "start", 0.01, rows)]
    assert check_journal_plans(inst, good, {}) == []
    broken = [r[:] for r in rows]
    broken[-1][2] = broken[-1][3] = inst.node_close_s[broken[-1][0]] + 999.0  # past its window
    problems = check_journal_plans(inst, [PlanRow(2, 0.0, "repair", "x", 0.01, broken)], {})
    assert problems and all(p.startswith("plan version 2") for p in problems)


def _journaled(inst, version, plan, state, committed=0, **kw):
    from services.onboard.journal import state_to_json

    return PlanRow(version, state.t_s, "repair", "r", 0.01,
                   [[v.node, v.arrive_s, v.start_s, v.depart_s] for v in plan.visits],
                   state=state_to_json(state, **kw), committed=committed)


def test_journaled_state_checks_the_first_leg_and_the_division_charge():
    """With the journaled state, a first leg that cannot be driven in time and distance
    already charged to the division are caught; from the first visit alone they were not."""

    from planner.state import MissionState

    inst = dataclasses.replace(random_instance(2, n_sites=4, n_divisions=3),
                               max_distance_per_division_m=500.0)
    far = [n for n in range(inst.n_nodes) if inst.node_site[n] != inst.start_site
           and inst.node_division[n] == 0 and inst.distance_m[inst.start_site,
                                                               inst.node_site[n]] > 0]
    assert far
    start = MissionState(t_s=0.0, site=inst.start_site,
                         views_ratings_deg=np.zeros((0, inst.n_ratings), dtype=np.int32))
    plan = schedule(inst, far[:1], start)
    assert plan is not None
    assert check_journal_plans(inst, [_journaled(inst, 1, plan, start)], {}) == []
    # the same plan, claimed from a state later than its arrival allows: the first leg breaks
    late = dataclasses.replace(start, t_s=plan.visits[0].arrive_s)
    problems = check_journal_plans(inst, [_journaled(inst, 2, plan, late)], {})
    assert problems and "visit 0" in problems[0] and "travel" in problems[0]
    # the division's distance already used up: the first leg breaks the per-division cap
    spent = dataclasses.replace(start, distance_in_division_m=500.0)
    problems = check_journal_plans(inst, [_journaled(inst, 3, plan, spent)], {})
    assert problems and "max_distance_per_division_m" in problems[0]
    # the old check (no state journaled) sees neither, and says what it could not see
    old = [dataclasses.replace(_journaled(inst, 4, plan, spent), state=None, committed=0)]
    assert check_journal_plans(inst, old, {}) == []
    # an excluded (forbidden) node in the plan is a problem
    problems = check_journal_plans(
        inst, [_journaled(inst, 5, plan, start, forbidden=frozenset({far[0]}))], {})
    assert problems and "already visited" in problems[0]


def test_committed_visit_must_match_the_journaled_state():
    """The committed first visit precedes the state: the state must be at its site, after it."""
    from planner.replan import advance_past
    from planner.state import MissionState

    inst = random_instance(2, n_sites=4, n_divisions=3)
    start = MissionState(t_s=0.0, site=inst.start_site,
                         views_ratings_deg=np.zeros((0, inst.n_ratings), dtype=np.int32))
    nodes = [n for n in range(inst.n_nodes) if inst.node_division[n] == 0][:1] + \
        [n for n in range(inst.n_nodes) if inst.node_division[n] == 2][:1]
    whole = schedule(inst, nodes, start)
    assert whole is not None
    after = advance_past(inst, start, whole.visits[0])
    rest = schedule(inst, nodes[1:], after)
    from planner.plan import Plan

    plan = Plan(visits=(whole.visits[0], *rest.visits))
    assert check_journal_plans(inst, [_journaled(inst, 1, plan, after, committed=1)], {}) == []
    problems = check_journal_plans(inst, [_journaled(inst, 2, plan, start, committed=1)], {})
    assert any("committed visit 0" in p for p in problems)


def test_lost_images_are_counted_against_the_journal(tmp_path):
    """An accepted image report the journal does not hold is counted lost; others are not."""
    with RoverOutbox(tmp_path / "rover.sqlite", "r1") as box:
        seqs = [box.add("image", "skylight/r1/image", 1.0, lambda s: b"{}", image_id=f"i{i}",
                        n_patches=2, n_accepted=n_ok) for i, n_ok in enumerate([1, 0, 2])]
    with Journal(tmp_path / "journal.sqlite", scenario="s", instance_hash="h") as j:
        j.record([MessageRow(key="skylight/r1/image", kind="image", status="accepted",
                             payload=b"{}", sender="r1", seq=seqs[0])])
    lost, held = lost_accepted_images(read_reports(tmp_path / "rover.sqlite"),
                                      read_messages(tmp_path / "journal.sqlite"), "r1")
    assert lost == [seqs[2]] and held == {seqs[0]}  # seqs[1] had nothing accepted


def test_offline_plan_value_over_time_ends_at_its_value():
    """The offline plan's value by division end climbs to its model value."""
    inst = random_instance(5, n_sites=5, n_divisions=3)
    off = offline_plan(inst, "greedy", 2.0, 0)
    values = [v for _t, v in off["value_over_time"]]
    assert values == sorted(values)
    np.testing.assert_allclose(values[-1], off["model_value_pct"])




def test_wire_plans_are_checked_and_foreign_ones_flagged():
    """A published plan of this instance passes; one made for another instance is flagged."""
    from services.pipeline.plan_io import plan_to_wire

    inst = random_instance(2, n_sites=4, n_divisions=3)
    other = random_instance(3, n_sites=4, n_divisions=3)
    nodes = [n for n in range(inst.n_nodes) if inst.node_division[n] == 1][:1]
    plan = schedule(inst, nodes)
    wire = plan_to_wire(inst, plan, version=1).model_dump_json().encode()
    assert check_wire_plans(inst, [wire], {}) == []
    foreign = plan_to_wire(other, schedule(other, [0]), version=2).model_dump_json().encode()

    hashed = dataclasses.replace(inst, input_hash="this-one")
    assert check_wire_plans(hashed, [foreign], {})




# ----- the whole audit on a hand-made run ------------------------------------------------------


def _state(seq: int, t_s: float, mode: str = "driving", odometer_m: float = 5.0) -> bytes:
    from schemas.messages import RoverState

    return RoverState(sender="r1", seq=seq, t_s=t_s, site="s0", mode=mode, battery_soc=1.0,
                      odometer_m=odometer_m).model_dump_json().encode()


def _image(inst, seq: int, t_s: float, verdicts: list[tuple[int, str | None]]) -> bytes:
    from schemas.messages import ImageReport, PatchResult

    patches = [PatchResult(patch=p, accepted=reason is None, reason=reason,
                           ratings_deg={n: 10.4 + k for k, n in enumerate(inst.rating_names)})
               for p, reason in verdicts]
    return ImageReport(sender="r1", seq=seq, image_id=f"img{seq}", t_s=t_s, site="s0",
                       pan_deg=0.0, tilt_deg=0.0, patches=patches).model_dump_json().encode()


@pytest.fixture
def hand_run(tmp_path):
    """A rover log of one state and three images, and a journal that holds only some of them."""
    inst = random_instance(2, n_sites=4, n_divisions=3)
    day = inst.division_length_s
    box = RoverOutbox(tmp_path / "rover.sqlite", "r1")
    seqs = {}
    with box:
        seqs["state"] = box.add("state", "skylight/r1/state", 10.0, lambda s: _state(s, 10.0))
        for name, t, verdicts in (("a", 20.0, [(0, None), (1, None)]),
                                  ("b", 2.5 * day, [(2, None), (3, "blur")]),
                                  ("c", 2.6 * day, [(1, "exposure")])):
            seqs[name] = box.add("image", "skylight/r1/image", t,
                                 lambda s, t=t, v=verdicts: _image(inst, s, t, v),
                                 image_id=name, n_patches=len(verdicts),
                                 n_accepted=sum(r is None for _p, r in verdicts))
        box.set_meta("sim_snapshot", json.dumps({"odometer_m": 42.0}))
        box.set_meta("link_counts", json.dumps({"up": {"dropped": 2}, "down": {}}))
        payload = {r.seq: r.payload for r in read_reports(tmp_path / "rover.sqlite")}
    with Journal(tmp_path / "journal.sqlite", scenario="s", instance_hash="h") as j:
        # the state journaled at the scheduler's clock (5 s), behind the rover's 10 s: clipped
        j.record([MessageRow(key="skylight/r1/state", kind="state", status="accepted",
                             payload=payload[seqs["state"]], sender="r1", seq=seqs["state"],
                             t_s=5.0),
                  MessageRow(key="skylight/r1/image", kind="image", status="accepted",
                             payload=payload[seqs["a"]], sender="r1", seq=seqs["a"], t_s=20.0),
                  MessageRow(key="skylight/r1/image", kind="image", status="rejected",
                             payload=b"{", reason="not JSON")])
    return inst, tmp_path, seqs


def test_audit_of_a_hand_made_run(hand_run):
    """Counts, the lost image, distance, value over time and each fault's evidence, by hand."""
    from services.onboard.faults import ResolvedFault

    inst, d, seqs = hand_run
    day = inst.division_length_s
    faults = [ResolvedFault(0, "drop", 0.0, 3 * day), ResolvedFault(1, "rover_slow", 0.0, 15.0),
              ResolvedFault(2, "reject_burst", 2 * day, 3 * day, {"reason": "blur"}),
              ResolvedFault(3, "clock_jump", 0.0, 0.0), ResolvedFault(4, "malformed", 1.0, 1.0)]
    rec = RunRecord(label="hand", faults_path=None, faults=faults, wall_s=1.0, rate=1.0,
                    finished=True, rover_log=d / "rover.sqlite", journal=d / "journal.sqlite",
                    rover="r1")
    r = audit_run(inst, rec)
    assert (r.images_taken, r.images_with_accepted) == (3, 2)
    assert (r.patch_views_accepted, r.patch_views_rejected) == (3, 2)
    assert r.accepted_images_lost == 1 and r.journal_image_reports == 1  # "b" never journaled
    assert r.distance_m == 42.0 and r.plans_published == 0 and r.replans == 0
    ratings = np.array([[10.4 + k for k in range(inst.n_ratings)]] * 3)
    whole = value_of_views(inst, np.array([0, 1, 2]), ratings)
    first = value_of_views(inst, np.array([0, 1]), ratings[:2])
    assert r.value_total == pytest.approx(whole.total)
    assert [v for _t, v in r.value_over_time] == pytest.approx(
        [first.model_value_pct, first.model_value_pct, whole.model_value_pct])
    effects = {f["kind"]: f["effect"] for f in r.faults}
    assert effects["drop"] == {"up_dropped": 2, "down_dropped": 0}
    assert effects["rover_slow"] == {"driving_states": 1}
    assert effects["reject_burst"] == {"patches_rejected": 1}  # the exposure one is not blur
    assert effects["clock_jump"] == {"reports_shifted": 0, "reports_caught_clock_skew": 1,
                                     "max_skew_caught_s": 5}
    assert effects["malformed"] == {"journal_rejected": 1}
    assert not any(f["survived"] for f in r.faults)  # an accepted image was lost
    assert "link counters" in r.notes[-1]


def test_rover_log_keeps_undecodable_reports_as_notes(hand_run, tmp_path):
    """A report whose payload is not a valid message is named, not fatal."""
    import sqlite3

    _inst, d, seqs = hand_run
    db = sqlite3.connect(d / "rover.sqlite")
    with db:
        db.execute("UPDATE report SET payload = ? WHERE seq = ?", (b'{"schema_version": 1}',
                                                                  seqs["c"]))
    db.close()
    log = RoverLog.read(d / "rover.sqlite")
    assert len(log.reports) == 3 and len(log.undecodable) == 1
    assert f"seq {seqs['c']}" in log.undecodable[0]


def test_journal_record_of_a_missing_file_is_empty(tmp_path):
    """No journal (the scheduler never wrote one) is an empty record, not an error."""
    rec = JournalRecord.read(tmp_path / "none.sqlite")
    assert rec.messages == [] and rec.plans == [] and rec.clipped == []


def test_accepted_views_by_time_and_rounded_like_the_scheduler(hand_run):
    """Views taken by ``until_s`` only; the state built from them holds whole degrees."""
    from services.onboard.mission_state import build_mission_state

    inst, d, _ = hand_run
    patch, ratings = accepted_views(d / "rover.sqlite", inst.rating_names, until_s=30.0)
    assert patch.tolist() == [0, 1] and ratings.shape == (2, inst.n_ratings)
    state = build_mission_state(inst.n_ratings, site=0, views_patch=patch,
                                views_ratings_deg=ratings)
    assert state.views_ratings_deg.dtype == np.int32
    assert state.views_ratings_deg[0].tolist() == [round(10.4 + k) for k in range(inst.n_ratings)]


@pytest.mark.parametrize("key, value", [("sim_snapshot", "{"), ("link_counts", "[1, 2]"),
                                        ("link_counts", '{"up": {"dropped": "x"}}')])
def test_malformed_simulator_meta_names_the_log(tmp_path, key, value):
    """A simulator entry that is not what the simulator writes is an error naming the log."""
    from services.missions.mission_audit import RoverEnd

    with RoverOutbox(tmp_path / "rover.sqlite", "r1") as box:
        box.set_meta(key, value)
    with pytest.raises(ValueError, match=r"rover log .*rover\.sqlite: malformed simulator meta"):
        RoverEnd.read(tmp_path / "rover.sqlite")


def test_a_rover_that_saved_nothing_drove_nothing(tmp_path):
    """No snapshot and no link counters: zero distance and no counters, not an error."""
    from services.missions.mission_audit import RoverEnd

    with RoverOutbox(tmp_path / "rover.sqlite", "r1"):
        pass
    assert RoverEnd.read(tmp_path / "rover.sqlite") == RoverEnd()


def _aimed_report(inst, seq: int, node: int, image: int, verdicts, tilt_shift_deg: float = 0.0):
    """An image report of ``image`` at ``node``, mid-division, with each patch's verdict."""
    from schemas.messages import ImageReport, PatchResult

    t_s = (int(inst.node_division[node]) + 0.5) * inst.division_length_s
    patches = [PatchResult(patch=p, accepted=reason is None, reason=reason,
                           ratings_deg={n: 5.0 for n in inst.rating_names})
               for p, reason in verdicts]
    msg = ImageReport(sender="r1", seq=seq, image_id=f"img{seq}", t_s=t_s,
                      site=inst.site_names[int(inst.node_site[node])],
                      pan_deg=float(inst.image_pan_deg[image]) % 360.0,
                      tilt_deg=float(inst.image_tilt_deg[image]) + tilt_shift_deg,
                      patches=patches)
    return t_s, msg.model_dump_json().encode()


def test_model_objective_audit_predicts_from_the_images_the_rover_kept(tiny_instance, tmp_path):
    """Under the model objective the audit maps each image report to the instance's image (the
    node of its division and site, its pan and tilt), leaves out an image whose every patch
    was rejected and one the instance does not hold, and gives by division end what the
    objective predicts of the images and views the ground had by then."""
    from planner.solvers import solve_checked
    from services.missions.mission_audit import predicted_of_views
    from services.pipeline.objectives import objective

    inst, goal = tiny_instance, objective("model")
    plan, _ = solve_checked("greedy", inst, time_limit_s=5.0, seed=0, objective=goal)
    route = plan.nodes

    def patches_of(image):
        return [int(p) for p in inst.view_patch[inst.view_image == image]][:3] or [0]

    kept = [(n, i) for n in route for i in range(inst.images_of(n).start, inst.images_of(n).stop)]
    other = next(n for n in range(inst.n_nodes)
                 if n not in route and inst.images_of(n).stop > inst.images_of(n).start)
    node0, image0 = kept[0]
    assert inst.image_aimed(node0, float(inst.image_pan_deg[image0]),
                            float(inst.image_tilt_deg[image0]) + 20.0) == -1
    reports = [(n, i, [(p, None) for p in patches_of(i)], 0.0) for n, i in kept] + [
        (node0, image0, [(0, None)], 20.0),  # aimed where the instance has no image
        (other, inst.images_of(other).start,  # every patch rejected
         [(p, "blur") for p in patches_of(inst.images_of(other).start)], 0.0)]
    with RoverOutbox(tmp_path / "rover.sqlite", "r1") as box:
        for node, image, verdicts, shift in reports:
            t_s, payload = _aimed_report(inst, 0, node, image, verdicts, shift)
            box.add("image", "skylight/r1/image", t_s,
                    lambda s, n=node, i=image, v=verdicts, d=shift: _aimed_report(inst, s, n, i, v, d)[1],
                    image_id=f"i{image}-{shift}", n_patches=len(verdicts),
                    n_accepted=sum(r is None for _p, r in verdicts))
    rec = RunRecord(label="model", faults_path=None, faults=[], wall_s=1.0, rate=1.0,
                    finished=True, rover_log=tmp_path / "rover.sqlite",
                    journal=tmp_path / "journal.sqlite", rover="r1")
    r = audit_run(inst, rec, goal)
    assert r.objective == "model" and r.predicted_over_time is not None
    assert audit_run(inst, rec).predicted_pct is None  # OPTWIND's audit predicts nothing more

    def expected(until_s):
        def due(node):
            return (int(inst.node_division[node]) + 0.5) * inst.division_length_s <= until_s
        patch = np.array([p for n, _i, vs, _d in reports if due(n) for p, why in vs
                          if why is None], dtype=np.int64)
        ratings = np.full((patch.size, inst.n_ratings), 5.0)
        images = np.array([i for n, i in kept if due(n)], dtype=np.int64)
        return predicted_of_views(inst, goal, patch, ratings, images)

    ends = [(k + 1) * inst.division_length_s for k in range(inst.n_divisions)]
    assert [v for _t, v in r.predicted_over_time] == pytest.approx([expected(t) for t in ends])
    # what the objective predicts of the plan itself: every image it planned was kept
    assert r.predicted_pct == pytest.approx(goal.score(inst, route).model_value_pct)
    assert r.predicted_pct > 10.0


def test_offline_plan_under_the_model_objective_says_what_it_predicts(tiny_instance):
    """Under the model objective the offline plan also reports its predicted model, by
    division end too, ending at the plan's prediction; under OPTWIND it has none."""
    from services.pipeline.objectives import objective

    goal = objective("model")
    off = offline_plan(tiny_instance, "greedy", 5.0, 0, objective=goal)
    assert off["objective"] == "model" and 10.0 < off["predicted_pct"] <= 100.0
    assert len(off["predicted_over_time"]) == tiny_instance.n_divisions
    assert off["predicted_over_time"][-1][1] == pytest.approx(off["predicted_pct"])
    assert "predicted_pct" not in offline_plan(tiny_instance, "greedy", 5.0, 0)
