"""Real ``rover-agent run`` daemons on one host, for tests and benchmarks: public and stable.

A ``Swarm`` starts daemons (simulated driver, the real gossip over real UDP) on a multicast
group and port of its own, each with its own state directory and a JSON log; ``close`` kills
every one. A ``Daemon`` reads back what its process did: ``status()`` (its ``status.json``),
``log()`` (its log lines, with millisecond wall-clock stamps), ``adopted_at(version)`` (when it
logged a target active). Every daemon shares this host's clock, so times read from several
logs compare exactly: a target handed to one rover and adopted by another is timed more finely
than the once-a-second ``status.json``. In a test::

    swarm = Swarm(tmp_path)
    try:
        rovers = [swarm.start(f"r{i}") for i in range(3)]
        swarm.wait_up(rovers)
        version = give_target(rovers[0], "t0", "ne")            # through its inbox
        delays = propagation(version, rovers[0], rovers[1:], 5.0)  # seconds, one per other rover
    finally:
        swarm.close()

The gossip alone, without daemons, has its own reference host in ``rover_agent.comms.testing``.
"""

from __future__ import annotations

import functools
import json
import os
import re
import signal
import subprocess
import sys
import time
from calendar import timegm
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .comms.testing import KEY_HEX, free_port, unique_group

__all__ = ["ADOPTED", "KEY_HEX", "Daemon", "Swarm", "drawing", "free_port", "give_target", "lists_all",
           "propagation", "unique_group", "wait_for"]

ADOPTED = re.compile(r"^target (v\d+@\S+) .*\bactive\b")


def _up_or_gone(d: Daemon) -> bool:
    return d.status() is not None or not d.alive()


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.05) -> Any:
    """``predicate()``'s first truthy value; AssertionError naming ``what`` after ``timeout`` s."""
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
    """Starts daemons on one gossip group/port of their own; kills every one at ``close``.
    ``cwd`` is the daemons' working directory (this process's when None)."""

    def __init__(self, root: Path, cwd: Path | None = None) -> None:
        self.root = root
        self.cwd = cwd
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
            proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=self.cwd, env=env,
                                    start_new_session=True)
        d = Daemon(rover_id, state_dir, log_path, proc, tuple(args))
        self.daemons.append(d)
        return d

    def wait_up(self, daemons: Sequence[Daemon], timeout: float = 30.0) -> None:
        for d in daemons:
            wait_for(functools.partial(_up_or_gone, d), timeout, f"{d.id} up")
            if not d.alive():
                raise AssertionError(f"{d.id} exited:\n{d.tail()}")

    def close(self) -> None:
        for d in self.daemons:
            try:
                d.kill()
            except (OSError, subprocess.TimeoutExpired):
                pass


# ----------------------------------------------------------------------------- targets


def drawing(corner: str = "ne", width: int = 20, height: int = 12) -> dict[str, Any]:
    """A ``PUT /api/target`` body attracting to one quarter of the field ("ne", "sw", ...)."""
    attract = [0] * (width * height)
    rows = range(height // 2) if corner[0] == "n" else range(height // 2, height)
    cols = range(width // 2, width) if corner[1] == "e" else range(width // 2)
    for r in rows:
        for c in cols:
            attract[r * width + c] = 1
    return {"drawing": {"width": width, "height": height, "attract": attract}}


def lists_all(d: Daemon, others: list[str]) -> bool:
    """Whether ``d``'s status lists every one of ``others`` as a peer, none lost."""
    peers = d.peers()
    return all(o in peers and not peers[o]["lost"] for o in others)


def _inbox_targets(d: Daemon) -> list[str]:
    return [m.group(1) for doc in d.log() if (m := ADOPTED.match(doc["msg"])) and " from inbox " in doc["msg"]]


def give_target(origin: Daemon, name: str, corner: str) -> str:
    """Drop a target into ``origin``'s inbox; the Lamport version it was issued as (from its log)."""
    before = len(_inbox_targets(origin))
    origin.drop(name, drawing(corner))
    return str(wait_for(lambda: (t := _inbox_targets(origin)[before:]) and t[0], 5.0, f"{origin.id} taking the target"))


def propagation(version: str, origin: Daemon, others: list[Daemon], timeout: float) -> list[float]:
    """Seconds from ``origin`` logging ``version`` active to each of ``others`` doing so."""
    t0 = wait_for(lambda: origin.adopted_at(version), 3.0, f"{origin.id} logging {version}")
    out = []
    for d in others:
        t = wait_for(functools.partial(d.adopted_at, version), timeout, f"{d.id} adopting {version}\n{d.tail()}")
        out.append(t - t0)
    return out
