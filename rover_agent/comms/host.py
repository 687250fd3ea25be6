"""What gossip needs from the rover (``GossipHost``), and the one ordering rule both share.

Gossip owns no rover state: it asks the host for the local state and the versions in force,
and tells it what arrived; the host decides what to adopt.
"""

from __future__ import annotations

from collections.abc import Awaitable, Sequence
from typing import Protocol, runtime_checkable

from .messages import CommandMsg, DetectionMsg, MarkerMsg, StateMsg, TargetMsg


@runtime_checkable
class GossipHost(Protocol):
    """What gossip needs from the rover. The daemon implements it; tests use small fakes.

    ``on_*`` methods may return a bool or an awaitable of one (the daemon saves to disk
    before it adopts); True means "adopted", and only then does gossip re-broadcast. They
    are called only for messages of this rover's team that are newer than what the host
    reports in force, but the host must still check versions itself: two may be in flight.
    """

    def local_state(self) -> StateMsg:
        """This rover's STATE; gossip fills sender, team, boot id and sequence."""
        ...

    def current_target(self) -> TargetMsg | None:
        """The target in force (a cleared one included), to re-send to lagging peers."""
        ...

    def current_command(self) -> CommandMsg | None: ...

    def current_markers(self) -> Sequence[MarkerMsg]:
        """Every marker known, removals (tombstones) included, each with its version."""
        ...

    def current_detections(self) -> Sequence[DetectionMsg]:
        """Every detection known, the latest version per (detector, tag id)."""
        ...

    def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
        """A STATE from any rover, other teams included (list them; fuse only your team's)."""
        ...

    def on_peer_lost(self, peer_id: str) -> None: ...

    def on_target(self, msg: TargetMsg) -> bool | Awaitable[bool]: ...

    def on_command(self, msg: CommandMsg) -> bool | Awaitable[bool]: ...

    def on_marker(self, msg: MarkerMsg) -> bool | Awaitable[bool]: ...

    def on_detection(self, msg: DetectionMsg) -> bool | Awaitable[bool]: ...

    # Optional (a host without them neither sends nor adopts obstacle sets):
    #   current_obstacles() -> ObstaclesMsg | None   the set in force, once an operator edited it
    #   on_obstacles(msg) -> bool | Awaitable[bool]  adopt a newer set


def command_newer(msg: CommandMsg, current: CommandMsg | None) -> bool:
    """Whether ``msg`` supersedes ``current``: see ``CommandMsg.order`` for why STOP wins ties."""
    return current is None or msg.order > current.order
