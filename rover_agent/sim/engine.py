"""The batched scenario simulator: N agents in one process, the daemon's control step.

Each tick is ``control.step.team_step``, the tick the daemon's ``decide`` is part of. Every
live agent fuses the c_k it has *heard* (not the truth): agents publish their state at the
gossip rate with a per-agent phase, each publication arrives after the gossip delay or is
lost, and a peer silent for longer than the dropout time leaves the fusion. Disabled agents
stop moving and publishing; their last words age out like a lost rover's. Events (target
changes, markers, disabling a region's agents) happen at their times; a simple range sensor
detects tags and markers that must be found.

With obstacles (or ``[planner] enabled``) the local planner (``control.planner``) sits
between controller and integrator: each agent's plan becomes a velocity that enters no
building and keeps the other rovers (true positions and last velocities, the k nearest)
outside the safety radius; the target is cut to the ground the agents can reach from
where they start (``reachable.reachable_target``) and renormalised. Unicycle agents get
(speed, turn rate) commands checked on the path they drive.

Simplification, stated: a lost publication is lost for every receiver at once (one radio
burst), so all live agents hear the same table. That keeps fusion O(N K^2) per tick instead
of O(N^2 K^2) and still exercises delay, loss and dropout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..control import (
    Basis,
    ControllerConfig,
    CoverageStats,
    ErgodicController,
    Marker,
    compose,
    coverage_coefficients,
    drawing_density,
    ergodic_metric,
    grid_coefficients,
    normalize_metric,
    reconstruct,
    start_stats,
    validate_density,
)
from ..control.detour import no_detour
from ..control.planner import (
    ObstacleMap,
    PlannerConfig,
    obstacle_map,
)
from ..control.planner import inside as inside_obstacle
from ..control.reachable import reachable_mask, reachable_target
from ..control.step import Avoidance, HeardTable, TeamState, team_step
from .scenario import MarkerSpec, Scenario, TargetSpec

FloatArray = NDArray[np.float64]


@dataclass
class SimResult:
    """What one run of a scenario at one swarm size produced (sampled once per second)."""

    scenario: str
    n_agents: int
    t: FloatArray  # (T,)
    positions: FloatArray  # (T, N, 2), NaN while disabled
    metric: FloatArray  # (T,) team ergodic metric against the explorers' target
    normalized: FloatArray  # (T,)
    region_fractions: dict[str, FloatArray]  # name -> (T,) share of live agents inside
    time_fractions: dict[str, float]  # name -> share of live agent-time inside over the run
    region_mass: dict[str, float]  # name -> target mass inside (final target)
    detections: FloatArray  # (T,) distinct tags detected so far
    target_grid: FloatArray  # (H, W) final explorers' target density, row 0 north
    phik_start: FloatArray
    phik_end: FloatArray
    coverage_start: FloatArray  # team c_k at the first sample
    coverage_end: FloatArray
    field_m: tuple[float, float]
    roles: list[str]
    events: list[dict[str, object]] = field(default_factory=list)
    wall_s: float = 0.0
    min_separation: float = float("inf")  # closest two rover centres ever came (planner runs only)
    obstacle_entries: int = 0  # agent-ticks that ended inside a building (planner runs only)
    obstacles: list[FloatArray] = field(default_factory=list)  # building outlines (P_i, 2), field metres
    unreachable: NDArray[np.bool_] | None = None  # (H, W) target cells no agent can reach (None: all can)
    target_since_s: float = 0.0  # when the final target came into force


def _drawing_grid(scn: Scenario, spec: TargetSpec) -> FloatArray:
    if spec.grid is not None:
        g = validate_density(spec.grid, name="target grid")
        return g / g.sum()
    if not spec.attract and not spec.repel:
        W, H = scn.grid
        return np.full((H, W), 1.0 / (W * H))
    return drawing_density(scn.mask(spec.attract), scn.mask(spec.repel), seed=scn.seed, smooth_cells=spec.smooth_cells)


def _free_start(scn: Scenario, omap: ObstacleMap, pos: FloatArray, rng: np.random.Generator) -> FloatArray:
    """Start positions redrawn (in the start area) until none is inside a building."""
    for _ in range(1000):
        bad = inside_obstacle(omap, pos)
        if not bad.any():
            return pos
        k = int(bad.sum())
        pos[bad] = np.column_stack([rng.uniform(*scn.start_x, k), rng.uniform(*scn.start_y, k)])
    raise ValueError("agents.start: the start area lies inside the obstacles")


def _inverted(spec: TargetSpec, grid: FloatArray) -> TargetSpec:
    if spec.grid is None and (spec.attract or spec.repel):
        return TargetSpec(attract=spec.repel, repel=spec.attract, smooth_cells=spec.smooth_cells)
    flipped = grid.max() - grid
    if not np.any(flipped > 0):  # a uniform target inverts to itself
        flipped = np.ones_like(grid)
    return TargetSpec(grid=flipped, smooth_cells=spec.smooth_cells)


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
_memory_kept = False


def _keep_freed_memory() -> None:
    """Let the C allocator keep freed blocks of up to 32 MB instead of returning them at once.

    Every tick makes the same few dozen temporaries of about a megabyte (a thousand agents'
    K x K tables, the rollout's trigonometry). By default glibc serves blocks that large
    from fresh mappings, or trims them off the heap when freed, so each tick pays for page
    faults on memory it had a moment before; at 1,000 agents that was about a seventh of
    the run. Kept, the blocks are reused. A process setting, done once; nothing happens
    where the C library has no ``mallopt``.
    """
    global _memory_kept
    if _memory_kept:
        return
    _memory_kept = True
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)
        libc.mallopt(_M_TRIM_THRESHOLD, 256 << 20)
    except (OSError, AttributeError):  # not glibc
        pass


class _Gossip:
    """The heard table every live agent shares: the last arrived state of each agent."""

    def __init__(self, n: int, K: int, scn: Scenario, rng: np.random.Generator) -> None:
        self.rate = scn.gossip_rate_hz
        self.delay = scn.gossip_delay_s
        self.loss = scn.gossip_loss
        self.dropout = scn.dropout_s
        self.phase = rng.uniform(0.0, 1.0, n)  # fraction of a period
        self.rng = rng
        self.ck = np.zeros((n, K, K))
        self.duration = np.zeros(n)
        self.pos = np.zeros((n, 2))
        self.vel = np.zeros((n, 2))
        self.delta = np.zeros((n, K, K))  # each sender's forecast, made on arrival
        self.sent = np.full(n, -np.inf)
        self.heard = np.full(n, -np.inf)
        self.pending: list[tuple[float, NDArray[np.int64], FloatArray, FloatArray, FloatArray, FloatArray, float]] = []

    def forget(self) -> None:
        """After a target change the old statistics describe another target."""
        self.heard[:] = -np.inf
        self.pending.clear()

    def publish(self, t: float, dt: float, alive: NDArray[np.bool_], stats: CoverageStats,
                pos: FloatArray, vel: FloatArray) -> None:
        """The live agents whose publication falls in this tick send their state."""
        ticks_before = np.floor((t - dt) * self.rate + self.phase)
        ticks_now = np.floor(t * self.rate + self.phase)
        who = np.flatnonzero(alive & (ticks_now > ticks_before) & (stats.duration > 0))
        if who.size and self.loss > 0:
            who = who[self.rng.random(who.size) >= self.loss]
        if who.size:
            dur = stats.duration[who]
            ck = stats.integral[who] / dur[:, None, None]
            self.pending.append((t + self.delay, who, ck, dur.copy(), pos[who].copy(), vel[who].copy(), t))

    def deliver(self, t: float, ctrl: ErgodicController) -> None:
        """Arrivals due by ``t`` replace what was heard of their senders.

        A sender's forecast (how it will move its c_k over the horizon) is worked out once, on
        arrival, from where it said it was and how fast it said it moved (``step.HeardTable``),
        not again at every control tick: one table serves thousands of agents, and a few
        arrivals per tick cost far less than forecasting every row every tick. A rover forecasts
        its few teammates at every tick instead, carried on by their age (``step.PeerTable``);
        ``control.step`` says why each does what it does.
        """
        keep = []
        for item in self.pending:
            due, who, ck, dur, pos, vel, sent = item
            if due <= t + 1e-9:
                self.ck[who], self.duration[who], self.pos[who], self.vel[who] = ck, dur, pos, vel
                self.sent[who] = sent
                self.heard[who] = t
                self.delta[who] = ctrl.peer_forecast(pos, vel, ck, dur)
            else:
                keep.append(item)
        self.pending = keep

    def fresh(self, t: float) -> NDArray[np.bool_]:
        return (t - self.heard) <= self.dropout


@dataclass
class _Active:
    """The target in force and the statistics gathered since it came into force."""

    grid: FloatArray = field(default_factory=lambda: np.zeros((1, 1)))
    phi: FloatArray = field(default_factory=lambda: np.zeros((1, 1)))
    phi_agents: FloatArray = field(default_factory=lambda: np.zeros((1, 1, 1)))  # (N, K, K), or (K, K) shared
    stats: CoverageStats = field(default_factory=lambda: CoverageStats(np.zeros((0, 1, 1)), np.zeros(0), np.zeros((0, 2))))
    top: float | None = None
    since: float = 0.0


def run_scenario(
    scn: Scenario,
    n_agents: int,
    *,
    duration_s: float | None = None,
    progress: Callable[[float], None] | None = None,
    stats_dtype: type | None = None,
) -> SimResult:
    """Run ``scn`` with ``n_agents`` for ``duration_s`` (default: the scenario's)."""
    import time

    wall0 = time.perf_counter()
    _keep_freed_memory()
    duration = scn.duration_s if duration_s is None else duration_s
    rng = np.random.default_rng(scn.seed)
    basis = Basis(scn.field_m, K=scn.K)
    cfg = ControllerConfig(
        dt=scn.dt, horizon=scn.horizon, horizon_dt=scn.horizon_dt, max_speed=scn.max_speed, dynamics=scn.dynamics
    )
    ctrl = ErgodicController(basis, cfg)
    dtype = stats_dtype or (np.float32 if n_agents >= 200 else np.float64)
    n = n_agents
    roles = ["dd_blocker" if i < min(scn.dd_blockers, n) else "explorer" for i in range(n)]
    blocker = np.array([r == "dd_blocker" for r in roles])

    pos = np.column_stack([rng.uniform(*scn.start_x, n), rng.uniform(*scn.start_y, n)])
    pos = np.clip(pos, 0.0, scn.field_m)
    omap: ObstacleMap | None = None
    reachable: NDArray[np.bool_] | None = None
    pcfg = PlannerConfig()
    if scn.planner:
        omap = obstacle_map([o.polygon() for o in scn.obstacles], scn.field_m, scn.clearance_m)
        pcfg = PlannerConfig(safety_radius=scn.safety_radius_m, clearance=scn.clearance_m)
        pos = _free_start(scn, omap, pos, rng)
        if not omap.empty:
            reachable = reachable_mask(omap, scn.cell_centres(), pos)
    x = pos if scn.dynamics == "single_integrator" else np.column_stack([pos, rng.uniform(-np.pi, np.pi, n)])
    alive = np.ones(n, dtype=bool)
    velocity = np.zeros((n, 2))
    plan = ctrl.initial_plan(n)
    gossip = _Gossip(n, basis.K, scn, rng)

    tags = np.zeros((0, 2))
    if scn.tags_count:
        L = np.asarray(scn.field_m)
        inside_n = round(scn.tags_inside * scn.tags_count) if scn.tags_region else 0
        pts = [rng.uniform(0, 1, (scn.tags_count - inside_n, 2)) * L]
        if inside_n:
            reg = scn.regions[scn.tags_region]  # type: ignore[index]
            found: list[FloatArray] = []
            while sum(len(f) for f in found) < inside_n:
                cand = rng.uniform(0, 1, (4 * inside_n, 2)) * L
                found.append(cand[reg.contains(cand)])
            pts.append(np.concatenate(found)[:inside_n])
        tags = np.concatenate(pts)
    tag_seen = np.zeros(len(tags), dtype=bool)

    spec = scn.target
    pending_markers = sorted(scn.markers, key=lambda m: m.at_s)
    known: list[Marker] = []
    hidden: list[MarkerSpec] = []
    events = list(scn.events)
    log: list[dict[str, object]] = []

    state = _Active()

    def apply_target() -> None:
        grid = _drawing_grid(scn, spec)
        if reachable is not None:
            grid = reachable_target(grid, reachable)
        drawing = grid_coefficients(grid, basis)
        phi_explorer = compose(basis, drawing, known, role="explorer")
        phi_blocker = compose(basis, drawing, known, role="dd_blocker")
        state.grid = grid
        state.phi = phi_explorer
        # One (K, K) target when every agent steers by it: no (N, K, K) copy to read each tick.
        state.phi_agents = np.where(blocker[:, None, None], phi_blocker, phi_explorer) if blocker.any() else phi_explorer
        state.stats = start_stats(basis, x[:, :2])
        state.top = None
        gossip.forget()

    def reveal(m: MarkerSpec, t: float, how: str) -> None:
        known.append(Marker(m.kind, m.x, m.y, m.weight))
        log.append({"t": round(t, 3), "event": f"marker {m.kind} at ({m.x:.0f}, {m.y:.0f}) {how}"})

    while pending_markers and pending_markers[0].at_s <= 0.0:
        m = pending_markers.pop(0)
        (hidden.append(m) if m.found_by_sensor else reveal(m, 0.0, "known"))
    apply_target()
    phi_start = state.phi.copy()

    steps = round(duration / cfg.dt)
    sample_every = max(1, round(1.0 / cfg.dt))
    L = np.asarray(scn.field_m)
    names = list(scn.regions)
    ts, xs, es, ns, dets = [], [], [], [], []
    fractions: dict[str, list[float]] = {k: [] for k in names}
    inside_time = dict.fromkeys(names, 0.0)
    alive_time = 0.0
    coverage_start = None
    range2 = scn.sensor_range_m**2
    min_gap, entries = float("inf"), 0
    detour = no_detour(n)
    agent_rows = np.arange(n)  # agent i publishes in row i of the gossip table

    for step in range(steps):
        t = step * cfg.dt
        changed = False
        while events and events[0].at_s <= t + 1e-9:
            ev = events.pop(0)
            if ev.action == "set_target" and ev.target is not None:
                spec = ev.target
                changed = True
            elif ev.action == "invert_target":
                spec = _inverted(spec, state.grid)
                changed = True
            elif ev.action == "disable_agents" and ev.region is not None:
                hit = alive & scn.regions[ev.region].contains(x[:, :2])
                alive &= ~hit
                log.append({"t": round(t, 3), "event": f"disabled {int(hit.sum())} agents in {ev.region}"})
            elif ev.action == "add_marker" and ev.marker is not None:
                if ev.marker.found_by_sensor:
                    hidden.append(ev.marker)
                else:
                    reveal(ev.marker, t, "added")
                    changed = True
            if ev.action in ("set_target", "invert_target"):
                log.append({"t": round(t, 3), "event": ev.action})
        while pending_markers and pending_markers[0].at_s <= t + 1e-9:
            m = pending_markers.pop(0)
            if m.found_by_sensor:
                hidden.append(m)
            else:
                reveal(m, t, "known")
                changed = True
        if hidden and step % sample_every == 0:
            for m in list(hidden):
                d2 = np.sum((x[alive, :2] - [m.x, m.y]) ** 2, axis=1)
                if d2.size and d2.min() <= range2:
                    hidden.remove(m)
                    reveal(m, t, "found")
                    changed = True
        if changed:
            apply_target()
            state.since = t

        gossip.deliver(t, ctrl)
        # Agent i's own (older) publication is row i of the shared table; fusion swaps it
        # for the agent's current c_k. Forecasts were made on arrival (``_Gossip.deliver``).
        heard = HeardTable(gossip.ck, gossip.fresh(t) & (gossip.sent > -np.inf), agent_rows, gossip.delta)
        avoidance = None if omap is None else Avoidance(omap, pcfg, detour)
        everyone = bool(alive.all())  # until agents are disabled: no masks to apply or gather by
        team, decision = team_step(ctrl, TeamState(x, plan, state.stats, velocity), state.phi_agents, heard,
                                   avoidance, alive=None if everyone else alive, stats_dtype=dtype)
        x, plan, stats, velocity = team.x, team.plan, team.stats, team.velocity
        if decision.detour is not None:
            detour = decision.detour
        state.stats = stats
        if omap is not None:
            if n > 1:
                gap = np.linalg.norm(x[:, None, :2] - x[None, :, :2], axis=-1)
                gap[np.arange(n), np.arange(n)] = np.inf
                min_gap = min(min_gap, float(gap.min()))
            entries += int(inside_obstacle(omap, x[alive, :2]).sum())
        gossip.publish(t + cfg.dt, cfg.dt, alive, stats, x[:, :2], velocity)

        live_pos = x[:, :2] if everyone else x[alive, :2]
        alive_time += live_pos.shape[0] * cfg.dt
        for k in names:
            inside_time[k] += float(scn.regions[k].contains(live_pos).sum()) * cfg.dt
        if (step + 1) % sample_every == 0:
            if len(tags) and live_pos.size:
                open_tags = np.flatnonzero(~tag_seen)
                if open_tags.size:
                    d2 = np.sum((tags[open_tags, None, :] - live_pos[None, :, :]) ** 2, axis=-1)
                    tag_seen[open_tags[d2.min(axis=1) <= range2]] = True
            c_team = coverage_coefficients(basis, stats)[alive].mean(axis=0) if alive.any() else np.zeros(basis.shape)
            if coverage_start is None:
                coverage_start = c_team
            e = float(ergodic_metric(c_team, state.phi, basis.lam))
            v, state.top = normalize_metric(e, state.top)
            ts.append(t + cfg.dt)
            xs.append(np.where(alive[:, None], x[:, :2], np.nan))
            es.append(e)
            ns.append(v)
            dets.append(float(tag_seen.sum()))
            for k in names:
                fractions[k].append(float(scn.regions[k].contains(live_pos).mean()) if live_pos.size else 0.0)
            if progress is not None:
                progress((step + 1) / steps)

    grid = state.grid
    if known:
        # Markers live in coefficient space; show what the explorers steer by.
        W, H = scn.grid
        grid = np.maximum(reconstruct(state.phi, basis, W, H), 0.0)
        grid /= grid.sum()
    centres = scn.cell_centres()
    region_mass = {k: float(grid[scn.regions[k].contains(centres)].sum() / grid.sum()) for k in names}
    c_end = coverage_coefficients(basis, state.stats)[alive].mean(axis=0) if alive.any() else np.zeros(basis.shape)
    return SimResult(
        scenario=scn.name,
        n_agents=n,
        t=np.array(ts),
        positions=np.array(xs),
        metric=np.array(es),
        normalized=np.array(ns),
        region_fractions={k: np.array(v) for k, v in fractions.items()},
        time_fractions={k: (inside_time[k] / alive_time if alive_time else 0.0) for k in names},
        region_mass=region_mass,
        detections=np.array(dets),
        target_grid=grid,
        phik_start=phi_start,
        phik_end=state.phi.copy(),
        coverage_start=coverage_start if coverage_start is not None else np.zeros(basis.shape),
        coverage_end=c_end,
        field_m=scn.field_m,
        roles=roles,
        events=log,
        wall_s=time.perf_counter() - wall0,
        min_separation=min_gap,
        obstacle_entries=entries,
        obstacles=[o.polygon() for o in scn.obstacles],
        unreachable=None if reachable is None else ~reachable,
        target_since_s=state.since,
    )
