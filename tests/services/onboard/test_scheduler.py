"""The scheduler core without Zenoh: journal-then-apply, duplicates, stale, bad input, replans,
commit window, recovery; and the clocks."""

from __future__ import annotations

import json
import time

import pytest
from helpers import scheduler_core

from planner.feasibility import check_plan
from planner.replan import planning_state
from planner.synthetic import random_instance
from schemas import messages as m
from services.onboard.clock import SimClock, WallClock, parse_utc
from services.onboard.journal import Journal
from services.onboard.scheduler_state import CoreSettings, SchedulerCore

R = "skylight/r1/"


class _Seq:
    def __init__(self, start=100):
        self.n = start

    def __call__(self):
        self.n += 1
        return self.n


@pytest.fixture
def inst():
    return random_instance(1, n_sites=6, n_divisions=4, n_patches=16)


def _core(inst, path, clock=None):
    return scheduler_core(inst, path, clock)


@pytest.fixture
def core(inst, tmp_path):
    c = _core(inst, tmp_path / "j.sqlite")
    assert c.replan("start") is not None
    yield c
    c.journal.close()


def _state_msg(seq, t_s, site, mode="idle", odo=0.0):
    return m.encode(m.RoverState(sender="r1", seq=seq, t_s=t_s, site=site, mode=mode,
                                 battery_soc=0.9, odometer_m=odo))


def _image_msg(inst, seq, node, t_s, *, reject=(), image_id=None):
    sl = inst.views_of(node)
    patches = []
    for i, (k, r) in enumerate(zip(inst.view_patch[sl], inst.view_ratings_deg[sl], strict=True)):
        ok = i not in reject
        patches.append(m.PatchResult(patch=int(k), accepted=ok, reason=None if ok else "blur",
                                     ratings_deg=dict(zip(inst.rating_names,
                                                          map(float, r), strict=True))))
    site = inst.site_names[int(inst.node_site[node])]
    return m.encode(m.ImageReport(sender="r1", seq=seq, image_id=image_id or f"img-{seq}",
                                  t_s=t_s, site=site, pan_deg=0.0, tilt_deg=-10.0,
                                  patches=patches))


def _first_visit(core):
    return core.current.plan.visits[0]


def test_start_plan_is_valid(core, inst):
    """The first plan passes the checker from the mission start."""
    assert core.current.version == 1
    assert check_plan(inst, core.current.plan, core.mission_state()) == []


def test_duplicates_applied_once(core, inst):
    """The same report twice (same batch and later) is applied once and counted as duplicate."""
    v = _first_visit(core)
    img = _image_msg(inst, 5, v.node, v.start_s)
    out = core.ingest([(R + "image", img), (R + "image", img)])
    core.ingest([(R + "image", img)])
    assert core.counters["accepted"] == 1 and core.counters["duplicates"] == 2
    assert len(core.views_patch) == inst.views_of(v.node).stop - inst.views_of(v.node).start
    assert out.ack_seqs == {"r1": [5, 5]}
    assert core.journal.counts() == {"accepted": 1, "rejected": 0, "duplicate": 2, "stale": 0}


def test_same_image_id_new_seq_is_duplicate(core, inst):
    """A re-sent image under a new seq but the same image_id is not counted twice."""
    v = _first_visit(core)
    core.ingest([(R + "image", _image_msg(inst, 5, v.node, v.start_s, image_id="a"))])
    core.ingest([(R + "image", _image_msg(inst, 6, v.node, v.start_s, image_id="a"))])
    assert core.counters["duplicates"] == 1


def test_stale_state_ignored_but_old_image_applied(core, inst):
    """An older state does not overwrite a newer one; an old (re-sent) image still counts."""
    site0 = inst.site_names[inst.start_site]
    core.ingest([(R + "state", _state_msg(10, 100.0, site0, odo=5.0))])
    out = core.ingest([(R + "state", _state_msg(9, 50.0, site0, odo=1.0))])
    assert core.last_state.odometer_m == 5.0 and core.counters["stale"] == 1
    assert out.ack_seqs == {"r1": [9]}
    v = _first_visit(core)
    core.ingest([(R + "image", _image_msg(inst, 3, v.node, v.start_s))])
    assert core.counters["accepted"] == 2


