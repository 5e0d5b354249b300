"""The Zenoh helper: settings, flags, keys, and a real loopback exchange with scouting off."""

from __future__ import annotations

import argparse
import json
import threading
import time

import pytest

from schemas.messages import Event, decode
from services.onboard import bus


def test_defaults_are_loopback_peer_without_multicast():
    """By default a peer listens on loopback and multicast scouting is off."""
    s = bus.BusSettings()
    conf = s.to_config()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == [bus.DEFAULT_PEER_LISTEN]
    assert json.loads(conf.get_json("connect/endpoints")) == [bus.DEFAULT_ROUTER]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_router_listens_on_default_endpoint():
    """A router listens on DEFAULT_ROUTER and connects nowhere unless told."""
    s = bus.BusSettings(mode="router")
    assert s.effective_listen == (bus.DEFAULT_ROUTER,)
    assert s.effective_connect == ()
    assert bus.BusSettings(listen=("tcp/127.0.0.1:5000",)).effective_connect == ()


@pytest.mark.parametrize(("kw", "words"), [
    ({"mode": "server"}, "bus mode"),
    ({"connect": ("localhost:7447",)}, "must look like"),
    ({"mode": "client", "listen": ("tcp/127.0.0.1:1",)}, "does not listen"),
])
def test_bad_settings(kw, words):
    """Bad settings raise ValueError saying what is wrong."""
    with pytest.raises(ValueError, match=words):
        bus.BusSettings(**kw)


def _flags(*argv):
    p = argparse.ArgumentParser()
    bus.add_bus_arguments(p)
    return p.parse_args(list(argv))


def test_flags_round_trip():
    """The shared flags parse into BusSettings."""
    args = _flags("--mode", "client", "--connect", "tcp/10.0.0.1:7447",
                  "--connect", "tcp/10.0.0.2:7447", "--insecure")
    s = bus.bus_settings_from_args(args)
    assert s == bus.BusSettings(mode="client", connect=("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"))


def test_a_service_without_certificates_refuses_to_start_open(tmp_path, monkeypatch):
    """No --tls-dir and nothing in the default folder: a UserError naming the folder looked
    at and --insecure; never an open bus by itself."""
    from services.pipeline.errors import UserError

    empty = tmp_path / "nothing-here"
    monkeypatch.setenv(bus.CERTS_ENV, str(empty))
    assert bus.default_cert_dir() == empty
    with pytest.raises(UserError, match=f"no certificates for 'scheduler-r1' in {empty}.*--insecure"):
        bus.bus_settings_from_args(_flags(), identity="scheduler-r1")
    monkeypatch.delenv(bus.CERTS_ENV)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert bus.default_cert_dir() == tmp_path / ".config" / "skylight" / "certs"
    with pytest.raises(UserError, match=r"\.config/skylight/certs"):
        bus.bus_settings_from_args(_flags(), identity="r1")
    with pytest.raises(UserError, match="--insecure means no TLS"):
        bus.bus_settings_from_args(_flags("--insecure", "--tls-dir", str(empty)))


def test_the_default_certificate_folder_makes_a_tls_client(tmp_path, monkeypatch):
    """With ``skylight certs`` output in $SKYLIGHT_CERTS, a service without TLS flags is a
    client over TLS to tls/127.0.0.1:7447 with its own identity's files."""
    from services.onboard.certs import make_certs

    make_certs(tmp_path / "certs", ("r1",))
    monkeypatch.setenv(bus.CERTS_ENV, str(tmp_path / "certs"))
    s = bus.bus_settings_from_args(_flags(), identity="r1")
    assert s.mode == "client" and s.effective_connect == ("tls/127.0.0.1:7447",)
    assert s.tls is not None and s.tls.cert == tmp_path / "certs" / "r1" / "r1.pem"
    assert "mutual TLS as 'r1'" in s.security_note()


def test_keys():
    """Rover keys follow the key table of docs/architecture.md; bad rover ids are refused."""
    k = bus.RoverKeys("r1")
    assert (k.state, k.plan_latest, k.ack, k.clock) == (
        "skylight/r1/state", "skylight/r1/plan/latest", "skylight/r1/ack", "skylight/clock")
    with pytest.raises(ValueError, match="rover id"):
        bus.RoverKeys("a/b")


def test_seq_counter_increases_across_instances():
    """A later counter starts above an earlier one's numbers (survives sender restarts)."""
    a = bus.SeqCounter()
    first = [a() for _ in range(100)]
    assert first == sorted(set(first))
    while time.time() * 1e6 <= first[-1]:  # the documented limit: < 1 number per microsecond
        time.sleep(1e-4)
    assert bus.SeqCounter()() > first[-1]


