"""The local planner: safe steps from random states, and its pieces against plain geometry.

The oracles here are independent of the planner's own geometry: matplotlib's point-in-polygon
on points sampled densely along each step, and rover distances sampled densely over the tick.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as PolygonPath

from rover_agent.control.detour import first_waypoint
from rover_agent.control.planner import (
    PlannerConfig,
    benchmark_case,
    closest_approach,
    inside,
    keep_right,
    nearest_neighbours,
    obstacle_map,
    plan_velocity,
    segments_blocked,
    time_to_collision,
)

L = np.array([100.0, 100.0])
DT, HORIZON_DT, SPEED = 0.1, 1.0, 2.0


def random_buildings(rng: np.random.Generator) -> list[np.ndarray]:
    """Three to six buildings: axis-aligned rectangles and rotated regular polygons."""
    polys = []
    for _ in range(rng.integers(3, 7)):
        c = rng.uniform(10, 90, 2)
        if rng.random() < 0.5:
            w, h = rng.uniform(4, 25, 2)
            polys.append(np.array([[c[0] - w / 2, c[1] - h / 2], [c[0] + w / 2, c[1] - h / 2],
                                   [c[0] + w / 2, c[1] + h / 2], [c[0] - w / 2, c[1] + h / 2]]))
        else:
            k = int(rng.integers(3, 9))
            a = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(k) / k
            polys.append(c + rng.uniform(3, 12) * np.stack([np.cos(a), np.sin(a)], axis=-1))
    return polys


def in_any(polys: list[np.ndarray], pts: np.ndarray) -> np.ndarray:
    out = np.zeros(len(pts), dtype=bool)
    for p in polys:
        out |= PolygonPath(p).contains_points(pts)
    return out


def random_states(rng: np.random.Generator, polys: list[np.ndarray], n: int, cfg: PlannerConfig):  # type: ignore[no-untyped-def]
    """n agents outside the buildings (a third of them hugging a wall), random plans, neighbours.

    Each neighbour moves at a known velocity (top speed at most) and starts far enough away
    that standing still is safe: |p_j - x| >= r + |v_j| dt. Every state then has a safe step.
    """
    x = np.empty((n, 2))
    filled = 0
    while filled < n:
        if rng.random() < 0.35:  # just outside an edge
            p = polys[rng.integers(len(polys))]
            i = rng.integers(len(p))
            a, b = p[i], p[(i + 1) % len(p)]
            e = b - a
            normal = np.array([e[1], -e[0]]) / np.linalg.norm(e)
            cand = a + rng.uniform(0.05, 0.95) * e + rng.choice([-1, 1]) * rng.uniform(0.01, 0.5) * normal
        else:
            cand = rng.uniform(0, 100, 2)
        if np.all((cand >= 0) & (cand <= L)) and not in_any(polys, cand[None])[0]:
            x[filled] = cand
            filled += 1
    heading = rng.uniform(0, 2 * np.pi, (n, 1))
    wobble = np.cumsum(rng.normal(0, 0.3, (n, 15)), axis=1)
    speed = rng.uniform(0.2, 1.0, (n, 1)) * SPEED
    plan = speed[..., None] * np.stack([np.cos(heading + wobble), np.sin(heading + wobble)], axis=-1)
    M = 6
    pos = np.full((n, M, 2), np.nan)
    vel = np.full((n, M, 2), np.nan)
    for i in range(n):
        for j in range(rng.integers(0, M + 1)):
            v = rng.normal(0, 1, 2)
            v *= rng.uniform(0, SPEED) / np.linalg.norm(v)
            while True:
                p = x[i] + rng.uniform(-6, 6, 2)
                if np.linalg.norm(p - x[i]) >= cfg.safety_radius + np.linalg.norm(v) * DT:
                    break
            pos[i, j], vel[i, j] = p, v
    return x, plan, pos, vel


def test_no_commanded_step_enters_a_building_or_a_rover_disc_over_1000_states() -> None:
    rng = np.random.default_rng(2024)
    cfg = PlannerConfig(safety_radius=1.5)
    s = np.linspace(0.0, 1.0, 41)
    checked, deflected = 0, 0
    for _ in range(20):
        polys = random_buildings(rng)
        omap = obstacle_map(polys, L, clearance=1.0)
        x, plan, pos, vel = random_states(rng, polys, 50, cfg)
        detour = np.where(rng.random((50, 1)) < 0.3, rng.uniform(0, 100, (50, 2)), np.nan)  # some mid-detour
        u, _ = plan_velocity(omap, x, plan, pos, vel, dt=DT, horizon_dt=HORIZON_DT, max_speed=SPEED,
                             detour=detour, cfg=cfg)
        assert u.shape == (50, 2) and np.all(np.isfinite(u))
        assert np.all(np.linalg.norm(u, axis=1) <= SPEED + 1e-9)
        deflected += int(np.sum(np.linalg.norm(u - plan[:, 0], axis=1) > 1e-9))
        for i in range(50):
            along = x[i] + s[:, None] * u[i] * DT  # the step, sampled every 1/40 of it
            assert np.all((along >= 0) & (along <= L)), f"step leaves the field at {x[i]}"
            assert not in_any(polys, along).any(), f"step from {x[i]} with {u[i]} enters a building"
            here = np.all(np.isfinite(pos[i]), axis=1)
            if here.any():
                # Rover j at p_j + v_j t, agent at x + u t, t in [0, dt].
                t = s[:, None, None] * DT
                gap = np.linalg.norm((pos[i][here] + vel[i][here] * t) - (x[i] + u[i] * t), axis=-1)
                assert gap.min() >= cfg.safety_radius - 1e-9, f"agent {i} comes within {gap.min():.3f} m"
            checked += 1
    assert checked == 1000
    assert deflected > 100  # the states really did make the planner work


def test_free_field_and_no_neighbours_leave_the_controller_untouched() -> None:
    omap = obstacle_map([], L)
    plan = np.random.default_rng(0).uniform(-1.4, 1.4, (30, 15, 2))
    x = np.random.default_rng(1).uniform(20, 80, (30, 2))
    u, detour = plan_velocity(omap, x, plan, np.zeros((30, 0, 2)), np.zeros((30, 0, 2)), dt=DT, horizon_dt=HORIZON_DT,
                              max_speed=SPEED)
    assert np.isnan(detour).all()
    np.testing.assert_allclose(u, plan[:, 0])


def test_neighbours_that_cannot_meet_the_rover_leave_the_controller_untouched() -> None:
    """Rovers too far to come within the planning radius during the look-ahead, whatever this
    one does (``could_meet``), change nothing: the command is the controller's, bit for bit."""
    rng = np.random.default_rng(4)
    omap = obstacle_map([], L)
    n = 20
    plan = rng.uniform(-1.4, 1.4, (n, 15, 2))
    x = rng.uniform(40, 60, (n, 2))
    ang = rng.uniform(0, 2 * np.pi, (n, 5))
    # 30 m away, closing at most 2 m/s: 6 m (each rover at top speed) in a 3 s look-ahead.
    pos = x[:, None, :] + 30.0 * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    vel = rng.uniform(-1.4, 1.4, (n, 5, 2)) * 0.7
    u, _ = plan_velocity(omap, x, plan, pos, vel, dt=DT, horizon_dt=HORIZON_DT, max_speed=SPEED)
    assert np.array_equal(u, plan[:, 0])


