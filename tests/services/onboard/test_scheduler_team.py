"""A team scheduler core without Zenoh: team-mates' news journaled, applied, checked, replayed;
commitments and the keep-out rule in its plans; contact lost and found."""

from __future__ import annotations

import numpy as np
import pytest

from planner.feasibility import check_plan
from planner.replan import planning_state
from planner.synthetic import random_instance
from schemas import messages as m
from services.onboard.clock import SimClock
from services.onboard.journal import Journal
from services.onboard.scheduler_state import CoreSettings, SchedulerCore

TEAM = ("r1", "r2")


@pytest.fixture
def inst():
    return random_instance(1, n_sites=6, n_divisions=4, n_patches=16)


def _core(inst, path, rover, team=TEAM, keep_out_m=0.0, clock=None):
    clock = clock or SimClock()
    j = Journal(path, scenario=inst.name, instance_hash="h", rover=rover)
    core = SchedulerCore(inst, j, CoreSettings(rover=rover, sender=f"scheduler-{rover}",
                                               team=team, keep_out_m=keep_out_m),
                         clock.now_s, observe_t=clock.observe)
    core.recover()
    return core


def _image(inst, rover, seq, node, t_s):
    sl = inst.views_of(node)
    patches = [m.PatchResult(patch=int(k), accepted=True,
                             ratings_deg=dict(zip(inst.rating_names, map(float, r), strict=True)))
               for k, r in zip(inst.view_patch[sl], inst.view_ratings_deg[sl], strict=True)]
    return m.encode(m.ImageReport(sender=rover, seq=seq, image_id=f"{rover}-n{node}", t_s=t_s,
                                  site=inst.site_names[int(inst.node_site[node])], pan_deg=0.0,
                                  tilt_deg=0.0, patches=patches))


def _news(core, seq, first_view=0):
    return m.encode(m.TeamNews(sender=core.settings.sender, seq=seq,
                               **core.news_fields(first_view)))


def _node_with_views(inst):
    return next(n for n in range(inst.n_nodes) if inst.views_of(n).stop > inst.views_of(n).start)


def test_team_mates_views_count_in_state_and_coverage(inst, tmp_path):
    """r1's accepted views, shared as news, count in r2's state and coverage and call a re-plan."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    node = _node_with_views(inst)
    r1.ingest([("skylight/r1/image", _image(inst, "r1", 10, node, 1.0))])
    assert len(r1.views_patch) > 0
    before = r2.coverage_fields()["model_value_pct"]
    out = r2.ingest([("skylight/r1/team", _news(r1, 11))])
    assert any("team-mate r1" in r for r in out.replan_reasons)
    assert not out.ack_seqs  # team news is not acknowledged to the rover
    state = r2.mission_state(commitments=False)
    assert len(state.views_patch) == len(r1.views_patch)
    assert r2.coverage_fields()["model_value_pct"] > before
    assert r2.coverage_fields()["model_value_pct"] == pytest.approx(
        r1.coverage_fields()["model_value_pct"])
    # the same news again tells nothing: journaled as a duplicate, not applied twice
    again = r2.ingest([("skylight/r1/team", _news(r1, 12))])
    assert not again.replan_reasons
    assert len(r2.mission_state(commitments=False).views_patch) == len(r1.views_patch)
    assert r2.journal.counts()["duplicate"] == 1


def test_commitments_of_earlier_rovers_only_and_keep_out(inst, tmp_path):
    """r2 plans around r1's committed stays (keep-out) and counts r1's planned views; r1
    ignores r2's plan; every plan passes the checker."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    assert r1.replan("start") is not None and r1.current.plan.visits
    for core, mate in ((r1, "r2"), (r2, "r1")):
        core.team.set_contact(mate, True)
    r2.ingest([("skylight/r1/team", _news(r1, 20))])
    forbidden = r2.plan_forbidden()
    r1_sites = {int(inst.node_site[v.node]) for v in r1.current.plan.visits}
    assert forbidden and all(int(inst.node_site[n]) in r1_sites for n in forbidden)
    assert len(r2.mission_state().views_patch) > len(r2.mission_state(commitments=False).views_patch)
    pub = r2.replan("start")
    assert pub is not None
    assert not check_plan(inst, pub.plan, planning_state(pub.state, pub.forbidden))
    for v in pub.plan.visits:  # no stay of r2 overlaps a stay of r1 at the same site
        for w in r1.current.plan.visits:
            if inst.node_site[v.node] == inst.node_site[w.node]:
                assert v.depart_s < w.arrive_s or w.depart_s < v.arrive_s
    # r1 is first in the order: r2's plan is no commitment of its
    r1.ingest([("skylight/r2/team", _news(r2, 21))])
    assert r1.plan_forbidden() == frozenset()


