"""``rover-agent run``: the process around one ``Rover``.

Load the config (``rover_agent.config`` lists its sources), lock the state directory so two
daemons never share it, set up logging, choose the driver, attach the operator API, and run
the rover until SIGINT/SIGTERM. Every failure before the rover runs is one line naming the
setting, and exit code 2.
"""

from __future__ import annotations

import argparse
import asyncio
import fcntl
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from ..config import FIELD_NAMES, ConfigError, RoverConfig
from ..config_file import load_config
from ..config_help import FIELD_HELP
from ..drivers.base import Driver, DriverError
from ..gridfile import read_target
from ..state import parse_target
from .rover import Rover

LOCK_FILE = "lock"


def make_driver(config: RoverConfig) -> Driver:
    """The configured vehicle driver; the MAVSDK one is imported only when chosen."""
    if config.driver == "mavsdk":
        from ..drivers.mavsdk_driver import MavsdkDriver

        return MavsdkDriver(config.mavlink_url, telemetry_hz=config.control_rate_hz if config.mavlink_set_rates else None)
    from ..drivers.rover_model import RoverParams
    from ..drivers.sim import SimDriver

    return SimDriver(
        config.field, config.home, params=RoverParams(max_speed=config.max_speed), time_scale=config.sim_time_scale
    )


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ts, level, logger, msg (and exc when there is one)."""

    def __init__(self, rover_id: str) -> None:
        super().__init__()
        self.rover_id = rover_id

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "rover": self.rover_id,
            "msg": record.getMessage(),
        }
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc)


def setup_logging(config: RoverConfig, stream: TextIO = sys.stderr) -> None:
    handler = logging.StreamHandler(stream)
    if config.log_format == "json":
        handler.setFormatter(JsonFormatter(config.id))
    else:
        handler.setFormatter(logging.Formatter(f"%(asctime)s %(levelname)-7s {config.id} %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(config.log_level.upper())


def lock_state_dir(state_dir: Path) -> int:
    """Hold an exclusive lock so two daemons never share one state directory."""
    fd = os.open(state_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ConfigError(f"state_dir: {state_dir} is in use by another rover-agent") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="TOML or YAML config file (see examples/rover.toml)")
    parser.add_argument("--target-file", type=Path, help="target applied at start: a PUT /api/target JSON body, or a "
                        "density grid as CSV (commas or whitespace), NPY or PNG (row 0 north)")
    parser.add_argument("--print-config", action="store_true", help="print the merged config as JSON (secrets hidden) and exit")
    group = parser.add_argument_group("settings (each also a config key and ROVER_AGENT_<NAME>)")
    for name in FIELD_NAMES:
        flag = "--" + name.replace("_", "-")
        if name == "insecure":
            group.add_argument(flag, action="store_const", const=True, default=argparse.SUPPRESS, help=FIELD_HELP[name])
        else:
            # Strings: pydantic validates, so a bad value gets the same one-line error from any source.
            group.add_argument(flag, dest=name, default=argparse.SUPPRESS, metavar=name.upper(), help=FIELD_HELP[name])


def _fail(message: str) -> int:
    print(f"rover-agent run: {message}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    overrides = {name: getattr(args, name) for name in FIELD_NAMES if hasattr(args, name)}
    try:
        config = load_config(args.config, overrides)
    except ConfigError as exc:
        return _fail(str(exc))
    if args.print_config:
        doc = config.model_dump(mode="json")
        doc["state_dir"] = str(config.resolved_state_dir)
        doc["home_lat"], doc["home_lon"] = config.home
        print(json.dumps(doc, indent=1))
        return 0
    initial_target = None
    if args.target_file is not None:
        try:
            initial_target = read_target(args.target_file)
            parse_target(initial_target, version=1, origin="target-file")
        except (OSError, ValueError) as exc:
            return _fail(f"--target-file {args.target_file}: {exc}")
    state_dir = config.resolved_state_dir
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
        lock_fd = lock_state_dir(state_dir)
    except ConfigError as exc:
        return _fail(str(exc))
    except OSError as exc:
        return _fail(f"state_dir: cannot use {state_dir}: {exc.strerror or exc}")
    setup_logging(config)
    try:
        driver = make_driver(config)
    except (DriverError, ImportError, ValueError) as exc:
        return _fail(f"driver: {exc}")
    rover = Rover(config, driver, state_dir)
    from ..api import attach

    try:
        attach(rover)  # the operator API: one more task of the rover's task group
    except ValueError as exc:
        os.close(lock_fd)
        return _fail(str(exc))
    try:
        return asyncio.run(rover.run(initial_target))
    except ValueError as exc:
        return _fail(f"--target-file {args.target_file}: {exc}")
    finally:
        os.close(lock_fd)
