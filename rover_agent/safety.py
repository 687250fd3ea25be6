"""The last word before a velocity reaches the vehicle: pure functions, no I/O, no clocks.

The controller proposes; this layer decides. Its rules, in the order they win:

1. no telemetry, or telemetry older than the timeout -> hold (a rover must not drive blind),
   and likewise while a critical task of the daemon is failing,
2. command STOP -> hold until RESUME,
3. command RECALL -> drive straight to the home/rally point, then hold there,
4. no target, or a stale one (only when a target time-to-live is configured) -> hold,
5. no fresh, finite proposal from the controller -> hold,
6. found outside the field -> drive back to the nearest point inside,
7. otherwise the proposal, with any component that would carry the rover over a wall
   within the look-ahead clipped away, then limited to the top speed.

Commands carry Lamport versions: a counter and the id of the rover that issued them. A
command that does not order after the one in force is ignored, so a stale message replayed
by the swarm's gossip can never undo a newer operator decision. Two commands issued with the
same counter were concurrent (neither operator had seen the other's); then the safer one
wins -- STOP over RECALL over RESUME -- whatever the rover ids, so a STOP is never lost to a
RESUME that did not know about it. This is the order of ``comms.wire.CommandMsg.order``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from .drivers.approach import SLOWDOWN_M, approach
from .vocabulary import COMMAND_PRIORITY, COMMAND_WORDS, CommandKind, CommandWord, kind_after

Action = Literal["drive", "hold"]

# How far outside the box still counts as inside: GPS noise must not trigger a recovery.
OUTSIDE_TOLERANCE_M = 0.25


@dataclass(frozen=True)
class CommandState:
    """The operator command in force and the Lamport version that set it.

    ``version`` is the counter (0 = never commanded) and ``origin`` the id of the rover that
    issued the command; together they order commands the same way on every rover.
    """

    kind: CommandKind = "run"
    version: int = 0
    origin: str = ""

    @property
    def order(self) -> tuple[int, int, str]:
        """Sort key: counter, then the safer command, then the issuing rover's id."""
        return (self.version, COMMAND_PRIORITY[self.kind], self.origin)


def apply_command(current: CommandState, kind: str, version: int, origin: str = "") -> CommandState | None:
    """The command state after an operator command, or None when it must be ignored.

    ``kind`` is ``stop``, ``recall`` or ``resume`` (which returns to ``run``). A command that
    does not order after the current one (see ``CommandState.order``) is ignored: it is a
    replay, already superseded, or a RESUME that lost a tie to a concurrent STOP.
    """
    if kind not in COMMAND_WORDS:
        raise ValueError(f"unknown command {kind!r}; expected {', '.join(COMMAND_WORDS)}")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ValueError(f"command version must be a positive integer, got {version!r}")
    word: CommandWord = kind
    new = CommandState(kind_after(word), version, origin)
    if new.order <= current.order:
        return None
    return new


@dataclass(frozen=True)
class Limits:
    """The rover's safety envelope, in field metres and seconds."""

    lengths: tuple[float, float]
    home: tuple[float, float]
    max_speed: float
    telemetry_timeout_s: float = 1.0
    proposal_timeout_s: float = 0.5
    target_ttl_s: float | None = None
    fence_lookahead_s: float = 2.0
    home_tolerance_m: float = 1.5
    # Inside this distance of home (or of the field, driving back in), the speed falls off
    # linearly (``drivers.approach``: no overshoot).
    home_slowdown_m: float = SLOWDOWN_M


@dataclass(frozen=True)
class Inputs:
    """What the daemon knows this tick. Ages are seconds; None means never received."""

    position: tuple[float, float] | None
    telemetry_age_s: float | None
    command: CommandState
    has_target: bool
    target_age_s: float | None
    proposal: tuple[float, float] | None
    proposal_age_s: float | None
    fault: str | None = None  # a critical task is down and has not recovered yet


@dataclass(frozen=True)
class Decision:
    """What to send: ``drive`` (v_east, v_north) or ``hold``; ``reason`` says which rule won."""

    action: Action
    v_east: float = 0.0
    v_north: float = 0.0
    reason: str = ""


