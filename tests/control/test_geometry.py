"""``control.geometry``: the one point-in-polygon test, outline checks and growing, and that
the planner, the configuration and the scenario files use them.

The inside test's oracle is matplotlib's point-in-polygon, an independent implementation."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as PolygonPath

from rover_agent import config, config_file, config_types
from rover_agent.control import geometry
from rover_agent.control.planner import inside, obstacle_map
from rover_agent.sim.scenario import Region


def random_outline(rng: np.random.Generator, centre: tuple[float, float] = (50.0, 50.0)) -> np.ndarray:
    """A star-shaped polygon (simple, often concave) of 3-12 corners around ``centre``."""
    k = int(rng.integers(3, 13))
    ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, k))
    r = rng.uniform(2.0, 10.0, k)
    return np.stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)], axis=-1)


def test_grow_polygon_moves_every_wall_out_by_the_margin() -> None:
    square = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)]
    for poly in (square, square[::-1]):
        grown = np.array(geometry.grow_polygon(poly, 1.0))
        assert grown.min(axis=0) == pytest.approx([-1.0, -1.0]) and grown.max(axis=0) == pytest.approx([5.0, 5.0])


@pytest.mark.parametrize("clockwise", [False, True])
def test_each_grown_edge_lies_the_margin_out_along_its_normal(clockwise: bool) -> None:
    """A convex outline: edge i of the grown one is edge i moved out by m, whatever the winding."""
    ang = np.array([0.1, 1.3, 2.2, 3.4, 4.9])
    P = np.stack([10 + 5 * np.cos(ang), 10 + 5 * np.sin(ang)], axis=-1)
    if clockwise:
        P = P[::-1]
    m = 0.75
    G = np.array(geometry.grow_polygon(P, m))
    n = geometry.edge_normals(P) * (-1.0 if clockwise else 1.0)  # outward
    # Both ends of grown edge i sit m out along edge i's normal, from the line of edge i.
    np.testing.assert_allclose(np.sum((G - P) * n, axis=-1), m, rtol=1e-12)
    np.testing.assert_allclose(np.sum((np.roll(G, -1, axis=0) - np.roll(P, -1, axis=0)) * n, axis=-1), m, rtol=1e-12)
    assert geometry.grow_polygon(P, 0.0) == [(float(x), float(y)) for x, y in P]


def test_the_planners_graph_corners_are_the_grown_outline() -> None:
    """The planner pushes convex corners out by the clearance with the same mitre."""
    P = np.array([[20.0, 20.0], [40.0, 22.0], [35.0, 45.0], [18.0, 38.0]])
    for poly in (P, P[::-1]):
        omap = obstacle_map([poly], (100.0, 100.0), clearance=1.5)
        grown = np.array(geometry.grow_polygon(poly, 1.5))
        assert sorted(map(tuple, omap.corners)) == sorted(map(tuple, grown))


@pytest.mark.parametrize("seed", range(20))
def test_inside_polygon_agrees_with_matplotlib(seed: int) -> None:
    rng = np.random.default_rng(seed)
    P = random_outline(rng)
    pts = rng.uniform(38.0, 62.0, (3000, 2))
    np.testing.assert_array_equal(geometry.inside_polygon(pts, P), PolygonPath(P).contains_points(pts))
    np.testing.assert_array_equal(geometry.inside_polygon(pts, P[::-1]), geometry.inside_polygon(pts, P))
    assert geometry.inside_polygon(pts.reshape(30, 100, 2), P).shape == (30, 100)


def test_nan_points_are_outside_and_a_corner_ray_counts_once() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    diamond = np.array([[1.0, 0.0], [2.0, 1.0], [1.0, 2.0], [0.0, 1.0]])
    assert not geometry.inside_polygon(np.array([np.nan, 1.0]), square)
    assert geometry.inside_polygon(np.array([1.0, 1.0]), diamond)  # the ray runs through the corner (2, 1)
    assert not geometry.inside_polygon(np.array([-1.0, 1.0]), diamond)  # it passes (0, 1) and (2, 1)


def test_inside_edges_is_any_of_the_outlines_and_is_the_planners_test() -> None:
    rng = np.random.default_rng(3)
    outlines = [random_outline(rng, (25.0, 25.0)), random_outline(rng, (70.0, 40.0)), random_outline(rng, (40.0, 75.0))]
    omap = obstacle_map(outlines, (100.0, 100.0))
    pts = rng.uniform(0.0, 100.0, (5000, 2))
    expected = np.any([geometry.inside_polygon(pts, P) for P in outlines], axis=0)
    assert expected.sum() > 50
    np.testing.assert_array_equal(inside(omap, pts), expected)
    np.testing.assert_array_equal(geometry.inside_edges(pts, omap.edge_a, omap.edge_b, omap.edge_poly, 3), expected)
    assert not geometry.inside_edges(pts, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64), 0).any()


def test_signed_area_is_positive_counter_clockwise() -> None:
    square = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.0), (0.0, 2.0)]
    assert geometry.signed_area2(square) == 12.0
    assert geometry.signed_area2(square[::-1]) == -12.0


@pytest.mark.parametrize(("points", "problem"), [
    ([(1, 1), (2, 2)], "a polygon needs at least 3 vertices, got 2"),
    ([(1, 1), (2, 2), 3], "vertex 2 must be a pair of numbers"),
    ([(1, 1), (2, float("nan")), (3, 1)], "vertex 1 is not finite"),
    ([(1, 1), (20, 1), (1, 5)], "vertex 1 at (20.0, 1.0) m lies outside the 10 x 10 m field"),
    ([(1, 1), (1, 1), (5, 1), (1, 5)], "vertex 1 repeats vertex 0"),
    ([(1, 1), (5, 5), (5, 1), (1, 5)], "the polygon crosses itself (edges 0 and 2)"),
    ([(1, 1), (2, 2), (3, 3)], "the polygon has zero area"),
    ([(1, 1), (5, 1), (5, 5), (1, 5)], None),
])
def test_polygon_problem_names_what_is_wrong(points: list, problem: str | None) -> None:
    assert geometry.polygon_problem(points, (10.0, 10.0)) == problem
    assert config_types.polygon_problem(points, (10.0, 10.0)) == problem


def test_the_vertex_limit_is_the_configurations() -> None:
    ang = np.linspace(0.0, 2.0 * np.pi, config_types.MAX_OBSTACLE_VERTICES + 1, endpoint=False)
    many = [(float(50 + 10 * np.cos(a)), float(50 + 10 * np.sin(a))) for a in ang]
    assert geometry.polygon_problem(many, (100.0, 100.0)) is None
    assert config_types.polygon_problem(many, (100.0, 100.0)) == (
        f"a polygon has at most {config_types.MAX_OBSTACLE_VERTICES} vertices, got {config_types.MAX_OBSTACLE_VERTICES + 1}")


def test_a_scenarios_polygon_region_uses_the_same_inside_test() -> None:
    rng = np.random.default_rng(9)
    P = random_outline(rng)
    region = Region("r", "polygon", {"points": [tuple(p) for p in P]})
    pts = rng.uniform(38.0, 62.0, (40, 50, 2))
    pts[0, :5] = np.nan
    np.testing.assert_array_equal(region.contains(pts), geometry.inside_polygon(pts, P))
    assert not region.contains(pts)[0, :5].any()


def test_the_configuration_refuses_a_home_inside_a_building() -> None:
    f = config.RoverConfig().field
    corners = [f.to_geodetic([x, y]) for x, y in ((10.0, 10.0), (30.0, 10.0), (30.0, 30.0), (10.0, 30.0))]
    home = f.to_geodetic([20.0, 20.0])
    building = [{"id": "hall", "polygon": [[float(a), float(b)] for a, b in corners]}]
    with pytest.raises(config.ConfigError, match="home point lies inside 'hall'"):
        config_file.load_config(None, {"obstacles": building, "home_lat": float(home[0]), "home_lon": float(home[1])})
    elsewhere = f.to_geodetic([50.0, 50.0])
    cfg = config_file.load_config(None, {"obstacles": building, "home_lat": float(elsewhere[0]),
                                    "home_lon": float(elsewhere[1])})
    assert len(cfg.obstacles) == 1
