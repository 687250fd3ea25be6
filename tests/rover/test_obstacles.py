"""Buildings: config validation, the planner under the controller in a running rover, the
team's obstacle set on the wire and across a restart."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest

from rover_agent.comms.testing import KEY_HEX, free_port, unique_group
from rover_agent.comms.wire import Codec, ObstaclePolygon, ObstaclesMsg, StateMsg
from rover_agent.config import ConfigError
from rover_agent.config_file import load_config
from rover_agent.vocabulary import Version
from tests.conftest import RunningRovers, clean_env, field_corners, run_cli, until
from tests.rover.conftest import MakeRover

SW = (40.08, -88.22)
KEY = bytes(range(32))


def geo(x: float, y: float) -> list[float]:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, SW[0], SW[1], 0.0)
    return [float(lat), float(lon)]


def building(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
    return [geo(x0, y0), geo(x1, y0), geo(x1, y1), geo(x0, y1)]


FIELD = field_corners(60, 40)


# ----------------------------------------------------------------------------- config


def test_obstacles_from_a_toml_file_in_field_metres(tmp_path: Path) -> None:
    cfg = tmp_path / "rover.toml"
    lines = [f"{k} = {v}" for k, v in FIELD.items()]
    poly = ", ".join(f"[{lat}, {lon}]" for lat, lon in building(10, 5, 20, 12))
    lines += [f'obstacles = [{{id = "hangar", polygon = [{poly}]}}]', "safety_radius = 3.0",
              "obstacle_clearance = 1.5"]
    cfg.write_text("\n".join(lines) + "\n")
    config = load_config(cfg)
    assert [o.id for o in config.obstacles] == ["hangar"]
    assert np.allclose(config.obstacle_polygons[0], [(10, 5), (20, 5), (20, 12), (10, 12)], atol=0.01)
    assert (config.safety_radius, config.obstacle_clearance) == (3.0, 1.5)


def test_obstacles_from_the_environment_as_json(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROVER_AGENT_OBSTACLES", json.dumps([{"id": "a", "polygon": building(1, 1, 5, 5)}]))
    config = load_config(None, FIELD)
    assert config.obstacles[0].id == "a"


@pytest.mark.parametrize(
    ("obstacles", "expect"),
    [
        ([{"id": "a", "polygon": [geo(1, 1), geo(5, 1)]}],
         "obstacles (from --obstacles): a: a polygon needs at least 3"),
        ([{"id": "a", "polygon": [geo(1, 1), geo(5, 5), geo(5, 1), geo(1, 5)]}], "a: the polygon crosses itself"),
        ([{"id": "a", "polygon": [geo(50, 1), geo(70, 1), geo(70, 5)]}], "a: vertex 1 at (70.0, 1.0) m lies outside"),
        ([{"id": "a", "polygon": [geo(1, 1), geo(2, 2), geo(3, 3)]}], "a: the polygon has zero area"),
        ([{"id": "a", "polygon": [[91.0, 0.0], geo(2, 2), geo(3, 1)]}], "a: vertex 0 is not a [lat, lon] pair"),
        ([{"id": "a", "polygon": building(1, 1, 3, 3)}, {"id": "a", "polygon": building(5, 5, 7, 7)}],
         "a: the id is used twice"),
        ([{"id": "no spaces", "polygon": building(1, 1, 3, 3)}], "obstacles.0.id (from --obstacles)"),
        ([{"id": "a", "polygon": building(1, 1, 3, 3), "height": 3}], "obstacles.0.height (from --obstacles): unknown"),
        ([{"id": "a", "polygon": building(25, 15, 35, 25)}], "home point lies inside 'a'"),
        ('[{"id": "a"', "obstacles (from --obstacles): must be a JSON list"),
    ],
)
def test_bad_obstacles_fail_with_one_line_naming_the_field(obstacles: Any, expect: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(None, {**FIELD, "obstacles": obstacles})
    text = str(err.value)
    assert "\n" not in text and expect in text, text


def test_bad_obstacles_stop_the_cli_with_one_line(tmp_path: Path) -> None:
    env = clean_env(ROVER_AGENT_OBSTACLES=json.dumps([{"id": "x", "polygon": [geo(1, 1), geo(2, 1)]}]))
    res = run_cli("run", "--print-config", "--state-dir", str(tmp_path), env=env)
    assert res.returncode == 2
    assert "obstacles (from ROVER_AGENT_OBSTACLES): x: a polygon needs at least 3 vertices" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(("name", "value"), [("safety_radius", -1), ("obstacle_clearance", -0.5)])
def test_negative_radii_are_refused(name: str, value: float) -> None:
    with pytest.raises(ConfigError, match=name):
        load_config(None, {name: value})


# ----------------------------------------------------------------------------- the rover


@pytest.fixture
def rover_settings(rover_settings: dict[str, Any]) -> dict[str, Any]:
    home = geo(8, 20)  # west of the wall, which covers the field's centre
    return {**rover_settings, "sim_time_scale": 4.0, "home_lat": home[0], "home_lon": home[1]}


def east_strip(width: int = 20, height: int = 12) -> dict[str, Any]:
    """Attract only along the east edge (the last three columns)."""
    attract = [1 if c >= width - 3 else 0 for r in range(height) for c in range(width)]
    return {"drawing": {"width": width, "height": height, "attract": attract}}


WALL = (25.0, 6.0, 32.0, 34.0)  # x0, y0, x1, y1 in field metres, across the way east


def crosses_wall(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether the straight move a -> b touches the wall's interior (sampled finely)."""
    x0, y0, x1, y1 = WALL
    for t in np.linspace(0.0, 1.0, 21):
        x, y = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        if x0 < x < x1 and y0 < y < y1:
            return True
    return False