def test_contact_lost_drops_commitments_keeps_facts(inst, tmp_path):
    """A team-mate out of contact: its planned views stop counting and its stays keep us out
    for one division at most; its accepted views stay; back in contact, all of it counts."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    r1.ingest([("skylight/r1/image", _image(inst, "r1", 10, _node_with_views(inst), 1.0))])
    r1.replan("start")
    r2.team.set_contact("r1", True)
    r2.ingest([("skylight/r1/team", _news(r1, 11))])
    assert r2.plan_forbidden()
    with_r1 = r2.plan_forbidden()
    assert r2.team.set_contact("r1", False, t_s=0.0) == "team-mate r1 out of contact"
    # its planned views stop counting; its stays keep r2 out for one division more at most
    assert len(r2.mission_state().views_patch) == len(r1.views_patch)
    near = {int(n) for n in with_r1 if any(
        v.arrive_s <= inst.division_length_s for v in r1.current.plan.visits
        if inst.node_site[v.node] == inst.node_site[n])}
    assert r2.plan_forbidden() <= with_r1 and r2.plan_forbidden() <= frozenset(near)
    assert r2.team.set_contact("r1", True) == "team-mate r1 back in contact"
    assert r2.plan_forbidden() == with_r1


def test_team_news_replayed_at_recovery(inst, tmp_path):
    """A restarted scheduler rebuilds its team-mates' views and plans from its journal."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    r1.ingest([("skylight/r1/image", _image(inst, "r1", 10, _node_with_views(inst), 1.0))])
    r1.replan("start")
    r2.ingest([("skylight/r1/team", _news(r1, 11))])
    views, plan = r2.team.views_known(), r2.team.plans["r1"].version
    r2.journal.close()
    again = _core(inst, tmp_path / "b.sqlite", "r2")
    assert again.team.views_known() == views and again.team.plans["r1"].version == plan
    # and the catch-up of everything it has already is nothing new
    out = again.ingest([("skylight/r1/team/latest", _news(r1, 30))])
    assert not out.replan_reasons and again.journal.counts()["duplicate"] == 1


