"""Coverage properties on the coverage suite's shapes, on runs short enough for the suite.

The figures themselves are ``rover-agent bench --coverage-suite``'s; these tests assert what
must hold: the walls are covered like the rest of the field, nobody rides a wall the drawing
does not touch, and more rovers do no worse on the same drawing.
"""

from __future__ import annotations

import pytest

from rover_agent.sim.coverage_suite import measure_run, suite_scenario

SHORT_S = 900.0


@pytest.fixture(scope="module")
def walls_runs() -> dict[int, dict[str, float]]:
    scn = suite_scenario("walls")
    return {n: measure_run(scn, n, scn.seed, SHORT_S) for n in (5, 25)}


@pytest.mark.parametrize("agents", [5, 25])
def test_the_walls_are_covered_in_proportion_to_their_mass(walls_runs: dict[int, dict[str, float]], agents: int) -> None:
    """A fence and a shore drawn along two walls: the cells touching a wall get their share of
    agent-time within 20 % (relative), and the 4 % strip is no longer avoided."""
    run = walls_runs[agents]
    print(f"{agents} agents: wall cells {run['wall_cells_time']:.3f} of the time for {run['wall_cells_mass']:.3f} of the mass; "
          f"4 % strip {run['strip_time']:.3f} for {run['strip_mass']:.3f}; TV 8x8 {run['8x8']:.3f}")
    assert abs(run["wall_cells_time"] / run["wall_cells_mass"] - 1.0) <= 0.2
    assert run["strip_time"] >= 0.8 * run["strip_mass"]


def test_no_mass_at_the_walls_means_no_time_there() -> None:
    scn = suite_scenario("two_modes")
    run = measure_run(scn, 5, scn.seed, 600.0)
    print(f"two modes: wall cells {run['wall_cells_time']:.4f} of the time for {run['wall_cells_mass']:.4f} of the mass")
    assert run["wall_cells_mass"] < 0.01
    assert run["wall_cells_time"] < 0.01


def test_twenty_five_rovers_cover_no_worse_than_five(walls_runs: dict[int, dict[str, float]]) -> None:
    """The same drawing is served at least as well by 25 rovers as by 5.
    (Before each tick's plan moved only part of the way to the law's new plan, 25 rovers
    chattered in place and did worse here: 0.078 against 0.055 at 1,800 s.)"""
    five, many = walls_runs[5], walls_runs[25]
    print(f"walls TV 8x8: 5 agents {five['8x8']:.3f}, 25 agents {many['8x8']:.3f}")
    assert many["8x8"] <= five["8x8"]


@pytest.fixture(scope="module")
def uniform_runs() -> dict[int, dict[str, float]]:
    scn = suite_scenario("uniform")
    return {n: measure_run(scn, n, scn.seed, 600.0) for n in (5, 25)}


def test_the_whole_field_alike_is_covered_no_worse_by_twenty_five(uniform_runs: dict[int, dict[str, float]]) -> None:
    """No drawing: every cell has the same share. At a fixed K = 10, 25 rovers did much worse
    than 5 here (TV 8x8 0.111 against 0.075 at 600 s, 0.141 against 0.056 at 1,800 s): their
    visits formed a lattice the basis could not see (``basis.modes_for_team``). At the rovers'
    K = 16 they do better than 5 (0.016 against 0.059 at 600 s)."""
    five, many = uniform_runs[5], uniform_runs[25]
    print(f"uniform TV 8x8: 5 agents {five['8x8']:.3f}, 25 agents {many['8x8']:.3f}")
    assert many["8x8"] <= five["8x8"]


def test_the_whole_field_alike_is_covered_right_up_to_the_walls(uniform_runs: dict[int, dict[str, float]]) -> None:
    """The wall strip of a uniform target gets its share, as a drawn fence does: nothing but the
    even spread asks rovers there. 600 s: 0.161 and 0.165 of the time for 0.154 of the mass (5
    and 25 rovers). Until the controller left its rollout's own visits out of the predicted
    statistics (``controller``, step 2) it got 0.077 and 0.126: the modes are even about each
    wall, so a path along a wall overlapped its own mirror image at the basis's resolution and
    the rollout's predicted coverage pushed it off, to about 0.4 L / (K - 1) from the wall
    (6-7 m at K = 16). At K = 10 (12 for 25) it had got a quarter to a half (0.041, 0.082)."""
    five, many = uniform_runs[5], uniform_runs[25]
    print(f"uniform 4 % strip: {five['strip_time']:.3f} / {many['strip_time']:.3f} of the time for {five['strip_mass']:.3f}")
    for run in (five, many):
        assert abs(run["strip_time"] / run["strip_mass"] - 1.0) <= 0.2
