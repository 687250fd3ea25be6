"""The rover's side of the gossip: what it tells the swarm and what it takes from it.

``comms.Gossip`` owns the socket and asks this object (its ``GossipHost``) what to send and
whether to adopt what arrived. Messages of other teams reach only ``on_peer_state`` (they are
listed, never fused); the ``on_*`` adopters hand each change to its book, which re-checks
the version under the ledger's lock, since two offers may be in flight at once.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

from ..comms import Gossip, GossipConfig
from ..comms.coefficients import Coefficients, coefficient_array
from ..comms.peers import is_ipv4
from ..comms.wire import CommandMsg, DetectionMsg, MarkerMsg, ObstaclesMsg, StateMsg, TargetMsg
from ..config import RoverConfig
from ..vocabulary import NO_FIX
from .commands import CommandBook, lamport
from .control_loop import ControlLoop
from .detections import DetectionBook
from .ledger import Ledger
from .obstacles import ObstacleBook
from .peers import Peers
from .targets import TargetBook

logger = logging.getLogger("rover_agent.rover")




class SwarmLink:
    """The ``GossipHost`` of one rover, and the ``gossip`` task that runs the endpoint."""

    def __init__(self, config: RoverConfig, ledger: Ledger, peers: Peers, control: ControlLoop,
                 targets: TargetBook, commands: CommandBook, detections: DetectionBook,
                 obstacles: ObstacleBook) -> None:
        self.config = config
        self._ledger = ledger
        self._peers = peers
        self._control = control
        self._targets = targets
        self._commands = commands
        self._detections = detections
        self._obstacles = obstacles
        self.refused: Counter[str] = Counter()  # swarm messages refused by this rover (not by gossip)
        self.gossip: Gossip | None = None
        self._closed_stats: dict[str, Any] | None = None  # the last endpoint's counters, once closed

    def gossip_config(self) -> GossipConfig:
        c = self.config
        peers = c.gossip_peer_addresses
        return GossipConfig(
            id=c.id, team=c.team, key=c.swarm_key_bytes, group=c.gossip_group, port=c.gossip_port,
            interface=c.gossip_interface, ttl=c.gossip_ttl, peers=peers,
            bind_host=c.gossip_interface if peers and is_ipv4(c.gossip_interface) else "0.0.0.0",
            insecure=c.insecure, state_rate_hz=c.gossip_rate_hz, dropout_s=c.dropout_s,
            receive_interval_s=c.gossip_receive_interval_s, wake_phase_s=self._control.phase,
            wake_interval_s=self._control.period,
            fanout=c.gossip_fanout, fanout_near_m=c.fanout_near_m, fanout_speed_mps=c.wall_speed_mps,
        )

    async def run(self) -> None:
        """Join the swarm for as long as the rover runs; a failure (no network yet) retries."""
        gossip = Gossip(self.gossip_config(), self)
        await gossip.start()
        self.gossip = gossip
        self._ledger.announcer = gossip
        c = self.config
        where = (f"unicast to {c.gossip_peers}" if c.gossip_peers
                 else f"{c.gossip_group}:{c.gossip_port} on {c.gossip_interface}")
        logger.info("gossip %s (%s)", where, "sealed" if gossip.codec.sealed else "UNAUTHENTICATED")
        try:
            await asyncio.Event().wait()
        finally:
            self._ledger.announcer = None
            self.gossip = None
            self._closed_stats = gossip.stats.snapshot()
            await gossip.close()

    # ------------------------------------------------------------------ what this rover sends

    def local_state(self) -> StateMsg:
        """This rover's heartbeat: position, velocity, health, versions in force, own c_k."""
        control, state = self._control, self._ledger.state
        tel, pos = control.telemetry, control.position
        own = control.own_ck()
        ck: tuple[float, ...] | Coefficients = () if own is None else Coefficients.of(own)  # the array, as the wire takes it
        located = tel is not None and pos is not None and all(map(math.isfinite, pos))
        cmd = state.command
        mode = cmd.kind if cmd.kind != "run" else control.decision.action
        return StateMsg(
            sender=self.config.id, team=self.config.team, role=self.config.role, send_time=time.monotonic(),
            x=pos[0] if located else 0.0, y=pos[1] if located else 0.0,  # type: ignore[index]
            lat=tel.lat if located else 0.0, lon=tel.lon if located else 0.0,  # type: ignore[union-attr]
            vx=tel.v_east if tel else 0.0, vy=tel.v_north if tel else 0.0,
            battery=min(max(tel.battery, 0.0), 1.0) if tel and math.isfinite(tel.battery) else -1.0,
            mode=mode if located else NO_FIX,
            target_version=self._targets.version_in_force, command_version=lamport(cmd),
            coverage_s=control.coverage_duration, K=self.config.K if ck else 0, ck=ck,
            obstacles_version=state.obstacles_version,
        )

    def current_target(self) -> TargetMsg | None:
        return self._targets.current_msg()

    def current_command(self) -> CommandMsg | None:
        return self._commands.current_msg()

    def current_markers(self) -> Sequence[MarkerMsg]:
        return self._targets.marker_msgs()

    def current_detections(self) -> Sequence[DetectionMsg]:
        return self._detections.msgs()

    def current_obstacles(self) -> ObstaclesMsg | None:
        return self._obstacles.current_msg()

    # ------------------------------------------------------------------ what arrives

    def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
        """List every rover heard; keep what team fusion and the teammate forecast need."""
        ck = None
        if msg.K == self.config.K and len(msg.ck) == self.config.K ** 2:
            ck = coefficient_array(msg.ck).reshape(self.config.K, self.config.K)  # as read, not rebuilt
        elif msg.K and msg.team == self.config.team:
            self.refused["peer_k_mismatch"] += 1  # listed, never fused: another basis
        located = msg.mode != NO_FIX
        was = self._peers.update(
            msg.sender, team=msg.team, ck=ck, target_version=msg.target_version,
            position=(msg.x, msg.y) if located else None, velocity=(msg.vx, msg.vy), duration_s=msg.coverage_s,
            stamp=arrived, role=msg.role, battery=None if msg.battery < 0 else msg.battery, mode=msg.mode,
            geo=(msg.lat, msg.lon) if located else None, command_version=msg.command_version,
            obstacles_version=msg.obstacles_version,
        )
        if was is None or was.lost:
            logger.info("peer %s (team %s) %s", msg.sender, msg.team, "back" if was is not None else "heard")

    def on_peer_lost(self, peer_id: str) -> None:
        if self._peers.mark_lost(peer_id):
            logger.warning("peer %s lost (silent > %g s); it leaves team fusion", peer_id, self.config.dropout_s)
            self._ledger.log.record_event("warning", "peer", f"peer {peer_id} lost")

    async def on_target(self, msg: TargetMsg) -> bool:
        return await self._targets.adopt(msg, self.refused)

    async def on_command(self, msg: CommandMsg) -> bool:
        return await self._commands.adopt(msg)

    async def on_marker(self, msg: MarkerMsg) -> bool:
        return await self._targets.adopt_marker(msg, self.refused)

    async def on_detection(self, msg: DetectionMsg) -> bool:
        return await self._detections.adopt(msg)

    async def on_obstacles(self, msg: ObstaclesMsg) -> bool:
        return await self._obstacles.adopt(msg, self.refused)

    # ------------------------------------------------------------------ status

    def stats(self) -> dict[str, Any] | None:
        """The endpoint's counters (the last ones once it closed); None before it started."""
        return self.gossip.stats.snapshot() if self.gossip is not None else self._closed_stats

    def status(self) -> dict[str, Any]:
        """The swarm endpoint's counters: packets, bytes, and rejections by reason (a wrong
        key shows as ``auth_failed``, a replayed packet as ``replay``)."""
        c = self.config
        doc: dict[str, Any] = {"enabled": c.gossip_enabled}
        if not c.gossip_enabled:
            return doc
        doc.update({
            "running": self.gossip is not None,
            "group": None if c.gossip_peers else f"{c.gossip_group}:{c.gossip_port}",
            "peers": c.gossip_peers or None,
            "interface": c.gossip_interface,
            "sealed": c.swarm_key is not None,
            "refused": dict(self.refused),
        })
        stats = self.stats()
        if stats is not None:
            doc.update(stats)
        return doc
