"""Supervision of the rover's background tasks: each one restarted when it fails.

A task is meant to run until cancelled: if it raises (or returns) it is logged, counted in
``faults`` and started again after a backoff (0.5 s doubling to 10 s). A critical task (one
the rover cannot drive safely without) is in ``down`` while it is not running, which makes
the control loop hold.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from ..missionlog import MissionLog

logger = logging.getLogger("rover_agent.rover")

TaskFactory = Callable[[], Awaitable[None]]


@dataclass(frozen=True)
class TaskSpec:
    name: str
    factory: TaskFactory
    critical: bool = False


class Supervisor:
    """The rover's task list, its fault counters and the set of critical tasks that are down."""

    def __init__(self, log: MissionLog) -> None:
        self._log = log
        self.faults: Counter[str] = Counter()
        self.down: set[str] = set()
        self.tasks: list[TaskSpec] = []

    def add(self, name: str, factory: TaskFactory, *, critical: bool = False) -> None:
        """Run ``factory()`` in the rover's task group, supervised; call before the rover runs."""
        self.tasks.append(TaskSpec(name, factory, critical))

    async def supervise(self, spec: TaskSpec) -> None:
        backoff = 0.5
        while True:
            try:
                await spec.factory()
                logger.warning("task %s ended; restarting", spec.name)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # supervised: logged, counted, restarted
                self.faults[f"task:{spec.name}"] += 1
                if spec.critical:
                    self.down.add(spec.name)
                logger.error("task %s failed (%s: %s); restarting in %.1f s", spec.name, type(exc).__name__, exc,
                             backoff, exc_info=exc)
                with contextlib.suppress(RuntimeError):
                    self._log.record_event("error", f"task:{spec.name}", f"{type(exc).__name__}: {exc}")
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2.0, 10.0)
            self.down.discard(spec.name)
