"""Receding-horizon ergodic control, batched over a leading agent axis.

Each tick, for every agent j (independently: the law needs only what the team shares):

1. Rollout. Drive the warm-start plan u_h (h = 0..H-1, each held for a rollout step of
   ``horizon_dt`` seconds) forward from the agent's state: x_{h+1} = x_h + f(x_h, u_h) dt_h.
   The rollout really moves, and it looks ``H * horizon_dt`` seconds ahead (15 s by default)
   while the loop replans every control period ``dt``.
2. Predicted team statistics at the horizon's end: the agent's own part its sums with the
   horizon's time added and none of its rollout's visits, teammates' parts either held at
   their current c_k or, when their positions and velocities are known, forecast along a
   straight line (``peer_forecast``):
       c_own^pred = S / (D + H dt_h)
       c^pred     = c_team + (c_own^pred - c_own) / N_team + forecast of the others
   Forecasting teammates is what keeps agents that share c_k from herding: without it,
   every agent sees the same deficit and all of them chase it together. The rollout's own
   visits, dt_h sum_h F(x_{h+1}) in the numerator, are left out on purpose. Counted in, they
   make every point of the rollout repel every other through the modes' kernel,
   sum_k Lambda_k F_k(x) F_k(y), which has a bump at the mirror image of y beyond each wall as
   well as at y (F_k is even about the walls): a plan along a wall was pushed off it until
   path and image were about 0.4 L / (K - 1) apart, and a uniform target's 4 % wall strip got
   0.120 of five rovers' time for 0.154 of its mass (1,800 s, K = 16). Left out, the strip gets
   0.161, and TV 8x8 of the coverage suite falls for 10 of 14 shapes and team sizes (1 and 5
   agents) and rises by at most 0.006 (README, the coverage section). The horizon's time stays
   in: it weighs the agent's own history (-H dt_h c_own / (D + H dt_h), a push away from where
   it has been), and without it five agents did worse on the walls and two modes.
3. Running cost along the rollout: the ergodic term's gradient
       l_x(x_h) ~ sum_k Lambda_k (c_k^pred - phi_k) dF_k/dx(x_h)
   its scale left to the saturation of step 5 (a positive factor on l_x scales rho and
   cancels there), except against the barrier, where it is scaled to unit size over the
   horizon first. Walls (``walls``):
   - "reflect" (single integrator): the rollout is not clipped. F_k is even about each wall
     and 2 L_i periodic, so F_k at an unclipped point x equals F_k at its mirror image
     fold(x) inside the box: the prediction is that of an agent bouncing off the walls, and
     the chain rule turns the gradient's normal part over as the bounce does. Nothing keeps
     agents off the walls, so the strip along a wall is covered like the rest of the field.
     The returned plan is folded to match (step 6).
   - "barrier" (unicycle, which cannot bounce on the spot): the rollout is clipped to the
     box and a barrier Phi grows from 0 to ``barrier_weight`` across a margin inside each
     wall. The cosine basis has dF_k/dx_i = 0 on the walls, so the ergodic term alone cannot
     pull an agent off a wall it slides along; the barrier can.
4. Co-state, integrated backwards from rho_H = 0 (the discrete adjoint of the rollout):
       rho_h = rho_{h+1} + l_x(x_{h+1}) + (df/dx)^T rho_{h+1} dt_h
5. Control: u_h = -R^-1 h(x_h)^T rho_h, saturated to the vehicle's limits. R is set per tick
   so the strongest control over the horizon is exactly the top speed: the law is then the
   same whatever the field size, the elapsed time or the metric's scale.
   Single integrator: the new plan is a partial step from the warm start towards that control,
       u' = sat(u + a (sat(-rho) - u)),   a = ``plan_step``,
   with sat the same top-speed scaling. Each tick is one iteration of the plan's optimisation,
   and the full step (a = 1) overshoots: the rollout of plan A favours plan B and B's favours
   A, so the command reversed at nearly every tick (measured on the coverage suite's ring: the
   median angle between consecutive commands beyond 90 degrees for 5 agents and near 180
   for 25, whose net progress fell to a few per cent of the top speed). A plan the law keeps
   is kept by the partial step too, so the law's fixed points do not change; only the
   two-tick cycle goes.

6. Fold (reflecting walls): an agent whose first control would carry it out of the box within
   one control period turns that axis of its whole plan over. By the symmetry of step 3 the
   folded plan has the same cost, and the command it starts with points back into the field:
   the agent bounces as its rollout did, and no command leaves the box.

The first control is applied for one control period; the sequence, advanced by that period,
warm-starts the next tick.

Single integrator: x = (east, north), u = (v_east, v_north), h = I, df/dx = 0.
Unicycle (differential drive): x = (east, north, heading), u = (speed, turn rate),
h(x) = [[cos th, 0], [sin th, 0], [0, 1]].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis
from .ergodic import CoverageStats, coverage_coefficients

FloatArray = NDArray[np.float64]
Dynamics = Literal["single_integrator", "unicycle"]
Walls = Literal["reflect", "barrier"]


@dataclass(frozen=True)
class ControllerConfig:
    """Tuning of the ergodic controller; speeds in metres (or box units) per second."""

    dt: float = 0.1  # control period, seconds
    horizon: int = 15  # rollout steps
    horizon_dt: float = 1.0  # seconds per rollout step
    max_speed: float = 1.0
    max_turn_rate: float = 1.5  # rad/s, unicycle only
    dynamics: Dynamics = "single_integrator"
    walls: Walls | None = None  # None: "reflect" for the single integrator, "barrier" for the unicycle
    barrier_margin: float = 0.04  # fraction of the shorter side where the barrier acts ("barrier" only)
    barrier_weight: float = 3.0  # barrier gradient at the wall, in units of the ergodic one
    plan_step: float = 0.3  # share of the way from the warm start to the new plan per tick (single integrator)

    def __post_init__(self) -> None:
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ValueError(f"dt must be positive, got {self.dt}")
        if not (self.horizon_dt > 0 and np.isfinite(self.horizon_dt)):
            raise ValueError(f"horizon_dt must be positive, got {self.horizon_dt}")
        if not (isinstance(self.horizon, int) and 1 <= self.horizon <= 1000):
            raise ValueError(f"horizon must be an integer in [1, 1000], got {self.horizon!r}")
        if not (self.max_speed > 0 and np.isfinite(self.max_speed)):
            raise ValueError(f"max_speed must be positive, got {self.max_speed}")
        if not (self.max_turn_rate > 0 and np.isfinite(self.max_turn_rate)):
            raise ValueError(f"max_turn_rate must be positive, got {self.max_turn_rate}")
        if self.dynamics not in ("single_integrator", "unicycle"):
            raise ValueError(f"unknown dynamics {self.dynamics!r}")
        if self.walls not in (None, "reflect", "barrier"):
            raise ValueError(f"walls must be 'reflect' or 'barrier', got {self.walls!r}")
        if self.walls == "reflect" and self.dynamics != "single_integrator":
            raise ValueError("reflecting walls need single-integrator dynamics (a unicycle cannot bounce on the spot)")
        if not 0 < self.barrier_margin < 0.5:
            raise ValueError(f"barrier_margin must lie in (0, 0.5), got {self.barrier_margin}")
        if not self.barrier_weight >= 0:
            raise ValueError(f"barrier_weight must be >= 0, got {self.barrier_weight}")
        if not 0 < self.plan_step <= 1:
            raise ValueError(f"plan_step must lie in (0, 1], got {self.plan_step}")

    @property
    def horizon_s(self) -> float:
        return self.horizon * self.horizon_dt

    @property
    def wall_law(self) -> Walls:
        """The wall handling in force: ``walls``, or the dynamics' default."""
        if self.walls is not None:
            return self.walls
        return "reflect" if self.dynamics == "single_integrator" else "barrier"

    @property
    def state_dim(self) -> int:
        return 2 if self.dynamics == "single_integrator" else 3


