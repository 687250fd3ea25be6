"""The ``status`` task: ``STATE_DIR/status.json`` rewritten once a second.

The ``/api/status`` document on disk, as a debugging aid for people and tests that cannot
reach the API. Not durable (no fsync): it is a view, not state.

One line of JSON (``python -m json.tool status.json`` to read it): an indented document goes
through json's pure-Python encoder, three to four times the cost of the C one (measured with
30 peers listed), and encoding it was 2 % of a daemon's CPU time among 20 rovers.

The document is made in the event loop and written by a thread of its own, so a stalled disk
cannot stall the control loop. The loop hands the write over and does not wait for it: waiting
(``asyncio.to_thread``) woke the loop once more a second to hear that it was done. A write not
done a second later (a slow disk) is not joined by another; its error, if it failed, ends the
task at the next turn, as an awaited one did at once.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ..pulse import sleep_on_grid
from ..state import atomic_write

STATUS_FILE = "status.json"


class StatusFile:
    def __init__(self, state_dir: Path, document: Callable[[], dict[str, Any]], *, phase: float = 0.0) -> None:
        self.path = state_dir / STATUS_FILE
        self._document = document
        self.phase = phase  # of the rover's wakeup grid (``pulse``): rewritten in a tick's wakeup

    def write(self) -> None:
        atomic_write(self.path, json.dumps(self._document()).encode(), durable=False)

    async def run(self) -> None:
        writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="status-file")
        pending: Future[None] | None = None
        try:
            while True:
                if pending is None or pending.done():
                    if pending is not None:
                        pending.result()  # a failed write ends the task here
                    doc = json.dumps(self._document()).encode()
                    pending = writer.submit(atomic_write, self.path, doc, durable=False)
                await sleep_on_grid(1.0, self.phase)
        finally:
            writer.shutdown(wait=False, cancel_futures=True)
