"""The operator API's own settings, separate from the rover's config so tests can tune them."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from pathlib import Path

from ..vocabulary import MIN_TOKEN
from .tls import TlsMaterial

MiB = 1024 * 1024


@dataclass(frozen=True)
class ApiSettings:
    """How the API behaves; every field has the production default.

    ``token``: the bearer token guarding every state-changing call and ``/ws`` (None: open,
    acceptable only on loopback -- see ``check_bind``). ``allowed_origins``: websocket
    Origins accepted (None: same host only; requests without an Origin, i.e. not from a
    browser, are always accepted). ``detection_rules``: detection kind -> marker kind
    (``{"ied": "dd", "hvt": "ee"}``); empty turns the rules off.
    """

    token: str | None = None
    allowed_origins: tuple[str, ...] | None = None
    max_body_bytes: int = 4 * MiB
    snapshot_interval_s: float = 0.2
    reconstruction_interval_s: float = 2.0
    reconstruction_resolution: int = 48
    ws_queue_size: int = 64
    ws_send_timeout_s: float = 5.0
    ws_auth_timeout_s: float = 5.0
    detection_rules: dict[str, str] = field(default_factory=dict)
    tls: TlsMaterial | None = None  # served over HTTPS/WSS with this pair (its fingerprint in /api/status)
    metric_sample_s: float = 1.0
    metric_history_len: int = 3600
    web_dir: Path | None = None

    def __post_init__(self) -> None:
        for kind, marker in self.detection_rules.items():
            if marker not in ("ee", "dd"):
                raise ValueError(f"detection rule {kind!r} -> {marker!r}: the marker kind must be 'ee' or 'dd'")
        if self.token is not None and len(self.token) < MIN_TOKEN:
            raise ValueError(f"token must be at least {MIN_TOKEN} characters")


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def check_bind(host: str, token: str | None, insecure: bool) -> None:
    """ValueError when the API would listen beyond this host with no token and no --insecure."""
    if token is not None or insecure:
        return
    if not is_loopback(host):
        raise ValueError(
            f"http_host {host}: the operator API needs a token to listen beyond this host "
            "(give --token, or --insecure on a bench)"
        )
