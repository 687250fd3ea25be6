"""Two discs that move: can they meet, how close do they come, and when do they touch.

The planner keeps rovers apart by asking these of every pair it considers: the rover
daemon's peer table asks ``could_meet`` to decide which rovers the planner must see at all,
and the dynamic window (``dynamic_window``) asks all three of its neighbours for every
candidate command. They are the closed forms of |d + w t| for a relative position d and a
relative velocity w held for t seconds; nothing here knows about buildings, candidates or
tiers. Pure numpy over any leading axes.
"""

from __future__ import annotations

from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .obstacle_map import _EPS

# Up to this many neighbours of a single agent (a daemon's), the planner's per-neighbour tests
# run in plain floats, one by one: about a microsecond each, against some thirty numpy calls
# for the array form whatever its size (measured on a daemon's eight: 34 us the array test,
# 11 us the floats). ``dynamic_window._near`` and ``keep_right`` take the float path below it.
FLOAT_GATE = 16

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def could_meet(rel_pos: ArrayLike, rel_vel: ArrayLike, radius: float, speed: float, horizon: float) -> BoolArray:
    """Whether a neighbour at d = p_j - x moving at v_j can come within ``radius`` of an agent
    that moves at any velocity up to ``speed``, within ``horizon`` seconds -> (...,).

    That is: some t in [0, horizon] has |d + v_j t| <= radius + speed t (the agent can close
    at most ``speed`` t of the gap by then). With g(t) = |d + v t|^2 - (r + s t)^2
    = a t^2 + 2 b t + c, a = |v|^2 - s^2, b = d . v - r s, c = |d|^2 - r^2 (both sides of the
    inequality are non-negative, so squaring keeps it), the minimum of g over the interval
    is at an end or, for a > 0, at t* = -b / a. A neighbour for which this is False can
    change no candidate's score in the dynamic window: its distance stays above r + s t, so
    no candidate step gets within the safety radius, no time to collision falls inside the
    velocity-obstacle look-ahead, and it is beyond the radius where steps must recede.
    """
    d = np.asarray(rel_pos, dtype=np.float64)
    v = np.asarray(rel_vel, dtype=np.float64)
    # Per component rather than sums over a last axis of two: the same arithmetic in fewer
    # numpy calls (this runs every tick, on a handful of neighbours, where calls are the cost).
    return np.asarray(_meets(d[..., 0], d[..., 1], v[..., 0], v[..., 1], _meeting_radius(radius), speed, horizon),
                      dtype=np.bool_)


def could_meet_one(dx: float, dy: float, vx: float, vy: float, radius: float, speed: float, horizon: float) -> bool:
    """``could_meet`` of one neighbour in plain floats (d = (dx, dy), v_j = (vx, vy)), the same
    answer bit for bit: the arithmetic is the same function's, on Python floats.

    A rover daemon asks it of every rover it has heard, each tick, from a loop over its peer
    table that has each one's floats in hand already; a few dozen float operations there
    cost less than the numpy calls that set up and read back a one-row array.
    """
    return bool(_meets(dx, dy, vx, vy, _meeting_radius(radius), speed, horizon))


def _meeting_radius(radius: float) -> float:
    """``radius`` widened by a hair: on the boundary counts as meeting."""
    return radius * (1.0 + 1e-9) + 1e-9


@overload
def _meets(dx: float, dy: float, vx: float, vy: float, r: float, speed: float, horizon: float) -> bool: ...
@overload
def _meets(dx: FloatArray, dy: FloatArray, vx: FloatArray, vy: FloatArray, r: float, speed: float,
           horizon: float) -> BoolArray: ...
def _meets(dx: Any, dy: Any, vx: Any, vy: Any, r: float, speed: float, horizon: float) -> Any:
    """``could_meet``'s test on components, for floats or arrays alike (the same operations in
    the same order, so floats and float64 arrays give the same answer)."""
    a = (vx * vx + vy * vy) - speed * speed
    b = (dx * vx + dy * vy) - r * speed
    c = (dx * dx + dy * dy) - r * r
    ah = a * horizon
    end = ah * horizon + 2.0 * b * horizon + c
    inner = (a > 0.0) & (b < 0.0) & (-b < ah) & (a * c <= b * b)
    return (c <= 0.0) | (end <= 0.0) | inner


def closest_approach(rel_pos: FloatArray, rel_vel: FloatArray, dt: float) -> FloatArray:
    """min_{t in [0, dt]} |d + w t| for (..., 2) relative positions d and velocities w -> (...,).

    t* = clip(-d . w / |w|^2, 0, dt).
    """
    dx, dy, wx, wy = rel_pos[..., 0], rel_pos[..., 1], rel_vel[..., 0], rel_vel[..., 1]
    ww = wx * wx + wy * wy
    return np.sqrt(closest_approach_sq_parts(dx, dy, wx, wy, dx * wx + dy * wy, np.maximum(ww, _EPS), dt))


def time_to_collision(rel_pos: FloatArray, rel_vel: FloatArray, radius: float) -> FloatArray:
    """First t >= 0 with |d + w t| = radius (inf if never; 0 if already closer) -> (...,).

    |w|^2 t^2 + 2 (d . w) t + |d|^2 - radius^2 = 0, smaller root.
    """
    dx, dy, wx, wy = rel_pos[..., 0], rel_pos[..., 1], rel_vel[..., 0], rel_vel[..., 1]
    ww = wx * wx + wy * wy
    return time_to_collision_parts(dx * dx + dy * dy, dx * wx + dy * wy, ww, np.maximum(ww, _EPS), radius)


# The two above on x and y components, with the dot products given and |w|^2 clamped away
# from 0 (``ww_safe``, which both divide by). The dynamic window calls these directly: it has
# those terms already, and on a daemon's few neighbours each numpy call saved is time saved.
# The closest approach comes squared: the window wants its minimum over the neighbours, and
# the square root of the minimum is the minimum of the square roots, bit for bit (a correctly
# rounded square root never reverses an order), at one root per candidate.
def closest_approach_sq_parts(dx: FloatArray, dy: FloatArray, wx: FloatArray, wy: FloatArray, dw: FloatArray,
                         ww_safe: FloatArray, dt: float) -> FloatArray:
    t = np.minimum(np.maximum(-dw / ww_safe, 0.0), dt)
    ex, ey = dx + wx * t, dy + wy * t
    sq: FloatArray = ex * ex + ey * ey
    return sq


def time_to_collision_parts(dd: FloatArray, dw: FloatArray, ww: FloatArray, ww_safe: FloatArray, radius: float) -> FloatArray:
    c = dd - radius**2
    disc = dw * dw - ww * c
    approaching = (dw < 0) & (disc > 0) & (ww > _EPS)
    t = (-dw - np.sqrt(np.maximum(disc, 0.0))) / ww_safe
    ttc: FloatArray = np.where(c <= 0, 0.0, np.where(approaching, t, np.inf))
    return ttc
