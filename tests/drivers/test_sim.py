"""The embedded simulated rover as a driver: it tracks setpoints, reports GPS, returns home."""

from __future__ import annotations

import asyncio
import math

import pytest

from rover_agent.control import Field
from rover_agent.drivers.base import DriverError
from rover_agent.drivers.sim import SimDriver

FIELD = Field(40.08, -88.22, 40.0810807, -88.2176551)


def centre() -> tuple[float, float]:
    lat, lon = FIELD.to_geodetic([100.0, 60.0])
    return float(lat), float(lon)


@pytest.mark.asyncio
async def test_moves_toward_the_commanded_velocity() -> None:
    drv = SimDriver(FIELD, centre(), time_scale=10.0)
    with pytest.raises(DriverError):
        await drv.set_velocity(1.0, 0.0)
    await drv.connect()
    start = drv.telemetry()
    assert start is not None and start.link == "up"
    await drv.set_velocity(1.5, 0.0)  # due east
    await asyncio.sleep(1.0)  # 10 simulated seconds
    tel = drv.telemetry()
    assert tel is not None and tel.mode == "offboard"
    x, y = FIELD.to_local(tel.lat, tel.lon)
    assert x - 100.0 > 8.0 and abs(y - 60.0) < 3.0
    assert tel.v_east == pytest.approx(1.5, abs=0.1) and abs(tel.v_north) < 0.1
    assert tel.heading_deg == pytest.approx(90.0, abs=3.0)  # compass east
    assert tel.battery < 1.0
    await drv.hold()
    await asyncio.sleep(0.5)
    tel = drv.telemetry()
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
