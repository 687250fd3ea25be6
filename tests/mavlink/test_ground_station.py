"""`rover-agent vehicle-sim` seen from an independent ground station: pymavlink.

pymavlink decodes the vehicle with its own tables (its PX4 mode map, its message classes), the
way QGroundControl or MAVProxy would: the test checks that it finds a PX4 ground rover, reads its
position, GPS fix and battery, arms it, puts it in offboard, drives it with
SET_POSITION_TARGET_LOCAL_NED and sees it stop and hold when the setpoints stop.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from rover_agent.vehicle_sim import DEFAULT_HOME_LAT, DEFAULT_HOME_LON

from .conftest import VehicleProc, free_udp_port, record

VELOCITY_ONLY = 0b0000_1101_1100_0111


@pytest.fixture
def mavutil(monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    # MAVLink 2 from the first frame; pymavlink would otherwise switch (and set this
    # variable for the whole process) when it first hears the vehicle.
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil as mu

    yield mu


class Station:
    """A pymavlink ground station on one UDP port, with the setpoint stream it may be sending."""

    def __init__(self, mu: Any, port: int) -> None:
        self.mu = mu
        self.mav = mu.mavlink
        self.conn = mu.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=255, source_component=190)
        self.counts: Counter[str] = Counter()
        self.last: dict[str, Any] = {}
        self.acks: list[Any] = []
        self.velocity: tuple[float, float] | None = None  # (north, east) streamed at 10 Hz
        self._next_setpoint = 0.0
        self._next_heartbeat = 0.0

    def pump(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Read for up to ``seconds`` (sending the station's heartbeat and setpoints meanwhile);
        True as soon as ``until()`` holds."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= self._next_heartbeat and self.conn.target_system:
                self._next_heartbeat = now + 1.0
                self.conn.mav.heartbeat_send(self.mav.MAV_TYPE_GCS, self.mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if self.velocity is not None and now >= self._next_setpoint:
                self._next_setpoint = now + 0.1
                vn, ve = self.velocity
                self.conn.mav.set_position_target_local_ned_send(
                    0, self.conn.target_system, self.conn.target_component, self.mav.MAV_FRAME_LOCAL_NED,
                    VELOCITY_ONLY, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0)
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_srcSystem() == (self.conn.target_system or 1):
                kind = msg.get_type()
                self.counts[kind] += 1
                self.last[kind] = msg
                if kind == "COMMAND_ACK":
                    self.acks.append(msg)
            if until is not None and until():
                return True
        return until is None

    def command(self, command: int, *params: float) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; the MAV_RESULT."""
        self.acks.clear()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component, command, 0, *p)
        assert self.pump(5.0, lambda: any(a.command == command for a in self.acks)), f"no ACK for {command}"
        return int(next(a.result for a in self.acks if a.command == command))

    def mode(self) -> str:
        return str(self.mu.mode_string_v10(self.last["HEARTBEAT"]))

    def armed(self) -> bool:
        return bool(self.last["HEARTBEAT"].base_mode & self.mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def north_east_m(self) -> tuple[float, float]:
        g = self.last["GLOBAL_POSITION_INT"]
        north = math.radians(g.lat / 1e7 - DEFAULT_HOME_LAT) * 6_371_000.0
        east = math.radians(g.lon / 1e7 - DEFAULT_HOME_LON) * 6_371_000.0 * math.cos(math.radians(DEFAULT_HOME_LAT))
        return north, east

    def speed(self) -> float:
        g = self.last["GLOBAL_POSITION_INT"]
        return math.hypot(g.vx, g.vy) / 100.0


def test_pymavlink_finds_a_px4_rover_arms_it_drives_it_in_offboard_and_sees_it_stop(
    vehicle_sims: Callable[..., VehicleProc], mavutil: Any
) -> None:
    port = free_udp_port()
    station = Station(mavutil, port)
    sim = vehicle_sims(port, status_hz=10.0)
    mav = station.mav
    try:
        hb = station.conn.wait_heartbeat(timeout=15)
        assert hb is not None, sim.log_tail()
        # Who it is: a ground rover on PX4, whose modes pymavlink decodes with PX4's table.
        assert hb.type == mav.MAV_TYPE_GROUND_ROVER
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, mav.MAV_COMP_ID_AUTOPILOT1)
        station.conn.target_system, station.conn.target_component = 1, mav.MAV_COMP_ID_AUTOPILOT1
        assert station.conn.mode_mapping() is mavutil.px4_map
        assert station.pump(5.0, lambda: {"HEARTBEAT", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "BATTERY_STATUS",
                                          "ATTITUDE", "EXTENDED_SYS_STATE", "HOME_POSITION"} <= set(station.last))
        assert station.mode() == "LOITER" and not station.armed()
        assert hb.system_status == mav.MAV_STATE_STANDBY

        # Where it is, its fix, its battery.
        g = station.last["GLOBAL_POSITION_INT"]
        assert g.lat / 1e7 == pytest.approx(DEFAULT_HOME_LAT, abs=1e-6)
        assert g.lon / 1e7 == pytest.approx(DEFAULT_HOME_LON, abs=1e-6)
        gps = station.last["GPS_RAW_INT"]
        assert gps.fix_type >= mav.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible > 0
        assert gps.lat == pytest.approx(g.lat, abs=20)
        sys_status = station.last["SYS_STATUS"]
        assert sys_status.battery_remaining == 100 and sys_status.voltage_battery > 10_000
        assert sys_status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS
        assert station.last["BATTERY_STATUS"].battery_remaining == 100
        assert station.last["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        home = station.last["HOME_POSITION"]
        assert home.latitude / 1e7 == pytest.approx(DEFAULT_HOME_LAT, abs=1e-6)

        # What it is made of, on request.
        assert station.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mav.MAV_RESULT_ACCEPTED
        assert station.pump(3.0, lambda: "AUTOPILOT_VERSION" in station.last)
        assert station.last["AUTOPILOT_VERSION"].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        station.conn.param_fetch_all()
        assert station.pump(3.0, lambda: "PARAM_VALUE" in station.counts and station.counts["PARAM_VALUE"] >= 2)
        assert station.conn.params.get("COM_OF_LOSS_T") == pytest.approx(0.5)

        # Arm.
        assert station.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert station.pump(3.0, station.armed), "heartbeat never reported armed"
        assert station.pump(3.0, lambda: station.last["HEARTBEAT"].system_status == mav.MAV_STATE_ACTIVE)

        # Offboard is refused without a setpoint stream (as PX4 refuses it), accepted with one.
        offboard = mavutil.px4_map["OFFBOARD"]
        assert station.command(mav.MAV_CMD_DO_SET_MODE, *offboard) == mav.MAV_RESULT_DENIED
        station.velocity = (1.0, 0.0)  # north
        station.pump(0.35)
        assert station.command(mav.MAV_CMD_DO_SET_MODE, *offboard) == mav.MAV_RESULT_ACCEPTED
        assert station.pump(3.0, lambda: station.mode() == "OFFBOARD")
        n0, e0 = station.north_east_m()

        # Drive north until the vehicle has covered 2 m, as the station measures it.
        assert station.pump(20.0, lambda: station.north_east_m()[0] - n0 > 2.0), sim.log_tail()
        n1, e1 = station.north_east_m()
        assert abs(e1 - e0) < 0.3 * (n1 - n0)
        assert station.last["GLOBAL_POSITION_INT"].vx > 50  # cm/s, north
        assert abs(station.last["ATTITUDE"].yaw) < 0.3  # heading north
        assert station.last["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_IN_AIR  # PX4: armed rover

        # The setpoints stop: the vehicle's offboard-loss failsafe stops it and holds.
        station.velocity = None
        assert station.pump(10.0, lambda: station.mode() == "LOITER" and station.speed() < 0.02), sim.log_tail()
        stopped = station.north_east_m()
        station.pump(1.0)
        assert math.dist(stopped, station.north_east_m()) < 0.05  # and stays put
        assert station.armed()
        assert sim.latest() is not None and sim.latest()["failsafes"] >= 1  # type: ignore[index]

        # Disarm: heartbeat says so.
        assert station.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
        assert station.pump(3.0, lambda: not station.armed())
        # An unknown command is answered, not ignored.
        assert station.command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500) == mav.MAV_RESULT_UNSUPPORTED
    finally:
        station.conn.close()
    counts = dict(station.counts)
    record("pymavlink station: messages received per kind", counts)
    # The streams keep PX4's proportions (onboard link, capped at the 20 Hz simulation rate).
    assert counts["GLOBAL_POSITION_INT"] > counts["SYS_STATUS"] > counts["HEARTBEAT"]
    assert counts["SYS_STATUS"] > counts["BATTERY_STATUS"]
    assert sim.stop() == 0


def test_a_second_ground_station_link_streams_at_px4s_normal_rates_and_commands_through_it(
    vehicle_sims: Callable[..., VehicleProc], mavutil: Any
) -> None:
    api_port, gcs_port = free_udp_port(), free_udp_port()
    api, gcs = Station(mavutil, api_port), Station(mavutil, gcs_port)
    sim = vehicle_sims(api_port, "--gcs-url", f"udpout://127.0.0.1:{gcs_port}", "--system-id", "3")
    try:
        for s in (api, gcs):
            hb = s.conn.wait_heartbeat(timeout=15)
            assert hb is not None and hb.get_srcSystem() == 3, sim.log_tail()
            s.conn.target_system, s.conn.target_component = 3, 1
        # Armed through the ground-station link: the API link's heartbeat says so.
        gcs.pump(0.5)
        assert gcs.command(gcs.mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == gcs.mav.MAV_RESULT_ACCEPTED
        assert api.pump(3.0, lambda: "HEARTBEAT" in api.last and api.armed())
        # Same time window on both links: the normal stream carries fewer positions.
        api.counts.clear()
        gcs.counts.clear()
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            api.pump(0.05)
            gcs.pump(0.05)
        record("positions in 2 s, API link vs ground-station link",
               (api.counts["GLOBAL_POSITION_INT"], gcs.counts["GLOBAL_POSITION_INT"]))
        assert gcs.counts["GLOBAL_POSITION_INT"] > 0
        assert api.counts["GLOBAL_POSITION_INT"] > 2 * gcs.counts["GLOBAL_POSITION_INT"]
        assert api.counts["SYS_STATUS"] > gcs.counts["SYS_STATUS"]
        # A station may change a stream's rate (MAV_CMD_SET_MESSAGE_INTERVAL); -1 stops it.
        assert gcs.command(gcs.mav.MAV_CMD_SET_MESSAGE_INTERVAL, gcs.mav.MAVLINK_MSG_ID_ATTITUDE, -1) == gcs.mav.MAV_RESULT_ACCEPTED
        gcs.pump(0.3)
        gcs.counts.clear()
        gcs.pump(1.5)
        assert gcs.counts["ATTITUDE"] == 0 and gcs.counts["GLOBAL_POSITION_INT"] > 0
    finally:
        api.conn.close()
        gcs.conn.close()
    assert sim.stop() == 0


def test_an_unusable_mavlink_url_is_a_one_line_error() -> None:
    import subprocess
    import sys

    from .conftest import REPO, child_env

    for url in ("serial:///dev/ttyS0", "udpout://127.0.0.1:notaport", "udpin://8.8.8.8:14540"):
        proc = subprocess.run([sys.executable, "-m", "rover_agent.cli", "vehicle-sim", "--mavlink-url", url],
                              capture_output=True, text=True, timeout=30, env=child_env(), cwd=REPO)
        assert proc.returncode == 2, (url, proc.stderr)
        lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("rover-agent vehicle-sim:")]
        assert len(lines) == 1 and url in lines[0], proc.stderr
