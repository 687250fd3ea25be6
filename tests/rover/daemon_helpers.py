"""Shared helpers of the daemon tests: real ``rover-agent`` processes and their files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pymap3d

ROVER_AGENT = [sys.executable, "-m", "rover_agent.cli"]


def clean_env(**extra: str) -> dict[str, str]:
    """The test's environment without any ROVER_AGENT_* leaking in from outside."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}
    env.update(extra)
    return env


def run_cli(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ROVER_AGENT, *args], capture_output=True, text=True, env=env or clean_env(), cwd=cwd, timeout=timeout)


def field_corners(width_m: float, height_m: float, sw: tuple[float, float] = (40.08, -88.22)) -> dict[str, float]:
    ne_lat, ne_lon, _ = pymap3d.enu2geodetic(width_m, height_m, 0.0, sw[0], sw[1], 0.0)
    return {"sw_lat": sw[0], "sw_lon": sw[1], "ne_lat": float(ne_lat), "ne_lon": float(ne_lon)}


def corner_drawing(width: int = 20, height: int = 12, corner: str = "ne") -> dict[str, Any]:
    """A drawing body with the attract stroke filling one quarter of the field."""
    attract = [0] * (width * height)
    rows = range(height // 2) if corner[0] == "n" else range(height // 2, height)
    cols = range(width // 2, width) if corner[1] == "e" else range(width // 2)
    for r in rows:
        for c in cols:
            attract[r * width + c] = 1
    return {"drawing": {"width": width, "height": height, "attract": attract}}


def read_status(state_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((state_dir / "status.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Daemons:
    """Starts ``rover-agent run`` processes and kills whatever is left at teardown."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
        log = open(self.tmp_path / f"daemon-{len(self.procs)}.log", "w")
        proc = subprocess.Popen([*ROVER_AGENT, "run", *args], stdout=log, stderr=subprocess.STDOUT, text=True,
                                env=env or clean_env(), cwd=self.tmp_path)
        log.close()
        self.procs.append(proc)
        return proc

    def log_of(self, proc: subprocess.Popen[str]) -> str:
        return (self.tmp_path / f"daemon-{self.procs.index(proc)}.log").read_text()

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)
