"""The ``missionlog`` task: the trajectory and metric rows, committed once a second."""

from __future__ import annotations

import math
import time

from ..handoff import Handoff
from ..missionlog import MissionLog
from ..pulse import reached, sleep_on_grid
from .control_loop import ControlLoop
from .ledger import Ledger


class Recorder:
    """Samples the control loop into the mission log at ``trajectory_hz`` (and 1 Hz metric)."""

    def __init__(self, log: MissionLog, control: ControlLoop, ledger: Ledger, trajectory_hz: float) -> None:
        self._log = log
        self._control = control
        self._ledger = ledger
        self.trajectory_hz = trajectory_hz

    async def run(self) -> None:
        next_traj = 0.0
        next_metric = 0.0
        control = self._control
        # Each commit is handed to the log's writer thread and not waited for (``handoff``);
        # while one is still in flight, its rows and the new ones wait for the next.
        committing = Handoff()
        while True:
            # Until the first trajectory row, look every control period: a restarted rover
            # drives from its first tick, and its log must not start a second later.
            look = min(1.0, 1.0 / self.trajectory_hz) if next_traj else control.period
            await sleep_on_grid(look, control.phase)
            now = time.monotonic()
            wall = time.time()
            tel, pos = control.telemetry, control.position
            if reached(now, next_traj, look) and tel is not None and pos is not None:
                self._log.add_trajectory((
                    wall, pos[0], pos[1], tel.lat, tel.lon, tel.heading_deg, math.hypot(tel.v_east, tel.v_north),
                    tel.battery, tel.mode, tel.link, control.decision.action,
                ))
                next_traj = now + 1.0 / self.trajectory_hz
            if reached(now, next_metric, look):
                loop = control.loop_stats.summary()
                self._log.add_metric((
                    wall, self._ledger.state.target_version.counter, control.metric_value, control.metric_norm,
                    control.team_size, loop["duration_ms"]["p99"], loop["jitter_ms"]["p99"],
                ))
                next_metric = now + 1.0
                if committing.ready():
                    committing.hand(self._log.flush())