@pytest.mark.parametrize("dynamics", ["single_integrator", "unicycle"])
def test_a_batch_of_agents_gets_the_commands_each_would_get_alone(dynamics: str) -> None:
    """Agents are independent in the dynamic window: scoring a batch (some preferences win
    outright, the others are scored again with every candidate) gives each agent the
    command it gets when planned on its own, bit for bit, neighbours near or absent."""
    rng = np.random.default_rng(8)
    omap = obstacle_map([np.array([[30.0, 30.0], [40.0, 30.0], [40.0, 40.0], [30.0, 40.0]])], L)
    n, m = 40, 6
    x = rng.uniform(25, 45, (n, 2))
    x = x[~inside(omap, x)]
    n = len(x)
    if dynamics == "unicycle":
        x = np.column_stack([x, rng.uniform(-np.pi, np.pi, n)])
        plan = np.stack([rng.uniform(-1, 1, (n, 15)) * SPEED, rng.uniform(-1.5, 1.5, (n, 15))], axis=-1)
    else:
        plan = rng.normal(0.0, 1.0, (n, 15, 2)) * SPEED
    pos = x[:, None, :2] + rng.uniform(-4.0, 4.0, (n, m, 2))
    vel = rng.normal(0.0, 1.0, (n, m, 2))
    pos[rng.random((n, m)) < 0.2] = np.nan  # absent slots, as nearest_neighbours pads them

    def command(rows: slice) -> np.ndarray:
        return plan_velocity(omap, x[rows], plan[rows], pos[rows], vel[rows], dt=DT, horizon_dt=HORIZON_DT,
                             max_speed=SPEED, dynamics=dynamics)[0]

    batch = command(slice(None))
    alone = np.concatenate([command(slice(i, i + 1)) for i in range(n)])
    assert np.array_equal(batch, alone)
    assert not np.array_equal(batch, plan[:, 0])  # the neighbours did make the planner work


