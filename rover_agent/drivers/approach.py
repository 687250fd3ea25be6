"""How a rover drives onto a point: the one law for every "drive there and stop" in the project.

The MAVLink driver's own return home (``return_mode="goto"``), the in-process simulated rover's
return and the vehicle simulator's RTL all drive straight at the point, at top speed until the
last metres and then slowing in proportion to the distance left, so that the rover stops on
the point instead of overshooting and circling it. Each caller decides when it has arrived
(its own radius) and what it does then.
"""

from __future__ import annotations

import math

# 1/s: over the last metres, the speed in m/s for each metre left. Slowing begins
# top_speed / APPROACH_GAIN metres out: 4 m at the simulated rover's 2 m/s.
APPROACH_GAIN = 0.5


def approach(east: float, north: float, top_speed: float) -> tuple[float, float]:
    """(east, north) velocity towards a point ``east``, ``north`` metres away, at most ``top_speed``."""
    dist = math.hypot(east, north)
    if dist == 0.0:
        return 0.0, 0.0
    speed = min(top_speed, APPROACH_GAIN * dist)
    return east / dist * speed, north / dist * speed
