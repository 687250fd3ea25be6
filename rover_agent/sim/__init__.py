"""``rover-agent sim SCENARIO``: batched simulation of a scenario file, faster than real time.

The simulator runs the daemon's control code over a leading agent axis (see ``engine``);
scenarios are TOML files (``scenarios/README.md``); ``report`` writes the artefacts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .engine import SimResult, run_scenario
from .scenario import Scenario, ScenarioError, load_scenario, parse_scenario

__all__ = ["Scenario", "ScenarioError", "SimResult", "load_scenario", "parse_scenario", "run_scenario"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a scenario name from scenarios/ (e.g. respec) or a path to a .toml file")
    parser.add_argument("--agents", type=int, action="append", help="swarm size (repeat for several); default: the scenario's")
    parser.add_argument("--duration", type=float, help="simulated seconds; default: the scenario's")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default out/sim/SCENARIO)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled, self.last = label, enabled, -1

    def __call__(self, fraction: float) -> None:
        pct = int(fraction * 100)
        if not self.enabled or pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        sys.stderr.write(f"\r{self.label} [{bar}] {pct:3d}%")
        if pct >= 100:
            sys.stderr.write("\n")
        sys.stderr.flush()


def main(args: argparse.Namespace) -> int:
    from .report import run_tv, write_outputs

    try:
        scn = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"rover-agent sim: {exc}", file=sys.stderr)
        return 2
    sizes = tuple(args.agents) if args.agents else scn.agents
    if any(n < 1 for n in sizes):
        print("rover-agent sim: --agents must be >= 1", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print("rover-agent sim: --duration must be > 0", file=sys.stderr)
        return 2
    results = []
    for n in sizes:
        bar = _Progress(f"{scn.name} N={n}", not args.quiet and sys.stderr.isatty())
        try:
            r = run_scenario(scn, n, duration_s=args.duration, progress=bar)
        except ValueError as exc:
            print(f"rover-agent sim: {scn.name}: {exc}", file=sys.stderr)
            return 2
        speed = r.t[-1] / r.wall_s if r.wall_s > 0 and len(r.t) else float("nan")
        print(f"{scn.name}: {n} agents, {r.t[-1] if len(r.t) else 0:.0f} s simulated in {r.wall_s:.1f} s "
              f"({speed:.0f}x real time, {n * (r.t[-1] / scn.dt) / max(r.wall_s, 1e-9):.0f} agent-steps/s); "
              f"normalized metric at end {r.normalized[-1] if len(r.normalized) else float('nan'):.3f}")
        tv = run_tv(r)
        print(f"{scn.name}: {n} agents, K = {r.phik_end.shape[0]}, "
              f"TV(visits, target) 8x8 {tv['8x8']:.3f}, 16x16 {tv['16x16']:.3f}")
        results.append(r)
    out = args.out or Path("out/sim") / scn.name
    files = write_outputs(results, out)
    print(f"wrote {', '.join(p.name for p in files)} to {out}/")
    return 0
