"""The planner's neighbours from the peer table: the rovers that could come within reach
during the look-ahead (``could_meet``) or that are within twice the reach, nearest first,
at most k of them. The table tests each peer in plain floats; this pins that it keeps the
same rovers, in the same order, as the array test over all of them."""

from __future__ import annotations

import time

import numpy as np

from rover_agent.control.planner import could_meet
from tests.rover.conftest import MakeRover


def test_the_neighbours_are_the_array_tests_choice_nearest_first(make_rover: MakeRover) -> None:
    rover = make_rover()
    peers = rover.peers
    rng = np.random.default_rng(9)
    reach, speed, horizon = 2.4, 2.0, 2.0
    kept_some = dropped_some = False
    for trial in range(60):
        now = time.monotonic()
        for pid in [p.id for p in peers.values()]:
            peers.mark_lost(pid)
        here = np.array([[rng.uniform(15, 45), rng.uniform(10, 30)]])
        m = int(rng.integers(1, 16))
        ang, rad = rng.uniform(0, 2 * np.pi, m), rng.uniform(0.5, 14.0, m)
        pos = here[0] + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
        vel = rng.normal(0.0, 1.5, (m, 2))
        for j in range(m):
            peers.update(f"t{trial}-{j}", team="blue", ck=None, position=(float(pos[j, 0]), float(pos[j, 1])),
                         velocity=(float(vel[j, 0]), float(vel[j, 1])), stamp=now)
        k = int(rng.integers(1, 10))
        got_pos, got_vel = peers.neighbours(here, now, reach_base=reach, max_speed=speed, time_horizon=horizon, k=k)
        d = pos - here[0]
        dist = np.hypot(d[:, 0], d[:, 1])
        near = np.flatnonzero((dist <= 2.0 * reach) | could_meet(d, vel, reach, speed, horizon))
        near = near[np.argsort(dist[near], kind="stable")][:k]
        assert got_pos.tobytes() == pos[near][None].tobytes() and got_pos.shape == (1, near.size, 2)
        assert got_vel.tobytes() == vel[near][None].tobytes() and got_vel.shape == (1, near.size, 2)
        kept_some |= near.size > 0
        dropped_some |= near.size < min(m, k)
    assert kept_some and dropped_some


def test_neighbours_at_equal_distances_keep_the_tables_order_and_k_bounds_them(make_rover: MakeRover) -> None:
    rover = make_rover()
    peers = rover.peers
    now = time.monotonic()
    here = np.array([[30.0, 20.0]])
    for pid, xy in (("c", (33.0, 20.0)), ("a", (27.0, 20.0)), ("b", (30.0, 22.0)), ("d", (30.0, 17.0))):
        peers.update(pid, team="blue", ck=None, position=xy, stamp=now)
    args = {"reach_base": 2.0, "max_speed": 2.0, "time_horizon": 2.0}
    pos, vel = peers.neighbours(here, now, k=8, **args)
    assert pos[0].tolist() == [[30.0, 22.0], [33.0, 20.0], [27.0, 20.0], [30.0, 17.0]]  # b, then c, a, d at 3 m
    assert vel.shape == (1, 4, 2) and not vel.any()
    assert peers.neighbours(here, now, k=2, **args)[0][0].tolist() == [[30.0, 22.0], [33.0, 20.0]]
    empty_pos, empty_vel = peers.neighbours(here, now, k=0, **args)
    assert empty_pos.shape == empty_vel.shape == (1, 0, 2)
