"""Fixtures for gossip tests with real processes: unique ports and names, children always reaped.

Each child runs ``python -m rover_agent.comms._selftest`` and prints JSON events; a reader
thread per child collects them so a test can wait for "r3 lists r1" or "r2 adopted v7".
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
KEY_HEX = "5a" * 32


def free_port() -> int:
    """A UDP port unlikely to collide with a parallel run (random, checked bindable)."""
    import socket

    for _ in range(100):
        port = random.randint(20000, 60000)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                continue
        return port
    raise RuntimeError("no free UDP port")


def unique_group() -> str:
    """A multicast group of its own per test, so concurrent runs never hear each other."""
    return f"239.{random.randint(100, 250)}.{random.randint(0, 255)}.{random.randint(1, 254)}"


class Child:
    """One selftest rover process and the events it printed."""

    def __init__(self, name: str, argv: Sequence[str]) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            list(argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            cwd=REPO, start_new_session=True,
        )
        self.events: list[dict[str, Any]] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.stderr_tail: list[str] = []
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            with self._cv:
                self.events.append(ev)
                self._cv.notify_all()

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr_tail = [*self.stderr_tail[-20:], line.decode(errors="replace")]

    def send(self, **req: Any) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((json.dumps(req) + "\n").encode())
        self.proc.stdin.flush()

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any] | None:
        """The first event (already seen or to come) matching ``pred``, or None on timeout."""
        deadline = time.monotonic() + timeout
        with self._cv:
            i = 0
            while True:
                while i < len(self.events):
                    if pred(self.events[i]):
                        return self.events[i]
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and i >= len(self.events)):
                    return None
                self._cv.wait(min(left, 0.05))

    def stats(self, timeout: float = 3.0) -> dict[str, Any]:
        n = len(self.events)
        self.send(op="stats")
        ev = self.wait_for(lambda e: e["ev"] == "stats" and self.events.index(e) >= n, timeout)
        assert ev is not None, f"{self.name} gave no stats; stderr: {''.join(self.stderr_tail)}"
        return ev

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=5)

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send(op="quit")
                self.proc.wait(timeout=2)
            except (OSError, subprocess.TimeoutExpired):
                pass
        if self.proc.poll() is None:
            self.kill()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass


def selftest_argv(rover_id: str, *extra: str, prefix: Sequence[str] = ()) -> list[str]:
    return [*prefix, sys.executable, "-m", "rover_agent.comms._selftest", "--id", rover_id, *extra]


@pytest.fixture
def spawn() -> Iterator[Callable[..., Child]]:
    """Start selftest rovers; every one is stopped (or killed) at teardown, pass or fail."""
    children: list[Child] = []

    def start(rover_id: str, *extra: str, prefix: Sequence[str] = ()) -> Child:
        c = Child(rover_id, selftest_argv(rover_id, *extra, prefix=prefix))
        children.append(c)
        return c

    yield start
    for c in children:
        c.stop()


# ----------------------------------------------------------------------------- namespaces


def _run(*cmd: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(cmd), capture_output=True, text=True, check=check, timeout=20)


def netns_unavailable() -> str | None:
    """None when network namespaces can be made here, else the reason they cannot."""
    if shutil.which("ip") is None:
        return "the 'ip' tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"rvprobe{uuid.uuid4().hex[:6]}"
    r = _run("ip", "netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"'ip netns add' failed: {r.stderr.strip()}"
    _run("ip", "netns", "del", probe, check=False)
    return None


class Hosts:
    """N namespaces ("hosts"), each with eth0 on one bridge living in a namespace of its own,
    so nothing touches the real host's interfaces."""

    def __init__(self, n: int) -> None:
        tag = uuid.uuid4().hex[:5]
        self.tag = tag
        self.bridge_ns = f"rvbr{tag}"
        self.names = [f"rvh{i}{tag}" for i in range(n)]
        self.subnet = f"10.{random.randint(64, 250)}.{random.randint(0, 255)}"
        self.addrs = [f"{self.subnet}.{i + 1}" for i in range(n)]
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.destroy()
            raise

    def _build(self) -> None:
        _run("ip", "netns", "add", self.bridge_ns)
        self._made.append(self.bridge_ns)
        b = ("ip", "-n", self.bridge_ns)
        _run(*b, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        _run(*b, "link", "set", "br0", "up")
        for i, ns in enumerate(self.names):
            _run("ip", "netns", "add", ns)
            self._made.append(ns)
            host_end, br_end = f"rv{self.tag}h{i}", f"rv{self.tag}b{i}"
            _run("ip", "link", "add", host_end, "type", "veth", "peer", "name", br_end)
            _run("ip", "link", "set", host_end, "netns", ns)
            _run("ip", "link", "set", br_end, "netns", self.bridge_ns)
            _run(*b, "link", "set", br_end, "master", "br0")
            _run(*b, "link", "set", br_end, "up")
            h = ("ip", "-n", ns)
            _run(*h, "link", "set", host_end, "name", "eth0")
            _run(*h, "addr", "add", f"{self.addrs[i]}/24", "dev", "eth0")
            _run(*h, "link", "set", "eth0", "up")
            _run(*h, "link", "set", "lo", "up")

    def exec_prefix(self, i: int) -> list[str]:
        return ["ip", "netns", "exec", self.names[i]]

    def link(self, i: int, up: bool) -> None:
        _run("ip", "-n", self.names[i], "link", "set", "eth0", "up" if up else "down")

    def destroy(self) -> None:
        for ns in reversed(self._made):
            _run("ip", "netns", "del", ns, check=False)
        self._made.clear()


@pytest.fixture
def make_hosts() -> Iterator[Callable[[int], Hosts]]:
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    made: list[Hosts] = []

    def make(n: int) -> Hosts:
        h = Hosts(n)
        made.append(h)
        return h

    yield make
    for h in made:
        h.destroy()
