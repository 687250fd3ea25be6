"""How fast the batched simulator runs a large swarm, behind ``rover-agent bench --sim-speed``.

Runs a scenario of the repository (default ``emp``) with N agents (default 1,000) for S
simulated seconds (default 120), R times (default 3), exactly as ``rover-agent sim`` does
(``sim.run_scenario``: gossip delay and loss, fusion, the controller, the statistics, the
metrics every second), and reports the real-time factor (simulated seconds per wall second)
and agent-steps per second (agents x control ticks per wall second), median and spread over
the runs. The first run warms caches like the others; none is dropped.

Keys of ``--json``: ``scenario``, ``agents``, ``simulated_s``, ``dt``, ``runs``, ``wall_s``
(one per run), ``real_time_factor`` {median, min, max}, ``agent_steps_per_s`` {median},
``load_average`` (1 minute, at the start; None where the system has none). Figures for
people: the machine's other load moves them, so compare ratios measured in one session.
"""

from __future__ import annotations

import os
import statistics
from typing import Any

from ..sim import load_scenario, run_scenario


def _load_average() -> float | None:
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def figures(scenario: str = "emp", agents: int = 1000, seconds: float = 120.0, runs: int = 3) -> dict[str, Any]:
    """Run ``scenario`` ``runs`` times with ``agents`` for ``seconds`` simulated; the figures above."""
    scn = load_scenario(scenario)
    load = _load_average()
    walls: list[float] = []
    simulated = 0.0
    for _ in range(runs):
        result = run_scenario(scn, agents, duration_s=seconds)
        walls.append(result.wall_s)
        simulated = float(result.t[-1]) if len(result.t) else seconds
    factors = [simulated / max(w, 1e-9) for w in walls]
    steps = round(simulated / scn.dt)
    return {
        "scenario": scn.name,
        "agents": agents,
        "simulated_s": simulated,
        "dt": scn.dt,
        "runs": runs,
        "wall_s": walls,
        "real_time_factor": {"median": statistics.median(factors), "min": min(factors), "max": max(factors)},
        "agent_steps_per_s": {"median": statistics.median(agents * steps / max(w, 1e-9) for w in walls)},
        "load_average": load,
    }


def report_text(fig: dict[str, Any]) -> str:
    """The figures of ``figures`` as lines for people."""
    rtf = fig["real_time_factor"]
    load = "unknown" if fig["load_average"] is None else f"{fig['load_average']:.2f}"
    return "\n".join([
        f"sim speed: {fig['scenario']}, {fig['agents']} agents, {fig['simulated_s']:.0f} s simulated "
        f"(dt {fig['dt']:g} s), {fig['runs']} runs, load average {load} at the start",
        f"real-time factor: median {rtf['median']:.1f}x (min {rtf['min']:.1f}x, max {rtf['max']:.1f}x); "
        f"wall {', '.join(f'{w:.2f}' for w in fig['wall_s'])} s",
        f"agent-steps/s: median {fig['agent_steps_per_s']['median']:.0f}",
    ])