# From this many agents up, arithmetic that runs along the horizon of (N, H, 2) arrays reads each
# (east, north) pair as one complex number (``_as_pairs``): numpy's inner loop then runs along
# the horizon, H long, instead of over a pair, and the work halves. The same additions in the
# same order (a complex sum adds its parts apart), so the result is the same to the bit; below
# it, a rover's few agents, the views cost more than they save.
_PAIRS_FROM = 16


def _as_pairs(*arrays: FloatArray) -> list[NDArray[np.complex128]] | None:
    """(N, H, 2) or (N, 2) float64 arrays seen as (N, H) or (N,) east + i north, or None: a small
    team, or an array whose pairs are not adjacent in memory (it is then used as it is)."""
    if arrays[0].shape[0] < _PAIRS_FROM or any(a.dtype != np.float64 or a.strides[-1] != a.itemsize for a in arrays):
        return None
    return [a.view(np.complex128)[..., 0] for a in arrays]


def _horizon_cumsum(a: FloatArray, reverse: bool = False) -> FloatArray:
    """Running sums of (N, H, 2) over the horizon from its start, or from its end (``reverse``)."""
    if a.shape[0] < _PAIRS_FROM:  # a rover's few agents: the plain sum, whose setup costs least
        return np.cumsum(a[:, ::-1], axis=1)[:, ::-1] if reverse else np.cumsum(a, axis=1)
    out = np.empty(a.shape)
    src, into = _as_pairs(a, out) or (a, out)
    if reverse:  # summed into the reversed view of a forward array: later arithmetic on it runs forwards
        np.cumsum(src[:, ::-1], axis=1, out=into[:, ::-1])
    else:
        np.cumsum(src, axis=1, out=into)
    return out


