"""One simulated rover as a running process: its MAVLink links and the simulation loop.

``VehicleSim`` is the rover whole: the rules (``behaviour``), what it says (``telemetry``) and
what it hears (``commands``), each a layer of its own; ``run`` opens the links and, at the
simulation rate, steps the model, sends the telemetry that is due and prints the status lines.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import signal
import sys
import time

from rover_agent.vehicle_link import Link, LinkUrlError
from rover_agent.vehicle_sim.commands import Px4Commands
from rover_agent.vehicle_sim.px4 import COMPONENT_ID

log = logging.getLogger("rover_agent.vehicle_sim")


class VehicleSim(Px4Commands):
    """One simulated rover: the model, its mode logic and its MAVLink face."""

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)
        urls = [(self.url, "onboard")] + ([(self.gcs_url, "normal")] if self.gcs_url else [])
        try:
            for url, profile in urls:
                link = Link(url, profile, system_id=self.system_id, component_id=COMPONENT_ID,
                            max_rate_hz=self.rate_hz, on_message=self.on_message)
                self.links.append(link)
                await link.open()
        except LinkUrlError as exc:
            print(f"rover-agent vehicle-sim: {exc}", file=sys.stderr)
            for link in self.links:
                link.close()
            return 2
        log.info(
            "vehicle-sim %d on %s, home %.7f, %.7f, %.0f Hz, failsafe %.2f s",
            self.system_id, ", ".join(u for u, _ in urls), self.home[0], self.home[1], self.rate_hz, self.failsafe_s,
        )
        try:
            period = 1.0 / self.rate_hz
            status_period = 1.0 / self.status_hz if self.status_hz > 0 else math.inf
            last = time.monotonic()
            next_tick = last
            next_status = last if self.status_hz > 0 else math.inf
            while not self._stop.is_set():
                now = time.monotonic()
                # Clamp dt: after a stall the model must not jump across the field in one step.
                self.step(now, min(now - last, 0.2))
                last = now
                for link in self.links:
                    for name in link.due(now):
                        fields = self.message(name, now)
                        if fields is not None:
                            link.send(name, fields, now)
                if now >= next_status:
                    next_status = now + status_period
                    # The API link's stream rates beside the vehicle's state: what a station asked for.
                    streams = {name: round(hz, 3) for name, hz in self.links[0].rates.items()}
                    sys.stdout.write(json.dumps({**self.status(now), "streams": streams}) + "\n")
                    sys.stdout.flush()
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay < -period:
                    next_tick = time.monotonic()
                    delay = 0.0
                # A plain sleep: waiting on the stop event with a timeout would make and cancel a
                # task every tick, several loop passes each; a stop waits at most one tick.
                await asyncio.sleep(max(0.0, delay))
            log.info("stopping")
            return 0
        finally:
            for link in self.links:
                link.close()
