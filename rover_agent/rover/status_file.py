"""The ``status`` task: ``STATE_DIR/status.json`` rewritten once a second.

The ``/api/status`` document on disk, as a debugging aid for people and tests that cannot
reach the API. Not durable (no fsync): it is a view, not state.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..state import atomic_write

STATUS_FILE = "status.json"


class StatusFile:
    def __init__(self, state_dir: Path, document: Callable[[], dict[str, Any]]) -> None:
        self.path = state_dir / STATUS_FILE
        self._document = document

    def write(self) -> None:
        atomic_write(self.path, json.dumps(self._document(), indent=1).encode(), durable=False)

    async def run(self) -> None:
        while True:
            doc = json.dumps(self._document(), indent=1).encode()
            await asyncio.to_thread(atomic_write, self.path, doc, durable=False)
            await asyncio.sleep(1.0)
