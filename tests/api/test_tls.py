"""HTTPS and WSS on a real ``rover-agent run``: self-signed and given certificates, pinned and refused."""

from __future__ import annotations

import json
import os
import signal
import socket
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import websockets.sync.client

from rover_agent.api.tls import CERT_FILE, KEY_FILE, fingerprint, self_signed

TOKEN = "tls-test-token-0123456789"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}


def _argv(state: Path, port: int, *extra: str, host: str = "127.0.0.1") -> list[str]:
    return [sys.executable, "-m", "rover_agent.cli", "run", "--id", "r1", "--gossip", "off", "--state-dir", str(state),
            "--http-host", host, "--http-port", str(port), "--token", TOKEN, *extra]


@contextmanager
def daemon(state: Path, *extra: str, host: str = "127.0.0.1") -> Iterator[tuple[str, Path]]:
    """A running daemon -> (base URL, its stderr log); stopped with SIGTERM afterwards."""
    port = _free_port()
    log = state.parent / f"{state.name}-{port}.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(_argv(state, port, *extra, host=host), stdout=out, stderr=subprocess.STDOUT,
                                env=_env(), start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            assert proc.poll() is None, log.read_text()
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert time.monotonic() < deadline, "the API did not listen:\n" + log.read_text()
            time.sleep(0.1)
        yield f"https://127.0.0.1:{port}", log
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)


def _status(url: str, verify: Path) -> dict[str, object]:
    deadline = time.monotonic() + 15
    while True:
        try:
            return httpx.get(url + "/api/status", verify=ssl.create_default_context(cafile=str(verify)),
                             timeout=5).json()  # type: ignore[no-any-return]
        except httpx.ConnectError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_self_signed_is_made_once_pinned_and_kept_across_restarts(tmp_path: Path) -> None:
    state = tmp_path / "st"
    with daemon(state, "--tls", "self-signed") as (url, log):
        cert = state / CERT_FILE
        doc = _status(url, cert)
        tls = doc["tls"]
        assert isinstance(tls, dict) and tls["enabled"] and tls["source"] == "self-signed"
        fp = fingerprint(cert.read_bytes())
        assert tls["fingerprint_sha256"] == fp and fp in log.read_text()  # printed for the operator to pin
        assert (state / KEY_FILE).stat().st_mode & 0o077 == 0  # the key is readable by the rover alone
        # A client that pins another certificate refuses this rover.
        other = self_signed(tmp_path / "other", "x", "127.0.0.1")
        with pytest.raises(httpx.ConnectError):
            httpx.get(url + "/healthz", verify=ssl.create_default_context(cafile=str(other.cert)), timeout=5)
        # Nor does the rover answer plain HTTP on its port.
        with pytest.raises(httpx.HTTPError):
            httpx.get(url.replace("https", "http") + "/healthz", timeout=5)
        # The operator websocket over WSS, authenticated as the app does it.
        ctx = ssl.create_default_context(cafile=str(cert))
        with websockets.sync.client.connect(url.replace("https", "wss") + "/ws", ssl=ctx, open_timeout=30) as ws:
            ws.send(json.dumps({"type": "auth", "token": TOKEN}))
            kinds = {json.loads(ws.recv(timeout=10))["type"] for _ in range(3)}
            assert "hello" in kinds and "snapshot" in kinds
        # And the app itself over HTTPS, and the operator's scripts, pinning the certificate.
        page = httpx.get(url + "/", verify=ctx, timeout=5)
        assert page.status_code == 200 and "<html" in page.text.lower()
        script = subprocess.run([sys.executable, "-m", "rover_agent.cli", "status", "--url", url, "--cacert", str(cert),
                                 "--json"], capture_output=True, text=True, env=_env(), timeout=60)
        assert script.returncode == 0 and json.loads(script.stdout)["id"] == "r1", script.stderr
        unpinned = subprocess.run([sys.executable, "-m", "rover_agent.cli", "status", "--url", url, "--json"],
                                  capture_output=True, text=True, env=_env(), timeout=60)
        assert unpinned.returncode == 2 and "certificate" in unpinned.stderr.lower()
    with daemon(state, "--tls", "self-signed") as (url, _):
        assert _status(url, state / CERT_FILE)["tls"]["fingerprint_sha256"] == fp  # type: ignore[index]


def test_given_certificate_and_key_are_served(tmp_path: Path) -> None:
    issued = self_signed(tmp_path / "issued", "r1", "127.0.0.1")  # as an organisation would hand them out
    state = tmp_path / "st"
    with daemon(state, "--tls-cert", str(issued.cert), "--tls-key", str(issued.key)) as (url, _):
        tls = _status(url, issued.cert)["tls"]
        assert tls == {"enabled": True, "source": "files", "fingerprint_sha256": issued.fingerprint_sha256}
    assert not (state / CERT_FILE).exists()  # nothing made when a pair is given


@pytest.mark.parametrize("extra, setting", [
    (["--tls-cert", "/nonexistent/cert.pem", "--tls-key", "/nonexistent/key.pem"], "tls_cert"),
    (["--tls-cert", __file__], "tls_cert"),  # without its key
    (["--tls", "self-signed", "--tls-cert", __file__, "--tls-key", __file__], "tls"),
    (["--tls-cert", __file__, "--tls-key", __file__], "tls_cert"),  # files, but not a certificate
])
def test_unusable_tls_settings_are_one_line_naming_the_setting(tmp_path: Path, extra: list[str],
                                                               setting: str) -> None:
    proc = subprocess.run(_argv(tmp_path / "st", _free_port(), *extra), capture_output=True, text=True,
                          env=_env(), timeout=60)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and setting in lines[0], proc.stderr


def test_plain_http_beyond_loopback_with_a_token_warns(tmp_path: Path) -> None:
    port = _free_port()
    proc = subprocess.Popen(_argv(tmp_path / "st", port, host="0.0.0.0"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=_env(), start_new_session=True, text=True)
    try:
        seen = ""
        deadline = time.monotonic() + 30
        assert proc.stdout is not None
        while "clear text" not in seen:
            line = proc.stdout.readline()
            assert line and time.monotonic() < deadline, seen
            seen += line
        assert "plain HTTP" in seen
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
