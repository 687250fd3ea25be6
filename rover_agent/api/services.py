"""What one app shares between requests: the rover view, the operations, the hub, the samplers.

``Services`` is built once per app (``create_app``) and reaches the routes through the
dependencies (``deps``). It also owns the shared ``GET /api/status`` body and the background
sampler that folds tick durations into the metrics and keeps the metric history.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections import deque
from typing import Any

from pydantic import ValidationError

from ..pulse import sleep_on_grid
from .adapter import RoverView
from .metrics import Metrics
from .models import StatusOut
from .ops import Operations
from .port import OperatedRover
from .settings import ApiSettings
from .ws import Hub

log = logging.getLogger("rover_agent.api")

STATUS_TTL_S = 0.1


class MetricHistory:
    """The normalized metric sampled since the last target change (the operator's trend)."""

    def __init__(self, view: RoverView, maxlen: int) -> None:
        self.view = view
        self.points: deque[tuple[float, float | None, float | None]] = deque(maxlen=maxlen)
        self.version: tuple[int, str | None] | None = None
        self.since: float | None = None
        self._t0 = time.monotonic()

    def sample(self) -> None:
        version = self.view.target_version()
        rec = self.view.target_record()
        if version != self.version:
            self.version = version
            self.points.clear()
            self._t0 = time.monotonic()
            self.since = rec.received_at if rec is not None else time.time()
        m = self.view.rover.metric()  # twice a second: not the whole status document
        if rec is None and m.get("value") is None:
            return
        self.points.append((time.monotonic() - self._t0, m.get("value"), m.get("normalized")))


class Services:
    """Everything one app shares between requests: the rover view and what hangs off it."""

    def __init__(self, rover: OperatedRover, settings: ApiSettings) -> None:
        self.settings = settings
        self.view = RoverView(rover, tls=settings.tls)
        self.ops = Operations(self.view, settings)
        self.hub = Hub(self.view, self.ops, settings)
        self.metrics = Metrics(self.view, lambda: len(self.hub.clients), lambda: self.hub.dropped)
        self.history = MetricHistory(self.view, settings.metric_history_len)
        self._status: tuple[float, Any, bytes] | None = None

    def status_json(self) -> bytes:
        """``GET /api/status`` encoded, shared by requests within ``STATUS_TTL_S`` of each other.

        Hundreds of polls a second (one touchscreen app per operator, dashboards) then cost
        the event loop -- which the control loop shares -- a few documents a second. Any
        change of the rover's saved state (a new ``RoverState`` object: target, command,
        markers) makes a fresh one at once, so a client always reads its own writes.
        """
        now = time.monotonic()
        state = self.view.rover.state
        cached = self._status
        if cached is None or cached[1] is not state or now - cached[0] > STATUS_TTL_S:
            raw = self.view.status()
            try:
                body = StatusOut.model_validate(raw).model_dump_json().encode()
            except ValidationError as exc:
                # The rover's document grew in a way the model does not know yet: answer it
                # as it is rather than fail the operator's most basic read.
                log.warning("status document does not match StatusOut (%s); served unvalidated", exc.error_count())
                body = json.dumps(raw, default=str).encode()
            cached = self._status = (now, state, body)
        return cached[2]

    async def sample_loop(self) -> None:
        """Fold tick durations into the histogram and sample the metric history."""
        while True:
            with contextlib.suppress(Exception):
                self.metrics.sample_ticks()
                self.view.loop_alive()
                self.history.sample()
            await sleep_on_grid(min(0.5, self.settings.metric_sample_s), self.view.rover.wake_phase)
