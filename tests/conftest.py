"""Suite-wide options, fixtures and helpers that several test folders share.

``--soak`` turns the bounded reliability runs into their long form: the README's test command
runs every test in its bounded mode (minutes); ``--soak`` also runs the tests marked ``soak``
and gives the ``soak`` fixture ``True``, which tests use to choose their long durations and
counts (e.g. a 60 s partition instead of a short one).

Shared here because more than one folder needs them: ``rovers`` (in-process rovers running in
the test's own event loop, each stopped and awaited at teardown), ``until`` (wait inside that
loop), ``field_corners`` (a field of a given size in metres), and the helpers for real
``rover-agent`` processes (``clean_env``, ``run_cli``, ``read_status``). Target bodies and
``wait_for`` come from the public harness ``rover_agent.testing``.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pymap3d
import pytest
import pytest_asyncio

from rover_agent.rover import Rover

ROVER_AGENT = [sys.executable, "-m", "rover_agent.cli"]
SW = (40.08, -88.22)  # the south-west corner of every test field unless a test moves it


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--soak", action="store_true", default=False,
                     help="also run the long soaks (tests marked soak) and use long durations")


# Folders (and files) whose tests are pure computation in the test's own process: numpy, the
# batched simulator, files under tmp_path; no daemons, sockets, browsers or tick timings. They
# are marked ``compute`` so that scripts/test can run them on every core while everything else
# runs one test at a time, undisturbed (those start real processes and some print tick timings
# that a second test on the same cores would inflate).
COMPUTE = ("control/", "planner/", "sim/", "state/", "gridfile/", "test_code_quality.py", "test_config.py",
           "test_safety.py", "test_missionlog.py")
# The longest of them (tens of seconds each), collected first: spread over the cores from the
# start, instead of one of them starting last and leaving the other cores idle at the end.
COMPUTE_FIRST = ("planner/test_coverage.py", "sim/test_scenarios.py", "sim/test_coverage_properties.py",
                 "control/test_controller.py")
TESTS = Path(__file__).parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    def rel(item: pytest.Item) -> str:
        return item.path.relative_to(TESTS).as_posix() if item.path.is_relative_to(TESTS) else ""

    for item in items:
        if rel(item).startswith(COMPUTE):
            item.add_marker(pytest.mark.compute)
    items.sort(key=lambda item: rel(item) not in COMPUTE_FIRST)  # stable: each file's own order is kept
    if config.getoption("--soak"):
        return
    skip = pytest.mark.skip(reason="a long soak: run with --soak")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def soak(request: pytest.FixtureRequest) -> bool:
    """Whether this run is the long soak (``--soak``) rather than the bounded mode."""
    return bool(request.config.getoption("--soak"))


# ----------------------------------------------------------------------------- fields


def field_corners(width_m: float, height_m: float, sw: tuple[float, float] = SW) -> dict[str, float]:
    """The corner settings (``sw_lat`` ... ``ne_lon``) of a field ``width_m`` x ``height_m`` metres."""
    ne_lat, ne_lon, _ = pymap3d.enu2geodetic(width_m, height_m, 0.0, sw[0], sw[1], 0.0)
    return {"sw_lat": sw[0], "sw_lon": sw[1], "ne_lat": float(ne_lat), "ne_lon": float(ne_lon)}


# ----------------------------------------------------------------------------- rovers in the test's loop


async def until(predicate: Callable[[], object], timeout: float = 3.0, what: str = "the condition",
                step: float = 0.01) -> float:
    """Seconds until ``predicate()`` holds, yielding to the loop between checks; AssertionError
    naming ``what`` after ``timeout`` s."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(step)
    return time.monotonic() - t0


class RunningRovers:
    """Rovers whose ``run()`` is a task in the test's event loop.

    ``stop`` ends one the orderly way (``request_stop``) and checks that ``run()`` returned 0
    within its ``stop_within`` seconds; the fixture stops every one still running at teardown,
    so a failing test never leaves a rover driving.
    """

    def __init__(self) -> None:
        self._tasks: dict[int, tuple[Rover, asyncio.Task[int], float]] = {}

    def start(self, rover: Rover, *, stop_within: float = 5.0) -> Rover:
        self._tasks[id(rover)] = (rover, asyncio.create_task(rover.run(), name=f"rover-{rover.config.id}"),
                                  stop_within)
        return rover

    async def stop(self, *rovers: Rover) -> None:
        """Stop these rovers (all at once) and check each exited 0 in time."""
        entries = [self._tasks.pop(id(r)) for r in rovers]
        for rover, _, _ in entries:
            rover.request_stop()
        for rover, task, stop_within in entries:
            assert await asyncio.wait_for(task, stop_within) == 0, f"rover {rover.config.id} exit code"

    async def stop_all(self) -> None:
        await self.stop(*(rover for rover, _, _ in list(self._tasks.values())))


@pytest_asyncio.fixture
async def rovers() -> AsyncIterator[RunningRovers]:
    """Start in-process rovers in the test's loop; each is stopped and awaited at teardown."""
    running = RunningRovers()
    try:
        yield running
    finally:
        await running.stop_all()


# ----------------------------------------------------------------------------- real processes


def clean_env(**extra: str) -> dict[str, str]:
    """The test's environment without any ROVER_AGENT_* leaking in from outside."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}
    env.update(extra)
    return env


def run_cli(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None,
            timeout: float = 30) -> subprocess.CompletedProcess[str]:
    """``rover-agent ARGS...`` to completion, output captured (a clean environment unless given)."""
    return subprocess.run([*ROVER_AGENT, *args], capture_output=True, text=True, env=env or clean_env(), cwd=cwd,
                          timeout=timeout)


def read_status(state_dir: Path) -> dict[str, Any] | None:
    """A rover's ``status.json`` in ``state_dir``; None until it has written a whole one."""
    try:
        return json.loads((state_dir / "status.json").read_text())  # type: ignore[no-any-return]
    except (OSError, ValueError):
        return None
