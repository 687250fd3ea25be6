"""Helpers of the API tests: a real rover serving the API (``tests.live_rover``), bodies.

One live rover is shared per module to keep the suite quick, so tests compare against the
state they found, not a fresh one.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pymap3d

from rover_agent.api import ApiSettings
from tests.live_rover import LiveRover, free_port

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
__all__ = ["AUTH", "TOKEN", "Live", "field_corners", "free_port", "quarter_drawing"]


def field_corners(width_m: float, height_m: float, sw: tuple[float, float] = (40.08, -88.22)) -> dict[str, float]:
    ne_lat, ne_lon, _ = pymap3d.enu2geodetic(width_m, height_m, 0.0, sw[0], sw[1], 0.0)
    return {"sw_lat": sw[0], "sw_lon": sw[1], "ne_lat": float(ne_lat), "ne_lon": float(ne_lon)}


def quarter_drawing(width: int = 20, height: int = 12, corner: str = "nw") -> dict[str, Any]:
    """A drawing whose attract stroke fills one quarter; row 0 is north, column 0 west."""
    attract = [0] * (width * height)
    rows = range(height // 2) if corner[0] == "n" else range(height // 2, height)
    cols = range(width // 2) if corner[1] == "w" else range(width // 2, width)
    for r in rows:
        for c in cols:
            attract[r * width + c] = 1
    return {"drawing": {"width": width, "height": height, "attract": attract}}


class Live(LiveRover):
    """The API tests' rover: a small 60 m x 40 m field, its sim running ten times real time."""

    defaults = dict(control_rate_hz=20, sim_time_scale=10.0, **field_corners(60, 40))

    def __init__(self, state_dir: Path, *, token: str | None = TOKEN, settings: ApiSettings | None = None,
                 **overrides: Any) -> None:
        super().__init__(state_dir, token=token, settings=settings, **overrides)

    def wait(self, predicate: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
            time.sleep(0.05)

    def target_key(self) -> tuple[Any, ...]:
        """What must stay the same when an input is refused."""
        s = self.rover.state
        t = s.target
        return (s.target_version, None if t is None else t.digest)
