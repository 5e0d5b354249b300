"""The bus of an all-in-one run: certificates made for the run in a private folder, removed
after it whatever happens; each child handed only its own identity's folder."""

from __future__ import annotations

import stat

import pytest

from services.missions.run_bus import RUN_CERT_DAYS, cert_days, run_bus


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_a_run_makes_private_certificates_and_removes_them():
    """The run's folder is mode 700 with keys mode 600, the router is mutual TLS with access
    rules for the run's rovers, and the folder is gone once the run ends."""
    with run_bus(("r1",)) as net:
        assert net.cert_dir is not None and net.endpoint.startswith("tls/127.0.0.1:")
        scratch = net.cert_dir.parent
        assert _mode(scratch) == 0o700 and _mode(net.cert_dir) == 0o700
        assert _mode(net.cert_dir / "r1" / "r1.key") == 0o600
        assert net.router.tls is not None and net.router.acl_rovers == ("r1",)
        assert "mutual TLS as 'router'" in net.router.security_note()
    assert not scratch.exists()


def test_the_certificates_are_removed_on_an_error_and_on_ctrl_c():
    """An exception or a KeyboardInterrupt inside the run still removes the folder."""
    for exc in (RuntimeError("a child died"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), run_bus(("r1",)) as net:
            scratch = net.cert_dir.parent
            raise exc
        assert not scratch.exists()


def test_each_child_gets_only_its_own_identity():
    """A child's flags name its own identity's folder: the CA certificate and its own key,
    no other identity's key and never the CA's."""
    with run_bus(("r1",)) as net:
        args = net.child_args("scheduler-r1")
        assert args[0] == "--tls-dir" and args[2:] == ("--tls-identity", "scheduler-r1")
        folder = net.cert_dir / "scheduler-r1"
        assert args[1] == str(folder)
        assert sorted(p.name for p in folder.iterdir()) == ["ca.pem", "scheduler-r1.key",
                                                           "scheduler-r1.pem"]


def test_an_insecure_run_is_plain_tcp_and_says_so():
    """--insecure: plain TCP, no certificates, the children told --insecure."""
    with run_bus(("r1",), insecure=True) as net:
        assert net.cert_dir is None and net.endpoint.startswith("tcp/")
        assert net.child_args("r1") == ("--insecure",)
        assert "INSECURE" in net.router.security_note()


def test_certificates_outlast_a_long_wall_clock_run():
    """A wall-clock run gets twice its planned length; a lockstep run one day."""
    assert cert_days("lockstep", 10 * 86_400) == RUN_CERT_DAYS
    assert cert_days("wall", 60.0) == RUN_CERT_DAYS
    assert cert_days("wall", 3 * 86_400) == pytest.approx(6.0)