def _hold(reason: str) -> Decision:
    return Decision("hold", 0.0, 0.0, reason)


def limit_speed(v: tuple[float, float], max_speed: float) -> tuple[float, float]:
    """Scale a velocity down (keeping its direction) so its magnitude is at most ``max_speed``."""
    speed = math.hypot(v[0], v[1])
    if speed <= max_speed or speed == 0.0:
        return v
    k = max_speed / speed
    return v[0] * k, v[1] * k


def is_outside(p: tuple[float, float], lengths: tuple[float, float], tol: float = OUTSIDE_TOLERANCE_M) -> bool:
    return not all(-tol <= p[i] <= lengths[i] + tol for i in (0, 1))


def clip_to_fence(
    p: tuple[float, float], v: tuple[float, float], lengths: tuple[float, float], lookahead_s: float
) -> tuple[float, float]:
    """Remove, per axis, the part of ``v`` that would leave the box within ``lookahead_s``.

    The allowed outward speed is the distance to the wall divided by the look-ahead, so the
    rover slows as it nears a wall and never aims past it; inward and along-wall motion is
    untouched, which leaves the controller free to slide along a wall and leave it.
    """
    out = list(v)
    for i in (0, 1):
        lo = -max(p[i], 0.0) / lookahead_s
        hi = max(lengths[i] - p[i], 0.0) / lookahead_s
        out[i] = min(max(out[i], lo), hi)
    return out[0], out[1]


def nearest_inside(p: tuple[float, float], lengths: tuple[float, float], margin: float) -> tuple[float, float]:
    """The closest point to ``p`` at least ``margin`` inside the box (or its centre line if narrow)."""
    q = []
    for i in (0, 1):
        m = min(margin, lengths[i] / 2.0)
        q.append(min(max(p[i], m), lengths[i] - m))
    return q[0], q[1]


def decide(limits: Limits, inputs: Inputs) -> Decision:
    """Apply the rules of this module, in order, to one tick's inputs."""
    pos = inputs.position
    if pos is None or inputs.telemetry_age_s is None:
        return _hold("no telemetry")
    if not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
        return _hold("telemetry position not finite")
    if inputs.telemetry_age_s > limits.telemetry_timeout_s:
        return _hold("telemetry stale")
    if inputs.fault:
        return _hold(f"fault: {inputs.fault}")
    if inputs.command.kind == "stop":
        return _hold("stopped by operator")
    if inputs.command.kind == "recall":
        if math.dist(pos, limits.home) <= limits.home_tolerance_m:
            return _hold("recalled: at home")
        v = approach(limits.home[0] - pos[0], limits.home[1] - pos[1], limits.max_speed, limits.home_slowdown_m)
        return Decision("drive", *limit_speed(v, limits.max_speed), reason="recalled: returning home")
    if not inputs.has_target:
        return _hold("no target")
    if limits.target_ttl_s is not None and (
        inputs.target_age_s is None or inputs.target_age_s > limits.target_ttl_s
    ):
        return _hold("target stale")
    if is_outside(pos, limits.lengths):
        goal = nearest_inside(pos, limits.lengths, margin=2.0 * limits.home_tolerance_m)
        v = approach(goal[0] - pos[0], goal[1] - pos[1], limits.max_speed, limits.home_slowdown_m)
        return Decision("drive", *limit_speed(v, limits.max_speed), reason="outside the field: returning")
    if inputs.proposal is None or inputs.proposal_age_s is None:
        return _hold("no control proposal")
    if inputs.proposal_age_s > limits.proposal_timeout_s:
        return _hold("control proposal stale")
    v = inputs.proposal
    if not (math.isfinite(v[0]) and math.isfinite(v[1])):
        return _hold("control proposal not finite")
    v = limit_speed(v, limits.max_speed)
    v = clip_to_fence(pos, v, limits.lengths, limits.fence_lookahead_s)
    return Decision("drive", v[0], v[1], reason="following the controller")