@pytest.mark.parametrize(("payload", "field"), [
    (b"{not json", "<payload>"),
    (json.dumps({"schema_version": 9, "sender": "r1", "seq": 1}).encode(), "schema_version"),
    (json.dumps({"schema_version": 1, "sender": "r1", "seq": "one", "t_s": 0, "mode": "idle",
                 "battery_soc": 1, "site": "S0"}).encode(), "seq"),
    (b'{"schema_version": 1, "pad": "' + b"x" * 2_000_000 + b'"}', "<payload>"),
    (_state_msg(1, 0.0, "Nowhere"), "site"),
])
def test_bad_input_rejected_journaled_and_reported(core, payload, field):
    """Malformed or meaningless input is journaled as rejected with an event naming the field."""
    out = core.ingest([(R + "state", payload)])
    assert core.counters["rejected"] == 1
    assert out.events[0]["kind"] == "rejected"
    assert out.events[0]["refs"]["field"] == field
    assert core.journal.counts()["rejected"] == 1
    # and the scheduler goes on
    core.ingest([(R + "state", _state_msg(2, 1.0, "S0"))])
    assert core.counters["accepted"] == 1


def test_unknown_patch_and_missing_ratings(core, inst):
    """An image naming a patch that does not exist, or lacking ratings, is rejected."""
    bad = json.loads(_image_msg(inst, 7, 0, 0.0))
    bad["patches"][0]["patch"] = 9999
    out = core.ingest([(R + "image", json.dumps(bad).encode())])
    assert out.events[0]["refs"]["field"] == "patches.0.patch"
    bad = json.loads(_image_msg(inst, 8, 0, 0.0))
    bad["patches"][0]["ratings_deg"] = {}
    out = core.ingest([(R + "image", json.dumps(bad).encode())])
    assert out.events[0]["refs"]["field"] == "patches.0.ratings_deg"


def test_command_only_from_ground(core):
    """A command from anyone but the ground id is refused; the ground's is obeyed."""
    villain = m.encode(m.Command(sender="villain", seq=1, action="pause"))
    out = core.ingest([(R + "cmd", villain)])
    assert not core.paused and out.events[0]["refs"]["field"] == "sender"
    core.ingest([(R + "cmd", m.encode(m.Command(sender="ground", seq=1, action="pause")))])
    assert core.paused and core.replan("x") is None
    out = core.ingest([(R + "cmd", m.encode(m.Command(sender="ground", seq=2, action="resume")))])
    assert not core.paused and out.replan_reasons


def test_exclude_sites_command(core, inst):
    """Excluded sites never appear in later plans, which stay valid."""
    site = inst.site_names[int(inst.node_site[_first_visit(core).node])]
    cmd = m.Command(sender="ground", seq=3, action="set_constraints",
                    constraints=m.Constraints(exclude_sites=[site]))
    out = core.ingest([(R + "cmd", m.encode(cmd))])
    assert out.reoptimise
    pub = core.replan("constraints")
    assert site not in {inst.site_names[int(inst.node_site[v.node])] for v in pub.plan.visits}
    assert check_plan(inst, pub.plan, planning_state(core.mission_state(), core.forbidden)) == []


def test_rejected_image_triggers_valid_replan(core, inst):
    """A rejected patch calls for a re-plan; the repaired plan is valid from the state after it."""
    v = _first_visit(core)
    site = inst.site_names[int(inst.node_site[v.node])]
    core.ingest([(R + "state", _state_msg(20, v.start_s, site, "imaging"))])
    out = core.ingest([(R + "image", _image_msg(inst, 21, v.node, v.start_s + 1, reject=(0,)))])
    assert any("rejected" in r for r in out.replan_reasons)
    pub = core.replan("; ".join(out.replan_reasons))
    assert pub.version == 2
    assert check_plan(inst, pub.plan, planning_state(core.mission_state(), core.forbidden)) == []


def test_commit_window_keeps_visit_in_progress(core, inst):
    """While the rover images at the first visit, a re-plan keeps that visit unchanged."""
    v = _first_visit(core)
    site = inst.site_names[int(inst.node_site[v.node])]
    core.now_s = lambda: v.start_s + 1.0
    core.ingest([(R + "state", _state_msg(30, v.start_s + 1.0, site, "imaging"))])
    pub = core.replan("test")
    assert pub.plan.visits[0] == v and pub.committed == v
    assert check_plan(inst, type(pub.plan)(visits=pub.plan.visits[1:]),
                      planning_state(pub.state, core.forbidden)) == []


def test_off_plan_and_late_detected(core, inst):
    """The rover at a site the plan never uses, or far behind, calls for a re-plan."""
    used = {int(inst.node_site[v.node]) for v in core.current.plan.visits} | {inst.start_site}
    unused = [s for s in range(inst.n_sites) if s not in used]
    if unused:
        out = core.ingest([(R + "state", _state_msg(40, 1.0, inst.site_names[unused[0]]))])
        assert any("did not put it" in r for r in out.replan_reasons)
    # the visit with the least slack, the rover at the site farthest from it just after its
    # planned start: it cannot make it in its window any more
    def slack(v):
        far_m = inst.distance_m[int(inst.node_site[v.node])].max()
        return inst.node_close_s[v.node] - v.start_s - far_m / inst.speed_m_per_s
    tight = min(core.current.plan.visits, key=slack)
    assert slack(tight) < 0
    far = int(inst.distance_m[int(inst.node_site[tight.node])].argmax())
    core.now_s = lambda: tight.start_s + 1.0
    out = core.ingest([(R + "state", _state_msg(41, tight.start_s + 1.0,
                                                inst.site_names[far], "driving"))])
    assert any("late" in r for r in out.replan_reasons)


