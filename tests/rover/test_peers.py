"""Peers are placed from their GPS fix in this rover's own field, not from the x/y they
report, which are measured from their own field corners."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest

from rover_agent.comms.wire import StateMsg
from rover_agent.control.field import Field, GeoProjector
from rover_agent.rover import NO_FIX
from tests.conftest import SW, RunningRovers, field_corners, until  # SW: rover A's south-west corner
from tests.rover.conftest import MakeRover


def ground(x: float, y: float) -> tuple[float, float]:
    """A ground point given in metres east/north of A's south-west corner -> (lat, lon)."""
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, SW[0], SW[1], 0.0)
    return float(lat), float(lon)


# B's field starts 15 m east and 8 m south of A's and is bigger: its x/y are not A's.
B_SW = ground(15.0, -8.0)
B_OFFSET = (15.0, -8.0)


@pytest.fixture
def rover_settings(rover_settings: dict[str, Any]) -> dict[str, Any]:
    return {**rover_settings, "id": "a", "sim_time_scale": 4.0}  # A's field: 60 m x 40 m from SW


def heartbeat(sender: str, *, ground_xy: tuple[float, float], reported: tuple[float, float],
              located: bool = True) -> StateMsg:
    """A peer's heartbeat as gossip delivers it: its fix and the x/y of its own field."""
    lat, lon = ground(*ground_xy)
    return StateMsg(sender=sender, team="blue", x=reported[0], y=reported[1], lat=lat, lon=lon,
                    mode="run" if located else NO_FIX)


@pytest.mark.asyncio
async def test_two_rovers_with_different_corners_see_each_other_where_they_really_are(
        tmp_path: Path, make_rover: MakeRover, rovers: RunningRovers) -> None:
    """Both rovers run; each one's heartbeat reaches the other. Status and the planner's
    neighbour list put the peer at its true ground position in the receiver's field."""
    b_home = ground(30.0, 20.0)  # in A's field; (15, 28) in B's
    a = make_rover(tmp_path / "a", home_lat=ground(10.0, 10.0)[0], home_lon=ground(10.0, 10.0)[1])
    b = make_rover(tmp_path / "b", id="b", home_lat=b_home[0], home_lon=b_home[1],
                   **field_corners(80, 50, sw=B_SW))
    rovers.start(a)
    rovers.start(b)
    await until(lambda: a.status()["position"] is not None and b.status()["position"] is not None, 10.0, "a fix")
    b_says, a_says = b.local_state(), a.local_state()
    a.on_peer_state(b_says, time.monotonic())
    b.on_peer_state(a_says, time.monotonic())
    a_status, b_status = a.status()["peers"], b.status()["peers"]
    a_neighbours = a.control.neighbours(np.array([[28.0, 20.0]]), time.monotonic())[0]
    await rovers.stop(a, b)

    assert (b_says.x, b_says.y) == pytest.approx((15.0, 28.0), abs=0.05)  # B's own frame
    [peer_b] = a_status
    assert peer_b["id"] == "b" and peer_b["placed_by"] == "gps"
    assert (peer_b["position"]["x"], peer_b["position"]["y"]) == pytest.approx((30.0, 20.0), abs=0.05)
    assert peer_b["position"]["lat"] == pytest.approx(b_home[0])
    [peer_a] = b_status  # A at (10, 10) in its field is (-5, 18) in B's
    assert (peer_a["position"]["x"], peer_a["position"]["y"]) == pytest.approx((-5.0, 18.0), abs=0.05)
    assert a_neighbours.shape == (1, 1, 2)
    np.testing.assert_allclose(a_neighbours[0, 0], (30.0, 20.0), atol=0.05)


def test_the_planner_avoids_the_peers_true_position_not_its_reported_one(make_rover: MakeRover) -> None:
    """One tick by hand: the peer stands right ahead on the ground, while the x/y it sends
    (from its own corners) would put it far away. The command keeps clear of where it is."""
    rover = make_rover(safety_radius=2.0)
    here = np.array([[20.0, 20.0]])
    plan = np.tile([[[2.0, 0.0]]], (1, rover.controller.config.horizon, 1))
    rover.on_peer_state(heartbeat("r2", ground_xy=(22.5, 20.0), reported=(50.0, 2.0)), time.monotonic())
    vx, vy = rover.control.local_plan(here, plan, time.monotonic())
    after = here[0] + np.array([vx, vy]) * rover.controller.config.dt
    assert math.dist(after, (22.5, 20.0)) >= 2.0
    assert (vx, vy) != (2.0, 0.0) and rover.status()["planner"]["neighbours"] == 1
    [peer] = rover.status()["peers"]
    assert (peer["position"]["x"], peer["position"]["y"]) == pytest.approx((22.5, 20.0), abs=1e-3)
    assert rover.peers["r2"].reported == (50.0, 2.0)


