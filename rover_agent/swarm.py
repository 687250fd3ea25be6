"""``rover-agent swarm -n N``: a local swarm of N real rover daemons on this machine.

Every rover is its own ``rover-agent run`` process with its own state directory and HTTP
port (base port + i); they gossip over loopback multicast, sealed with a swarm key made for
this launch (or the one given). With ``--driver mavsdk`` each rover also gets its own
``rover-agent vehicle-sim`` speaking MAVLink to it over loopback UDP (vehicle i is MAVLink
system i, on UDP port ``--mavlink-base-port`` + i - 1), and every vehicle also streams to a
ground station on UDP ``--gcs-port`` (14550, where QGroundControl listens), so QGroundControl
shows the whole swarm. The rovers start (and rally) at homes spread along the field's south edge.

Ctrl-C (or SIGTERM) stops everything: the daemons first, so each holds its vehicle and
flushes its state, then the vehicle simulators.
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .comms.settings import DEFAULT_GROUP
from .config import RoverConfig
from .vocabulary import MAX_K

MAVLINK_BASE_PORT = 14540
GCS_PORT = 14550


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None


def rover_homes(config: RoverConfig, n: int) -> list[tuple[float, float]]:
    """N homes in a row a tenth of the way up the field, as (lat, lon)."""
    L1, L2 = config.field.lengths
    pts = [(L1 * (i + 1) / (n + 1), 0.1 * L2) for i in range(n)]
    return [(float(lat), float(lon)) for lat, lon in config.field.to_geodetic(pts)]


def plan_children(args: argparse.Namespace) -> list[Child]:
    """The command lines of every process in the swarm, vehicles first."""
    base_config = RoverConfig()
    key = args.swarm_key or secrets.token_hex(32)
    root: Path = args.state_root
    homes = rover_homes(base_config, args.n)
    exe = [sys.executable, "-m", "rover_agent.cli"]
    vehicles: list[Child] = []
    rovers: list[Child] = []
    for i in range(args.n):
        rid = f"rover-{i + 1}"
        lat, lon = homes[i]
        argv = [
            *exe, "run",
            "--id", rid,
            "--team", args.team,
            "--http-host", args.http_host,
            "--http-port", str(args.base_port + i),
            "--state-dir", str(root / rid),
            "--gossip-group", args.gossip_group,
            "--gossip-port", str(args.gossip_port),
            "--gossip-interface", "127.0.0.1",
            "--swarm-key", key,
            "--home-lat", repr(lat),
            "--home-lon", repr(lon),
            "--driver", args.driver,
        ]
        if args.K is not None:
            argv += ["--K", str(args.K)]
        if args.token:
            argv.append(f"--token={args.token}")  # one word: a token may begin with "-"
        if args.config:
            argv += ["--config", str(args.config)]
        if args.driver == "mavsdk":
            port = args.mavlink_base_port + i
            argv += ["--mavlink-url", f"udpin://0.0.0.0:{port}"]
            vehicle = [
                *exe, "vehicle-sim", "--mavlink-url", f"udpout://127.0.0.1:{port}",
                "--home-lat", repr(lat), "--home-lon", repr(lon), "--system-id", str(i + 1),
            ]
            if args.gcs_port:
                vehicle += ["--gcs-url", f"udpout://127.0.0.1:{args.gcs_port}"]
            vehicles.append(Child(f"vehicle-{i + 1}", vehicle))
        rovers.append(Child(rid, argv))
    return vehicles + rovers


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-n", type=int, default=5, help="number of rovers (default 5)")
    parser.add_argument("--base-port", type=int, default=8000, help="HTTP port of rover 1; rover i uses base + i - 1")
    parser.add_argument("--http-host", default="127.0.0.1", help="where the daemons listen (default 127.0.0.1)")
    parser.add_argument("--driver", choices=["sim", "mavsdk"], default="sim",
                        help="sim (in-process) or mavsdk (one vehicle-sim each)")
    parser.add_argument("--mavlink-base-port", type=int, default=MAVLINK_BASE_PORT, help="UDP port of vehicle 1's MAVLink link")
    parser.add_argument("--gcs-port", type=int, default=GCS_PORT,
                        help=f"UDP port on 127.0.0.1 every vehicle-sim also streams to, for a ground station "
                             f"(default {GCS_PORT}; 0: none)")
    parser.add_argument("--team", default="alpha", help="team of every rover (default alpha)")
    parser.add_argument("--gossip-group", default=DEFAULT_GROUP, help=f"multicast group (default {DEFAULT_GROUP})")
    parser.add_argument("--gossip-port", type=int, default=47999, help="multicast port")
    parser.add_argument("--swarm-key", default=None, help="64 hex digits; default: a fresh key for this launch")
    parser.add_argument("--token", default=None, help="operator API token for every rover")
    parser.add_argument("--config", type=Path, default=None, help="a config file every rover reads first")
    parser.add_argument("--K", type=int, default=None, choices=range(2, MAX_K + 1), metavar="K",
                        help="basis modes per axis of every rover, over the config file's and ROVER_AGENT_K "
                             "(default: theirs, else the rovers' own, 16)")
    parser.add_argument("--state-root", type=Path, default=Path("out/swarm"),
                        help="state directories go below this (default out/swarm)")


def swarm_args(**given: Any) -> argparse.Namespace:
    """``rover-agent swarm``'s arguments at their defaults with ``given`` in their place, so a
    benchmark plans exactly the children the command would (and a new option reaches it)."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([])
    unknown = sorted(set(given) - set(vars(args)))
    if unknown:
        raise TypeError(f"not options of rover-agent swarm: {unknown}")
    vars(args).update(given)
    return args


