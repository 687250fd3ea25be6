"""How a rover drives onto a point: the one law for every "drive there and stop" in the project.

The safety layer's recall home and its return into the field, the MAVLink driver's own return
home (``return_mode="goto"``), the in-process simulated rover's return and the vehicle
simulator's RTL all drive straight at the point, at top speed until ``slowdown_m`` from it and
then in proportion to the distance left, so that the rover stops on the point instead of
overshooting and circling it. The slowing is set by a distance, not a time, so it is the same
in metres whatever the top speed (a simulation run faster than real time has a faster one).
Each caller decides when it has arrived (its own radius) and what it does then.
"""

from __future__ import annotations

import math

SLOWDOWN_M = 5.0  # slowing begins this far from the point


def approach(east: float, north: float, top_speed: float, slowdown_m: float = SLOWDOWN_M) -> tuple[float, float]:
    """(east, north) velocity towards a point ``east``, ``north`` metres away, at most ``top_speed``."""
    dist = math.hypot(east, north)
    if dist == 0.0:
        return 0.0, 0.0
    speed = top_speed * min(1.0, dist / slowdown_m)
    return east / dist * speed, north / dist * speed