@pytest.mark.asyncio
async def test_rover_drives_around_a_building_between_it_and_the_only_attract_region(
        make_rover: MakeRover, rovers: RunningRovers) -> None:
    rover = rovers.start(make_rover(obstacles=[{"id": "wall", "polygon": building(*WALL)}]))
    path: list[tuple[float, float]] = []
    states: set[str] = set()
    await asyncio.sleep(0.2)
    assert (await rover.apply_target(east_strip())).applied
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        m = rover.driver.model  # type: ignore[attr-defined]
        path.append((m.east, m.north))
        states.add(rover.status()["planner"]["state"])
        if m.east > 45.0:
            break
        await asyncio.sleep(0.005)
    await rovers.stop(rover)

    assert path[-1][0] > 45.0, f"never got past the building: ended at {path[-1]}"
    assert path[0][0] < WALL[0]
    for a, b in itertools.pairwise(path):
        assert not crosses_wall(a, b), f"entered the building between {a} and {b}"
    assert "detouring" in states
    status = rover.status()
    assert status["obstacles"] and status["planner"]["ticks"] > 0


@pytest.mark.asyncio
async def test_alone_in_an_open_field_the_planner_is_not_called(make_rover: MakeRover, rovers: RunningRovers) -> None:
    rover = rovers.start(make_rover())
    await rover.apply_target(east_strip())
    await until(lambda: rover.loop_stats.ticks >= 20, 10.0, "20 control ticks")
    await rovers.stop(rover)
    assert rover.loop_stats.ticks >= 20
    assert rover.planner_stats.ticks == 0
    assert rover.status()["planner"]["state"] == "clear" and rover.status()["obstacles"] == []


def test_a_peer_in_the_way_is_avoided_as_a_disc(make_rover: MakeRover) -> None:
    """One control tick by hand: a teammate parked right ahead changes the command so that
    the rover does not end the tick within the safety radius of it."""
    rover = make_rover(safety_radius=2.0)
    here = np.array([[20.0, 20.0]])
    plan = np.tile([[[2.0, 0.0]]], (1, rover.controller.config.horizon, 1))
    free = rover.control.local_plan(here, plan, time.monotonic())
    assert free == (2.0, 0.0) and rover.planner_stats.ticks == 0
    rover.peer_update("r2", team="blue", ck=None, position=(22.5, 20.0), velocity=(0.0, 0.0))
    vx, vy = rover.control.local_plan(here, plan, time.monotonic())
    dt = rover.controller.config.dt
    after = here[0] + np.array([vx, vy]) * dt
    assert math.dist(after, (22.5, 20.0)) >= 2.0
    assert (vx, vy) != (2.0, 0.0) and rover.planner_stats.ticks == 1
    assert rover.status()["planner"]["neighbours"] == 1


# ----------------------------------------------------------------------------- the team's set


