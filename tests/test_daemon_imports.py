"""What a rover daemon loads: nothing it does not use on the common path.

Every imported module stays resident in every daemon, and hundreds of daemons share a few
machines, so a heavy import on a path most rovers never take is memory paid hundreds of times.
This imports what ``rover-agent run --driver sim`` imports (the command, the operator API and
its server, the embedded vehicle) in a fresh interpreter and checks that the optional parts
stay out: TLS certificates, the MAVSDK driver and its gRPC, map files' image reader, the
batched simulator, the benchmarks, the MAVLink vehicle simulator.
"""

from __future__ import annotations

import json
import subprocess
import sys

DAEMON_MODULES = (
    "rover_agent.cli",
    "rover_agent.rover.main",
    "rover_agent.api",
    "rover_agent.api.app",
    "rover_agent.api.server",
    "rover_agent.drivers.sim",
)

NOT_ON_THE_COMMON_PATH = (
    "cryptography.x509",  # only a rover serving TLS
    "mavsdk",
    "grpc",  # only the MAVSDK driver
    "PIL",  # only a map or target read from an image
    "matplotlib",
    "scipy",
    "rover_agent.sim",
    "rover_agent.bench",
    "rover_agent.vehicle_sim",
    "rover_agent.drivers.mavsdk_driver",
)


def test_a_simulated_rover_daemon_loads_none_of_the_optional_parts() -> None:
    code = (
        "import importlib, json, sys\n"
        f"for m in {DAEMON_MODULES!r}: importlib.import_module(m)\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    proc = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded = set(json.loads(proc.stdout))
    print(f"{len(loaded)} modules loaded")
    assert {m for m in NOT_ON_THE_COMMON_PATH if m in loaded} == set()
