"""``rover-agent bench``: figures to compare across changes, never pass/fail.

Tests assert behaviour; benchmarks print numbers. One entry point runs one bench at a time:

- micro (the default, ``micro``): the control core in this process: controller tick, phi_k,
  new target, the 1,000-agent step, the local planner's tick, and unless ``--skip-coverage``
  the bimodal coverage run against i.i.d. sampling;
- ``--swarm N [--minutes M]`` (``swarm``): N real daemons on this machine: missed ticks,
  memory per daemon, CPU, and target propagation to every rover;
- ``--load`` (``load``): one real daemon's operator API under ``--clients`` websockets and
  ``--rate`` ``GET /api/status`` a second: the control tick idle and under load; exits 1 when
  the tick p99 under load is not within 2x of idle or the load was not served;
- ``--gossip`` (``gossip``): the gossip alone between reference hosts: propagation to 5 and 20
  rovers, bytes a second per rover, CPU of one rover hearing 50 peers;
- ``--planner-tick`` (``planner_tick``): what the local planner adds to a rover's control tick,
  an in-process rover with no buildings and with six;
- ``--propagation [N]`` (``propagation``): target propagation across N real daemons, timed from
  their logs;
- ``--sim-speed`` (``sim_speed``): the batched simulator's real-time factor and agent-steps/s
  for 1,000 agents of a scenario (``--sim-agents``, ``--sim-seconds``, ``--sim-runs``,
  ``--sim-scenario``).

``--json`` prints one JSON object for any of them.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_arguments", "main"]

BENCHES = ("swarm", "load", "gossip", "planner_tick", "propagation", "coverage_suite", "sim_speed")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Benchmarks: figures to compare across changes, never pass/fail. One bench a run: "
                          "micro (the default), --swarm, --load, --gossip, --planner-tick, --propagation, "
                          "--coverage-suite or --sim-speed.")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    micro = parser.add_argument_group("micro (the default): the control core in this process (rover_agent.bench.micro)")
    micro.add_argument("--skip-coverage", action="store_true", help="timings only (skips about 3-4 min of coverage runs)")
    swarm = parser.add_argument_group("--swarm: N real daemons on this machine (rover_agent.bench.swarm)")
    swarm.add_argument("--swarm", type=int, metavar="N", help="instead: run N real daemons and measure the swarm")
    swarm.add_argument("--minutes", type=float, default=10.0, help="how long the --swarm run lasts (default 10)")
    load = parser.add_argument_group("--load: the operator API under load (rover_agent.bench.load)")
    load.add_argument("--load", action="store_true", help="instead: load one real daemon's API and measure its ticks")
    from .load import add_options as add_load_options

    add_load_options(load, duration_flag="--load-seconds")
    gossip = parser.add_argument_group("--gossip: the gossip between reference hosts (rover_agent.bench.gossip)")
    gossip.add_argument("--gossip", action="store_true",
                        help="instead: propagation to 5 and 20 rovers, bytes/s per rover, CPU hearing 50 peers (~2 min)")
    planner = parser.add_argument_group("--planner-tick: the planner inside a rover's tick "
                                        "(rover_agent.bench.planner_tick)")
    planner.add_argument("--planner-tick", action="store_true",
                         help="instead: one in-process rover's tick with no buildings and with six")
    planner.add_argument("--planner-seconds", type=float, default=20.0, metavar="S",
                         help="how long each of the three --planner-tick runs lasts (default 20)")
    prop = parser.add_argument_group("--propagation: a target across N real daemons (rover_agent.bench.propagation)")
    prop.add_argument("--propagation", type=int, nargs="?", const=20, metavar="N",
                      help="instead: N daemons (default 20), a target given to one, timed to every other")
    prop.add_argument("--rounds", type=int, default=3, help="targets given in the --propagation run (default 3)")
    prop.add_argument("--control-rate-hz", type=float, default=2.0,
                      help="the --propagation daemons' control rate (default 2)")
    speed = parser.add_argument_group("--sim-speed: the batched simulator's speed (rover_agent.bench.sim_speed)")
    speed.add_argument("--sim-speed", action="store_true",
                       help="instead: run a scenario with 1,000 agents a few times; real-time factor, agent-steps/s")
    speed.add_argument("--sim-agents", type=int, default=1000, metavar="N", help="agents in the --sim-speed runs (default 1000)")
    speed.add_argument("--sim-seconds", type=float, default=120.0, metavar="S",
                       help="simulated seconds per --sim-speed run (default 120)")
    speed.add_argument("--sim-runs", type=int, default=3, metavar="R", help="--sim-speed runs, median taken (default 3)")
    speed.add_argument("--sim-scenario", default="emp", metavar="NAME",
                       help="the --sim-speed scenario: a name from scenarios/ or a path (default emp)")
    from ..sim.coverage_suite import add_options as add_suite_options

    add_suite_options(parser.add_argument_group("--coverage-suite: TV over the drawn shapes of scenarios/coverage "
                                                "(rover_agent.sim.coverage_suite)"))


def _chosen(args: argparse.Namespace) -> list[str]:
    return [b for b in BENCHES if getattr(args, b) not in (None, False)]


def _usage_error(args: argparse.Namespace) -> str | None:
    chosen = _chosen(args)
    if len(chosen) > 1:
        return "give at most one of " + ", ".join("--" + b.replace("_", "-") for b in chosen)
    if args.swarm is not None and args.swarm < 1:
        return f"--swarm needs N >= 1, not {args.swarm}"
    if args.propagation is not None and args.propagation < 2:
        return f"--propagation needs N >= 2 daemons, not {args.propagation}"
    if args.rounds < 1:
        return f"--rounds needs at least 1, not {args.rounds}"
    if args.sim_agents < 1 or args.sim_runs < 1:
        return f"--sim-agents and --sim-runs need at least 1, not {args.sim_agents} and {args.sim_runs}"
    for flag, value in (("--minutes", args.minutes), ("--planner-seconds", args.planner_seconds),
                        ("--control-rate-hz", args.control_rate_hz), ("--sim-seconds", args.sim_seconds)):
        if not value > 0:
            return f"{flag} must be positive, not {value:g}"
    return None


def main(args: argparse.Namespace) -> int:
    error = _usage_error(args)
    if error is not None:
        print(f"rover-agent bench: {error}", file=sys.stderr)
        return 2
    indent = None if args.json else 2
    if args.sim_speed:
        from ..sim.scenario import ScenarioError
        from . import sim_speed

        try:
            fig = sim_speed.figures(args.sim_scenario, args.sim_agents, args.sim_seconds, args.sim_runs)
        except ScenarioError as exc:
            print(f"rover-agent bench: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(fig, indent=indent) if args.json else sim_speed.report_text(fig))
        return 0
    if args.coverage_suite:
        from ..sim.coverage_suite import main as suite_main

        return suite_main(args)
    if args.load:
        from .load import benchmark, report_text

        report = benchmark(clients=args.clients, rate=args.rate, duration=args.load_seconds, block=args.block,
                           processes=args.processes, saturate_s=args.saturate)
        print(json.dumps(report) if args.json else report_text(report))
        return 0 if report["ok"] else 1
    if args.swarm is not None:
        from .swarm import swarm_figures

        print(json.dumps(swarm_figures(args.swarm, args.minutes), indent=indent))
        return 0
    if args.gossip:
        from . import gossip

        print(json.dumps(gossip.figures(), indent=indent))
        return 0
    if args.planner_tick:
        from . import planner_tick

        print(json.dumps(planner_tick.figures(args.planner_seconds), indent=indent))
        return 0
    if args.propagation is not None:
        from . import propagation

        if args.json:
            print(json.dumps(propagation.figures(args.propagation, args.rounds, args.control_rate_hz,
                                                 say=lambda line: print(line, file=sys.stderr))))
        else:
            propagation.figures(args.propagation, args.rounds, args.control_rate_hz)
        return 0
    from . import micro

    result = micro.measure(skip_coverage=args.skip_coverage)
    print(json.dumps(result) if args.json else micro.report_text(result))
    return 0
