"""The one owner of the rover's durable state: commit, save, log, announce.

Every change to what must survive a restart (target, markers, command, detections,
obstacles, the last inbox file applied) goes through ``Ledger.commit``: the new
``RoverState`` is written atomically to ``STATE_DIR/state.json`` and only then becomes the
state in force. The mission-log row follows (``record``: a log failure is counted and
reported, never undoes a change), and the change is announced to the swarm last, so a
rover never tells its team about a change it could lose in a crash.

Changes are serialised by ``lock``: a book takes it, checks the version against the state
in force, commits, and releases it. The inbox file being applied rides along in a context
variable (``applying_inbox``), so its stamp lands in the same atomic write as its change and
a change from another task saved meanwhile (a gossip adoption) does not carry it.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import logging
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Any, Protocol

from ..comms.wire import DetectionMsg, MarkerMsg
from ..missionlog import MissionLog
from ..state import InboxStamp, RoverState, StateStore
from ..vocabulary import Version

logger = logging.getLogger("rover_agent.rover")

_INBOX_FILE: contextvars.ContextVar[InboxStamp | None] = contextvars.ContextVar("inbox_file", default=None)


@dataclass(frozen=True)
class ChangeResult:
    """The answer to a change: applied or not, why, and the version now in force
    (``version`` the Lamport counter, ``origin`` the rover that issued it)."""

    applied: bool
    version: int
    origin: str = ""
    reason: str = ""

    @classmethod
    def of(cls, applied: bool, v: Version, reason: str = "") -> ChangeResult:
        return cls(applied, v.counter, v.origin, reason)


class Announcer(Protocol):
    """What the ledger tells the swarm after a commit (``comms.Gossip`` is the real one)."""

    def announce_target(self) -> None: ...
    def announce_command(self) -> None: ...
    def announce_marker(self, msg: MarkerMsg) -> None: ...
    def announce_detection(self, msg: DetectionMsg) -> None: ...
    def announce_obstacles(self) -> None: ...


@contextlib.contextmanager
def applying_inbox(stamp: InboxStamp) -> Iterator[None]:
    """Within this block, commits made by this task carry the inbox file's stamp."""
    token = _INBOX_FILE.set(stamp)
    try:
        yield
    finally:
        _INBOX_FILE.reset(token)


class Ledger:
    """The rover's ``RoverState``: read it anywhere, write it only through ``commit``."""

    def __init__(self, store: StateStore, log: MissionLog, faults: Counter[str]) -> None:
        self.store = store
        self.log = log
        self._faults = faults
        self.state: RoverState = store.load()
        self.lock = asyncio.Lock()
        self.announcer: Announcer | None = None  # set while the rover is in a swarm

    async def commit(self, new_state: RoverState) -> None:
        """Save ``new_state`` atomically (off the event loop), then make it the state in force.

        Call with ``lock`` held. An OSError leaves the state in force as it was.
        """
        stamp = _INBOX_FILE.get()
        if stamp is not None:
            new_state = replace(new_state, inbox=stamp)
        await asyncio.to_thread(self.store.save, new_state)
        self.state = new_state

    def replace_unsaved(self, new_state: RoverState) -> None:
        """Start from a corrected state without a write: only for what was loaded at start
        and found unusable (the saved file is rewritten by the next commit)."""
        self.state = new_state

    async def record(self, fut: Future[Any]) -> None:
        """Wait for a mission-log row; a log failure is reported but never undoes a change."""
        try:
            await asyncio.wrap_future(fut)
        except Exception as exc:  # noqa: BLE001 - the log is secondary to the state file
            self._faults["missionlog"] += 1
            logger.error("mission log write failed: %s", exc)

    async def record_all(self, futs: Sequence[Future[Any]]) -> None:
        for fut in futs:
            await self.record(fut)

    def announce(self, what: Callable[[Announcer], None]) -> None:
        """Tell the swarm, when the rover is in one (after the commit, never before)."""
        if self.announcer is not None:
            what(self.announcer)

    def save_now(self) -> None:
        """The final write at shutdown (synchronous: the loop is ending)."""
        try:
            self.store.save(self.state)
        except OSError as exc:
            logger.error("could not save state on exit: %s", exc)
