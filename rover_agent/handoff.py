"""A write handed to a thread and not waited for, one at a time.

The rover's once-a-second writers (``status_file``, ``recorder``) keep their disk writes off the
event loop, so a stalled disk cannot stall the control loop, and do not await them: awaiting a
thread's result wakes the loop once more to hear that it is done, which among dozens of daemons
a core costs more than the little the wakeup does. A write not done when the next is due (a slow
disk) is not joined by another; one that failed raises at the next turn, as an awaited one
raised at once. The MAVLink driver hands its setpoints to its sender thread the same way (a
slow link: a setpoint due while the last is still going out is dropped, and the next turn
sends the velocity current then).
"""

from __future__ import annotations

from concurrent.futures import Future
from typing import Any


class Handoff:
    """The one write in flight, if any."""

    def __init__(self) -> None:
        self._pending: Future[Any] | None = None

    def ready(self) -> bool:
        """Whether the next write may go (none in flight); the last one's error raises here."""
        pending = self._pending
        if pending is None:
            return True
        if not pending.done():
            return False
        self._pending = None
        pending.result()
        return True

    def hand(self, write: Future[Any]) -> None:
        """The write just handed to a thread."""
        self._pending = write
