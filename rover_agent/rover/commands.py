"""The command book: STOP, RECALL and RESUME, from an operator or a teammate.

A command is versioned like a target, and ``safety.CommandState.order`` decides between
concurrent ones: a STOP beats a RESUME of the same counter. The command in force is part of
the saved state, so a rover restarted after STOP stays stopped.
"""

from __future__ import annotations

import logging
from dataclasses import replace

from ..comms.wire import CommandMsg, command_action, command_word
from ..safety import CommandState, apply_command
from ..vocabulary import Version, next_version, word_for
from .ledger import ChangeResult, Ledger
from .peers import Peers

logger = logging.getLogger("rover_agent.rover")


def lamport(cmd: CommandState) -> Version:
    return Version(cmd.version, cmd.origin)


class CommandBook:
    """The operator command in force on this rover."""

    def __init__(self, own_id: str, team: str, ledger: Ledger, peers: Peers) -> None:
        self.own_id = own_id
        self.team = team
        self._ledger = ledger
        self._peers = peers
        # The message for the command in force, built once per command: gossip asks for it
        # on every teammate STATE it hears (to see who lags).
        self._msg: tuple[CommandState, CommandMsg] | None = None

    async def command(self, kind: str, *, version: Version | None = None) -> ChangeResult:
        """STOP, RECALL or RESUME; one that does not order after the command in force is
        ignored (ValueError for an unknown word)."""
        if version is None:
            newest = lamport(self._ledger.state.command)
            heard = self._peers.newest("command")
            version = next_version(heard if heard is not None and heard > newest else newest, self.own_id)
        new, current = await self._set(kind, version)
        if new is None:
            logger.info("command %s %s ignored (in force: %s %s)", kind, version, current.kind, lamport(current))
            return ChangeResult(False, current.version, current.origin, "not newer")
        self._ledger.announce(lambda a: a.announce_command())
        return ChangeResult.of(True, version)

    async def _set(self, kind: str, v: Version) -> tuple[CommandState | None, CommandState]:
        ledger = self._ledger
        async with ledger.lock:
            current = ledger.state.command
            new = apply_command(current, kind, v.counter, v.origin)
            if new is not None:
                await ledger.commit(replace(ledger.state, command=new))
        await ledger.record(ledger.log.record_command(kind=kind, version=v.counter, origin=v.origin,
                                                      applied=new is not None))
        if new is not None:
            logger.info("command %s (%s): now %s", kind, v, new.kind)
        return new, current

    async def adopt(self, msg: CommandMsg) -> bool:
        """Adopt a teammate's command if it orders after the one in force."""
        if msg.team != self.team:
            return False
        new, _ = await self._set(command_word(msg.action), msg.version)
        return new is not None

    def current_msg(self) -> CommandMsg | None:
        cmd = self._ledger.state.command
        if cmd.version == 0:
            return None
        if self._msg is None or self._msg[0] is not cmd:
            self._msg = (cmd, CommandMsg(sender=self.own_id, team=self.team, version=lamport(cmd),
                                         action=command_action(word_for(cmd.kind))))
        return self._msg[1]
