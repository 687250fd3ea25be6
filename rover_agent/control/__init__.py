"""The ergodic control core: pure math, no I/O, no asyncio.

Arrays carry a leading agent axis, so one rover's daemon (N = 1) and the batched simulator
(N in the thousands) run the same code. Read in this order: ``field`` (GPS box -> metres),
``basis`` (F_k, Lambda_k), ``targets`` (phi_k from grids, drawings, markers),
``ergodic`` (c_k, team fusion, metric), ``controller`` (the receding-horizon law),
``geometry`` (outlines: inside tests, validity, growing), ``planner`` (buildings and other
rovers, between the controller and the vehicle: ``obstacle_map``, ``detour``,
``encounter`` (two moving discs: will they meet, how close, how soon), ``dynamic_window``,
``reachable``), ``step`` (one control tick, the same for
the daemon and every simulator), ``simulate`` (the closed loop in memory).
"""

from .basis import DEFAULT_K, ROVER_K, Basis
from .controller import ControllerConfig, ErgodicController, integrate
from .detour import no_detour
from .ergodic import (
    CoverageStats,
    advance_stats,
    coverage_coefficients,
    ergodic_metric,
    normalize_metric,
    start_stats,
    team_coefficients,
)
from .field import Field
from .planner import (
    ObstacleMap,
    PlannerConfig,
    obstacle_map,
    plan_velocity,
)
from .simulate import CoverageRun, run_coverage, step_team, step_team_avoiding
from .step import (
    Avoidance,
    Decision,
    HeardTable,
    PeerTable,
    TeamState,
    TrueTeam,
    decide,
    start_team,
    team_step,
    team_view,
)
from .targets import (
    Marker,
    compose,
    drawing_density,
    grid_coefficients,
    reconstruct,
    role_view,
    uniform_coefficients,
    validate_density,
)

__all__ = [
    "DEFAULT_K",
    "ROVER_K",
    "Avoidance",
    "Basis",
    "ControllerConfig",
    "CoverageRun",
    "CoverageStats",
    "Decision",
    "ErgodicController",
    "Field",
    "HeardTable",
    "Marker",
    "ObstacleMap",
    "PeerTable",
    "PlannerConfig",
    "TeamState",
    "TrueTeam",
    "advance_stats",
    "compose",
    "coverage_coefficients",
    "decide",
    "drawing_density",
    "ergodic_metric",
    "grid_coefficients",
    "integrate",
    "no_detour",
    "normalize_metric",
    "obstacle_map",
    "plan_velocity",
    "reconstruct",
    "role_view",
    "run_coverage",
    "start_stats",
    "start_team",
    "step_team",
    "step_team_avoiding",
    "team_coefficients",
    "team_step",
    "team_view",
    "uniform_coefficients",
    "validate_density",
]
