"""Development certificates give each host only what it needs: the CA's key stays apart, only
the router's certificate may serve, and validity is short and printed."""

import datetime as dt
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from services.commands.cli import main
from services.onboard.bus import BusSettings, TlsFiles, free_tcp_endpoint
from services.onboard.certs import DEFAULT_DAYS, identities_for, make_certs


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("certs") / "c", ("r1", "r2"))


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_each_deployed_folder_holds_no_private_key_but_its_own(certs):
    """Every identity's folder has exactly the CA certificate and its own certificate and key;
    ca.key is only in ca/; keys are mode 600 in folders of mode 700."""
    assert set(certs.identity_dirs) == set(identities_for(("r1", "r2")))
    for ident, folder in certs.identity_dirs.items():
        assert sorted(p.name for p in folder.iterdir()) == sorted(
            ["ca.pem", f"{ident}.pem", f"{ident}.key"]), ident
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
        assert stat.S_IMODE((folder / f"{ident}.key").stat().st_mode) == 0o600
    keys = [p for p in certs.ca_dir.parent.rglob("*.key")]
    assert [p for p in keys if p.name == "ca.key"] == [certs.ca_dir / "ca.key"]
    assert stat.S_IMODE(certs.ca_dir.stat().st_mode) == 0o700


def test_only_the_router_may_act_as_a_server(certs):
    """The router's certificate has names and server-auth; every other one is client-only."""
    for ident, folder in certs.identity_dirs.items():
        c = _cert(folder / f"{ident}.pem")
        eku = list(c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
        try:
            names = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        except x509.ExtensionNotFound:
            names = None
        if ident == "router":
            assert ExtendedKeyUsageOID.SERVER_AUTH in eku
            assert {"localhost", "router"} <= set(names.get_values_for_type(x509.DNSName))
        else:
            assert eku == [ExtendedKeyUsageOID.CLIENT_AUTH], ident
            assert names is None, ident


def test_a_client_certificate_cannot_pose_as_a_router(certs):
    """A holder of a scheduler's certificate who listens on loopback as a router is refused by
    a rover that connects there: its certificate names no host and may not serve."""
    import zenoh

    root = certs.ca_dir.parent
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    impostor = zenoh.open(BusSettings(mode="router", listen=(ep,),
                                      tls=TlsFiles.from_dir(root, "scheduler-r1")).to_config())
    try:
        with pytest.raises(zenoh.ZError):
            zenoh.open(BusSettings(mode="client", connect=(ep,),
                                   tls=TlsFiles.from_dir(root, "r1")).to_config())
    finally:
        impostor.close()
    # the real router's certificate is accepted on the same terms (the test can fail)
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    router = zenoh.open(BusSettings(mode="router", listen=(ep,),
                                    tls=TlsFiles.from_dir(root, "router")).to_config())
    try:
        zenoh.open(BusSettings(mode="client", connect=(ep,),
                               tls=TlsFiles.from_dir(root, "r1")).to_config()).close()
    finally:
        router.close()


def test_validity_is_short_by_default_and_printed(tmp_path, capsys):
    """`skylight certs` makes certificates valid DEFAULT_DAYS days and says until when."""
    assert DEFAULT_DAYS <= 31
    assert main(["certs", "--out", str(tmp_path / "c")]) == 0
    err = capsys.readouterr().err
    c = _cert(tmp_path / "c" / "ground" / "ground.pem")
    assert f"valid until {c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC" in err
    days = (c.not_valid_after_utc - dt.datetime.now(dt.UTC)).total_seconds() / 86400
    assert DEFAULT_DAYS - 0.01 < days <= DEFAULT_DAYS + 0.01
    assert "keep it here" in err


@pytest.mark.parametrize("argv, message", [
    (["--days", "0"], "--days: expected a finite number > 0"),
    (["--days", "5000"], "--days must be from one second"),
    (["--rover", "r/1"], "--rover: rover id"),
])
def test_bad_arguments_are_named(tmp_path, capsys, argv, message):
    """A validity out of range or a bad rover id is one line naming the option, exit 2."""
    try:
        code = main(["certs", "--out", str(tmp_path / "c"), *argv])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())


def test_expired_certificates_are_refused_by_the_router(tmp_path):
    """Certificates made to expire within seconds stop working once expired."""
    import time

    import zenoh

    made = make_certs(tmp_path / "c", ("r1",), days=3 / 86400)  # three seconds
    root = made.ca_dir.parent
    ep = free_tcp_endpoint().replace("tcp/", "tls/")
    wait = (made.not_after - dt.datetime.now(dt.UTC)).total_seconds() + 1
    time.sleep(max(0.0, wait))
    with pytest.raises(zenoh.ZError):
        router = zenoh.open(BusSettings(mode="router", listen=(ep,),
                                        tls=TlsFiles.from_dir(root, "router")).to_config())
        try:
            zenoh.open(BusSettings(mode="client", connect=(ep,),
                                   tls=TlsFiles.from_dir(root, "r1")).to_config())
        finally:
            router.close()
