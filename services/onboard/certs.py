"""Development certificates for authenticated Zenoh: one CA, one certificate per identity.

``skylight certs --out DIR`` writes, with the ``cryptography`` package, one folder per host
role, so that each host gets exactly what it needs and nothing else:

- ``DIR/ca/``: ``ca.pem`` and ``ca.key``, the signing material. It stays on the machine that
  made the certificates: no deployed folder holds ``ca.key``.
- ``DIR/<identity>/``: ``ca.pem``, ``<identity>.pem`` and ``<identity>.key``, the folder to
  deploy to the host of that identity (``--tls-dir DIR/<identity>``, or ``--tls-dir DIR`` on a
  development machine: :meth:`services.onboard.bus.TlsFiles.from_dir` looks in the identity's
  subfolder). The identities are ``router``, ``ground``, ``mission`` (the mission runner, which
  puts the clock) and, per rover ``<r>``, ``<r>`` (the rover) and ``scheduler-<r>``. The common
  name is the identity, and also the sender id the payloads carry, so a receiver can check one
  against the other.

Only the router's certificate may act as a server: it alone has subject alternative names
(``localhost``, ``127.0.0.1``, ``router`` and any ``router_names``) and the server-auth
extended key usage (and client-auth, for router-to-router links). Every other certificate is
client-only (client-auth, no names), so holding one does not let anyone pose as a router.
Validity is short by default (:data:`DEFAULT_DAYS`); the expiry is returned and printed.
Keys are ECDSA P-256 in PKCS#8 (what rustls, Zenoh's TLS, reads), written mode 600 in folders
of mode 700. A site uses its own CA (docs/operations.md): any PEM CA and certificates whose
common names are the identities above do.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Identities every deployment has besides the per-rover ones.
FIXED_IDENTITIES = ("router", "ground", "mission")


def identities_for(rovers: tuple[str, ...]) -> tuple[str, ...]:
    """Every identity of a deployment with these rover ids."""
    out = list(FIXED_IDENTITIES)
    for r in rovers:
        out += [r, f"scheduler-{r}"]
    return tuple(out)


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                       serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))
    path.chmod(0o600)


def _write_cert(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


#: Validity of development certificates unless asked otherwise, days.
DEFAULT_DAYS = 30


@dataclass(frozen=True)
class CertSet:
    """What :func:`make_certs` wrote: the CA folder, one folder per identity, the expiry."""

    ca_dir: Path
    identity_dirs: dict[str, Path]
    not_after: dt.datetime

    @property
    def files(self) -> list[Path]:
        return sorted(p for d in (self.ca_dir, *self.identity_dirs.values()) for p in d.iterdir())


def _private_dir(path: Path) -> Path:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    path.chmod(0o700)
    return path


def make_certs(out: Path, rovers: tuple[str, ...] = ("r1",), *, days: float = DEFAULT_DAYS,
               router_names: tuple[str, ...] = ()) -> CertSet:
    """Write a development CA (``out/ca/``) and a deployable folder per identity
    (``out/<identity>/``) into ``out``.

    Parameters
    ----------
    out : Path
        A new or empty folder.
    rovers : tuple of str
        Rover ids: each gets a rover identity and a ``scheduler-<r>`` one.
    days : float
        Validity from now (and five minutes before, for clock skew), 1 second to 3650 days.
    router_names : tuple of str
        More DNS names (or IP addresses) the router is reached by, besides ``localhost``,
        ``127.0.0.1`` and ``router``.

    Raises
    ------
    ValueError
        ``out`` exists and is not an empty folder (certificates are never overwritten), or
        ``days`` is out of range.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not 1 / 86400 <= days <= 3650:
        raise ValueError(f"--days must be from one second (1/86400) to 3650, got {days}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out} exists and is not an empty folder; certificates are "
                         "never overwritten: give a new folder")
    _private_dir(out)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    until = now + dt.timedelta(minutes=5) + dt.timedelta(days=days)
    ca_key = _key()
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "skylight development CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    ca_dir = _private_dir(out / "ca")
    _write_cert(ca_dir / "ca.pem", ca)
    _write_key(ca_dir / "ca.key", ca_key)
    dirs: dict[str, Path] = {}
    for ident in identities_for(rovers):
        key = _key()
        builder = (x509.CertificateBuilder()
                   .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ident)]))
                   .issuer_name(ca_name).public_key(key.public_key())
                   .serial_number(x509.random_serial_number())
                   .not_valid_before(now).not_valid_after(until)
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                                  critical=True)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                       ca_key.public_key()), critical=False))
        if ident == "router":
            builder = (builder
                       .add_extension(x509.SubjectAlternativeName(
                           [_san(n) for n in ("localhost", "127.0.0.1", "router",
                                              *router_names)]), critical=False)
                       .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                             ExtendedKeyUsageOID.CLIENT_AUTH]),
                                      critical=False))
        else:
            builder = builder.add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        d = dirs[ident] = _private_dir(out / ident)
        _write_cert(d / "ca.pem", ca)
        _write_cert(d / f"{ident}.pem", cert)
        _write_key(d / f"{ident}.key", key)
    return CertSet(ca_dir=ca_dir, identity_dirs=dirs, not_after=until)


def _san(name: str) -> Any:
    """A subject alternative name: an IP address where ``name`` is one, else a DNS name."""
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)
