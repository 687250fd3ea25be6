"""``--allowed-origins`` and ``--detection-rules`` on a real ``rover-agent run``, and their errors."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import websockets.sync.client
from websockets.exceptions import InvalidStatus

from tests.conftest import ROVER_AGENT, clean_env, run_cli

TOKEN = "origins-test-token-0123456789"
OPS = "https://ops-tablet.example:8443"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def daemon(state: Path, *extra: str) -> Iterator[str]:
    port = _free_port()
    log = state.parent / "daemon.log"
    with log.open("wb") as out:
        proc = subprocess.Popen([*ROVER_AGENT, "run", "--id", "r1", "--gossip", "off", "--state-dir", str(state),
                                 "--http-port", str(port), "--token", TOKEN, *extra],
                                stdout=out, stderr=subprocess.STDOUT, env=clean_env(), start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 30
        while True:
            assert proc.poll() is None, log.read_text()
            try:
                if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)


def test_origins_and_rules_from_the_command_line_of_a_real_daemon(tmp_path: Path) -> None:
    with daemon(tmp_path / "st", "--allowed-origins", f"{OPS}/", "--detection-rules", "ied=dd, hvt=ee") as url:
        ws_url = url.replace("http", "ws") + "/ws?token=" + TOKEN
        # A page from the allowed origin connects; one from any other is refused.
        with websockets.sync.client.connect(ws_url, origin=OPS, open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        with pytest.raises((InvalidStatus, websockets.exceptions.ConnectionClosed)):
            with websockets.sync.client.connect(ws_url, origin="https://evil.example",
                                                open_timeout=10) as ws:
                ws.recv(timeout=10)
        # The rules are in force: an ied becomes a disabling device where it was seen.
        auth = {"Authorization": f"Bearer {TOKEN}"}
        r = httpx.post(url + "/api/detections", json={"tag_id": 5, "kind": "ied", "x": 30.0, "y": 20.0},
                       headers=auth, timeout=10)
        assert r.status_code == 201, r.text
        assert r.json()["marker"]["applied"] and r.json()["detection"]["marker_kind"] == "dd"
        rules = httpx.get(url + "/api/detections", timeout=10).json()["rules"]
        assert rules == {"ied": "dd", "hvt": "ee"}
        markers = httpx.get(url + "/api/markers", timeout=10).json()["markers"]
        assert [(m["kind"], round(m["x"]), round(m["y"])) for m in markers] == [("dd", 30, 20)]


def test_print_config_environment_and_file_show_the_settings(tmp_path: Path) -> None:
    cfg = tmp_path / "rover.toml"
    cfg.write_text('allowed_origins = "https://a.example"\ndetection_rules = "hvt=ee"\n')
    doc = json.loads(run_cli("run", "--config", str(cfg), "--print-config").stdout)
    assert (doc["allowed_origins"], doc["detection_rules"]) == ("https://a.example", "hvt=ee")
    env = clean_env(ROVER_AGENT_DETECTION_RULES="ied=dd")
    doc = json.loads(run_cli("run", "--config", str(cfg), "--print-config", env=env).stdout)
    assert doc["detection_rules"] == "ied=dd"  # the environment over the file


@pytest.mark.parametrize("flag, value, setting", [
    ("--allowed-origins", "ops-tablet:8443", "allowed_origins"),
    ("--detection-rules", "ied=boom", "detection_rules"),
    ("--detection-rules", "=dd", "detection_rules"),
])
def test_bad_values_are_one_line_naming_the_setting(tmp_path: Path, flag: str, value: str, setting: str) -> None:
    proc = run_cli("run", "--state-dir", str(tmp_path / "st"), flag, value)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and setting in lines[0], proc.stderr