def test_division_tick(core, inst):
    """Crossing into a new division asks for a re-plan once."""
    t = [0.0]
    core.now_s = lambda: t[0]
    core.on_tick()
    t[0] = inst.division_length_s + 1
    assert core.on_tick() == "division 1 begins"
    assert core.on_tick() is None


def test_recovery_rebuilds_the_same_state(inst, tmp_path):
    """A new core on the same journal has the same coverage, plan version and counters."""
    path = tmp_path / "j.sqlite"
    a = _core(inst, path)
    pub = a.replan("start")
    a.journal_plan(pub, None, None)
    v = pub.plan.visits[0]
    site = inst.site_names[int(inst.node_site[v.node])]
    a.ingest([(R + "state", _state_msg(50, v.start_s, site, "imaging", odo=12.0)),
              (R + "image", _image_msg(inst, 51, v.node, v.start_s, reject=(1,))),
              (R + "image", b"junk")])
    pub2 = a.replan("rejected")
    a.journal_plan(pub2, None, None)
    before = (a.coverage_fields(), a.current.version, dict(a.counters))
    a.journal.close()
    b = _core(inst, path)
    after = (b.coverage_fields(), b.current.version, dict(b.counters))
    assert before[0]["patches"] == after[0]["patches"]
    assert before[0]["model_value_pct"] == after[0]["model_value_pct"]
    assert before[1] == after[1]
    assert before[2] == after[2]
    assert [v.node for v in b.current.plan.visits] == [v.node for v in a.current.plan.visits]
    # and a duplicate after the restart is still recognised
    b.ingest([(R + "image", _image_msg(inst, 51, v.node, v.start_s, reject=(1,)))])
    assert b.counters["duplicates"] == 1
    b.journal.close()


def test_other_scenario_journal_refused(inst, tmp_path):
    """A journal made for another instance cannot be opened by this one."""
    path = tmp_path / "j.sqlite"
    Journal(path, scenario="other", instance_hash="zzz").close()
    with pytest.raises(ValueError, match="belongs to scenario 'other'"):
        _core(inst, path)


# ----- clocks --------------------------------------------------------------------------------

def test_sim_clock_follows_messages_and_never_rewinds():
    """A simulated clock runs at the given rate from the last message and never goes back."""
    c = SimClock()
    assert c.now_s() == 0.0
    assert c.set(100.0, 1000.0)
    time.sleep(0.01)
    assert c.now_s() > 100.0
    assert not c.set(50.0, 0.0)  # a rewind is ignored, the pause is kept
    t = c.now_s()
    time.sleep(0.01)
    assert c.now_s() == t >= 100.0
    c.observe(500.0)
    assert c.now_s() == 500.0


def test_wall_clock_and_utc_parsing():
    """The wall clock counts from the mission start; times need a timezone."""
    assert WallClock("2000-01-01T00:00:00Z").now_s() > 7e8
    assert WallClock("2999-01-01T00:00:00Z").now_s() == 0.0
    with pytest.raises(ValueError, match="no timezone"):
        parse_utc("2025-01-01T00:00:00")
    with pytest.raises(ValueError, match="rate"):
        WallClock("2025-01-01T00:00:00Z", rate=0)


def test_future_rover_time_not_believed(inst, tmp_path):
    """A report far ahead of the clock is placed at the clock's time, in the journal too."""
    clock = SimClock(t_s=100.0)
    j = Journal(tmp_path / "j.sqlite", scenario=inst.name, instance_hash="h")
    core = SchedulerCore(inst, j, CoreSettings(max_clock_skew_s=60.0), clock.now_s)
    core.recover()
    node = int(inst.node_index(0, int(inst.node_site[0]))) if inst.node_division[0] == 0 else 0
    out = core.ingest([(R + "image", _image_msg(inst, 1, node, 100.0 + 3 * 3600.0))])
    assert out.events[0]["refs"]["what"] == "clock_skew"
    assert [r.t_s for r in j.messages()] == [100.0]
    late = core.ingest([(R + "image", _image_msg(inst, 2, node, 10.0))])  # old: believed
    assert late.events == [] and [r.t_s for r in j.messages()] == [100.0, 10.0]
    j.close()


