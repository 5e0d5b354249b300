"""Team news over mutual TLS: a scheduler publishes only under its own rover id, its
team-mates read it and query its catch-up, rovers read none of it, forgeries are dropped."""

from __future__ import annotations

import time

import pytest

from services.onboard.bus import (
    BusSettings,
    RoverKeys,
    TlsFiles,
    access_control,
    free_tcp_endpoint,
    publish_json,
    query_json,
)
from services.onboard.certs import make_certs

TEAM = ("r1", "r2")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls") / "certs"
    make_certs(d, TEAM)
    return d


def _open(ep, certs_dir, ident, mode="client"):
    import zenoh

    return zenoh.open(BusSettings(mode=mode, connect=(ep,) if mode == "client" else (),
                                  listen=(ep,) if mode == "router" else (),
                                  tls=TlsFiles.from_dir(certs_dir, ident),
                                  acl_rovers=TEAM if mode == "router" else ()).to_config())


def _collect(session, key):
    got: list[bytes] = []
    session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got


def _until(fn, timeout_s=15.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if fn():
            return True
        time.sleep(0.02)
    return False


def test_team_rules_name_each_scheduler_own_team_key():
    """The access rules let scheduler-<r> put only skylight/<r>/team and read its mates'."""
    acl = access_control(TEAM)
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["scheduler-r1-team-put"]["key_exprs"] == ["skylight/r1/team"]
    assert rules["scheduler-r2-team-put"]["key_exprs"] == ["skylight/r2/team"]
    read = rules["scheduler-r1-team-read"]["key_exprs"]
    assert "skylight/r2/team" in read and "skylight/r2/team/latest" in read
    assert not any(k.startswith("skylight/r1/") for k in read)
    assert not any("team" in k for r in rules.values() if r["id"].startswith(("r1-", "r2-"))
                   for k in r["key_exprs"])  # no rover reads or writes team keys


def test_team_news_over_tls_follows_the_rules(certs):
    """scheduler-r2 hears scheduler-r1's news and its catch-up answer; rovers hear nothing of
    it; a rover's or a team-mate's forgery on another's team key is dropped."""
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    router = _open(ep, certs, "router", mode="router")
    s1, s2, r1, r2, ground = (_open(ep, certs, i) for i in
                              ("scheduler-r1", "scheduler-r2", "r1", "r2", "ground"))
    try:
        k1, k2 = RoverKeys("r1"), RoverKeys("r2")
        at_s2 = _collect(s2, k1.team)
        at_ground = _collect(ground, k2.team)
        at_r1 = _collect(r1, k2.team)
        at_r2 = _collect(r2, k1.team)
        s1.declare_queryable(k1.team_latest, lambda q: q.reply(k1.team_latest, b"catch-up r1"))
        # the rules allow the good put: repeat it until the subscription is routed
        assert _until(lambda: publish_json(s1, b"news r1", key=k1.team) or b"news r1" in at_s2)
        for who, key, what in [(s1, k2.team, b"r1 forging r2"), (r2, k1.team, b"rover forging"),
                               (ground, k1.team, b"ground forging")]:
            publish_json(who, what, key=key)
        publish_json(s1, b"sentinel", key=k1.team)
        assert _until(lambda: b"sentinel" in at_s2)
        assert _until(lambda: query_json(s2, k1.team_latest, timeout_s=1.0) == [b"catch-up r1"])
        assert query_json(r2, k1.team_latest, timeout_s=0.5) == []  # a rover may not ask
        assert set(at_s2) == {b"news r1", b"sentinel"}
        assert at_ground == [] and at_r1 == []  # r1's forgery of r2's news reached no one
        assert [x for x in at_r2 if x != b"rover forging"] == []  # (a session sees its own)
    finally:
        for s in (s1, s2, r1, r2, ground, router):
            s.close()


def test_lockstep_done_keys_reach_only_the_runner_from_their_owner(certs):
    """Each participant may put only its own "done up to t" key, which the mission runner (and
    the ground, which reads all of its rovers) hears and the others do not: a rover forging
    its scheduler's done, or another rover's, reaches no one."""
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    router = _open(ep, certs, "router", mode="router")
    runner, s1, r1, r2, ground = (_open(ep, certs, i) for i in
                                  ("mission", "scheduler-r1", "r1", "r2", "ground"))
    try:
        k1 = RoverKeys("r1")
        at_runner = _collect(runner, k1.rover_done)
        runner.declare_subscriber(k1.scheduler_done,
                                  lambda s: at_runner.append(s.payload.to_bytes()))
        at_ground = _collect(ground, k1.rover_done)
        at_s1 = _collect(s1, k1.rover_done)
        assert _until(lambda: publish_json(r1, b"r1 done", key=k1.rover_done)
                      or b"r1 done" in at_runner)
        for who, key, what in [(r1, k1.scheduler_done, b"r1 forging its scheduler"),
                               (r2, k1.rover_done, b"r2 forging r1"),
                               (ground, k1.scheduler_done, b"ground forging")]:
            publish_json(who, what, key=key)
        publish_json(s1, b"s1 done", key=k1.scheduler_done)
        assert _until(lambda: b"s1 done" in at_runner)
        assert set(at_runner) == {b"r1 done", b"s1 done"}
        assert set(at_ground) <= {b"r1 done"} and at_s1 == []
    finally:
        for s in (s1, r1, r2, ground, runner, router):
            s.close()