def test_a_peer_on_a_neighbouring_field_is_kept_but_not_pulled_onto_this_fields_edge(
        make_rover: MakeRover) -> None:
    """A rover 5 km east is listed where it is; it is no disc at this field's east edge,
    where clamping it into the field would have put it, right beside this rover."""
    rover = make_rover(safety_radius=2.0)
    far = (5060.0, 20.0)
    rover.on_peer_state(heartbeat("far", ground_xy=far, reported=(10.0, 10.0)), time.monotonic())
    rover.peers["far"].velocity = (-1.0, 0.0)  # even heading this way, it is 5 km off
    here = np.array([[59.0, 20.0]])
    plan = np.tile([[[0.0, 2.0]]], (1, rover.controller.config.horizon, 1))
    assert rover.control.local_plan(here, plan, time.monotonic()) == (0.0, 2.0)
    assert rover.planner_stats.ticks == 0 and rover.status()["planner"]["neighbours"] == 0
    [peer] = rover.status()["peers"]
    assert peer["placed_by"] == "gps" and not peer["lost"]
    assert (peer["position"]["x"], peer["position"]["y"]) == pytest.approx(far, abs=0.5)


def test_without_a_fix_or_a_usable_one_the_reported_position_stands(make_rover: MakeRover) -> None:
    rover = make_rover()
    rover.on_peer_state(heartbeat("nofix", ground_xy=(5.0, 5.0), reported=(0.0, 0.0), located=False),
                        time.monotonic())
    rover.peer_update("plain", team="blue", ck=None, position=(12.0, 7.0))  # no geo: as reported
    rover.peer_update("bad", team="blue", ck=None, position=(3.0, 4.0), geo=(math.nan, 0.0))
    rover.peer_update("pole", team="blue", ck=None, position=(3.0, 4.0), geo=(95.0, 0.0))
    peers = {p["id"]: p for p in rover.status()["peers"]}
    assert peers["nofix"]["position"] is None
    for pid, xy in (("plain", (12.0, 7.0)), ("bad", (3.0, 4.0)), ("pole", (3.0, 4.0))):
        assert peers[pid]["placed_by"] == "reported"
        assert (peers[pid]["position"]["x"], peers[pid]["position"]["y"]) == xy


def test_the_projection_is_the_fields_own() -> None:
    """The per-heartbeat projection agrees with ``Field.to_local`` to well under a millimetre,
    near the field and tens of kilometres away."""
    f = Field(**field_corners(60, 40, sw=SW))
    g = GeoProjector(f.sw_lat, f.sw_lon)
    rng = np.random.default_rng(7)
    for lat, lon in zip(SW[0] + rng.uniform(-0.3, 0.3, 100), SW[1] + rng.uniform(-0.3, 0.3, 100)):
        np.testing.assert_allclose(g.to_local(float(lat), float(lon)), f.to_local(lat, lon), atol=1e-6)


def test_the_team_views_rows_follow_every_heartbeat(make_rover: MakeRover) -> None:
    """The teammates' stacked rows are made again when an entry changes (a heartbeat, a
    teammate lost) and only then; what the control step gets is always what the table holds,
    and it cannot be written to."""
    rover = make_rover()
    peers, K = rover.peers, rover.basis.K
    tv = rover.state.target_version
    rng = np.random.default_rng(5)

    def hear(pid: str, x: float) -> None:
        peers.update(pid, team="blue", ck=rng.normal(size=(K, K)), position=(x, 5.0), velocity=(0.1 * x, -0.2),
                     duration_s=x, stamp=100.0)

    def expected(table: Any, ids: list[str], now: float) -> None:
        ps = [peers[i] for i in ids]
        np.testing.assert_array_equal(table.ck, np.array([p.ck for p in ps]))
        np.testing.assert_array_equal(table.duration, [p.duration_s for p in ps])
        np.testing.assert_array_equal(table.position, [p.position for p in ps])
        np.testing.assert_array_equal(table.velocity, [p.velocity for p in ps])
        np.testing.assert_array_equal(table.age_s, [(now - p.stamp) * peers.time_scale for p in ps])

    for i in range(3):
        hear(f"m{i}", 1.0 + i)
    first = peers.peer_table(100.5, tv)
    expected(first, ["m0", "m1", "m2"], 100.5)
    again = peers.peer_table(100.7, tv)
    assert again.ck is first.ck and again.position is first.position  # nothing heard in between
    expected(again, ["m0", "m1", "m2"], 100.7)
    with pytest.raises(ValueError):
        again.ck[0, 0, 0] = 1.0
    hear("m1", 9.0)
    expected(peers.peer_table(100.8, tv), ["m0", "m1", "m2"], 100.8)
    peers.mark_lost("m0")
    expected(peers.peer_table(100.9, tv), ["m1", "m2"], 100.9)
    peers.update("nofix", team="blue", ck=np.zeros((K, K)), stamp=100.0)
    table = peers.peer_table(101.0, tv)
    assert table.ck.shape == (3, K, K) and np.isnan(table.position[2]).all()
    peers.mark_lost("m1"), peers.mark_lost("m2"), peers.mark_lost("nofix")
    empty = peers.peer_table(101.0, tv)
    assert empty.ck.shape == (0, K, K) and empty.position.shape == (0, 2) and empty.age_s.shape == (0,)