def stop_children(children: list[Child], grace_s: float = 5.0) -> None:
    rovers = [c for c in children if c.name.startswith("rover") and c.proc and c.proc.poll() is None]
    others = [c for c in children if not c.name.startswith("rover") and c.proc and c.proc.poll() is None]
    for group in (rovers, others):
        for c in group:
            assert c.proc is not None
            c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in group:
            assert c.proc is not None
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def main(args: argparse.Namespace) -> int:
    if not 1 <= args.n <= 500:
        print("rover-agent swarm: -n must be within 1..500", file=sys.stderr)
        return 2
    if not 1 <= args.base_port <= 65535 - args.n:
        print("rover-agent swarm: --base-port leaves no room for the rovers' ports", file=sys.stderr)
        return 2
    if args.driver == "mavsdk" and args.n > 250:
        print("rover-agent swarm: --driver mavsdk takes at most 250 rovers (one MAVLink system id each)", file=sys.stderr)
        return 2
    if not 0 <= args.gcs_port <= 65535:
        print("rover-agent swarm: --gcs-port must be within 0..65535", file=sys.stderr)
        return 2
    hex_digits = "0123456789abcdefABCDEF"
    if args.swarm_key is not None and (len(args.swarm_key) != 64 or any(c not in hex_digits for c in args.swarm_key)):
        print("rover-agent swarm: --swarm-key must be 64 hex digits", file=sys.stderr)
        return 2
    children = plan_children(args)
    stopping = False

    def on_signal(signum: int, _frame: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        for c in children:
            c.proc = subprocess.Popen(c.argv, env=env, stdin=subprocess.DEVNULL)
        print(f"{args.n} rovers up ({args.driver} driver); operator UI: http://{args.http_host}:{args.base_port}/")
        print(f"rover i answers on port {args.base_port} + i - 1; state in {args.state_root}/; Ctrl-C stops the swarm")
        sys.stdout.flush()
        while not stopping:
            for c in children:
                assert c.proc is not None
                code = c.proc.poll()
                if code is not None:
                    print(f"{c.name} exited with code {code}", file=sys.stderr)
                    stopping = True
            time.sleep(0.2)
    finally:
        stop_children(children)
    print("swarm stopped")
    return 0
