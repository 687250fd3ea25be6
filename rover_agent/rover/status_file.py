"""The ``status`` task: ``STATE_DIR/status.json`` rewritten once a second.

The ``/api/status`` document on disk, as a debugging aid for people and tests that cannot
reach the API. Not durable (no fsync): it is a view, not state.

One line of JSON (``python -m json.tool status.json`` to read it): an indented document goes
through json's pure-Python encoder, three to four times the cost of the C one (measured with
30 peers listed), and encoding it was 2 % of a daemon's CPU time among 20 rovers.

The document is made in the event loop and written by a thread of its own (``handoff``: not
waited for, one write at a time).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ..handoff import Handoff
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
        handoff = Handoff()
        try:
            while True:
                if handoff.ready():
                    doc = json.dumps(self._document()).encode()
                    handoff.hand(writer.submit(atomic_write, self.path, doc, durable=False))
                await sleep_on_grid(1.0, self.phase)
        finally:
            writer.shutdown(wait=False, cancel_futures=True)
