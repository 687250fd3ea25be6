"""Real processes over UDP on loopback: a `rover-agent vehicle-sim` child per test, always reaped.

The vehicle simulator prints a JSON status line per tick (``--status-hz``); a reader thread
collects them so a test can watch the vehicle from outside the MAVLink link it is testing.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from rover_agent.vehicle_sim.px4 import OFFBOARD_LOSS_S

REPO = Path(__file__).resolve().parents[2]
# How soon a vehicle whose setpoints stopped must hold: its offboard-loss failsafe, and a second
# for the processes involved to be scheduled on a loaded machine (the times are printed).
STOPPED_S = OFFBOARD_LOSS_S + 1.0


def _mavsdk_usable() -> str | None:
    """None if MAVSDK's native library loads and starts here, else the reason it does not."""
    probe = (
        "from mavsdk.asyncio import Mavsdk, Configuration, ComponentType\n"
        "m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))\n"
        "m.destroy()\n"
    )
    try:
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot start a MAVSDK probe: {exc}"
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        return f"MAVSDK's native library cannot run here: {tail[0]}"
    return None


_REASON = _mavsdk_usable()
if _REASON is not None:
    pytest.skip(_REASON, allow_module_level=True)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        return int(s.getsockname()[1])


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class VehicleProc:
    """One `rover-agent vehicle-sim` child and the status lines it printed."""

    def __init__(self, port: int, *extra: str, status_hz: float = 20.0) -> None:
        self.port = port
        self.cmd = [
            sys.executable, "-m", "rover_agent.cli", "vehicle-sim",
            "--mavlink-url", f"udpout://127.0.0.1:{port}",
            "--status-hz", str(status_hz), *extra,
        ]
        self.status: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(), cwd=REPO
        )
        self.stderr_lines: list[str] = []
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                item = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                self.status.append(item)

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr_lines.append(line.rstrip())

    def snapshot(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self.status)

    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self.status[-1] if self.status else None

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            last = self.latest()
            if last is not None and pred(last):
                return last
            time.sleep(0.02)
        raise AssertionError(f"vehicle never reached the state; last {self.latest()}\n" + self.log_tail())

    def log_tail(self, n: int = 15) -> str:
        return "\n".join(self.stderr_lines[-n:])

    def kill(self) -> float:
        """SIGKILL, as a crash would; returns the monotonic time it was sent."""
        t = time.monotonic()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        return t

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                return self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        return int(self.proc.returncode)


@pytest.fixture
def vehicle_sims() -> Iterator[Callable[..., VehicleProc]]:
    """Factory for vehicle-sim children; every one is killed at teardown."""
    started: list[VehicleProc] = []

    def start(port: int, *extra: str, status_hz: float = 20.0) -> VehicleProc:
        v = VehicleProc(port, *extra, status_hz=status_hz)
        started.append(v)
        return v

    yield start
    for v in started:
        if v.proc.poll() is None:
            v.proc.kill()
            v.proc.wait(timeout=10)


@pytest.fixture
def children() -> Iterator[list[subprocess.Popen[str]]]:
    """Other child processes a test starts; killed (and continued, if stopped) at teardown."""
    procs: list[subprocess.Popen[str]] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGCONT)
                p.kill()
            except ProcessLookupError:
                pass
            p.wait(timeout=10)


def median(values: list[float]) -> float:
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


FIGURES: dict[str, Any] = {}


def record(name: str, value: Any) -> None:
    """Keep a measured figure; printed in the terminal summary (``-rA`` not needed)."""
    FIGURES[name] = value


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if FIGURES:
        terminalreporter.section("MAVLink figures")
        for k, v in FIGURES.items():
            terminalreporter.write_line(f"{k}: {v}")
