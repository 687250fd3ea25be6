"""The planner in the loop: controller -> planner -> integrator, through the scenario simulator."""

from __future__ import annotations

import numpy as np
import pytest

from rover_agent.control.planner import edge_distance, inside, obstacle_map, segments_blocked
from rover_agent.sim import ScenarioError, load_scenario, parse_scenario, run_scenario

ONE_ROVER = """
name = "detour"
description = "one rover, one building, one attract region behind it"
duration_s = {duration}
seed = 4
[field]
width_m = 100
height_m = 100
grid = [50, 50]
[agents]
count = 1
start = {{ x = [10, 14], y = [46, 54] }}
max_speed = 2.0
[[regions]]
name = "goal"
shape = "disc"
center = [85, 50]
radius = 8
[target]
attract = ["goal"]
"""

WALL = """
[[obstacles]]
shape = "rect"
x = [40, 60]
y = [10, 90]
"""

# A cup open to the west, around the start: the way out leads away from the goal first.
CUP = """
[[obstacles]]
shape = "polygon"
points = [[5, 30], [35, 30], [35, 70], [5, 70], [5, 65], [30, 65], [30, 35], [5, 35]]
"""


@pytest.mark.parametrize("building", [WALL, CUP], ids=["wall", "cup"])
def test_a_building_between_the_agent_and_the_only_attract_region_is_rounded_in_bounded_time(building: str) -> None:
    """It gets there within 120 s and then spends most of its time there, read over 270 s: a
    lone rover on a disc barely wider than the basis resolves leaves it now and then (130-400 s:
    1.0 of the time behind the wall, 0.94 in the cup), so a 20 s window was a lottery (0.65 in
    the cup)."""
    scn = parse_scenario(ONE_ROVER.format(duration=400) + building)
    omap = obstacle_map([o.polygon() for o in scn.obstacles], scn.field_m)
    assert segments_blocked(omap, np.array([12.0, 50.0]), np.array([85.0, 50.0]))  # no straight line
    r = run_scenario(scn, 1)
    there = scn.regions["goal"].contains(r.positions[:, 0])
    assert there.any(), "the rover never reached the attract region"
    assert r.t[there][0] <= 120.0
    assert there[r.t > 130].mean() > 0.8  # and it stays there
    assert r.obstacle_entries == 0


def test_the_obstacles_scenario_covers_the_east_without_entering_a_building_or_a_rover_disc() -> None:
    scn = load_scenario("obstacles")
    assert len(scn.obstacles) == 3 and scn.planner
    r = run_scenario(scn, 5, duration_s=240)
    assert r.obstacle_entries == 0
    assert r.min_separation >= scn.safety_radius_m
    east = r.region_fractions["east"]
    assert east[r.t > 120].mean() > 0.6
    # The target the team steers by has no mass inside a building.
    omap = obstacle_map([o.polygon() for o in scn.obstacles], scn.field_m)
    assert r.target_grid[inside(omap, scn.cell_centres())].sum() == 0.0


def test_with_nothing_to_avoid_the_planner_is_transparent() -> None:
    text = ONE_ROVER.format(duration=60)
    assert not parse_scenario(text).planner
    off = run_scenario(parse_scenario(text), 1)
    on = run_scenario(parse_scenario(text + "[planner]\nenabled = true\n"), 1)
    np.testing.assert_array_equal(on.positions, off.positions)


@pytest.mark.parametrize(
    "extra, needle",
    [
        ("[[obstacles]]\nshape = 'ring'\ncenter = [50, 50]\ninner = 1\nouter = 5\n", "obstacles[0].shape"),
        ("[[obstacles]]\nshape = 'blob'\n", "obstacles[0].shape"),
        ("[[obstacles]]\nshape = 'polygon'\npoints = [[1, 1], [2, 2], [3, 3]]\n", "obstacles[0]: the shape has no area"),
        ("[[obstacles]]\nshape = 'rect'\nx = [200, 210]\ny = [0, 10]\n", "outside the field"),
        ("[planner]\nradius = 3\n", "planner: unknown keys"),
    ],
)
def test_bad_obstacles_name_the_key(extra: str, needle: str) -> None:
    text = "[field]\nwidth_m = 50\nheight_m = 50\n" + extra
    if "[agents]" not in extra:
        text += "[agents]\n"
    with pytest.raises(ScenarioError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario(text)


def test_unicycle_agents_get_the_planner_with_obstacles() -> None:
    text = "[field]\nwidth_m = 50\nheight_m = 50\n[[obstacles]]\nshape = 'rect'\nx = [1, 2]\ny = [1, 2]\n[agents]\ndynamics = 'unicycle'\n"
    scn = parse_scenario(text)
    assert scn.planner and scn.dynamics == "unicycle"


def test_the_report_draws_the_buildings_and_marks_their_cells(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from rover_agent.sim.report import write_outputs

    scn = load_scenario("obstacles")
    r = run_scenario(scn, 3, duration_s=20)
    omap = obstacle_map([o.polygon() for o in scn.obstacles], scn.field_m)
    assert len(r.obstacles) == 3 and r.unreachable is not None
    walls = inside(omap, scn.cell_centres())
    assert np.all(r.unreachable[walls])
    # All free ground is reachable here, but for cell centres that lie on a building's edge.
    assert np.all(edge_distance(omap, scn.cell_centres()[r.unreachable & ~walls]) < 1e-6)
    written = write_outputs([r], tmp_path)
    assert {p.name for p in written} >= {"trajectories.png", "reconstruction.png"}
    # The buildings are filled on the trajectory plot: its grey appears (it does not without buildings).
    import matplotlib.image

    grey = np.all(np.abs(matplotlib.image.imread(tmp_path / "trajectories.png")[..., :3] - 0.45) < 0.01, axis=-1)
    assert grey.mean() > 0.02
