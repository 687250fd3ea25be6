"""The decisions of the vehicle simulator and of MavsdkDriver, without any link: what each one
drives at, given its state."""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import json
import math
import threading
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import pymap3d
import pytest

from rover_agent.drivers import mavsdk_threads
from rover_agent.drivers.base import DriverError
from rover_agent.drivers.mavsdk_driver import MavsdkDriver
from rover_agent.drivers.mavsdk_engagement import Engagement
from rover_agent.drivers.mavsdk_messages import VELOCITY_ONLY_TYPE_MASK, SetpointSender
from rover_agent.drivers.mavsdk_telemetry import Fix, Latest, subscribe
from rover_agent.vehicle_link import Link
from rover_agent.vehicle_sim import add_arguments
from rover_agent.vehicle_sim.behaviour import MAX_GAP_S
from rover_agent.vehicle_sim.vehicle import VehicleSim


def sim(*argv: str) -> VehicleSim:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return VehicleSim(parser.parse_args(list(argv)))


def setpoint(**kw: object) -> dict[str, object]:
    base: dict[str, object] = {"target_system": 1, "coordinate_frame": 1, "type_mask": VELOCITY_ONLY_TYPE_MASK, "vx": 1.0, "vy": -0.5}
    base.update(kw)
    return base


def test_sim_takes_only_velocity_setpoints_in_local_ned_for_itself() -> None:
    v = sim()
    v.on_setpoint(setpoint(target_system=7), 1.0)
    v.on_setpoint(setpoint(coordinate_frame=8), 1.0)
    v.on_setpoint(setpoint(type_mask=0b111 << 3), 1.0)
    v.on_setpoint(setpoint(vx=float("nan")), 1.0)
    assert v.setpoint is None
    v.on_setpoint(setpoint(), 2.0)
    assert v.setpoint is not None and (v.setpoint.v_north, v.setpoint.v_east) == (1.0, -0.5)


def test_sim_offboard_follows_fresh_setpoints_and_fails_safe_after_timeout() -> None:
    v = sim("--failsafe-s", "0.5")
    v.armed, v.mode = True, "offboard"
    v.on_setpoint(setpoint(), 10.0)
    assert v.commanded_velocity(10.4) == (-0.5, 1.0)  # (east, north)
    assert v.commanded_velocity(10.51) == (0.0, 0.0)
    assert v.mode == "hold" and v.failsafes == 1
    # Hold is sticky: a late setpoint does not start it again; only a mode change does.
    v.on_setpoint(setpoint(), 11.0)
    assert v.commanded_velocity(11.1) == (0.0, 0.0)


def test_sim_disarmed_never_moves_and_return_drives_home_then_holds() -> None:
    v = sim()
    v.mode = "offboard"
    v.on_setpoint(setpoint(), 1.0)
    assert v.commanded_velocity(1.1) == (0.0, 0.0)
    v.armed, v.mode = True, "return"
    v.model.east, v.model.north = 30.0, 40.0
    ve, vn = v.commanded_velocity(2.0)
    assert ve < 0 and vn < 0 and math.isclose(math.atan2(vn, ve), math.atan2(-40, -30))
    v.model.east, v.model.north = 0.2, 0.1
    assert v.commanded_velocity(3.0) == (0.0, 0.0) and v.mode == "hold"


def test_sim_advances_in_steps_of_its_rate_whenever_it_is_brought_up_to_date() -> None:
    one, many = sim("--rate-hz", "20"), sim("--rate-hz", "20")
    for v in (one, many):
        v.armed, v.mode = True, "offboard"
        v.on_setpoint(setpoint(vx=1.5, vy=0.5), 100.0)
        v.advance(100.0)
    one.advance(100.2)  # four steps of 50 ms in one go ...
    for i in range(1, 5):
        many.advance(100.0 + 0.05 * i)  # ... are the same four steps, one at a time
    assert math.isclose(one.model.east, many.model.east, abs_tol=1e-12)
    assert math.isclose(one.model.north, many.model.north, abs_tol=1e-12) and one.model.north > 0
    assert math.isclose(one.model.speed, many.model.speed, abs_tol=1e-12)
    # The failsafe fires in the step it falls due in, and is the rules' next event until then.
    assert one.next_event() == 100.0 + one.failsafe_s
    one.advance(100.45)
    assert one.mode == "offboard"
    one.advance(100.6)
    assert one.mode == "hold" and one.failsafes == 1 and one.next_event() == math.inf
    # After a stall the model takes up where it was: at most MAX_GAP_S is simulated.
    stalled = sim()
    stalled.armed, stalled.mode = True, "return"
    stalled.model.east = 40.0
    stalled.advance(0.0)
    stalled.advance(30.0)
    assert 40.0 - stalled.model.east < MAX_GAP_S * stalled.model.params.max_speed


