"""The ``inbox`` task: JSON files dropped into ``STATE_DIR/inbox/`` become changes.

A JSON file holds a ``PUT /api/target`` body, ``{"command": "stop" | "recall" | "resume"}``,
``{"clear_target": true}`` (uniform exploration, as ``DELETE /api/target``),
``{"marker": {"kind", "x", "y", ["id", "weight"]}}`` or ``{"remove_marker": ID}``; a ``.csv``,
``.txt``, ``.npy`` or ``.png`` file is a density grid (``rover_agent.gridfile``, the reader the
API and the command line use), the paper tablet's whitespace-separated grids included. Each
file is applied exactly once, even across a kill: its change is saved with the file's stamp
(``state.InboxStamp``) in one atomic write and the file deleted afterwards; a file that
still matches the saved stamp is the leftover of a kill between the two and is deleted
without being applied again. A file that makes no valid change is renamed ``*.rejected``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from pathlib import Path

from ..gridfile import target_of_bytes
from ..pulse import sleep_on_grid
from ..state import InboxStamp
from ..vocabulary import Version
from .commands import CommandBook
from .ledger import ChangeResult, Ledger, applying_inbox
from .targets import TargetBook

logger = logging.getLogger("rover_agent.rover")

INBOX_DIR = "inbox"
INBOX_SUFFIXES = (".json", ".csv", ".txt", ".npy", ".png")


class Inbox:
    def __init__(self, state_dir: Path, ledger: Ledger, targets: TargetBook, commands: CommandBook, *,
                 phase: float = 0.0) -> None:
        self.path = state_dir / INBOX_DIR
        self.phase = phase  # of the rover's wakeup grid (``pulse``): the inbox is looked at in a tick's wakeup
        self._ledger = ledger
        self._targets = targets
        self._commands = commands

    async def run(self) -> None:
        self.path.mkdir(exist_ok=True)
        while True:
            for path in sorted(p for p in self.path.iterdir() if p.suffix.lower() in INBOX_SUFFIXES):
                await self.apply_file(path)
            await sleep_on_grid(0.2, self.phase)

    async def _apply(self, body: object) -> ChangeResult:
        if isinstance(body, dict) and "command" in body:
            version = None
            if body.get("version") is not None:
                version = Version(int(body["version"]), str(body.get("origin") or ""))
            return await self._commands.command(str(body["command"]), version=version)
        if isinstance(body, dict) and body.get("clear_target") is True:
            return await self._targets.clear(source="inbox")
        if isinstance(body, dict) and isinstance(body.get("marker"), dict):
            m = body["marker"]
            return await self._targets.add_marker(str(m.get("kind")), float(m["x"]), float(m["y"]),
                                                  weight=float(m.get("weight", 1.0)), marker_id=m.get("id"),
                                                  source="inbox")
        if isinstance(body, dict) and "remove_marker" in body:
            return await self._targets.remove_marker(str(body["remove_marker"]), source="inbox")
        if not isinstance(body, dict):
            raise ValueError("an inbox file holds one JSON object")
        return await self._targets.apply(body, source="inbox")

    async def apply_file(self, path: Path) -> None:
        """Apply one inbox file exactly once (see the module docstring)."""
        try:
            mtime_ns = path.stat().st_mtime_ns
            raw = path.read_bytes()
            stamp = InboxStamp.of(path.name, raw, mtime_ns)
            if stamp == self._ledger.state.inbox:
                logger.info("inbox %s: applied before the restart; deleting it", path.name)
                path.unlink()
                return
            body = json.loads(raw) if path.suffix.lower() == ".json" else target_of_bytes(raw, path.name)
            with applying_inbox(stamp):
                result = await self._apply(body)
            logger.info("inbox %s: %s", path.name, "applied" if result.applied else f"ignored ({result.reason})")
            path.unlink()
        except (ValueError, TypeError, KeyError, OSError) as exc:
            logger.error("inbox %s rejected: %s", path.name, exc)
            with contextlib.suppress(OSError):
                os.replace(path, path.with_suffix(".rejected"))