def test_gap_in_views_is_seen_and_filled(inst, tmp_path):
    """News that skips views leaves a gap (a catch-up is due); the full news fills it."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    nodes = [n for n in range(inst.n_nodes) if inst.views_of(n).stop > inst.views_of(n).start]
    r1.ingest([("skylight/r1/image", _image(inst, "r1", 10, nodes[0], 1.0))])
    first = len(r1.views_patch)
    r1.ingest([("skylight/r1/image", _image(inst, "r1", 11, nodes[1], 2.0))])
    r2.ingest([("skylight/r1/team", _news(r1, 12, first_view=first))])
    assert r2.team.gaps() == ["r1"]
    r2.ingest([("skylight/r1/team/latest", _news(r1, 13))])
    assert r2.team.gaps() == []
    assert len(r2.mission_state(commitments=False).views_patch) == len(r1.views_patch)


@pytest.mark.parametrize("edit, field", [
    ({"rover": "r3", "sender": "scheduler-r3"}, "rover"),  # not the key's team-mate
    ({"rating_names": ["nope"]}, "rating_names"),
    ({"views": [{"image_id": "x", "t_s": 1.0, "site": "nowhere", "patch": 0,
                 "ratings_deg": [0.0]}]}, "views.0.site"),
    ({"planned": [{"patch": 10**6, "ratings_deg": [0.0]}]}, "planned.0.patch"),
])
def test_bad_team_news_is_rejected_with_the_field(inst, tmp_path, edit, field):
    """Team news that does not fit the team or the instance is journaled as rejected, naming
    the field; nothing of it is applied."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    fields = {**r1.news_fields(0), "total_views": 1}
    z = len(inst.rating_names)
    for k, v in edit.items():
        if k in ("views", "planned"):
            v = [{**x, "ratings_deg": [0.0] * z} for x in v]
        fields[k] = v
    fields.setdefault("sender", "scheduler-r1")
    sender = fields.pop("sender")
    if fields["rating_names"] == ["nope"]:
        fields["views"], fields["planned"] = [], []
    payload = m.encode(m.TeamNews(sender=sender, seq=5, **fields))
    out = r2.ingest([("skylight/r1/team", payload)])
    assert r2.journal.counts()["rejected"] == 1
    assert out.events and out.events[0]["refs"]["field"] == field
    assert r2.team.views_known() == {"r1": 0}


@pytest.mark.parametrize("bad, why", [
    ({"sender": "scheduler-r2"}, "must come from scheduler-r1"),
    ({"first_view": 3, "total_views": 2}, "run past total_views"),
])
def test_team_news_schema_refuses_inconsistent_headers(bad, why):
    """TeamNews refuses a sender that is not the rover's scheduler and views past the total."""
    fields = {"sender": "scheduler-r1", "seq": 1, "rover": "r1", "t_s": 0.0,
              "rating_names": ["a"], "first_view": 0, "total_views": 0, **bad}
    with pytest.raises(m.MessageError, match=why):
        m.decode("team", m.TeamNews.model_construct(**fields).model_dump_json())


def test_own_team_key_is_not_an_input(inst, tmp_path):
    """A scheduler refuses news on its own team key (only its team-mates' are inputs)."""
    r1 = _core(inst, tmp_path / "a.sqlite", "r1")
    r1.ingest([("skylight/r1/team", _news(r1, 5))])
    assert r1.journal.counts()["rejected"] == 1
    assert np.array_equal(r1.mission_state().views_patch, np.zeros(0))


def test_light_heartbeat_of_a_missed_plan_asks_for_it(inst, tmp_path):
    """A heartbeat without its plan naming a version we lack marks a gap; the catch-up with
    the plan fills it; a heartbeat of a plan we have is nothing new."""
    r1, r2 = _core(inst, tmp_path / "a.sqlite", "r1"), _core(inst, tmp_path / "b.sqlite", "r2")
    r1.replan("start")
    light = m.encode(m.TeamNews(sender="scheduler-r1", seq=40,
                                **r1.news_fields(0, with_plan=False)))
    r2.ingest([("skylight/r1/team", light)])
    assert r2.team.gaps() == ["r1"] and "r1" not in r2.team.plans
    r2.ingest([("skylight/r1/team/latest", _news(r1, 41))])
    assert r2.team.gaps() == [] and r2.team.plans["r1"].version == r1.current.version
    again = m.encode(m.TeamNews(sender="scheduler-r1", seq=42,
                                **r1.news_fields(0, with_plan=False)))
    r2.ingest([("skylight/r1/team", again)])
    assert r2.journal.counts()["duplicate"] == 1
    with pytest.raises(m.MessageError, match="has_plan"):
        m.decode("team", m.TeamNews.model_construct(
            **{**r1.news_fields(0), "sender": "scheduler-r1", "seq": 1,
               "has_plan": False}).model_dump_json())