def test_loopback_pub_sub_query_liveliness():
    """Two peers on loopback exchange a message, a query and a liveliness token."""
    import zenoh

    ep = bus.free_tcp_endpoint()
    got, arrived = [], threading.Event()

    def on_sample(sample):
        got.append(sample.payload.to_bytes())
        arrived.set()

    with zenoh.open(bus.BusSettings(listen=(ep,), connect=()).to_config()) as a, \
            zenoh.open(bus.BusSettings(connect=(ep,)).to_config()) as b:
        keys = bus.RoverKeys("rt")
        a.declare_subscriber(keys.event, on_sample)
        a.declare_queryable(keys.status, lambda q: q.reply(keys.status, b'{"ok": true}'))
        token = a.liveliness().declare_token(keys.liveliness)  # undeclared when dropped
        out = bus.Outbox(b, sender="tester")
        # a subscription needs a moment to propagate: re-publish until it lands
        for _ in range(50):
            sent = out.put(keys.event, Event, kind="info", text="hello")
            if arrived.wait(0.1):
                break
        assert decode("event", got[0]).text == "hello"
        assert decode("event", got[0]).sender == "tester"
        assert sent.seq > 0
        # the queryable and the token propagate apart from the subscription: on a loaded
        # machine a query sent the moment the subscription lands can find no queryable yet
        answers: list[bytes] = []
        alive_keys: list[str] = []
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (answers and alive_keys):
            answers = answers or bus.query_json(b, keys.status, timeout_s=0.5)
            alive_keys = alive_keys or [
                str(r.ok.key_expr) for r in b.liveliness().get(keys.liveliness, timeout=0.5)]
        assert answers == [b'{"ok": true}']
        assert alive_keys == [keys.liveliness]
        token.undeclare()


def test_router_command_relays_between_clients(tmp_path):
    """``skylight router`` relays between two clients and exits 0 on SIGINT."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    import zenoh

    root = Path(__file__).resolve().parents[3]
    ep = bus.free_tcp_endpoint()
    env = {**os.environ, "PYTHONPATH": str(root)}
    p = subprocess.Popen([sys.executable, "-m", "services.commands.cli", "router", "--listen", ep,
                          "--insecure"],
                         cwd=root, env=env, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 20
        conf = bus.BusSettings(mode="client", connect=(ep,))
        while True:  # the router needs a moment to listen: a client refuses to open before
            try:
                a = zenoh.open(conf.to_config())
                break
            except zenoh.ZError:
                assert time.monotonic() < deadline, "router did not come up"
                time.sleep(0.2)
        got, arrived = [], threading.Event()
        with a, zenoh.open(conf.to_config()) as b:
            a.declare_subscriber("skylight/rt/event",
                                 lambda s: (got.append(s.payload.to_bytes()), arrived.set()))
            for _ in range(50):
                b.put("skylight/rt/event", b"{}")
                if arrived.wait(0.1):
                    break
            assert got == [b"{}"] * len(got) and got
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(20) == 0
        assert b"stopped" in p.stderr.read()


def test_the_transport_delivers_the_largest_payload_and_drops_what_is_larger():
    """A payload of schemas' MAX_PAYLOAD_BYTES crosses a link whole; one a byte over the
    link's limit never arrives (dropped by Zenoh as it is reassembled, not held)."""
    import zenoh

    from schemas.messages import MAX_PAYLOAD_BYTES

    assert bus.DEFAULT_MAX_MESSAGE_BYTES > MAX_PAYLOAD_BYTES
    ep = bus.free_tcp_endpoint()
    got: list[int] = []
    with zenoh.open(bus.BusSettings(listen=(ep,)).to_config()) as a, \
            zenoh.open(bus.BusSettings(connect=(ep,)).to_config()) as b:
        a.declare_subscriber("skylight/r1/state", lambda s: got.append(len(s.payload.to_bytes())))
        time.sleep(1.0)
        for size in (MAX_PAYLOAD_BYTES, bus.DEFAULT_MAX_MESSAGE_BYTES + 1, 1000):
            b.put("skylight/r1/state", b"x" * size)
        deadline = time.monotonic() + 10
        while 1000 not in got and time.monotonic() < deadline:
            time.sleep(0.05)
    assert got == [MAX_PAYLOAD_BYTES, 1000]


def test_bad_message_limit_is_refused():
    """A transport limit outside 64 KiB..1 GiB is refused by name."""
    with pytest.raises(ValueError, match="max_message_bytes"):
        bus.BusSettings(max_message_bytes=10)


def test_no_shared_memory_on_any_bus():
    """Shared memory is off for the services and the official router: a put that came through
    a shared segment would escape the transport's message limit."""
    assert bus.BusSettings().to_config().get_json("transport/shared_memory/enabled") == "false"
    assert bus.zenohd_config(("r1",))["transport"]["shared_memory"] == {"enabled": False}