def test_streams_go_out_on_a_shared_grid_and_never_in_bursts() -> None:
    link = Link("udpout://127.0.0.1:9", "onboard", system_id=1, component_id=1, max_rate_hz=20.0,
                on_message=lambda msg, link: None)
    link.rates = {"GLOBAL_POSITION_INT": 10.0, "SYS_STATUS": 5.0, "HEARTBEAT": 1.0, "ATTITUDE": 100.0}
    assert set(link.due(1000.013)) == set(link.rates)  # a new stream goes out at once
    sent: dict[str, list[float]] = {name: [] for name in link.rates}
    wakeups = 0
    while link.next_due() < 1002.0:
        now = link.next_due()
        wakeups += 1
        for name in link.due(now):
            sent[name].append(now)
    # 2 s: ATTITUDE capped at the simulation rate, 20 Hz; the others on its multiples, together.
    assert len(sent["ATTITUDE"]) == 40 and wakeups == 40
    assert len(sent["GLOBAL_POSITION_INT"]) == 20 and len(sent["SYS_STATUS"]) == 10
    assert set(sent["SYS_STATUS"]) <= set(sent["GLOBAL_POSITION_INT"]) <= set(sent["ATTITUDE"])
    assert len(sent["HEARTBEAT"]) == 2
    # A stall of 3 s: one of each at the next wakeup, then the cadence again.
    assert set(link.due(now + 3.0)) == set(link.rates)
    assert link.due(now + 3.001) == []


def test_sim_status_position_is_home_plus_local_offset() -> None:
    v = sim("--home-lat", "47.0", "--home-lon", "8.0")
    v.model.east, v.model.north = 100.0, -50.0
    s = v.status(5.0)
    e, n, _ = pymap3d.geodetic2enu(s["lat"], s["lon"], 0.0, 47.0, 8.0, 0.0)
    assert abs(e - 100.0) < 0.01 and abs(n + 50.0) < 0.01


def fresh_driver(**options: object) -> MavsdkDriver:
    d = MavsdkDriver("udpin://0.0.0.0:1", **options)  # never connected
    d._latest.fix = Fix(40.0, -88.0, time.monotonic())
    return d


def test_driver_streams_a_command_only_while_it_is_renewed() -> None:
    d = fresh_driver(command_timeout_s=0.5)
    asyncio.run(d.set_velocity(0.7, -0.2))
    now = time.monotonic()
    assert d._desired_velocity(now) == (0.7, -0.2)
    assert d._desired_velocity(now + 0.6) == (0.0, 0.0)


def test_driver_holds_while_the_link_is_down() -> None:
    d = fresh_driver(link_timeout_s=1.0)
    asyncio.run(d.set_velocity(1.0, 0.0))
    d._latest.fix = Fix(40.0, -88.0, time.monotonic() - 1.5)
    assert d._desired_velocity(time.monotonic()) == (0.0, 0.0)
    t = d.telemetry()
    assert t is not None and t.link == "down"


def test_driver_goto_points_at_the_home_and_stops_there() -> None:
    d = fresh_driver(return_speed=1.5, arrive_radius_m=1.0)
    home_lat, home_lon, _ = pymap3d.enu2geodetic(-30.0, 40.0, 0.0, 40.0, -88.0, 0.0)
    asyncio.run(d.return_home(float(home_lat), float(home_lon)))
    ve, vn = d._desired_velocity(time.monotonic())  # type: ignore[misc]
    assert math.isclose(math.hypot(ve, vn), 1.5, rel_tol=1e-6)
    assert math.isclose(math.atan2(vn, ve), math.atan2(40.0, -30.0), abs_tol=1e-3)
    d._latest.fix = Fix(float(home_lat), float(home_lon), time.monotonic())
    assert d._desired_velocity(time.monotonic()) == (0.0, 0.0)


def test_driver_rejects_bad_input_and_options() -> None:
    d = fresh_driver()
    with pytest.raises(DriverError):
        asyncio.run(d.set_velocity(float("nan"), 0.0))
    with pytest.raises(DriverError):
        asyncio.run(d.return_home(float("inf"), 0.0))
    with pytest.raises(ValueError):
        MavsdkDriver("udpin://0.0.0.0:1", stream_hz=2.0)
    with pytest.raises(DriverError):
        asyncio.run(fresh_driver(return_mode="rtl").return_home(40.0, -88.0))  # no link to ask


