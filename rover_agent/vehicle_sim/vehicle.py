"""One simulated rover as a running process: its MAVLink links and the simulation loop.

``VehicleSim`` is the rover whole: the rules (``behaviour``), what it says (``telemetry``) and
what it hears (``commands``), each a layer of its own; ``run`` opens the links and wakes
when a stream, a status line or the failsafe is due: it brings the model up to date, sends
the telemetry that is due and prints the status lines.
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

IDLE_S = 0.2  # the longest sleep with nothing due (how long a stop can wait)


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
            status_period = 1.0 / self.status_hz if self.status_hz > 0 else math.inf
            next_status = time.monotonic() if self.status_hz > 0 else math.inf
            while not self._stop.is_set():
                now = time.monotonic()
                self.advance(now)
                for link in self.links:
                    for name in link.due(now):
                        fields = self.message(name, now)
                        if fields is not None:
                            link.send(name, fields, now)
                if now >= next_status:
                    next_status = max(next_status + status_period, now)
                    # The API link's stream rates beside the vehicle's state: what a station asked for.
                    streams = {name: round(hz, 3) for name, hz in self.links[0].rates.items()}
                    sys.stdout.write(json.dumps({**self.status(now), "streams": streams}) + "\n")
                    sys.stdout.flush()
                # Wake when something is due, not at the simulation rate: the model is brought up
                # to date at every wakeup and message (``advance``), so between events there is
                # nothing to do. A stop waits at most IDLE_S.
                wake = min([link.next_due() for link in self.links] + [next_status, self.next_event(), now + IDLE_S])
                # A plain sleep: waiting on the stop event with a timeout would make and cancel a
                # task every time, several loop passes each.
                await asyncio.sleep(max(0.0, wake - time.monotonic()))
            log.info("stopping")
            return 0
        finally:
            for link in self.links:
                link.close()
