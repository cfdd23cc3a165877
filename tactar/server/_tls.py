"""Self-signed certificate for HTTPS on the LAN (the Quest browser needs a secure context).

Made on first run in ``<config dir>/tls/`` and reused while it is valid and its SAN still
covers this machine's addresses; otherwise it is made again (the headset then asks once
more to accept it).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import socket
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

_VALID_DAYS = 825
_RENEW_BEFORE_DAYS = 30


@dataclass(frozen=True)
class CertificatePaths:
    cert: Path
    key: Path
    created: bool
    """True when this call made a new certificate."""


def lan_addresses() -> list[str]:
    """IPv4 addresses of this machine other than loopback (no packet is sent)."""
    found: set[str] = set()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            found.add(str(info[4][0]))
    except OSError:
        pass
    found |= _interface_addresses()
    return sorted(a for a in found if not ipaddress.ip_address(a).is_loopback)


def _interface_addresses() -> set[str]:
    """Every interface's IPv4 address (Linux ioctl; empty elsewhere)."""
    try:
        import fcntl
        import struct
    except ImportError:
        return set()
    out: set[str] = set()
    siocgifaddr = 0x8915
    for _, name in socket.if_nameindex():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                req = struct.pack("256s", name[:15].encode())
                res = fcntl.ioctl(s.fileno(), siocgifaddr, req)
            except OSError:
                continue
            out.add(socket.inet_ntoa(res[20:24]))
    return out


def _wanted_names() -> tuple[list[str], list[str]]:
    host = socket.gethostname()
    dns = sorted({"localhost", host, f"{host}.local"})
    ips = ["127.0.0.1", *lan_addresses()]
    return dns, ips


def _covers(cert: x509.Certificate, dns: list[str], ips: list[str]) -> bool:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    have_ips = {str(a) for a in san.get_values_for_type(x509.IPAddress)}
    have_dns = set(san.get_values_for_type(x509.DNSName))
    renew_at = cert.not_valid_after_utc - dt.timedelta(days=_RENEW_BEFORE_DAYS)
    return set(ips) <= have_ips and set(dns) <= have_dns and dt.datetime.now(dt.UTC) < renew_at


def ensure_certificate(directory: str | os.PathLike[str]) -> CertificatePaths:
    """The certificate and key in ``directory``, made (again) when missing or stale."""
    d = Path(directory)
    cert_path, key_path = d / "cert.pem", d / "key.pem"
    dns, ips = _wanted_names()
    if cert_path.is_file() and key_path.is_file():
        try:
            cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
            if _covers(cert, dns, ips):
                return CertificatePaths(cert_path, key_path, created=False)
        except ValueError:
            pass
    d.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([
        x509.NameAttribute(NameOID.COMMON_NAME, f"tactar on {socket.gethostname()}"[:64]),
        x509.NameAttribute(NameOID.ORGANIZATION_NAME, "tactar (self-signed)"),
    ])
    now = dt.datetime.now(dt.UTC)
    san = x509.SubjectAlternativeName(
        [x509.DNSName(n) for n in dns] + [x509.IPAddress(ipaddress.ip_address(a)) for a in ips]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=_VALID_DAYS))
        .add_extension(san, critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False
        )
        .sign(key, hashes.SHA256())
    )
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return CertificatePaths(cert_path, key_path, created=True)


def certificate_fingerprint(cert_path: str | os.PathLike[str]) -> str:
    """SHA-256 fingerprint (AA:BB:...) to compare with what the headset shows."""
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    return cert.fingerprint(hashes.SHA256()).hex(":").upper()