def test_keep_right_turns_one_agent_as_it_turns_it_in_a_batch() -> None:
    """A single agent's few neighbours take a plain-float path; it turns the preferences the
    batched form turns, to the same bits, and leaves the others as given."""
    rng = np.random.default_rng(11)
    n, m, radius = 400, 8, 1.4
    x = rng.uniform(20.0, 80.0, (n, 2))
    pos = x[:, None, :] + rng.uniform(-4.0, 4.0, (n, m, 2))
    pos[rng.random((n, m)) < 0.15] = np.nan
    v = rng.normal(0.0, 1.5, (n, 2))
    v[::37] = 0.0  # standing still: nothing to turn
    towards = pos[:, 0] - x  # aimed at a neighbour, so that many turn
    v[1::3] = np.where(np.isfinite(towards[1::3]), towards[1::3], v[1::3])
    batch = keep_right(x, v, pos, radius)
    alone = np.concatenate([keep_right(x[i:i + 1], v[i:i + 1], pos[i:i + 1], radius) for i in range(n)])
    assert np.array_equal(batch, alone)
    turned = np.any(batch != v, axis=1)
    assert 20 < turned.sum() < n - 20


def test_segment_and_inside_tests_match_matplotlib() -> None:
    rng = np.random.default_rng(5)
    polys = random_buildings(rng)
    omap = obstacle_map(polys, L)
    pts = rng.uniform(0, 100, (5000, 2))
    np.testing.assert_array_equal(inside(omap, pts), in_any(polys, pts))
    a, b = rng.uniform(0, 100, (400, 2)), rng.uniform(0, 100, (400, 2))
    dense = a[:, None] + np.linspace(0, 1, 400)[None, :, None] * (b - a)[:, None]
    touched = in_any(polys, dense.reshape(-1, 2)).reshape(400, 400).any(axis=1)
    blocked = segments_blocked(omap, a, b)
    # Dense sampling can miss a corner clipped by a hair; it can never see a crossing that is not there.
    assert not np.any(touched & ~blocked)
    assert np.mean(blocked != touched) < 0.01


def test_waypoint_goes_round_a_wall_by_the_shorter_side() -> None:
    wall = np.array([[45.0, 10.0], [55.0, 10.0], [55.0, 70.0], [45.0, 70.0]])
    omap = obstacle_map([wall], L, clearance=1.0)
    way, found = first_waypoint(omap, np.array([[20.0, 50.0]]), np.array([[80.0, 50.0]]))
    assert found[0]
    np.testing.assert_allclose(way[0], [44.0, 71.0], atol=1e-9)  # the north corner, grown by 1 m
    # A goal sealed inside a ring of buildings has no path.
    ring = [np.array([[30, 30], [70, 30], [70, 35], [30, 35]]), np.array([[30, 65], [70, 65], [70, 70], [30, 70]]),
            np.array([[30, 35], [35, 35], [35, 65], [30, 65]]), np.array([[65, 35], [70, 35], [70, 65], [65, 65]])]
    closed = obstacle_map([np.asarray(r, dtype=float) for r in ring], L)
    _, found = first_waypoint(closed, np.array([[10.0, 10.0]]), np.array([[50.0, 50.0]]))
    assert not found[0]


def test_closest_approach_and_time_to_collision_are_the_closed_forms() -> None:
    d = np.array([[5.0, 0.0]])
    w = np.array([[-10.0, 0.0]])
    assert closest_approach(d, w, 0.1)[0] == pytest.approx(4.0)
    assert closest_approach(d, w, 1.0)[0] == pytest.approx(0.0)
    assert time_to_collision(d, w, 1.0)[0] == pytest.approx(0.4)
    assert time_to_collision(d, -w, 1.0)[0] == np.inf
    assert time_to_collision(np.array([[0.5, 0.0]]), w, 1.0)[0] == 0.0


def test_nearest_neighbours_skip_self_and_pad_with_nan() -> None:
    p = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    pos, vel = nearest_neighbours(p, np.zeros((3, 2)), 4)
    assert pos.shape == (3, 2, 2)
    np.testing.assert_allclose(np.sort(pos[0, :, 0]), [1.0, 5.0])
    pos, _ = nearest_neighbours(p, np.zeros((3, 2)), 2, valid=[True, True, False])
    assert np.isnan(pos[0]).any(axis=1).sum() == 1


def test_the_benchmark_tick_detours_and_keeps_the_speed_limit() -> None:
    """The tick ``rover-agent bench`` times (its ``planner_tick_ms``; the budget was 5 ms):
    the same command every time, within the top speed, off the plan's line through the
    building and not into it. The time is printed, not asserted: a loaded machine misses any
    budget."""
    import time

    case = benchmark_case()
    first, detour = plan_velocity(**case)  # type: ignore[arg-type]
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        again, _ = plan_velocity(**case)  # type: ignore[arg-type]
        times.append(time.perf_counter() - t0)
        np.testing.assert_array_equal(again, first)
    speed = float(np.linalg.norm(first[0]))
    assert np.isfinite(first).all() and 0.0 < speed <= 2.0 + 1e-9
    x = np.asarray(case["x"], dtype=float)
    assert not inside(case["omap"], x[:, :2] + first * 0.1).any()  # type: ignore[arg-type]
    plan = np.asarray(case["plan"], dtype=float)
    assert not np.allclose(first[0], plan[0, 0]), "the plan's line runs into a building; the tick must leave it"
    print(f"planner tick median {np.median(times) * 1e3:.2f} ms over {len(times)}")


