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
    """The same drawing, at the default K = 10, is served at least as well by 25 rovers as by 5.
    (Before each tick's plan moved only part of the way to the law's new plan, 25 rovers
    chattered in place and did worse here: 0.078 against 0.055 at 1,800 s.)"""
    five, many = walls_runs[5], walls_runs[25]
    print(f"K=10 TV 8x8: 5 agents {five['8x8']:.3f}, 25 agents {many['8x8']:.3f}")
    assert many["8x8"] <= five["8x8"]


@pytest.mark.xfail(strict=True, reason="known: on the whole field alike, 25 agents' visits form a lattice of period about "
                   "2 L / K that the K = 10 basis cannot see, and the walls get a third of their share")
def test_the_whole_field_alike_is_covered_no_worse_by_twenty_five_and_right_up_to_the_walls() -> None:
    """No drawing: every cell has the same share. 25 rovers must cover it no worse than 5, and
    the wall strip must get its share. Today neither holds (TV 8x8 0.111 against 0.075 at
    600 s, 0.141 against 0.056 at 1,800 s; the 4 % strip 0.04-0.05 of the time for 0.15 of the
    mass): this test fails until the law mends it, and then fails again as an unexpected pass,
    to be made a plain test."""
    scn = suite_scenario("uniform")
    five, many = (measure_run(scn, n, scn.seed, 600.0) for n in (5, 25))
    print(f"uniform, K=10 TV 8x8: 5 agents {five['8x8']:.3f}, 25 agents {many['8x8']:.3f}; "
          f"4 % strip {five['strip_time']:.3f} / {many['strip_time']:.3f} of the time for {five['strip_mass']:.3f}")
    assert many["8x8"] <= five["8x8"]
    assert min(five["strip_time"], many["strip_time"]) >= 0.8 * five["strip_mass"]
