"""`rover-agent run --driver mavsdk` against `rover-agent vehicle-sim`, both real processes.

The daemon arms the vehicle, puts it in offboard and drives it toward a drawn corner; the
position it reports (``STATE_DIR/status.json``, written once a second) follows the vehicle's.
Killing the vehicle leaves the daemon up with the link reported down; a new vehicle on the same
port is picked up and driven again without touching the daemon.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pymap3d
import pytest

from .conftest import STOPPED_S, VehicleProc, child_env, free_udp_port, record

daemon = pytest.importorskip("rover_agent.rover", reason="the rover daemon is not in this build")


def read_status(state_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((state_dir / "status.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def wait_until(pred: Callable[[], Any], timeout: float, what: str, step: float = 0.05) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def ne_drawing(width: int = 20, height: int = 12) -> dict[str, Any]:
    """Attract the north-east quarter: the rover leaves the field's centre going north-east."""
    attract = [1 if r < height // 2 and c >= width // 2 else 0 for r in range(height) for c in range(width)]
    return {"drawing": {"width": width, "height": height, "attract": attract}}


def gap_m(status: dict[str, Any], vehicle: dict[str, Any]) -> float:
    p = status["position"]
    e, n, _ = pymap3d.geodetic2enu(p["lat"], p["lon"], 0.0, vehicle["lat"], vehicle["lon"], 0.0)
    return math.hypot(float(e), float(n))


def start_daemon(port: int, tmp_path: Path, children: list[subprocess.Popen[str]]) -> tuple[subprocess.Popen[str], Path, Callable[[], str]]:
    """``rover-agent run --driver mavsdk`` on ``port``, steered to the north-east: the process,
    its state directory and a reader of its log's tail."""
    st = tmp_path / "st"
    target = tmp_path / "target.json"
    target.write_text(json.dumps(ne_drawing()))
    env = {k: v for k, v in child_env().items() if not k.startswith("ROVER_AGENT_")}
    log_path = tmp_path / "daemon.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "rover_agent.cli", "run", "--driver", "mavsdk",
             "--mavlink-url", f"udpin://0.0.0.0:{port}", "--state-dir", str(st), "--target-file", str(target)],
            stdout=log, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path,
        )
    children.append(proc)
    return proc, st, lambda: log_path.read_text()[-3000:]


def wait_driving(st: Path) -> None:
    wait_until(lambda: (s := read_status(st)) and s["link"] == "up" and s["mode"] == "offboard"
               and s["safety"]["action"] == "drive" and s, 30, "the daemon driving in offboard")