def _positions_along(x0: FloatArray, plan: FloatArray, cfg: ControllerConfig) -> tuple[FloatArray, FloatArray | None]:
    """Rollout: positions x_1..x_H (N, H, 2) and, for the unicycle, headings th_0..th_{H-1}."""
    dt = cfg.horizon_dt
    if cfg.dynamics == "single_integrator":
        p = _horizon_cumsum(plan)
        p *= dt
        pairs = _as_pairs(p, x0[:, :2])
        if pairs is None:
            p += x0[:, None, :2]
        else:
            pairs[0] += pairs[1][:, None]
        return p, None
    theta0 = x0[:, 2:3]
    theta = theta0 + np.concatenate([np.zeros_like(theta0), np.cumsum(plan[:, :-1, 1], axis=1) * dt], axis=1)
    step = plan[:, :, 0, None] * np.stack([np.cos(theta), np.sin(theta)], axis=-1) * dt
    return x0[:, None, :2] + np.cumsum(step, axis=1), theta


def _reverse_cumsum(a: FloatArray, axis: int = 1) -> FloatArray:
    return np.flip(np.cumsum(np.flip(a, axis=axis), axis=axis), axis=axis)


class ErgodicController:
    """The receding-horizon law for N agents sharing one basis and configuration.

    Stateless: everything that persists between ticks (the warm-start plan, the statistics)
    is passed in and returned, so the daemon (N = 1) and the simulator (N in the thousands)
    run the same arithmetic.
    """

    def __init__(self, basis: Basis, config: ControllerConfig | None = None) -> None:
        self.basis = basis
        self.config = config or ControllerConfig()
        L = np.asarray(basis.lengths)
        self._lengths = L
        self._margin = self.config.barrier_margin * float(L.min())
        self._far_wall = L - self._margin
        self._lam_over_h = basis.lam * basis.inv_h
        self._reflect = self.config.wall_law == "reflect"
        # t_h = h dt_h, h = 1..H (1, H, 1): the horizon's times, the same at every call
        self._horizon_times = (np.arange(1, self.config.horizon + 1) * self.config.horizon_dt)[None, :, None]
        self._horizon_times.flags.writeable = False

    def initial_plan(self, n_agents: int) -> FloatArray:
        """A zero plan (N, H, 2): the first tick's rollout stands still and plans from there."""
        return np.zeros((n_agents, self.config.horizon, 2))

    def barrier_gradient(self, p: FloatArray) -> FloatArray:
        """Gradient of the wall barrier at points (..., 2), pointing out of the box (unit scale)."""
        m = self._margin
        inner = np.minimum(p - m, 0.0)
        outer = np.maximum(p - self._far_wall, 0.0)
        return (inner + outer) * (self.config.barrier_weight / m)

    def plan(
        self,
        state: ArrayLike,
        plan: ArrayLike,
        own_integral: ArrayLike,
        own_duration: ArrayLike,
        team_ck: ArrayLike,
        team_size: ArrayLike,
        phik: ArrayLike,
        own_ck: ArrayLike | None = None,
        peers_forecast: ArrayLike | None = None,
    ) -> FloatArray:
        """One tick for N agents -> the new plan (N, H, 2); apply ``new_plan[:, 0]``.

        state (N, 2|3); plan (N, H, 2); own_integral (N, K, K) and own_duration (N,) are the
        agent's running sums (``CoverageStats``); team_ck (N, K, K) each agent's fused team
        statistics; team_size (N,) how many agents that fusion averaged; phik (K, K) or
        (N, K, K) the target each agent steers by; own_ck (N, K, K), if the caller already
        has the agent's own c_k, saves recomputing it; peers_forecast (N, K, K), the change
        the agent's teammates will make to the team c_k over the horizon (``peer_forecast``).
        ``ergodic.fuse_team`` makes team_ck, team_size and peers_forecast from what was heard.
        """
        cfg, basis = self.config, self.basis
        x0 = np.asarray(state, dtype=np.float64)
        u = np.asarray(plan, dtype=np.float64)
        S = np.asarray(own_integral, dtype=np.float64)
        D = np.asarray(own_duration, dtype=np.float64)
        dt, H = cfg.horizon_dt, cfg.horizon

        p, theta = _positions_along(x0, u, cfg)
        if not self._reflect:
            p = np.clip(p, 0.0, self._lengths)

        # cos / sin of omega_i x_i at every rollout point: (K, N, axis, H). Single precision:
        # a prediction needs no more, and it makes the trigonometry much faster.
        cos, sin = basis.rollout_terms(p)
        assert sin is not None

        # Predicted statistics at the end of the horizon (step 2). In place after the first
        # product: one pass each over the block's (N, K, K) table and no temporaries.
        if own_ck is None:
            own_ck = coverage_coefficients(basis, CoverageStats(S, D, p[:, 0]))
        c_pred: NDArray[Any] = S * (1.0 / (D + H * dt))[:, None, None]  # own_pred
        c_pred -= own_ck
        c_pred *= 1.0 / np.asarray(team_size, dtype=np.float64)[:, None, None]
        c_pred += team_ck
        if peers_forecast is not None:
            c_pred += peers_forecast

        # Ergodic gradient along the rollout (constant factors dropped): d/dx_i sum_k W_k F_k
        # with W = Lambda (c_pred - phi) / h_k.
        c_pred -= phik
        c_pred *= self._lam_over_h
        w = c_pred.astype(np.float32)  # (N, K1, K2)
        g = basis.gradient_sums(cos, sin, w)  # (N, H, 2)
        if not self._reflect:
            # Scaled to unit size over the horizon, the scale the barrier is set in. Under
            # reflecting walls nothing is added, and the saturation below sets the scale.
            top = np.sqrt((g * g).sum(axis=-1).max(axis=1))  # (N,)
            g = g / np.maximum(top, 1e-300)[:, None, None] + self.barrier_gradient(p)

        # Backward pass: rho_h sums the running-cost gradient at x_{h+1} .. x_H; for a large
        # team laid out forwards, for arithmetic on a reversed view costs several times as much.
        rho_p = _horizon_cumsum(g, reverse=True)  # (N, H, 2)
        if cfg.dynamics == "single_integrator":
            new_plan = self._saturate_velocity(np.negative(rho_p, out=rho_p))
            if cfg.plan_step < 1.0:  # a partial step from the warm start (docstring, step 5)
                new_plan = self._saturate_velocity(u + cfg.plan_step * (new_plan - u))
            return self.fold(x0, new_plan) if self._reflect else new_plan
        assert theta is not None  # the unicycle rollout always has headings
        return self._unicycle_controls(u, theta, rho_p)

    def fold(self, state: FloatArray, plan: FloatArray) -> FloatArray:
        """The plan turned over on every axis its first control would leave the box by within dt."""
        nxt = state[:, :2] + plan[:, 0] * self.config.dt  # (N, 2)
        leaving = (nxt < 0.0) | (nxt > self._lengths)
        if not leaving.any():  # the usual tick: nobody is at a wall
            return plan
        turning = leaving.any(axis=1)  # only the few agents at a wall: a pass over their plans alone
        folded = plan.copy()
        folded[turning] *= np.where(leaving[turning], -1.0, 1.0)[:, None, :]  # a sign per axis
        return folded

    def _saturate_velocity(self, direction: FloatArray) -> FloatArray:
        """-R^-1 rho with R chosen so the largest |u| over the horizon is the top speed."""
        squares = direction * direction  # one pass over the plan, then two reads of it
        # (N,); no reduction over an axis of 2, and the maximum by the ufunc's reduce (what .max runs)
        top = np.sqrt(np.maximum.reduce(squares[..., 0] + squares[..., 1], axis=1))
        return direction * (self.config.max_speed / np.maximum(top, 1e-300))[:, None, None]

    def _unicycle_controls(self, u: FloatArray, theta: FloatArray, rho_p: FloatArray) -> FloatArray:
        """u = -R^-1 h^T rho for (speed, turn rate) with the heading co-state from the adjoint.

        d x_{h+1} / d theta_h = v_h dt (-sin th_h, cos th_h), so the heading co-state gathers
        that lever arm over the later steps. R_v makes the strongest speed the top speed;
        R_w = R_v * l^2 with l = top speed / top turn rate, the turning radius, keeps units right.
        """
        cfg = self.config
        heading = np.stack([np.cos(theta), np.sin(theta)], axis=-1)  # (N, H, 2)
        normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
        gv = np.sum(heading * rho_p, axis=-1)  # h^T rho, speed channel (N, H)
        # theta_h moves x_{h+1}, whose co-state is rho_p[:, h]; omega_h moves theta_{h+1..}.
        lever = u[:, :, 0] * cfg.horizon_dt * np.sum(normal * rho_p, axis=-1)  # (N, H)
        rho_th = np.concatenate([_reverse_cumsum(lever[:, 1:]), np.zeros_like(lever[:, :1])], axis=1)
        top = np.max(np.abs(gv), axis=1)
        inv_r = cfg.max_speed / np.where(top > 0, top, 1.0)  # R_v^-1 (N,)
        radius = cfg.max_speed / cfg.max_turn_rate
        v = np.clip(-inv_r[:, None] * gv, -cfg.max_speed, cfg.max_speed)
        w = np.clip(-inv_r[:, None] * rho_th / radius**2, -cfg.max_turn_rate, cfg.max_turn_rate)
        return np.stack([v, w], axis=-1)

    def shift(self, plan: FloatArray) -> FloatArray:
        """The warm start for the next tick: the plan advanced by one control period.

        Rollout steps last ``horizon_dt``; a control period moves the plan along by the
        fraction dt / horizon_dt of a step (linear interpolation, last control held).
        """
        nxt = np.concatenate([plan[:, 1:], plan[:, -1:]], axis=1)
        f = min(1.0, self.config.dt / self.config.horizon_dt)
        return plan + f * (nxt - plan)

    def peer_forecast(
        self,
        positions: ArrayLike,
        velocities: ArrayLike,
        ck: ArrayLike,
        durations: ArrayLike,
        age_s: ArrayLike | None = None,
    ) -> FloatArray:
        """How much each of M agents will move its own c_k over the horizon -> (M, K, K).

        A teammate is assumed to keep its velocity (a straight line that bounces off the walls
        under "reflect", F_k being even about them, or stops at them under "barrier"):
            x_j'    = x_j + v_j a_j     (only with ``age_s``)
            delta_j = (dt_h sum_h F(x_j' + v_j t_h) - H dt_h c_j) / (D_j + H dt_h)
        ``age_s`` (M,) or scalar: seconds the reported positions are old, to carry them on to
        now before the horizon starts (a rover forecasting at every tick from a table); None
        forecasts from the positions as given. ``fuse_team`` sums an agent's teammates'
        deltas and divides by the team size to get that agent's ``peers_forecast``. Only
        what gossip carries is needed: position, velocity, c_k, D.
        """
        cfg, basis = self.config, self.basis
        x = np.asarray(positions, dtype=np.float64)
        v = np.asarray(velocities, dtype=np.float64)
        c = np.asarray(ck, dtype=np.float64)
        D = np.asarray(durations, dtype=np.float64)
        hdt, H = cfg.horizon_dt, cfg.horizon
        if age_s is not None:
            x = x + v * np.asarray(age_s, dtype=np.float64)[..., None]
            if not self._reflect:
                x = np.clip(x, 0.0, self._lengths)
        # x_j + v_j t_h built as (M, axis, H), the layout the rollout tables take, so numpy's
        # loops run along the horizon; passed on as the (M, H, 2) view of it.
        along = v[:, :, None] * self._horizon_times[..., 0]
        along += x[:, :, None]
        path = along.transpose(0, 2, 1)
        if not self._reflect:
            path = np.clip(path, 0.0, self._lengths)
        cos, _ = basis.rollout_terms(path, with_sin=False)  # (K, M, 2, H)
        visited = basis.visit_sums(cos)
        return (hdt * visited - H * hdt * c) / (D + H * hdt)[:, None, None]


def integrate(
    state: ArrayLike, control: ArrayLike, config: ControllerConfig, lengths: ArrayLike
) -> FloatArray:
    """Advance N agents by one tick of their kinematics, kept inside the box (N, 2|3)."""
    x = np.asarray(state, dtype=np.float64)
    u = np.asarray(control, dtype=np.float64)
    L = np.asarray(lengths, dtype=np.float64)
    dt = config.dt
    if config.dynamics == "single_integrator":
        squares = u * u
        speed = np.sqrt(squares[..., 0] + squares[..., 1])  # no reduction over an axis of 2
        u = u * np.minimum(1.0, config.max_speed / np.maximum(speed, 1e-300))[..., None]
        return np.clip(x + u * dt, 0.0, L)
    v = np.clip(u[:, 0], -config.max_speed, config.max_speed)
    w = np.clip(u[:, 1], -config.max_turn_rate, config.max_turn_rate)
    th = x[:, 2]
    pos = x[:, :2] + (v * dt)[:, None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
    return np.concatenate([np.clip(pos, 0.0, L), (th + w * dt)[:, None]], axis=-1)
