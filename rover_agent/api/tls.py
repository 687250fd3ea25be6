"""HTTPS and WSS for the operator API: a given certificate, or one made for this rover.

In the field the operator's tablet reaches a rover over Wi-Fi, and the bearer token that
controls the whole swarm must not cross the air in clear text. ``--tls-cert``/``--tls-key``
serve a certificate the operator's organisation issued; ``--tls self-signed`` makes an EC
P-256 key and a certificate for this rover in its state directory on first start and keeps
them across restarts, so an operator can pin its SHA-256 fingerprint (printed at start and
shown in ``/api/status``). Either way the pair is loaded into an SSL context before the rover
runs, so a wrong file is one line naming the setting, not a failure at the first request.

The X.509 half of ``cryptography`` is imported only by a rover that serves TLS: it is about
2 MB of a daemon's memory that a rover behind the base station's proxy never uses.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..state import atomic_write

if TYPE_CHECKING:
    from cryptography import x509

CERT_FILE = "tls-cert.pem"
KEY_FILE = "tls-key.pem"
VALID_DAYS = 3650


class TlsError(ValueError):
    """A certificate or key that cannot serve; ``str()`` is the one line to show."""


@dataclass(frozen=True)
class TlsMaterial:
    """The pair the API serves, and what an operator pins."""

    cert: Path
    key: Path
    fingerprint_sha256: str  # of the certificate's DER bytes, hex, colon-separated
    source: str  # "files" or "self-signed"

    def status(self) -> dict[str, object]:
        return {"enabled": True, "source": self.source, "fingerprint_sha256": self.fingerprint_sha256}


def fingerprint(cert_pem: bytes) -> str:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    der = x509.load_pem_x509_certificate(cert_pem).public_bytes(serialization.Encoding.DER)
    digest = hashlib.sha256(der).hexdigest().upper()
    return ":".join(digest[i:i + 2] for i in range(0, len(digest), 2))


def load(cert: Path, key: Path, *, source: str = "files", setting: str = "tls_cert") -> TlsMaterial:
    """Check that ``cert`` and ``key`` make a working server pair; TlsError naming the setting."""
    for name, path in ((setting, cert), ("tls_key", key)):
        if not path.is_file():
            raise TlsError(f"{name}: {path} is not a readable file")
    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(str(cert), str(key))
        fp = fingerprint(cert.read_bytes())
    except (ssl.SSLError, ValueError, OSError) as exc:
        raise TlsError(f"{setting}: {cert} with {key} is not a usable certificate and key ({exc})") from None
    return TlsMaterial(cert, key, fp, source)


def _names(rover_id: str, http_host: str) -> list[x509.GeneralName]:
    from cryptography import x509

    names: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for dns in {rover_id, socket.gethostname()}:
        if dns and all(c.isalnum() or c in "-." for c in dns):
            names.append(x509.DNSName(dns))
    try:
        ip = ipaddress.ip_address(http_host)
        if not ip.is_unspecified and not ip.is_loopback:
            names.append(x509.IPAddress(ip))
    except ValueError:
        if http_host and http_host != "localhost":
            names.append(x509.DNSName(http_host))
    return names


def self_signed(state_dir: Path, rover_id: str, http_host: str) -> TlsMaterial:
    """This rover's own pair, made on first start and kept in ``state_dir``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    cert, key = state_dir / CERT_FILE, state_dir / KEY_FILE
    if cert.is_file() and key.is_file():
        return load(cert, key, source="self-signed", setting="tls")
    state_dir.mkdir(parents=True, exist_ok=True)
    private = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"rover-agent {rover_id}")])
    now = datetime.datetime.now(datetime.UTC)
    certificate = (
        x509.CertificateBuilder()
        .subject_name(subject).issuer_name(subject)
        .public_key(private.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(_names(rover_id, http_host)), critical=False)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(private, hashes.SHA256())
    )
    key_pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
    atomic_write(key, key_pem)
    os.chmod(key, 0o600)
    atomic_write(cert, certificate.public_bytes(serialization.Encoding.PEM))
    return load(cert, key, source="self-signed", setting="tls")
