"""Fixtures of the rover's tests: in-process rovers (the real ``SimDriver``) and real daemons.

``make_rover(state_dir=None, **overrides)`` builds a ``Rover`` from ``rover_settings`` (a
60 m x 40 m field, 20 Hz control, the sim ten times real time; a module overrides the fixture
``rover_settings`` to change its defaults); every mission log it opened is closed at teardown.
``rover`` is one such rover already running in the test's loop (see ``tests.conftest.rovers``).
``daemons`` starts ``rover-agent run`` processes and kills whatever is left at teardown.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from rover_agent.config import RoverConfig
from rover_agent.rover import Rover, make_driver
from tests.conftest import ROVER_AGENT, RunningRovers, clean_env, field_corners

MakeRover = Callable[..., Rover]


@pytest.fixture
def rover_settings() -> dict[str, Any]:
    """The settings every ``make_rover`` starts from (before its overrides)."""
    return dict(id="r1", team="blue", control_rate_hz=20, sim_time_scale=10.0, **field_corners(60, 40))


@pytest.fixture
def make_rover(tmp_path: Path, rover_settings: dict[str, Any]) -> Iterator[MakeRover]:
    """Build a rover on ``state_dir`` (the test's tmp_path unless given) with the sim driver."""
    made: list[Rover] = []

    def make(state_dir: Path | None = None, **overrides: Any) -> Rover:
        state_dir = tmp_path if state_dir is None else state_dir
        state_dir.mkdir(parents=True, exist_ok=True)
        config = RoverConfig(**{**rover_settings, "state_dir": state_dir, **overrides})
        rover = Rover(config, make_driver(config), state_dir)
        made.append(rover)
        return rover

    yield make
    for rover in made:
        rover.log.close()


@pytest_asyncio.fixture
async def rover(make_rover: MakeRover, rovers: RunningRovers) -> Rover:
    """A rover with the default settings, running; it must stop within 3 s at teardown."""
    return rovers.start(make_rover(), stop_within=3.0)


class Daemons:
    """Starts ``rover-agent run`` processes and kills whatever is left at teardown."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
        log = open(self.tmp_path / f"daemon-{len(self.procs)}.log", "w")
        proc = subprocess.Popen([*ROVER_AGENT, "run", *args], stdout=log, stderr=subprocess.STDOUT, text=True,
                                env=env or clean_env(), cwd=self.tmp_path)
        log.close()
        self.procs.append(proc)
        return proc

    def log_of(self, proc: subprocess.Popen[str]) -> str:
        return (self.tmp_path / f"daemon-{self.procs.index(proc)}.log").read_text()

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)


@pytest.fixture
def daemons(tmp_path: Path) -> Iterator[Daemons]:
    d = Daemons(tmp_path)
    try:
        yield d
    finally:
        d.close()


def field_flags(width_m: float = 60.0, height_m: float = 40.0) -> list[str]:
    """The ``--sw-lat ... --ne-lon`` flags of a field ``width_m`` x ``height_m`` metres."""
    return [a for k, v in field_corners(width_m, height_m).items() for a in (f"--{k.replace('_', '-')}", repr(v))]


def drop(state_dir: Path, name: str, body: dict[str, Any]) -> Path:
    """Put a file in a rover's inbox the way a script should: written aside, then renamed in."""
    inbox = state_dir / "inbox"
    inbox.mkdir(parents=True, exist_ok=True)
    tmp = inbox / f".{name}.tmp"
    tmp.write_text(json.dumps(body))
    final = inbox / name
    os.replace(tmp, final)
    return final