def test_daemon_drives_the_mavlink_vehicle_and_survives_its_restart(
    vehicle_sims: Callable[..., VehicleProc], children: list[subprocess.Popen[str]], tmp_path: Path
) -> None:
    port = free_udp_port()
    sim = vehicle_sims(port, status_hz=10.0)
    proc, st, daemon_log = start_daemon(port, tmp_path, children)
    try:
        wait_driving(st)
        v = sim.latest()
        assert v is not None and v["armed"] and v["mode"] == "offboard"

        # It moves, and the daemon's position follows the vehicle's.
        time.sleep(3.0)
        v0 = sim.latest()
        assert v0 is not None and math.hypot(v0["east"], v0["north"]) > 1.0, v0
        s0 = read_status(st)
        assert s0 is not None
        # status.json is up to 1 s old: allow the distance the rover covers in that time.
        assert gap_m(s0, v0) < 1.2 * 2.0 + 0.5, (s0["position"], v0)
        time.sleep(2.0)
        v1, s1 = sim.latest(), read_status(st)
        assert v1 is not None and s1 is not None
        moved_vehicle = math.hypot(v1["east"] - v0["east"], v1["north"] - v0["north"])
        moved_daemon = math.hypot(s1["position"]["x"] - s0["position"]["x"], s1["position"]["y"] - s0["position"]["y"])
        assert moved_vehicle > 1.0 and moved_daemon > 0.5, (moved_vehicle, moved_daemon)
        assert gap_m(s1, v1) < 1.2 * 2.0 + 0.5

        # Freeze the whole daemon (SIGSTOP) while it drives: the vehicle stops by itself, and
        # once continued the daemon takes it back.
        wait_until(lambda: (v := sim.latest()) and v["mode"] == "offboard" and v["speed"] > 0.3, 10, "driving")
        proc.send_signal(signal.SIGSTOP)
        frozen = time.monotonic()
        try:
            held = wait_until(lambda: (v := sim.latest()) and v["mode"] == "hold" and v, 3, "the vehicle's failsafe")
            hold_s = held["t"] - frozen
            time.sleep(max(0.0, 3.0 - (time.monotonic() - frozen)))
        finally:
            proc.send_signal(signal.SIGCONT)
        assert hold_s < STOPPED_S, hold_s
        wait_until(lambda: (v := sim.latest()) and v["mode"] == "offboard" and v["speed"] > 0.3, 10,
                   "the daemon driving again after the freeze")

        # Kill the vehicle: the daemon stays up and reports the link down.
        wait_until(lambda: (s := read_status(st)) and s["link"] == "up" and s["mode"] == "offboard", 5,
                   "status.json up to date after the freeze")
        killed = sim.kill()
        wait_until(lambda: (s := read_status(st)) and s["link"] == "down", 8, "link down in status.json")
        down_s = time.monotonic() - killed
        assert proc.poll() is None, daemon_log()
        # The daemon itself notices within ~1 s; status.json is rewritten once a second on top;
        # two more seconds for a loaded machine (the time is printed).
        assert down_s < 1.0 + 1.0 + 2.0, down_s

        # A new vehicle on the same port: the daemon reconnects and drives it by itself.
        time.sleep(0.5)
        sim2 = vehicle_sims(port, status_hz=10.0)
        restarted = time.monotonic()
        wait_until(lambda: (v := sim2.latest()) and v["mode"] == "offboard" and v["speed"] > 0.3, 20,
                   "the new vehicle driven in offboard")
        resumed_s = time.monotonic() - restarted
        wait_until(lambda: (s := read_status(st)) and s["link"] == "up" and s["mode"] == "offboard", 5,
                   "link up again in status.json")
        assert proc.poll() is None, daemon_log()

        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0, daemon_log()
        wait_until(lambda: (v := sim2.latest()) and v["mode"] == "hold", 3, "the vehicle holding after the daemon stopped")
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n--- daemon log ---\n{daemon_log()}") from None
    record("daemon SIGSTOPped 3 s -> vehicle hold, s", round(hold_s, 3))
    record("daemon: vehicle-sim kill -> status.json link down, s", round(down_s, 3))
    record("daemon: vehicle-sim restart -> driven in offboard again, s (incl. process start)", round(resumed_s, 3))




def test_daemon_stopped_as_its_vehicle_dies_still_exits(
    vehicle_sims: Callable[..., VehicleProc], children: list[subprocess.Popen[str]], tmp_path: Path
) -> None:
    """Stopping the daemon just as the vehicle goes (a pod deleted whole) leaves its last
    command to the vehicle unanswered inside MAVSDK. That call must not keep the process from
    exiting (it did: the interpreter waited at exit for the thread stuck in it, for ever)."""
    port = free_udp_port()
    sim = vehicle_sims(port, status_hz=10.0)
    proc, st, daemon_log = start_daemon(port, tmp_path, children)
    wait_driving(st)
    sim.kill()
    proc.send_signal(signal.SIGTERM)
    stopped = time.monotonic()
    try:
        code = proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the daemon did not exit within 20 s\n--- daemon log ---\n{daemon_log()}") from None
    assert code == 0, daemon_log()
    assert (read_status(st) or {}).get("safety", {}).get("reason") == "stopped", daemon_log()
    record("daemon stopped as its vehicle was killed -> exited, s", round(time.monotonic() - stopped, 3))
