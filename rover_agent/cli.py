"""The ``rover-agent`` command: one subcommand per way of running the product.

Each subcommand lives in its own module, which offers ``add_arguments(parser)`` and
``main(args) -> int``; it is imported only when chosen, so one command never pays for
another's dependencies.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("rover_agent.demo", "run a short simulated coverage mission and write its plots"),
    "sim": ("rover_agent.sim", "batched simulation of a scenario file (scenarios/)"),
    "bench": ("rover_agent.bench",
              "benchmarks: micro (default), --swarm, --load, --gossip, --planner-tick, --propagation "
              "(--json for one JSON object)"),
    "run": ("rover_agent.rover.main", "run one rover daemon"),
    "swarm": ("rover_agent.swarm", "a local swarm of N rover daemons (and vehicle simulators)"),
    "vehicle-sim": ("rover_agent.vehicle_sim", "a simulated rover speaking MAVLink"),
    "ctl": ("rover_agent.api.ctl", "talk to a rover's operator API (status, target, marker, obstacle, stop/recall/resume)"),
    "log": ("rover_agent.missionlog", "mission log tools (export)"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rover-agent", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or only == name:
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError as exc:
                if exc.name != module:
                    raise
                p.set_defaults(_missing=module)
                continue
            mod.add_arguments(p)
            p.set_defaults(_main=mod.main)
    return parser


# Script shortcuts onto ``ctl``: ``rover-agent status --url URL`` is ``rover-agent ctl --url URL
# status``; ``rover-agent command stop`` is ``ctl stop``. ctl's own options may come anywhere.
SHORTCUTS = ("status", "target", "marker", "obstacle", "command")
_CTL_VALUED = ("--url", "--token", "--timeout", "--cacert")


def _expand_shortcut(args: list[str]) -> list[str]:
    options: list[str] = []
    rest: list[str] = []
    it = iter(args[1:])
    for a in it:
        name = a.split("=", 1)[0]
        if name in _CTL_VALUED:
            options += [a] if "=" in a else [a, next(it, "")]
        elif a == "--json":
            options.append(a)
        else:
            rest.append(a)
    action = [] if args[0] == "command" else [args[0]]
    return ["ctl", *options, *action, *rest]


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list and args_list[0] in SHORTCUTS:
        args_list = _expand_shortcut(args_list)
    chosen = next((a for a in args_list if a in SUBCOMMANDS), None)
    parser = build_parser(chosen)
    args = parser.parse_args(args_list)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "_missing", None):
        print(f"rover-agent {args.command}: not available in this build", file=sys.stderr)
        return 2
    return int(args._main(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
