"""The bus of one all-in-one run: the runner's own router and what its children are told.

By default a run is authenticated as a deployment is: the runner makes a CA and one
certificate per identity for this run alone (``services.onboard.certs.make_certs``) in a
private temporary folder (mode 700, keys mode 600), holds the router itself (mutual TLS on a
free loopback port, the access rules of ``services.onboard.bus.access_control`` for the run's
rovers, deny by default) and starts each child as a client with its own identity's folder.
The folder, the CA's key with it, is removed when the run ends, on an error or Ctrl-C too; a
run killed outright leaves it behind, its certificates valid for :data:`RUN_CERT_DAYS` only.

With ``insecure`` the router is plain TCP with no access rules: any local process can read
and forge every message, and the runner's caller says so (:meth:`RunBus.security_note`).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from services.onboard.bus import BusSettings, TlsFiles, free_tcp_endpoint

#: Validity of a run's certificates, days: longer than any run (a wall-clock run says how long
#: it needs with ``min_days``), short enough that a folder left by a killed run soon expires.
RUN_CERT_DAYS = 1.0


def cert_days(clock: str, planned_wall_s: float) -> float:
    """Days a run's certificates must last: :data:`RUN_CERT_DAYS`, or twice the planned wall
    length of a ``wall``-clock run when that is longer (a lockstep run takes minutes)."""
    if clock != "wall":
        return RUN_CERT_DAYS
    return max(RUN_CERT_DAYS, 2 * planned_wall_s / 86_400)


@dataclass(frozen=True)
class RunBus:
    """The runner's router and its children's flags.

    Attributes
    ----------
    router : BusSettings
        The runner's own session: a router listening on ``endpoint``.
    endpoint : str
        Where the children connect (``tls/127.0.0.1:PORT``, ``tcp/...`` when insecure).
    cert_dir : Path or None
        The run's certificates (``skylight certs`` layout), None when insecure.
    """

    router: BusSettings
    endpoint: str
    cert_dir: Path | None

    def child_args(self, identity: str) -> tuple[str, ...]:
        """The TLS flags of a child with this identity (``--insecure`` on an open run).

        The child gets its identity's own folder: the CA certificate and its own key and
        certificate, never the CA's key or another identity's key.
        """
        if self.cert_dir is None:
            return ("--insecure",)
        return ("--tls-dir", str(self.cert_dir / identity), "--tls-identity", identity)



def run_security_note(insecure: bool) -> str:
    """What a runner says once at start about its runs' bus."""
    if insecure:
        return BusSettings().security_note()
    return ("Zenoh over mutual TLS with certificates made for this run (removed after it) "
            "and the access rules, deny by default")


@contextmanager
def run_bus(rovers: tuple[str, ...], *, insecure: bool = False,
            min_days: float = RUN_CERT_DAYS) -> Iterator[RunBus]:
    """A :class:`RunBus` for a run of these rovers; its certificates are removed on exit.

    Parameters
    ----------
    rovers : tuple of str
        The run's rover ids (each gets a rover and a scheduler identity, and access rules).
    insecure : bool
        An open bus instead (plain TCP, no certificates, no access rules).
    min_days : float
        Least validity of the certificates, days (at least :data:`RUN_CERT_DAYS`).
    """
    if insecure:
        ep = free_tcp_endpoint()
        yield RunBus(BusSettings(mode="router", listen=(ep,)), ep, None)
        return
    from services.onboard.certs import make_certs

    scratch = Path(tempfile.mkdtemp(prefix="skylight-run-certs-"))  # mode 700
    try:
        certs = scratch / "certs"
        make_certs(certs, rovers, days=max(RUN_CERT_DAYS, min_days))
        ep = free_tcp_endpoint().replace("tcp/", "tls/")
        router = BusSettings(mode="router", listen=(ep,),
                             tls=TlsFiles.from_dir(certs, "router"), acl_rovers=rovers)
        yield RunBus(router, ep, certs)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
