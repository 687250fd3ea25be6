"""The embedded simulated rover as a driver: it tracks setpoints, reports GPS, returns home."""

from __future__ import annotations

import asyncio
import math

import pytest

from rover_agent.control import Field
from rover_agent.drivers import sim
from rover_agent.drivers.base import DriverError, Telemetry
from rover_agent.drivers.sim import SimDriver

FIELD = Field(40.08, -88.22, 40.0810807, -88.2176551)


def centre() -> tuple[float, float]:
    lat, lon = FIELD.to_geodetic([100.0, 60.0])
    return float(lat), float(lon)


async def watch(drv: SimDriver, seconds: float) -> Telemetry | None:
    """Read the telemetry every 0.1 s for ``seconds`` (as the control loop does); the last."""
    tel = drv.telemetry()
    for _ in range(round(seconds / 0.1)):
        await asyncio.sleep(0.1)
        tel = drv.telemetry()
    return tel


@pytest.mark.asyncio
async def test_moves_toward_the_commanded_velocity() -> None:
    drv = SimDriver(FIELD, centre(), time_scale=10.0)
    with pytest.raises(DriverError):
        await drv.set_velocity(1.0, 0.0)
    await drv.connect()
    start = drv.telemetry()
    assert start is not None and start.link == "up"
    await drv.set_velocity(1.5, 0.0)  # due east
    tel = await watch(drv, 1.0)  # 10 simulated seconds, read as a daemon's control loop reads it
    assert tel is not None and tel.mode == "offboard"
    x, y = FIELD.to_local(tel.lat, tel.lon)
    assert x - 100.0 > 8.0 and abs(y - 60.0) < 3.0
    assert tel.v_east == pytest.approx(1.5, abs=0.1) and abs(tel.v_north) < 0.1
    assert tel.heading_deg == pytest.approx(90.0, abs=3.0)  # compass east
    assert tel.battery < 1.0
    await drv.hold()
    tel = await watch(drv, 0.5)
    assert tel is not None and math.hypot(tel.v_east, tel.v_north) < 0.05
    await drv.close()
    await drv.close()


@pytest.mark.asyncio
async def test_return_home_drives_there_and_holds() -> None:
    lat, lon = FIELD.to_geodetic([20.0, 20.0])
    drv = SimDriver(FIELD, (float(lat), float(lon)), time_scale=20.0)
    await drv.connect()
    await drv.return_home(*centre())
    for _ in range(100):
        await asyncio.sleep(0.1)
        tel = drv.telemetry()
        assert tel is not None
        if tel.mode == "hold":
            break
    assert tel is not None
    x, y = FIELD.to_local(tel.lat, tel.lon)
    assert math.hypot(x - 100.0, y - 60.0) < 1.0
    await drv.close()


@pytest.mark.asyncio
async def test_stepped_on_demand_over_the_time_since_and_never_more_than_a_catch_up() -> None:
    """The model moves by the wall time between two looks at it, under the command that held
    in between; a gap longer than ``MAX_CATCHUP_S`` (a stalled loop) replays only that much,
    and a vehicle that was silent (closed, then connected again) has not moved meanwhile."""
    clock = [1000.0]
    drv = SimDriver(FIELD, centre(), time_scale=1.0, clock=lambda: clock[0])
    await drv.connect()
    await drv.set_velocity(1.0, 0.0)
    start = drv.telemetry()
    assert start is not None
    x0 = FIELD.to_local(start.lat, start.lon)[0]
    tel: Telemetry | None = start
    for _ in range(40):  # 4 s read at 10 Hz, as the daemon reads it
        clock[0] += 0.1
        tel = drv.telemetry()
        assert tel is not None and tel.stamp == clock[0]
    assert tel is not None
    x1 = FIELD.to_local(tel.lat, tel.lon)[0]
    assert 2.5 < x1 - x0 <= 4.0 + 1e-9  # accelerating to 1 m/s, never faster
    clock[0] += 30.0  # the loop stalls for 30 s
    tel = drv.telemetry()
    assert tel is not None
    x2 = FIELD.to_local(tel.lat, tel.lon)[0]
    assert 0.0 < x2 - x1 <= sim.MAX_CATCHUP_S * 1.0 + 1e-6
    await drv.close()
    clock[0] += 10.0
    await drv.connect()
    tel = drv.telemetry()
    assert tel is not None and FIELD.to_local(tel.lat, tel.lon)[0] == pytest.approx(x2, abs=1e-9)
