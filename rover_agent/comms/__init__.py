"""Swarm communication: the authenticated wire format and the gossip transport.

``messages`` are what rovers tell each other; ``wire`` turns them into datagrams of at most
1,200 bytes and any bytes back into one message or one ``Rejected`` (``errors``), with the
``replay`` guard refusing any datagram seen before; ``gossip`` spreads them over UDP multicast
(or a unicast peer list, ``peers``) and talks to the rover only through the ``GossipHost``
protocol (``host``), so it owns no state. Its parts: ``settings``, ``stats``, ``sockets``,
``peer_table``, ``fanout`` (where a unicast heartbeat goes) and the ``receive`` pipeline.
"""

from ..vocabulary import next_version
from .gossip import (
    Gossip,
    GossipConfig,
    GossipHost,
    GossipStats,
    PeerInfo,
    PeerTable,
    command_newer,
)
from .wire import (
    MAX_DATAGRAM,
    PROTOCOL_VERSION,
    Codec,
    CommandAction,
    CommandMsg,
    DetectionMsg,
    MarkerAction,
    MarkerInfo,
    MarkerMsg,
    Reason,
    Rejected,
    ReplayGuard,
    StateMsg,
    TargetMsg,
    Version,
    WireError,
    decode,
    encode,
    new_boot_id,
    parse_key,
)

__all__ = [
    "MAX_DATAGRAM", "PROTOCOL_VERSION", "Codec", "CommandAction", "CommandMsg", "DetectionMsg", "Gossip",
    "GossipConfig", "GossipHost", "GossipStats", "MarkerAction", "MarkerInfo", "MarkerMsg", "PeerInfo", "PeerTable",
    "Reason", "Rejected", "ReplayGuard", "StateMsg", "TargetMsg", "Version", "WireError", "command_newer", "decode",
    "encode", "new_boot_id", "next_version", "parse_key",
]
