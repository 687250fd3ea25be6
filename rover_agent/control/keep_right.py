"""The keep-right convention of the local planner: a preference aimed into a close
neighbour's disc is turned to pass it on the right, so two rovers meeting head-on both turn
and pass instead of holding each other up (``control.planner`` has the tiers it feeds).

Batched over agents; one agent's few neighbours (a daemon's, up to ``FLOAT_GATE``) take a plain
float path that gives the same turn to the bit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .encounter import FLOAT_GATE
from .obstacle_map import _EPS

FloatArray = NDArray[np.float64]


def keep_right(x: FloatArray, v_pref: FloatArray, neighbour_pos: FloatArray, radius: float) -> FloatArray:
    """Preferences aimed into a close neighbour's disc, turned to pass it on the right -> (N, 2).

    For the nearest neighbour within 2 ``radius`` at d = p_j - x, with psi the angle from the
    preference to d and beta = asin(min(1, radius / |d|)) the half-angle the disc subtends:
    if |psi| < beta the preference turns to the heading angle(d) - beta, same speed. Two
    rovers meeting head-on each turn right and pass; scoring candidates by closeness to the
    preference alone leaves both standing still, each its own best option while the other
    blocks the way (measured: two rovers held at a building's corner for good).
    """
    P = np.asarray(neighbour_pos, dtype=np.float64)
    if P.size == 0:
        return v_pref
    if x.shape[0] == 1 and P.shape[1] <= FLOAT_GATE:
        return _keep_right_one(x, v_pref, P, radius)
    # Per component, as in the window's scores: a few neighbours, so numpy calls are the cost.
    dx, dy = P[..., 0] - x[:, None, 0], P[..., 1] - x[:, None, 1]  # (N, M)
    dist = np.sqrt(dx * dx + dy * dy)
    if not (dist <= 2.0 * radius).any():
        return v_pref  # nobody near enough to pass: every preference stands
    dist = np.where(np.isfinite(dist), dist, np.inf)
    j = dist.argmin(axis=1)
    rows = np.arange(x.shape[0])
    dxj, dyj, rj = dx[rows, j], dy[rows, j], dist[rows, j]
    vx, vy = v_pref[:, 0], v_pref[:, 1]
    speed = np.sqrt(vx * vx + vy * vy)
    ang_d = np.arctan2(dyj, dxj)
    psi = np.angle(np.exp(1j * (ang_d - np.arctan2(vy, vx))))
    beta = np.arcsin(np.minimum(1.0, radius / np.maximum(rj, _EPS)))
    turn = (rj <= 2.0 * radius) & (np.abs(psi) < beta) & (speed > _EPS)
    if not turn.any():
        return v_pref
    heading = ang_d - beta
    turned = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    return np.where(turn[:, None], turned, v_pref)


def _keep_right_one(x: FloatArray, v_pref: FloatArray, P: FloatArray, radius: float) -> FloatArray:
    """``keep_right`` for one agent's few neighbours (a daemon's), bit for bit the same.

    Finding the nearest neighbour and the tests on distance and speed are plain floats
    (differences, products and square roots round as numpy's do); the angles are numpy's own
    functions on one value each, as the array form computes them on its one row. That spares
    the array form's two dozen numpy calls on arrays of one to eight values, most of them
    indexing."""
    hx, hy = x[0].tolist()
    rj = math.inf
    dxj = dyj = 0.0
    for px, py in P[0].tolist():
        dx, dy = px - hx, py - hy
        dist = math.sqrt(dx * dx + dy * dy)
        if dist < rj:  # the first of the nearest, as argmin; a NaN row never is
            rj, dxj, dyj = dist, dx, dy
    if not rj <= 2.0 * radius:
        return v_pref  # nobody near enough to pass
    vx, vy = v_pref[0].tolist()
    speed = math.sqrt(vx * vx + vy * vy)
    if not speed > _EPS:
        return v_pref
    ang_d = np.arctan2(dyj, dxj)
    psi = np.angle(np.exp(1j * (ang_d - np.arctan2(vy, vx))))
    beta = np.arcsin(min(1.0, radius / max(rj, _EPS)))
    if not abs(psi) < beta:
        return v_pref
    heading = ang_d - beta
    return np.array([[speed * np.cos(heading), speed * np.sin(heading)]])
