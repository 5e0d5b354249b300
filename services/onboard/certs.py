"""Development certificates for authenticated Zenoh: one CA, one certificate per identity.

``skylight certs --out DIR`` writes, with the ``cryptography`` package:

- ``ca.pem`` (and ``ca.key``, to sign more; keep it off the rovers): a self-signed CA;
- ``<identity>.pem`` and ``<identity>.key`` for every identity, the certificate's common name
  being the identity: ``router``, ``ground``, ``mission`` (the mission runner, which puts the
  clock) and, per rover ``<r>``, ``<r>`` (the rover) and ``scheduler-<r>``. The common name is
  also the sender id the payloads carry, so a receiver can check one against the other.

Every certificate names ``localhost``, ``127.0.0.1`` and its identity as subject alternative
names (a router reached as ``tls/router:7447`` in ``compose.yaml`` matches its own name).
Keys are ECDSA P-256 in PKCS#8 (what rustls, Zenoh's TLS, reads). These are for development
and tests; a site uses its own CA (docs/operations.md, "A site's own CA"): any PEM CA and
certificates whose common names are the identities above do.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from pathlib import Path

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


def make_certs(out: Path, rovers: tuple[str, ...] = ("r1",), *, days: int = 365) -> list[Path]:
    """Write a development CA and a certificate per identity into ``out``; returns the files.

    Raises
    ------
    ValueError
        ``out`` exists and is not an empty folder (certificates are never overwritten), or
        ``days`` is not in 1..3650.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not 1 <= days <= 3650:
        raise ValueError(f"--days must be 1..3650, got {days}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out} exists and is not an empty folder; certificates are "
                         "never overwritten: give a new folder")
    out.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    until = now + dt.timedelta(days=days)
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
    written = [out / "ca.pem", out / "ca.key"]
    _write_cert(written[0], ca)
    _write_key(written[1], ca_key)
    for ident in identities_for(rovers):
        key = _key()
        sans = [x509.DNSName("localhost"), x509.DNSName(ident),
                x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ident)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(until)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_cert(out / f"{ident}.pem", cert)
        _write_key(out / f"{ident}.key", key)
        written += [out / f"{ident}.pem", out / f"{ident}.key"]
    return written
