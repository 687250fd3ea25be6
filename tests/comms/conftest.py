"""Fixtures for gossip tests with real processes: unique ports and names, children always reaped.

Each child runs ``python -m rover_agent.comms._selftest`` and prints JSON events; a reader
thread per child collects them so a test can wait for "r3 lists r1" or "r2 adopted v7".
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from tests.netns import Hosts, netns_unavailable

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