def test_reachable_ground_excludes_buildings_and_sealed_courtyards() -> None:
    from rover_agent.control.reachable import reachable_mask, reachable_target

    ring = [np.array([[30, 30], [70, 30], [70, 35], [30, 35]]), np.array([[30, 65], [70, 65], [70, 70], [30, 70]]),
            np.array([[30, 35], [35, 35], [35, 65], [30, 65]]), np.array([[65, 35], [70, 35], [70, 65], [65, 65]])]
    omap = obstacle_map([np.asarray(r, dtype=float) for r in ring], L)
    c = np.arange(100) + 0.5
    X, Y = np.meshgrid(c, 100 - c)
    centres = np.stack([X, Y], axis=-1)
    outside = reachable_mask(omap, centres, np.array([[10.0, 10.0]]))
    courtyard = (X > 35) & (X < 65) & (Y > 35) & (Y < 65)
    walls = inside(omap, centres)
    np.testing.assert_array_equal(outside, ~walls & ~courtyard)
    # From inside the courtyard it is the other way round.
    np.testing.assert_array_equal(reachable_mask(omap, centres, np.array([[50.0, 50.0]])), courtyard)
    # The reachable target: the operator's target on the reachable cells, renormalised.
    grid = np.where(courtyard, 3.0, 1.0)
    phi = reachable_target(grid, outside)
    assert phi.sum() == pytest.approx(1.0) and phi[~outside].sum() == 0.0
    np.testing.assert_allclose(phi[outside], 1.0 / outside.sum())


@pytest.mark.parametrize("dynamics", ["single_integrator", "unicycle"])
def test_a_crowded_team_running_the_planner_never_closes_below_the_safety_radius(dynamics: str) -> None:
    """Thirty rovers in a 30 m yard with a building, each wanting a random command every
    tick (speeds and turns change at will, so last velocities mislead): every pair that
    starts apart stays apart, all through 300 ticks."""
    from rover_agent.control import ControllerConfig, integrate

    rng = np.random.default_rng(11)
    yard = np.array([30.0, 30.0])
    omap = obstacle_map([np.array([[12.0, 12.0], [18.0, 12.0], [18.0, 18.0], [12.0, 18.0]])], yard)
    cfg = PlannerConfig(safety_radius=1.5)
    ctl = ControllerConfig(dt=DT, max_speed=SPEED, dynamics=dynamics)  # type: ignore[arg-type]
    grid = np.stack(np.meshgrid(np.arange(6), np.arange(6)), axis=-1).reshape(-1, 2) * 1.8 + 2.0
    grid = grid[~inside(omap, grid)][:30]
    x = grid if dynamics == "single_integrator" else np.column_stack([grid, rng.uniform(-np.pi, np.pi, len(grid))])
    vel = np.zeros((len(grid), 2))
    closest = np.inf
    for _ in range(300):
        if dynamics == "single_integrator":
            want = rng.normal(0.0, 1.0, (len(x), 15, 2)) * SPEED
        else:
            want = np.stack([rng.uniform(-1, 1, (len(x), 15)) * SPEED, rng.uniform(-1.5, 1.5, (len(x), 15))], axis=-1)
        pos, nv = nearest_neighbours(x, vel, cfg.neighbours)
        u, _ = plan_velocity(omap, x, want, pos, nv, dt=DT, horizon_dt=HORIZON_DT, max_speed=SPEED, cfg=cfg,
                             dynamics=dynamics, max_turn_rate=ctl.max_turn_rate)
        moved = integrate(x, u, ctl, yard)
        # Straight moves within the tick: the closest approach of every pair over it.
        a, b = x[:, None, :2] - x[None, :, :2], (moved[:, None, :2] - moved[None, :, :2]) - (x[:, None, :2] - x[None, :, :2])
        t = np.clip(-np.sum(a * b, axis=-1) / np.maximum(np.sum(b * b, axis=-1), 1e-12), 0.0, 1.0)
        gap = np.linalg.norm(a + t[..., None] * b, axis=-1)
        np.fill_diagonal(gap, np.inf)
        closest = min(closest, float(gap.min()))
        assert not inside(omap, moved[:, :2]).any()
        vel = (moved[:, :2] - x[:, :2]) / DT
        x = moved
    assert closest >= cfg.safety_radius - 1e-9, f"two rovers came within {closest:.3f} m"
    assert closest < cfg.safety_radius + 0.5  # they really were crowded
