"""The target and markers book: what happens when a target or a marker arrives.

A target reaches a rover from an operator (API, websocket, inbox, ``--target-file``) or from a
teammate (gossip). Either way it is validated first (a rejected one changes nothing), its
phi_k computed off the event loop, and it is taken only if its Lamport version orders after
the one in force; then it is committed through the ledger, the control loop's steering is
swapped and its coverage restarted, the mission log records it, and the swarm is told.

Markers (easter eggs ``ee`` attract, disabling devices ``dd`` repel) are versioned one by one
and removed as tombstones, so an older add cannot bring a removed marker back. They change
the composed phi_k the rover steers by, not the drawing, and do not restart coverage.

"Clear" means uniform exploration: a new, flat target (versioned, saved, spread like any
other). Holding the swarm is the STOP command's job.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Mapping
from concurrent.futures import Future
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..comms.wire import Codec, MarkerAction, MarkerInfo, MarkerMsg, TargetMsg, WireError
from ..config import RoverConfig
from ..control import Basis, Marker, compose, drawing_density, grid_coefficients
from ..control.field import Field
from ..safety import is_outside
from ..state import MarkerRecord, TargetRecord, parse_target
from ..vocabulary import MARKER_ID, MAX_MARKER_ID, Version, next_version
from .control_loop import ControlLoop
from .ledger import ChangeResult, Ledger
from .peers import Peers

logger = logging.getLogger("rover_agent.rover")
FloatArray = NDArray[np.float64]

# One cell of constant density: the uniform target over the whole field.
UNIFORM_TARGET: dict[str, Any] = {"grid": {"width": 1, "height": 1, "data": [1.0]}}
# Encodes (sealed, the larger form) to check a message fits one datagram; never sends.
SIZE_PROBE = Codec(bytes(32))


def same_lengths(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Field sizes agree to float32 precision and a centimetre: coefficients are per field."""
    return all(abs(float(x) - float(y)) <= 1e-4 * max(abs(float(y)), 1.0) + 0.01 for x, y in zip(a, b))


