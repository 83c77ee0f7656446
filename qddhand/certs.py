"""``qddhand certs init``: the project CA, one certificate, key and password per identity.

Layout of the directory (0700): ``ca.crt`` and ``ca.key`` (the CA), for each identity
``NAME.crt``, ``NAME.key`` (EC P-256, PKCS#8) and ``NAME.password`` (for the user/password
alternative), and ``users.txt`` (the router's ``user:password`` dictionary). Keys,
passwords and the dictionary are 0600 from the moment they exist. An existing CA is reused
and only missing identities are added, unless ``force``.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from collections.abc import Iterable
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from qddhand.services.errors import ConfigError
from qddhand.services.shell.security.credentials import USERS

CA_DAYS, LEAF_DAYS = 3650, 825


def _write(path: Path, data: bytes, secret: bool) -> None:
    """Create ``path`` with its final mode from the start (never briefly world-readable)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _builder(subject: str, issuer: x509.Name, public_key, days: int) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.UTC)
    return (
        x509.CertificateBuilder()
        .subject_name(_name(subject))
        .issuer_name(issuer)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(hours=1))
        .not_valid_after(now + datetime.timedelta(days=days))
    )


def _make_ca(d: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    usage = x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=True,
        crl_sign=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )
    cert = (
        _builder("qddhand-ca", _name("qddhand-ca"), key.public_key(), CA_DAYS)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage, critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write(d / "ca.key", _pem(key), secret=True)
    _write(d / "ca.crt", cert.public_bytes(serialization.Encoding.PEM), secret=False)
    return key, cert


def _load_ca(d: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    try:
        key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), None)
        cert = x509.load_pem_x509_certificate((d / "ca.crt").read_bytes())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{d}: cannot read the CA ({e}); use --force to make a new one") from None
    return key, cert


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _make_leaf(d: Path, ident: str, ca_key, ca_cert: x509.Certificate, hosts: Iterable[str]):
    key = ec.generate_private_key(ec.SECP256R1())
    eku = x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH])
    cert = (
        _builder(ident, ca_cert.subject, key.public_key(), LEAF_DAYS)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_san(hosts), critical=False)
        .add_extension(eku, critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write(d / f"{ident}.key", _pem(key), secret=True)
    _write(d / f"{ident}.crt", cert.public_bytes(serialization.Encoding.PEM), secret=False)
    _write(d / f"{ident}.password", secrets.token_urlsafe(24).encode(), secret=True)


def init_certs(
    directory: str | Path,
    identities: Iterable[str],
    router_hosts: Iterable[str] = ("localhost", "127.0.0.1"),
    force: bool = False,
) -> list[str]:
    """Make (or complete) the credentials directory; returns the identities created."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"{d} exists and is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    d.chmod(0o700)
    if force or not (d / "ca.key").exists():
        ca_key, ca_cert = _make_ca(d)
        missing = list(identities)
    else:
        ca_key, ca_cert = _load_ca(d)
        missing = [i for i in identities if not (d / f"{i}.key").exists()]
    hosts = tuple(router_hosts)
    for ident in missing:
        _make_leaf(d, ident, ca_key, ca_cert, hosts)
    users = [f"{p.stem}:{p.read_text().strip()}" for p in sorted(d.glob("*.password")) if p.stem]
    _write(d / USERS, ("\n".join(users) + "\n").encode(), secret=True)
    return missing
