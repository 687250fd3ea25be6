"""The one law for driving onto a point (``drivers.approach``)."""

from __future__ import annotations

import math

import pytest

from rover_agent.drivers.approach import SLOWDOWN_M, approach
from rover_agent.drivers.rover_model import RoverModel


def test_far_away_at_top_speed_straight_at_the_point_then_slower_in_proportion() -> None:
    ve, vn = approach(30.0, -40.0, 1.5)
    assert math.hypot(ve, vn) == pytest.approx(1.5)
    assert math.atan2(vn, ve) == pytest.approx(math.atan2(-40.0, 30.0))
    ve, vn = approach(0.0, 2.0, 1.5)
    assert (ve, vn) == pytest.approx((0.0, 1.5 * 2.0 / SLOWDOWN_M))
    assert approach(-1.0, 0.0, 20.0, slowdown_m=4.0) == pytest.approx((-5.0, 0.0))  # metres, whatever the speed
    assert approach(0.0, 0.0, 1.5) == (0.0, 0.0)


def test_a_rover_model_driven_by_it_stops_on_the_point_without_passing_it() -> None:
    rover = RoverModel(east=-20.0, north=5.0, heading=0.0)
    overshoot = 0.0
    for _ in range(600):  # 60 s at 10 Hz
        v = approach(-rover.east, -rover.north, rover.params.max_speed)
        rover.drive(0.1, 0.05, lambda _t: v)
        overshoot = max(overshoot, rover.east)  # the point is east of the start: beyond it is east > 0
    assert math.hypot(rover.east, rover.north) < 0.1
    assert overshoot < 0.3
    assert rover.speed < 0.05
