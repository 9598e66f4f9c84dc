"""``pushpick bus certs``: a CA and per-host certificates for TLS between Zenoh routers.

Made with the ``cryptography`` package (ECDSA P-256, SHA-256). Each host certificate serves
both ends of a link (server and client auth, for mutual TLS) and names the host twice: its
common name is the subject the other router's access control matches
(``cert_common_names``), its subject-alternative names are where it is reached (the name a
connecting router verifies). An existing CA in the folder is reused, so adding a host later
keeps every certificate already handed out valid (docs/bus.md, "Adding a host").
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.bus_security import _write_private

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.\-]{0,62}$")
CA_CERT, CA_KEY = "ca.pem", "ca-key.pem"
DEFAULT_HOSTS = (
    ("router-ops", ("router-ops", "localhost", "127.0.0.1")),
    ("router-cell", ("router-cell", "localhost", "127.0.0.1")),
)


@dataclass(frozen=True)
class HostSpec:
    """One host certificate: common name and the names/addresses it is reached at."""

    name: str
    sans: tuple[str, ...]


def parse_host(text: str) -> HostSpec:
    """``NAME`` or ``NAME=SAN,SAN`` (DNS names or IP addresses); the name is always a SAN."""
    name, _, rest = text.partition("=")
    sans = [s.strip() for s in rest.split(",") if s.strip()]
    for n in [name, *sans]:
        if not _NAME.match(n) and not _is_ip(n):
            raise ValueError(f"bad host name {n!r}: letters, digits, '.', '-' (or an IP address)")
    return HostSpec(name, tuple(dict.fromkeys([name, *sans])))


def _is_ip(s: str) -> bool:
    try:
        ipaddress.ip_address(s)
    except ValueError:
        return False
    return True


def _pem_key(k: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return k.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _name(cn: str) -> Any:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "pushpick"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _ca(out: Path, days: int) -> tuple[Any, Any]:
    """The CA of ``out``: loaded when present, else made (its key 0600)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    cert_p, key_p = out / CA_CERT, out / CA_KEY
    if cert_p.is_file() and key_p.is_file():
        cert = x509.load_pem_x509_certificate(cert_p.read_bytes())
        key = serialization.load_pem_private_key(key_p.read_bytes(), password=None)
        return cert, key
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name("pushpick bus CA"))
        .issuer_name(_name("pushpick bus CA"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    out.mkdir(parents=True, exist_ok=True)
    _write_private(key_p, _pem_key(key).decode())
    cert_p.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert, key


def _host_cert(ca_cert: Any, ca_key: Any, host: HostSpec, days: int) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    sans: list[x509.GeneralName] = [
        x509.IPAddress(ipaddress.ip_address(s)) if _is_ip(s) else x509.DNSName(s) for s in host.sans
    ]
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(host.name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def make_certs(out: Path, hosts: list[HostSpec] | None = None, days: int = 825) -> dict[str, Any]:
    """Write the CA (made once) and a certificate + key per host into ``out``; the file names.

    Keys are written with mode 0600; a host's files are replaced when it is named again."""
    from cryptography.hazmat.primitives import serialization

    if not 1 <= days <= 3650:
        raise ValueError(f"--days must be 1..3650, got {days}")
    hosts = hosts or [HostSpec(n, s) for n, s in DEFAULT_HOSTS]
    ca_cert, ca_key = _ca(out, days)
    written: dict[str, Any] = {"ca": str(out / CA_CERT), "ca_key": str(out / CA_KEY), "hosts": {}}
    for h in hosts:
        cert, key = _host_cert(ca_cert, ca_key, h, days)
        cp, kp = out / f"{h.name}.pem", out / f"{h.name}-key.pem"
        _write_private(kp, _pem_key(key).decode())
        cp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written["hosts"][h.name] = {"cert": str(cp), "key": str(kp), "sans": list(h.sans)}
    return written
