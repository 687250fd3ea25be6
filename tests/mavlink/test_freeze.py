"""A frozen control loop must not leave the rover driving.

A child process drives a `rover-agent vehicle-sim` through MavsdkDriver and then freezes for
3 s, by blocking its event loop or by being SIGSTOPped. The vehicle is watched through its own
status lines: it must be commanded to stop (failsafe -> hold) and stand still well before the
freeze ends. The vehicle's failsafe is 0.5 s (PX4's COM_OF_LOSS_T); the bound, ``STOPPED_S``,
leaves a second on top for the two other processes on a loaded machine, and the times
themselves are printed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from .conftest import REPO, STOPPED_S, VehicleProc, child_env, free_udp_port, median, record

SPEED = 0.5  # m/s the child commands


class Child:
    """The freeze_child process and the events it printed."""

    def __init__(self, children: list[subprocess.Popen[str]], *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.mavlink.freeze_child", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(), cwd=REPO,
        )
        children.append(self.proc)
        self.events: list[dict[str, Any]] = []
        self.stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                self.events.append(json.loads(line))
            except ValueError:
                pass

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line.rstrip())

    def wait_event(self, name: str, timeout: float, after: int = 0) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            found = [e for e in self.events if e["event"] == name]
            if len(found) > after:
                return found[after]
            if self.proc.poll() is not None and not any(e["event"] == name for e in self.events[len(found):]):
                time.sleep(0.2)
                found = [e for e in self.events if e["event"] == name]
                if len(found) > after:
                    return found[after]
                raise AssertionError(f"child exited ({self.proc.returncode}) before {name!r}:\n" + self.tail())
            time.sleep(0.02)
        raise AssertionError(f"no {name!r} event in time; events {[e['event'] for e in self.events]}:\n" + self.tail())

    def tail(self, lines: int = 200) -> str:
        """The child's last log lines (and, from a hung child, every thread's stack)."""
        return "\n".join(self.stderr[-lines:])


def first_after(status: list[dict[str, Any]], t0: float, pred: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
    for s in status:
        if s["t"] > t0 and pred(s):
            return s
    raise AssertionError(f"no status after {t0:.2f} matching; last {status[-1] if status else None}")


def last_before(status: list[dict[str, Any]], t0: float) -> dict[str, Any]:
    before = [s for s in status if s["t"] <= t0]
    assert before, "no status before the freeze"
    return before[-1]


def analyse(status: list[dict[str, Any]], frozen_at: float, thawed_at: float) -> tuple[float, float]:
    """(seconds to hold, seconds to standstill) after the freeze; asserts the stream went quiet."""
    before = last_before(status, frozen_at)
    assert before["mode"] == "offboard" and before["speed"] > 0.6 * SPEED, before
    hold = first_after(status, frozen_at, lambda s: s["mode"] == "hold")
    still = first_after(status, frozen_at, lambda s: s["speed"] < 0.02)
    # Nothing reached the vehicle while frozen: its setpoint count stood still.
    quiet = [s["setpoints"] for s in status if frozen_at + 0.2 < s["t"] < thawed_at - 0.05]
    assert quiet and quiet[0] == quiet[-1], f"setpoints kept arriving while frozen: {quiet[0]} -> {quiet[-1]}"
    return hold["t"] - frozen_at, still["t"] - frozen_at


def test_loop_blocked_vehicle_stops(vehicle_sims: Callable[..., VehicleProc], children: list[subprocess.Popen[str]]) -> None:
    port = free_udp_port()
    sim = vehicle_sims(port)
    cycles = 3
    child = Child(children, "--url", f"udpin://0.0.0.0:{port}", "--cycles", str(cycles),
                  "--speed", str(SPEED), "--freeze", "sleep", "--freeze-s", "3", "--dump-after-s", "75")
    child.wait_event("done", 90)
    assert child.proc.wait(timeout=10) == 0
    status = sim.snapshot()
    to_hold, to_still = [], []
    for cycle in range(cycles):
        frozen = child.wait_event("freeze", 1, after=cycle)["t"]
        thawed = child.wait_event("thaw", 1, after=cycle)["t"]
        h, s = analyse(status, frozen, thawed)
        to_hold.append(h)
        to_still.append(s)
        if cycle < cycles - 1:  # it resumed after the freeze: offboard and driving again
            first_after(status, thawed, lambda s: s["mode"] == "offboard" and s["speed"] > 0.6 * SPEED)
    assert max(to_hold) < STOPPED_S, to_hold
    assert max(to_still) < STOPPED_S, to_still
    record("loop blocked -> vehicle commanded to stop (hold), s (median of %d)" % cycles, round(median(to_hold), 3))
    record(f"loop blocked -> vehicle at standstill from {SPEED} m/s, s (median of {cycles})", round(median(to_still), 3))


def test_process_stopped_vehicle_stops(vehicle_sims: Callable[..., VehicleProc], children: list[subprocess.Popen[str]]) -> None:
    port = free_udp_port()
    sim = vehicle_sims(port)
    child = Child(children, "--url", f"udpin://0.0.0.0:{port}", "--cycles", "1",
                  "--speed", str(SPEED), "--freeze", "sigstop", "--freeze-s", "3")
    child.wait_event("stop_me", 40)
    time.sleep(0.3)
    os.kill(child.proc.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        time.sleep(3.0)
    finally:
        os.kill(child.proc.pid, signal.SIGCONT)
    thawed = time.monotonic()
    child.wait_event("done", 30)
    assert child.proc.wait(timeout=10) == 0
    status = sim.snapshot()
    h, s = analyse(status, frozen, thawed)
    assert h < STOPPED_S and s < STOPPED_S, (h, s)
    first_after(status, thawed, lambda s: s["mode"] == "offboard" and s["speed"] > 0.6 * SPEED)
    record("SIGSTOP -> hold, standstill, s", (round(h, 3), round(s, 3)))


def test_offboard_plugin_would_keep_driving(vehicle_sims: Callable[..., VehicleProc], children: list[subprocess.Popen[str]]) -> None:
    """Why the driver does not use MAVSDK's Offboard plugin: through it, a blocked loop keeps the
    vehicle driving. If this starts failing, MAVSDK stopped resending on its own; the driver's
    design stays correct either way.

    The vehicle's failsafe is 1.5 s here: still inside the 2 s block, so a plugin that stopped
    resending would show as hold, but longer than a loaded machine can pause its resender."""
    port = free_udp_port()
    sim = vehicle_sims(port, "--failsafe-s", "1.5")
    child = Child(children, "--url", f"udpin://0.0.0.0:{port}", "--via", "offboard-plugin",
                  "--speed", str(SPEED), "--freeze", "sleep", "--freeze-s", "2", "--drive-s", "1.5")
    frozen = child.wait_event("freeze", 40)["t"]
    thawed = child.wait_event("thaw", 10)["t"]
    child.wait_event("done", 20)
    status = sim.snapshot()
    during = [s for s in status if frozen + 1.0 < s["t"] < thawed - 0.05]
    assert during and all(s["mode"] == "offboard" and s["speed"] > 0.6 * SPEED for s in during), (
        during[-1:], "\n".join(sim.stderr_lines), "\n".join(child.stderr))
    record("offboard plugin, loop blocked 2 s: vehicle still driving at the end", during[-1]["speed"])