class FakeFeed:
    """The plain Telemetry plugin's subscribe_* methods, keeping each callback by stream."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Callable[[Any, Any], None]] = {}

    def __getattr__(self, name: str) -> Callable[[Callable[[Any, Any], None]], int]:
        if not name.startswith("subscribe_"):
            raise AttributeError(name)

        def keep(callback: Callable[[Any, Any], None]) -> int:
            self.callbacks[name.removeprefix("subscribe_")] = callback
            return len(self.callbacks)

        return keep


def test_setpoint_fields_are_json_with_the_velocity_as_given() -> None:
    from rover_agent.drivers.mavsdk_messages import _SETPOINT_FIELDS

    for v in (0.0, -0.0, 1e-5, 0.1 + 0.2, 1.5, -2.0, 123456.789, 5e-324):
        fields = json.loads(_SETPOINT_FIELDS % (4_000_000_000, 7, 1, VELOCITY_ONLY_TYPE_MASK, v, -v))
        assert fields == {"time_boot_ms": 4_000_000_000, "target_system": 7, "target_component": 1, "coordinate_frame": 1,
                          "type_mask": VELOCITY_ONLY_TYPE_MASK, "x": 0.0, "y": 0.0, "z": 0.0, "vx": v, "vy": -v,
                          "vz": 0.0, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0}


class HeldCalls:
    """A session stand-in whose blocking calls return when the test says, and whose queued
    setpoints are sent at once."""

    autopilot = "px4"
    target_system = 1

    def __init__(self) -> None:
        self.pending: list[asyncio.Future[Any]] = []
        self.action = SimpleNamespace(arm=lambda: None)
        self.direct = SimpleNamespace(send_command=lambda message: None)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        answer: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self.pending.append(answer)
        return await answer

    def queue(self, fn: Callable[..., Any], *args: Any) -> concurrent.futures.Future[None]:
        sent: concurrent.futures.Future[None] = concurrent.futures.Future()
        sent.set_result(None)
        return sent


@pytest.mark.parametrize("turns", [0, 1, 2, 3])
def test_engaging_ends_when_cancelled_as_the_vehicle_answers(turns: int) -> None:
    """Closing the driver cancels its supervisor, which may be waiting on the vehicle's answer
    to an arm command. A cancel that lands as the answer arrives must still end it (Python
    3.11's asyncio.wait_for returned the answer instead, and the supervisor ran on, so close
    waited for it forever)."""

    async def scenario() -> None:
        s = HeldCalls()
        engagement = Engagement(SetpointSender(0.1), reengage=True, grace_s=2.0, ack_timeout_s=3.0)
        engage = asyncio.create_task(engagement.engage(s, lambda: (0.0, 0.0)))  # type: ignore[arg-type]
        while not s.pending:
            await asyncio.sleep(0)
        s.pending[0].set_result(None)  # the vehicle answers the arm command ...
        for _ in range(turns):
            await asyncio.sleep(0)  # ... and the loop runs on a little ...
        engage.cancel()  # ... as the driver is closed
        with pytest.raises(asyncio.CancelledError):
            async with asyncio.timeout(2.0):
                await engage

    asyncio.run(scenario())


def test_a_cancelled_close_is_cancelled_and_leaves_the_link_down() -> None:
    """The caller's timeout around ``close`` (the daemon's shutdown step) must end it, even
    while the supervisor takes its time to stop: the cancel goes on up, it is not swallowed."""

    async def scenario() -> None:
        driver = MavsdkDriver("udpin://0.0.0.0:14999")
        never = asyncio.Event()

        async def slow_to_stop() -> None:
            try:
                await asyncio.Event().wait()
            finally:
                await asyncio.shield(never.wait())  # its cleanup outlasts the caller's patience

        driver._set_link("up")
        driver._supervisor = asyncio.create_task(slow_to_stop())
        await asyncio.sleep(0)
        closing = asyncio.create_task(driver.close())
        await asyncio.sleep(0.05)
        assert not closing.done()
        closing.cancel()
        with pytest.raises(asyncio.CancelledError):
            async with asyncio.timeout(2.0):
                await closing
        assert driver.link_changes[-1][1] == "down"
        never.set()

    asyncio.run(scenario())


def test_telemetry_callbacks_write_whole_values_and_no_fix_is_not_a_position() -> None:
    from mavsdk.plugins.telemetry import FlightMode

    feed, latest, kept_before = FakeFeed(), Latest(), mavsdk_threads.kept()
    subscribe(feed, latest)
    assert set(feed.callbacks) == {"position", "velocity_ned", "heading", "battery", "armed", "flight_mode"}
    cb = feed.callbacks
    for lat, lon in ((0.0, 0.0), (math.nan, 8.0), (47.0, math.inf)):  # before a fix, or garbage
        cb["position"](SimpleNamespace(latitude_deg=lat, longitude_deg=lon), None)
        assert latest.fix is None and latest.position_stamp == -math.inf
    before = time.monotonic()
    # As MAVSDK calls them: from a thread of its own.
    caller = threading.Thread(target=cb["position"], args=(SimpleNamespace(latitude_deg=47.1, longitude_deg=8.2), None))
    caller.start()
    caller.join()
    fix = latest.fix
    assert fix is not None and (fix.lat, fix.lon) == (47.1, 8.2) and before <= fix.stamp <= time.monotonic()
    assert latest.position_stamp == fix.stamp
    cb["velocity_ned"](SimpleNamespace(north_m_s=0.5, east_m_s=-0.25), None)
    assert latest.velocity == (0.5, -0.25)
    cb["heading"](SimpleNamespace(heading_deg=370.0), None)
    cb["heading"](SimpleNamespace(heading_deg=math.nan), None)
    assert latest.heading_deg == 10.0
    cb["battery"](SimpleNamespace(remaining_percent=150.0), None)
    cb["battery"](SimpleNamespace(remaining_percent=math.nan), None)
    assert latest.battery == 1.0
    cb["armed"](True, None)
    cb["flight_mode"](FlightMode.OFFBOARD, None)
    assert latest.armed and latest.mode == "offboard"
    cb["flight_mode"](FlightMode.POSCTL, None)
    assert latest.mode == "posctl"
    assert mavsdk_threads.kept() == kept_before  # threads Python started own their states


def test_driver_telemetry_is_none_before_the_first_fix() -> None:
    assert MavsdkDriver("udpin://0.0.0.0:1").telemetry() is None


def test_sim_modes_are_px4_modes_and_offboard_needs_a_setpoint_stream() -> None:
    from rover_agent.vehicle_sim.px4 import MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, px4_custom_mode, px4_mode_name

    assert px4_custom_mode("offboard") == 6 << 16
    assert px4_custom_mode("hold") == (4 << 16) | (3 << 24)  # AUTO / LOITER
    assert px4_custom_mode("return") == (4 << 16) | (5 << 24)  # AUTO / RTL
    assert px4_mode_name(4, 3) == "hold" and px4_mode_name(6, 0) == "offboard" and px4_mode_name(1, 0) is None
    v = sim()
    assert v.request_mode("offboard", 1.0) == MAV_RESULT_DENIED and v.mode == "hold"
    v.on_setpoint(setpoint(), 1.0)
    assert v.request_mode("offboard", 1.2) == MAV_RESULT_ACCEPTED and v.mode == "offboard"
    assert v.request_mode(None, 1.3) == MAV_RESULT_DENIED and v.mode == "offboard"
    v.request_arm(True)
    hb = v.message("HEARTBEAT", 1.3)
    assert hb is not None and hb["type"] == 10 and hb["autopilot"] == 12
    assert hb["base_mode"] & 128 and hb["custom_mode"] == 6 << 16
    v.request_arm(False)
    assert v.mode == "hold" and not v.message("HEARTBEAT", 1.4)["base_mode"] & 128  # type: ignore[index]


class RefusingSession:
    """A session whose vehicle refuses to arm."""

    action = SimpleNamespace(arm=lambda: None)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        raise DriverError("arming refused: pre-arm checks")


def test_engagement_when_to_engage_and_the_retries_after_a_refusal() -> None:
    engagement = Engagement(SetpointSender(0.1), reengage=True, grace_s=2.0, ack_timeout_s=1.0)
    offboard, held = Latest(armed=True, mode="offboard"), Latest(armed=True, mode="hold")
    assert engagement.due(0.0, held, returning=False)  # not engaged yet
    assert not engagement.due(0.0, held, returning=True)  # the autopilot is taking it home
    # Engaged (as ``engage`` leaves it) at t0.
    engagement.engaged, engagement._engaged_at = True, 100.0
    assert not engagement.due(101.0, offboard, returning=False)
    assert not engagement.due(101.0, held, returning=False)  # left, but within the grace: maybe stale
    assert engagement.due(102.5, held, returning=False)
    assert engagement.due(102.5, Latest(armed=False, mode="offboard"), returning=False)  # disarmed
    engagement.reengage = False
    assert not engagement.due(102.5, held, returning=False)  # a pilot took it: left alone
    engagement.release()  # the link went down: the next look engages, reengage or not
    assert engagement.due(102.5, held, returning=False)

    async def refused_twice() -> list[float]:
        retry_at = []
        for _ in range(2):
            await engagement.attempt(RefusingSession(), lambda: (0.0, 0.0))  # type: ignore[arg-type]
            retry_at.append(engagement._retry_at - time.monotonic())
        return retry_at

    first, second = asyncio.run(refused_twice())
    assert not engagement.engaged and not engagement.ready.is_set()
    assert 0.5 < first <= 1.0 and 1.5 < second <= 2.0  # asked again less and less often
    assert not engagement.due(time.monotonic(), held, returning=False)
    engagement.forget_refusals()  # the link came up again: maybe another vehicle, asked at once
    assert engagement.due(time.monotonic(), held, returning=False)