def test_offer_publishes_only_better_valid_plans(core, inst):
    """A background plan is published (re-timed, valid) when worth more now; never when not."""
    from dataclasses import replace as dc_replace

    from planner.plan import Plan
    from planner.scoring import score_route

    _, after, warm, _ = core.reoptimise_inputs()
    assert len(warm.visits) >= 2
    one = Plan(visits=warm.visits[:1])
    assert score_route(inst, one.nodes, after).total < score_route(inst, warm.nodes, after).total
    assert core.offer(one, 0.1) is None  # worse than the current plan
    core.current = dc_replace(core.current, plan=one)
    pub = core.offer(warm, 0.1)
    assert pub is not None and pub.method == "reoptimise" and pub.version == 2
    assert check_plan(inst, pub.plan, planning_state(pub.state, core.forbidden)) == []


def test_a_message_that_breaks_apply_does_not_poison_the_journal(core, inst, monkeypatch):
    """If applying a journaled message fails, the core reports it and goes on, live and on
    replay (where the row is quarantined: it would fail at every restart)."""
    def boom(*_a, **_k):
        raise ZeroDivisionError("bug")

    monkeypatch.setattr(core, "_apply_image", boom)
    out = core.ingest([(R + "image", _image_msg(inst, 70, 0, 0.0))])
    assert out.events[0]["refs"]["what"] == "apply_failed"
    assert core.counters["accepted"] == 1
    assert core.recover() == 0  # replay survives it too, and sets the row aside
    assert [e["refs"]["what"] for e in core.recovery_events] == ["quarantined"]


def test_sim_mode_skew_bound_follows_the_rate():
    """Sim mode's default bound: 60 s at rest, 5 ms of wall time at speed; wall mode none."""
    from services.onboard.scheduler import SchedulerSettings, sim_skew_bound_s

    assert sim_skew_bound_s(0.0) == 60.0
    assert sim_skew_bound_s(201_600.0) == pytest.approx(1008.0)  # tiny in 3 wall s
    assert sim_skew_bound_s(201_600.0) < 3600.0 - 201_600.0 * 0.005  # a 1 h step, 5 ms late
    assert SchedulerSettings(journal="j", synthetic_seed=1).max_clock_skew_s is None
    with pytest.raises(ValueError, match="max_clock_skew_s"):
        SchedulerSettings(journal="j", synthetic_seed=1, max_clock_skew_s=0.0)


def test_skew_is_judged_at_arrival_and_reported_once_per_batch(inst, tmp_path):
    """A report's time is compared with the clock when it arrived (not when handled), and a
    batch of skewed reports gives one event naming the skew and the count; all still count."""
    clock = SimClock(t_s=1000.0)
    j = Journal(tmp_path / "j.sqlite", scenario=inst.name, instance_hash="h")
    core = SchedulerCore(inst, j, CoreSettings(), clock.now_s, skew_bound_s=lambda: 500.0)
    core.recover()
    # arrived at t=400 (the clock has moved on to 1000 since): 700 s ahead of its arrival
    out = core.ingest([(R + "state", _state_msg(1, 1100.0, inst.site_names[0]), 400.0)])
    assert [e["refs"]["what"] for e in out.events] == ["clock_skew"]
    assert out.events[0]["refs"]["skew_s"] == pytest.approx(700.0)
    assert [r.t_s for r in j.messages()] == [400.0]
    node = 0
    out = core.ingest([(R + "image", _image_msg(inst, 2, node, 4000.0), 1000.0),
                       (R + "image", _image_msg(inst, 3, node, 4100.0), 1000.0),
                       (R + "state", _state_msg(4, 1200.0, inst.site_names[0]), 1000.0)])
    skews = [e for e in out.events if e["refs"].get("what") == "clock_skew"]
    assert len(skews) == 1 and skews[0]["refs"]["reports"] == 2
    assert skews[0]["refs"]["skew_s"] == pytest.approx(3100.0)
    assert core.clock_skewed == 3 and len(core.views_patch) > 0  # the images count
    assert core.status_fields(0)["counters"].clock_skewed == 3  # and Status reports them
    j.close()


def test_first_plan_is_not_empty_on_mars_arsia(tmp_path):
    """The first plan on the Mars scenario (whose repair-from-nothing came back empty every
    time) has visits, passes the checker and is worth at least the greedy plan."""
    from pathlib import Path

    from planner.scoring import score_route
    from planner.solvers.greedy import greedy_route
    from services.pipeline.team import load_mission_instance

    inst = load_mission_instance(Path(__file__).resolve().parents[3] / "scenarios" /
                                 "mars_arsia.toml", None)
    core = _core(inst, tmp_path / "j.sqlite")
    pub = core.replan("start", budget_s=1.0)
    state = core.mission_state()
    assert pub.plan.visits
    assert check_plan(inst, pub.plan, state) == []
    greedy = score_route(inst, greedy_route(inst, state), state).total
    assert score_route(inst, pub.plan.nodes, state).total >= greedy - 1e-9
    core.journal.close()
