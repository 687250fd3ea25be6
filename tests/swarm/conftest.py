"""Real ``rover-agent run`` daemons (sim driver) talking over real UDP, and their files.

Each daemon logs JSON lines with millisecond wall-clock stamps, so a test on one host can
time what happened in several processes (a target given to one rover, adopted by another)
more finely than the once-a-second ``status.json``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from calendar import timegm
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.comms.conftest import KEY_HEX, free_port, unique_group
from tests.netns import Hosts, netns_unavailable

__all__ = ["KEY_HEX", "Daemon", "Swarm", "free_port", "unique_group", "wait_for"]

REPO = Path(__file__).resolve().parents[2]
ADOPTED = re.compile(r"^target (v\d+@\S+) .*\bactive\b")


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def _stamp(ts: str) -> float:
    """Seconds since the epoch of a log stamp like 2026-12-13T12:00:00.123Z."""
    head, _, ms = ts.rstrip("Z").partition(".")
    return timegm(time.strptime(head, "%Y-%m-%dT%H:%M:%S")) + int(ms or 0) / 1000.0


@dataclass
class Daemon:
    """One ``rover-agent run`` process and its state directory."""

    id: str
    state_dir: Path
    log_path: Path
    proc: subprocess.Popen[bytes]
    args: Sequence[str] = field(default_factory=tuple)

    def status(self) -> dict[str, Any] | None:
        try:
            return json.loads((self.state_dir / "status.json").read_text())  # type: ignore[no-any-return]
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def log(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log_path.read_text(errors="replace").splitlines():
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            if isinstance(doc, dict) and "msg" in doc:
                doc["t"] = _stamp(doc["ts"])
                out.append(doc)
        return out

    def adopted_at(self, version: str) -> float | None:
        """Wall-clock time this rover logged target ``version`` (e.g. "v2@r0") active."""
        for doc in self.log():
            m = ADOPTED.match(doc["msg"])
            if m and m.group(1) == version:
                return float(doc["t"])
        return None

    def peers(self) -> dict[str, dict[str, Any]]:
        s = self.status()
        return {p["id"]: p for p in s["peers"]} if s else {}

    def target(self) -> str | None:
        s = self.status()
        if not s or not s["target"]["origin"]:
            return None
        return f"v{s['target']['version']}@{s['target']['origin']}"

    def drop(self, name: str, body: dict[str, Any]) -> None:
        """Hand the rover an operator change through its inbox (atomically, as the API will)."""
        inbox = self.state_dir / "inbox"
        inbox.mkdir(exist_ok=True)
        tmp = inbox / f".{name}.tmp"
        tmp.write_text(json.dumps(body))
        os.replace(tmp, inbox / f"{name}.json")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)

    def tail(self, n: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except FileNotFoundError:
            return ""


class Swarm:
    """Starts daemons on one gossip group/port of their own; kills every one at teardown."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.group = unique_group()
        self.port = free_port()
        self.daemons: list[Daemon] = []

    def start(self, rover_id: str, *args: str, key: str | None = KEY_HEX, interface: str = "127.0.0.1",
              dropout_s: float = 3.0, prefix: Sequence[str] = ()) -> Daemon:
        state_dir = self.root / rover_id
        state_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.root / f"{rover_id}.log"
        argv = [
            *prefix, sys.executable, "-m", "rover_agent.cli", "run", "--id", rover_id, "--state-dir", str(state_dir),
            "--gossip-group", self.group, "--gossip-port", str(self.port), "--gossip-interface", interface,
            "--dropout-s", str(dropout_s), "--log-format", "json", "--control-rate-hz", "5", *args,
        ]
        if key is not None:
            argv += ["--swarm-key", key]
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env,
                                    start_new_session=True)
        d = Daemon(rover_id, state_dir, log_path, proc, tuple(args))
        self.daemons.append(d)
        return d

    def wait_up(self, daemons: Sequence[Daemon], timeout: float = 30.0) -> None:
        for d in daemons:
            wait_for(lambda d=d: d.status() is not None or not d.alive(), timeout, f"{d.id} up")
            assert d.alive(), f"{d.id} exited:\n{d.tail()}"

    def close(self) -> None:
        for d in self.daemons:
            try:
                d.kill()
            except (OSError, subprocess.TimeoutExpired):
                pass


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[Swarm]:
    s = Swarm(tmp_path)
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def hosts4() -> Iterator[Hosts]:
    """Four network namespaces on one bridge (see ``tests.netns.Hosts``)."""
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    h = Hosts(4)
    try:
        yield h
    finally:
        h.destroy()


class Recorder:
    """A socket in the swarm's multicast group that keeps every datagram it hears."""

    def __init__(self, group: str, port: int, interface: str = "127.0.0.1") -> None:
        from rover_agent.comms.gossip import multicast_socket

        self.group, self.port = group, port
        self.sock = multicast_socket(group, port, interface)
        self.sock.setblocking(False)
        self.packets: list[bytes] = []

    def drain(self) -> int:
        n = 0
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return n
            self.packets.append(data)
            n += 1

    def record(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.drain()
            time.sleep(0.01)

    def replay(self, packets: Sequence[bytes]) -> None:
        for data in packets:
            self.sock.sendto(data, (self.group, self.port))
            time.sleep(0.0005)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def recorder(swarm: Swarm) -> Iterator[Recorder]:
    r = Recorder(swarm.group, swarm.port)
    try:
        yield r
    finally:
        r.close()