class TargetBook:
    """The target and markers in force on this rover, and phi_k composed from them."""

    def __init__(self, config: RoverConfig, field: Field, basis: Basis, ledger: Ledger, peers: Peers,
                 control: ControlLoop) -> None:
        self.config = config
        self.field = field
        self.basis = basis
        self._ledger = ledger
        self._peers = peers
        self._marker_msgs: tuple[tuple[MarkerRecord, ...], tuple[MarkerMsg, ...]] = ((), ())
        self._control = control
        self._target_phik: FloatArray | None = None  # the drawing's (or grid's) own phi_k
        self._msg: TargetMsg | None = None
        # The saved target could not be used here (a teammate's coefficients for another K, say,
        # after the swarm's K was changed): the rover holds its version, for the Lamport order,
        # but runs nothing, so it says so to the team and takes that same version again.
        self._lacking = False

    # ------------------------------------------------------------------ start

    def restore(self) -> None:
        """Take the saved target back at start; one this field cannot use is dropped."""
        state = self._ledger.state
        if state.target is not None:
            try:
                self._target_phik = self.coefficients(state.target)
            except ValueError as exc:
                logger.error("restored target %s unusable (%s); holding without a target until a teammate "
                             "sends it again", state.target.lamport, exc)
                self._ledger.replace_unsaved(replace(state, target=None))
                self._lacking = True
        self._recompose()
        rec = self._ledger.state.target
        if rec is not None:
            logger.info("restored target %s (%s, %s); command %s", rec.lamport, rec.source, rec.digest,
                        self._ledger.state.command.kind)
            # A kill between saving a change and logging it leaves the mission log without a
            # target the rover runs: record it now, once.
            if not self._ledger.log.has_target(rec.version, rec.origin):
                self._log_target(rec, applied=True)

    # ------------------------------------------------------------------ phi_k

    @property
    def phik(self) -> FloatArray | None:
        """The composed phi_k the rover steers by (None: no target and no marker)."""
        return self._control.steering.phik

    def coefficients(self, rec: TargetRecord) -> FloatArray:
        """phi_k of a target; ValueError when it makes no usable target for this field."""
        if rec.kind == "coefficients":
            assert rec.phik is not None and rec.lengths is not None
            if rec.phik.shape != self.basis.shape:
                raise ValueError(f"coefficients have shape {rec.phik.shape}, this rover uses K = {self.config.K}")
            if not same_lengths(rec.lengths, self.field.lengths):
                raise ValueError(f"coefficients are for a {rec.lengths[0]:.1f} x {rec.lengths[1]:.1f} m field")
            if not np.all(np.isfinite(rec.phik)):
                raise ValueError("coefficients are not finite")
            return np.array(rec.phik, dtype=np.float64)
        if rec.kind == "grid":
            assert rec.data is not None
            grid = rec.data
        else:
            grid = drawing_density(rec.attract, rec.repel)
        return grid_coefficients(grid, self.basis)

    def _recompose(self) -> None:
        """The phi_k this rover steers by: the drawing's, with the live markers, for its role."""
        state = self._ledger.state
        markers = [Marker(m.kind, m.x, m.y, m.weight) for m in state.live_markers]
        if self._target_phik is None and not markers:
            phik = None
        else:
            phik = compose(self.basis, self._target_phik, markers, role=self.config.role)
        self._control.steer_by(phik)
        self._msg = self._make_msg()

    # ------------------------------------------------------------------ targets

    def _version(self, given: Version | None, current: Version, heard: str | None) -> Version:
        """The version of a change made here: the next after the newest known, unless given.

        "Known" includes what teammates' heartbeats say they hold: an operator acting here
        while a newer change is still on its way must not be overruled by it.
        """
        if given is not None:
            return given
        newest = current
        seen = self._peers.newest(heard) if heard is not None else None
        if seen is not None and seen > newest:
            newest = seen
        return next_version(newest, self.config.id)

    async def apply(self, spec: Mapping[str, Any], *, version: Version | None = None,
                    source: str = "api") -> ChangeResult:
        """Make a ``PUT /api/target`` body the active target; ValueError for a malformed one.

        The version is the next one after the newest known (a given ``version`` must be newer,
        else the body is ignored). The change is on disk before this returns, then announced.
        """
        ledger = self._ledger
        async with ledger.lock:
            current = ledger.state.target_version
            v = self._version(version, current, "target")
            rec = parse_target(spec, version=v.counter, origin=v.origin, source=source)
            reason = ""
            if v <= current:
                reason = f"version {v} is not newer than {current}"
            elif rec.team is not None and rec.team != self.config.team:
                reason = f"target is for team {rec.team!r}, this rover is in {self.config.team!r}"
            if reason:
                await ledger.record(self._log_target(rec, applied=False))
                logger.info("target %s from %s ignored: %s", v, source, reason)
                return ChangeResult.of(False, current, reason)
            target_phik = await asyncio.to_thread(self.coefficients, rec)
            await self._install(rec, target_phik, v)
        await ledger.record(self._log_target(rec, applied=True))
        logger.info("target %s from %s active (%s %dx%d, %s)", v, source, rec.kind, rec.width, rec.height, rec.digest)
        ledger.announce(lambda a: a.announce_target())
        return ChangeResult.of(True, v)

    async def clear(self, *, version: Version | None = None, source: str = "api") -> ChangeResult:
        """Back to uniform exploration: a new, flat target, versioned like any other."""
        return await self.apply(UNIFORM_TARGET, version=version, source=source)

    async def _install(self, rec: TargetRecord | None, target_phik: FloatArray | None, version: Version) -> None:
        """Commit and switch to a new target (None: a teammate's "no target"); coverage restarts."""
        # The saved coverage sums were gathered for the old target: they go with it.
        await self._ledger.commit(replace(self._ledger.state, target=rec, target_version=version, coverage=None))
        self._target_phik = target_phik
        self._lacking = False
        self._recompose()
        self._control.restart_coverage()

    async def adopt(self, msg: TargetMsg, swarm_counts: Any) -> bool:
        """Adopt a teammate's target (or its "no target") if it is for this team, this basis
        and newer. Only phi_k is taken: the message's marker list has no per-marker versions,
        so markers are adopted from MARKER messages alone (tombstones included)."""
        if msg.team != self.config.team:
            return False
        if msg.K != self.config.K or not same_lengths(msg.lengths, self.field.lengths):
            swarm_counts["target_mismatch"] += 1
            logger.warning("target %s from %s refused: K = %d on %.1f x %.1f m, this rover: K = %d on %.1f x %.1f m",
                           msg.version, msg.sender, msg.K, *msg.lengths, self.config.K, *self.field.lengths)
            return False
        rec: TargetRecord | None = None
        phik: FloatArray | None = None
        if not msg.cleared:
            arr = np.asarray(msg.phik, dtype=np.float64).reshape(self.basis.shape)
            rec = TargetRecord(msg.version.counter, msg.version.origin, "coefficients", phik=arr,
                               lengths=(float(msg.lengths[0]), float(msg.lengths[1])), team=self.config.team,
                               received_at=time.time(), source=f"gossip:{msg.sender}")
            phik = self.coefficients(rec)
        async with self._ledger.lock:
            current = self._ledger.state.target_version
            again = self._lacking and msg.version == current and not msg.cleared
            if msg.version <= current and not again:
                return False
            await self._install(rec, phik, msg.version)
        if rec is not None:
            await self._ledger.record(self._log_target(rec, applied=True))
        logger.info("target %s from %s (via %s) %s", msg.version, msg.version.origin, msg.sender,
                    "cleared" if msg.cleared else "active")
        return True

    def _log_target(self, rec: TargetRecord, *, applied: bool) -> Future[Any]:
        return self._ledger.log.record_target(
            version=rec.version, origin=rec.origin, team=rec.team, kind=rec.kind, width=rec.width,
            height=rec.height, digest=rec.digest, applied=applied, body=rec.to_json(),
        )

    # ------------------------------------------------------------------ markers

    async def add_marker(
        self, kind: str, x: float, y: float, *, weight: float = 1.0, marker_id: str | None = None,
        version: Version | None = None, source: str = "api",
    ) -> ChangeResult:
        """Add (or move) an easter egg ``ee`` or disabling device ``dd`` at field metres (x, y)."""
        Marker(kind, x, y, weight)  # type: ignore[arg-type]  # validates kind, finiteness, weight
        if is_outside((x, y), self.field.lengths, tol=0.0):
            raise ValueError(f"marker ({x:.1f}, {y:.1f}) m lies outside the field")
        if marker_id is not None and not MARKER_ID.match(marker_id):
            raise ValueError(f"marker id {marker_id!r}: 1-{MAX_MARKER_ID} letters, digits, '.', '_' or '-'")
        ledger = self._ledger
        async with ledger.lock:
            v = self._version(version, ledger.state.markers_version, None)
            mid = marker_id or f"{self.config.id[:20]}-{v.counter}"
            old = ledger.state.marker(mid)
            if old is not None and v <= old.lamport:
                return ChangeResult.of(False, old.lamport, "not newer")
            rec = MarkerRecord(mid, kind, float(x), float(y), float(weight), v.origin, v.counter)  # type: ignore[arg-type]
            await ledger.commit(ledger.state.with_marker(rec))
            self._recompose()
        await self._log_marker(rec, source)
        ledger.announce(lambda a: a.announce_marker(self.marker_msg(rec)))
        return ChangeResult(True, v.counter, v.origin, mid)

    async def remove_marker(self, marker_id: str, *, version: Version | None = None,
                            source: str = "api") -> ChangeResult:
        """Remove a marker: it stays as a tombstone, so an older add cannot bring it back."""
        ledger = self._ledger
        async with ledger.lock:
            v = self._version(version, ledger.state.markers_version, None)
            old = ledger.state.marker(marker_id)
            if old is None or old.removed:
                return ChangeResult.of(False, ledger.state.markers_version, f"no marker {marker_id!r}")
            if v <= old.lamport:
                return ChangeResult.of(False, old.lamport, "not newer")
            rec = replace(old, origin=v.origin, version=v.counter, removed=True)
            await ledger.commit(ledger.state.with_marker(rec))
            self._recompose()
        await self._log_marker(rec, source)
        ledger.announce(lambda a: a.announce_marker(self.marker_msg(rec)))
        return ChangeResult.of(True, v)

    async def adopt_marker(self, msg: MarkerMsg, swarm_counts: Any) -> bool:
        """Adopt a marker change newer than this rover's record of that marker (tombstones too)."""
        if msg.team != self.config.team:
            return False
        removed = msg.action == MarkerAction.REMOVE
        if not removed and is_outside((msg.x, msg.y), self.field.lengths):
            swarm_counts["marker_outside"] += 1
            return False
        ledger = self._ledger
        async with ledger.lock:
            old = ledger.state.marker(msg.id)
            if old is not None and msg.version <= old.lamport:
                return False
            rec = MarkerRecord(msg.id, msg.kind, float(msg.x), float(msg.y), float(msg.weight), msg.version.origin,
                               msg.version.counter, removed)
            await ledger.commit(ledger.state.with_marker(rec))
            self._recompose()
        await self._log_marker(rec, f"gossip:{msg.sender}")
        return True

    async def _log_marker(self, rec: MarkerRecord, source: str) -> None:
        log = self._ledger.log
        if rec.removed:
            fut = log.record_detection(action="remove", marker_id=rec.id, kind=None, x=None, y=None, lat=None,
                                       lon=None, weight=None, origin=rec.origin)
        else:
            lat, lon = (float(c) for c in self.field.to_geodetic([rec.x, rec.y]))
            fut = log.record_detection(action="add", marker_id=rec.id, kind=rec.kind, x=rec.x, y=rec.y, lat=lat,
                                       lon=lon, weight=rec.weight, origin=rec.origin)
        await self._ledger.record(fut)
        logger.info("marker %s %s (%s, %s)", rec.id,
                    "removed" if rec.removed else f"{rec.kind} at ({rec.x:.1f}, {rec.y:.1f})", rec.lamport, source)

    # ------------------------------------------------------------------ as the swarm carries them

    def current_msg(self) -> TargetMsg | None:
        """The target to offer the team; None while the saved one is unusable here (offering it
        as "cleared" would stop teammates from taking the real one)."""
        return None if self._lacking else self._msg

    @property
    def version_in_force(self) -> Version:
        """The target version a heartbeat reports: the ledger's, or none while the saved target
        is unusable here, so a teammate that has it sends it (gossip's catch-up)."""
        return Version() if self._lacking else self._ledger.state.target_version

    def _make_msg(self) -> TargetMsg | None:
        """The target in force as the swarm carries it: the drawing's phi_k (markers travel
        on their own, with their own versions; the ones that fit ride along for information)."""
        state = self._ledger.state
        v = state.target_version
        if v.counter == 0:
            return None
        base: dict[str, Any] = dict(sender=self.config.id, team=self.config.team, version=v, K=self.config.K,
                                    lengths=self.field.lengths)
        if state.target is None or self._target_phik is None:
            return TargetMsg(**base, cleared=True)
        phik = tuple(float(c) for c in self._target_phik.ravel())
        markers = [MarkerInfo(id=m.id, kind=m.kind, x=m.x, y=m.y, weight=m.weight) for m in state.live_markers]
        while True:
            msg = TargetMsg(**base, phik=phik, markers=tuple(markers))
            try:
                SIZE_PROBE.encode(msg)
                return msg
            except WireError:
                if not markers:
                    raise
                markers.pop()

    def marker_msg(self, m: MarkerRecord) -> MarkerMsg:
        return MarkerMsg(sender=self.config.id, team=self.config.team, version=m.lamport,
                         action=MarkerAction.REMOVE if m.removed else MarkerAction.ADD,
                         id=m.id, kind=m.kind, x=m.x, y=m.y, weight=m.weight)

    def marker_msgs(self) -> tuple[MarkerMsg, ...]:
        """Every marker as the swarm carries it, built once per marker set: gossip asks on
        every teammate STATE it hears, to compare the set's fingerprint."""
        markers = self._ledger.state.markers
        if self._marker_msgs[0] is not markers:
            self._marker_msgs = (markers, tuple(self.marker_msg(m) for m in markers))
        return self._marker_msgs[1]
