"""Two moving discs: ``could_meet`` against distances sampled densely over the look-ahead, and
its one-neighbour float form against the array form, bit for bit."""

from __future__ import annotations

import numpy as np

from rover_agent.control.encounter import could_meet, could_meet_one

R, SPEED, HORIZON = 2.4, 2.0, 2.0


def cases(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets 0-15 m in any direction, velocities up to about 4 m/s: near, far, either way."""
    ang, rad = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.0, 15.0, n)
    d = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    return d, rng.normal(0.0, 1.5, (n, 2))


def test_could_meet_is_the_sampled_gap_closing_within_the_horizon() -> None:
    """Some t in [0, horizon] with |d + v t| <= r + s t, sampled at 4,001 times; cases within a
    sample spacing of the boundary are left out (sampling cannot tell them apart)."""
    d, v = cases(np.random.default_rng(3), 4000)
    t = np.linspace(0.0, HORIZON, 4001)
    gap = np.linalg.norm(d[:, None, :] + v[:, None, :] * t[None, :, None], axis=-1) - (R + SPEED * t)
    sampled = (gap <= 0.0).any(axis=1)
    clear = np.abs(gap.min(axis=1)) > 0.01
    got = could_meet(d, v, R, SPEED, HORIZON)
    assert np.array_equal(got[clear], sampled[clear])
    assert sampled[clear].any() and not sampled[clear].all()


def test_the_float_form_answers_as_the_array_form() -> None:
    """On random cases, and on ones placed exactly on the boundary (|d| = r, a neighbour at
    rest or moving at the agent's top speed), where the rounding of each operation decides."""
    rng = np.random.default_rng(4)
    d, v = cases(rng, 20000)
    ang = rng.uniform(0, 2 * np.pi, 2000)
    edge = np.stack([R * np.cos(ang), R * np.sin(ang)], axis=-1)
    still, top = np.zeros((1000, 2)), SPEED * np.stack([np.cos(ang[:1000]), np.sin(ang[:1000])], axis=-1)
    d = np.concatenate([d, edge, edge[:1000] * 1.5])
    v = np.concatenate([v, np.concatenate([still, top]), -top])
    for radius, speed, horizon in ((R, SPEED, HORIZON), (0.6, 0.5, 3.0), (2.0, 0.0, 0.1)):
        array = could_meet(d, v, radius, speed, horizon)
        one = [could_meet_one(float(a), float(b), float(c), float(e), radius, speed, horizon)
               for (a, b), (c, e) in zip(d, v)]
        assert np.array_equal(array, one), (radius, speed, horizon)
        assert array.any() and not array.all()