@pytest.mark.asyncio
async def test_an_edited_set_travels_one_datagram_and_the_newest_wins(tmp_path: Path, make_rover: MakeRover) -> None:
    a = make_rover(tmp_path / "a", id="a", obstacles=[{"id": "wall", "polygon": building(*WALL)}])
    b = make_rover(tmp_path / "b", id="b", obstacles=[{"id": "wall", "polygon": building(*WALL)}])
    other_team = make_rover(tmp_path / "c", id="c", team="red")
    codec = Codec(KEY)

    assert a.current_obstacles() is None  # the configured set is not gossiped
    assert (await a.add_obstacle([[2, 2], [6, 2], [6, 6]], obstacle_id="tent")).applied
    assert (await a.remove_obstacle("wall")).applied
    msg = a.current_obstacles()
    assert msg is not None and msg.version == Version(2, "a")
    wire = codec.decode(codec.encode(msg))
    assert isinstance(wire, ObstaclesMsg)
    assert await b.on_obstacles(wire)
    assert [o.id for o in b.obstacles] == ["tent"] and b.state.obstacles_version == Version(2, "a")
    assert b.control.steering.raw.n_polygons == 1
    assert not await b.on_obstacles(wire)  # not newer
    assert not await other_team.on_obstacles(wire)
    # A newer edit on b comes back to a the same way, and its heartbeat says so.
    assert (await b.add_obstacle([[40, 2], [44, 2], [44, 6]], obstacle_id="shed")).applied
    state = codec.decode(codec.encode(b.local_state()))
    assert isinstance(state, StateMsg) and state.obstacles_version == Version(3, "b")
    assert await a.on_obstacles(codec.decode(codec.encode(b.current_obstacles())))  # type: ignore[arg-type]
    assert sorted(o.id for o in a.obstacles) == ["shed", "tent"]

    for r in (a, b, other_team):
        r.log.close()
    # Saved: a rover restarted on b's state directory holds the edited set, not its config's.
    again = make_rover(tmp_path / "b", id="b", obstacles=[{"id": "wall", "polygon": building(*WALL)}])
    assert sorted(o.id for o in again.obstacles) == ["shed", "tent"]
    assert again.state.obstacles_version == Version(3, "b")
    assert again.control.steering.raw.n_polygons == 2


@pytest.mark.asyncio
async def test_an_invalid_set_from_a_peer_is_refused_and_counted(make_rover: MakeRover) -> None:
    rover = make_rover()
    bowtie = ObstaclesMsg(sender="x", team="blue", version=Version(5, "x"), lengths=rover.field.lengths,
                          polygons=(ObstaclePolygon(id="b", points=((1, 1), (5, 5), (5, 1), (1, 5))),))
    wrong_field = ObstaclesMsg(sender="x", team="blue", version=Version(6, "x"), lengths=(10.0, 10.0),
                               polygons=(ObstaclePolygon(id="b", points=((1, 1), (5, 1), (5, 5))),))

    assert not await rover.on_obstacles(bowtie)
    assert not await rover.on_obstacles(wrong_field)
    rover.log.close()
    assert rover.state.obstacles is None and rover.state.obstacles_version == Version()
    assert rover.swarm_counts["obstacles_invalid"] == 1 and rover.swarm_counts["obstacles_mismatch"] == 1


@pytest.mark.asyncio
async def test_an_edit_on_one_rover_reaches_a_teammate_over_real_gossip_and_a_late_joiner_catches_up(
        tmp_path: Path, make_rover: MakeRover, rovers: RunningRovers) -> None:
    net = dict(gossip="on", gossip_interface="127.0.0.1", gossip_group=unique_group(), gossip_port=free_port(),
               swarm_key=KEY_HEX, gossip_rate_hz=10.0)
    config_set = [{"id": "wall", "polygon": building(*WALL)}]
    a = make_rover(tmp_path / "a", id="a", obstacles=config_set, **net)
    b = make_rover(tmp_path / "b", id="b", obstacles=config_set, **net)
    late = make_rover(tmp_path / "c", id="c", obstacles=config_set, **net)

    rovers.start(a)
    rovers.start(b)
    await until(lambda: "b" in a.peers and "a" in b.peers, 15.0, "the two rovers to hear each other")
    assert (await a.add_obstacle([[2, 2], [6, 2], [6, 6]], obstacle_id="tent")).applied
    await until(lambda: any(o.id == "tent" for o in b.obstacles), 15.0, "b to adopt a's edit")
    assert b.state.obstacles_version == a.state.obstacles_version
    assert b.status()["obstacle_set"]["source"] == "edited"
    rovers.start(late)
    await until(lambda: any(o.id == "tent" for o in late.obstacles), 15.0, "the late rover to catch up")
    await rovers.stop(a, b, late)


def test_a_rover_in_the_clearance_band_still_gets_out_and_one_inside_a_building_says_so(make_rover: MakeRover) -> None:
    rover = make_rover(obstacles=[{"id": "wall", "polygon": building(*WALL)}], obstacle_clearance=1.0)
    plan = np.tile([[[-2.0, 0.0]]], (1, rover.controller.config.horizon, 1))  # the controller wants west
    # 0.5 m from the wall: inside the grown outline, outside the real one.
    band = rover.control.local_plan(np.array([[WALL[0] - 0.5, 20.0]]), plan, time.monotonic())
    assert band[0] < 0 and rover.status()["planner"]["state"] != "inside"
    rover.control.local_plan(np.array([[28.0, 20.0]]), plan, time.monotonic())
    assert rover.status()["planner"]["state"] == "inside"
