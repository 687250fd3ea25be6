"""The ``checkpoint`` task: this rover's coverage sums saved with its state, and restored.

The team's time average is the mean of every member's c_k; a rover that restarted with empty
statistics would pull it back towards where it stands. So the running sums (S_k, D) are
committed with the state every ``CHECKPOINT_S`` seconds and at shutdown, tagged with the
target they were gathered for, and taken back at start if that target is still in force.
At most ``CHECKPOINT_S`` of coverage is lost to a kill.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import replace

import numpy as np

from ..state import CoverageRecord, RoverState
from .control_loop import ControlLoop
from .ledger import Ledger

logger = logging.getLogger("rover_agent.rover")

CHECKPOINT_S = 10.0


class Checkpoint:
    def __init__(self, ledger: Ledger, control: ControlLoop, every_s: float = CHECKPOINT_S) -> None:
        self._ledger = ledger
        self._control = control
        self.every_s = every_s

    def restore(self) -> bool:
        """Put the saved sums back into the control loop if they belong to the target in force."""
        state = self._ledger.state
        rec = state.coverage
        if rec is None or rec.target_version != state.target_version or state.target is None:
            return False
        if rec.integral.shape != self._control.basis.shape:
            logger.warning("saved coverage has K = %d, this rover uses K = %d; starting afresh",
                           rec.integral.shape[0], self._control.basis.shape[0])
            return False
        self._control.resume_coverage(rec.integral, rec.duration)
        logger.info("coverage restored: %.0f s gathered for target %s", rec.duration, rec.target_version)
        return True

    def record(self) -> CoverageRecord | None:
        """The sums as they stand, for the target in force (None before the first tick)."""
        stats = self._control.stats
        if stats is None:
            return None
        return CoverageRecord(self._ledger.state.target_version, np.array(stats.integral[0]),
                              float(stats.duration[0]), time.time())

    def with_coverage(self, state: RoverState) -> RoverState:
        rec = self.record()
        return state if rec is None else replace(state, coverage=rec)

    async def save(self) -> None:
        async with self._ledger.lock:
            new = self.with_coverage(self._ledger.state)
            if new is not self._ledger.state:
                await self._ledger.commit(new)

    async def run(self) -> None:
        while True:
            await asyncio.sleep(self.every_s)
            await self.save()
