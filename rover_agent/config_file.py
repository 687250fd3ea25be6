"""Where a rover's settings come from, merged (``load_config``): flags over environment over
the config file over defaults, and a bad value as one line naming the setting and its source.

``config`` holds the settings themselves and their checks; this module reads the TOML or
YAML file, hands its values to the settings' lowest source and turns a validation failure
into the message an operator reads.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from pydantic_settings import SettingsError

from .config import ENV_PREFIX, FIELD_NAMES, ConfigError, FileSource, RoverConfig


def read_config_file(path: Path) -> dict[str, Any]:
    """Parse a TOML or YAML config file into field values; ConfigError naming the problem."""
    suffix = path.suffix.lower()
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"config: cannot read {path}: {exc.strerror or exc}") from None
    # The parsers are imported here, for the one file read: a daemon configured by flags and
    # environment (a pod) does not carry them.
    import tomllib

    import yaml

    try:
        if suffix == ".toml":
            data: Any = tomllib.loads(raw.decode("utf-8"))
        elif suffix in (".yaml", ".yml"):
            data = yaml.safe_load(raw) or {}
        else:
            raise ConfigError(f"config: {path}: expected a .toml, .yaml or .yml file")
    except (tomllib.TOMLDecodeError, yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"config: {path} is not valid {suffix[1:].upper()}: {first}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config: {path}: expected a table of key = value at the top level")
    by_lower = {name.lower(): name for name in FIELD_NAMES}
    values: dict[str, Any] = {}
    for key, value in data.items():
        name = by_lower.get(str(key).lower())
        if name is None:
            raise ConfigError(f"config: {path}: unknown key {key!r}")
        values[name] = value
    return values


def load_config(
    config_file: Path | str | None = None, overrides: Mapping[str, Any] | None = None
) -> RoverConfig:
    """Merge flags (``overrides``), environment, file and defaults; ConfigError on bad input."""
    if config_file is None:
        config_file = os.environ.get(ENV_PREFIX + "CONFIG") or None
    file_values = read_config_file(Path(config_file)) if config_file else {}
    flags = {k: v for k, v in (overrides or {}).items() if v is not None}
    FileSource.values = file_values
    try:
        return RoverConfig(**flags)
    except ValidationError as exc:
        raise ConfigError(_one_line(exc, flags, os.environ, config_file)) from None
    except SettingsError as exc:
        # An environment variable for a list-valued setting is decoded as JSON before any check
        # of the field's own runs; only that can fail here.
        found = re.search(r'field "(\w+)"', str(exc))
        name = found.group(1) if found else "config"
        raise ConfigError(f"invalid config: {name} (from {ENV_PREFIX}{name.upper()}): not valid JSON") from None
    finally:
        FileSource.values = {}


def _one_line(
    exc: ValidationError, flags: Mapping[str, Any], env: Mapping[str, str], config_file: Path | str | None
) -> str:
    """The first validation error as ``invalid config: FIELD (from SOURCE): REASON``."""
    lowered_env = {k.lower() for k in env}
    parts = []
    for err in exc.errors()[:3]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or "config"
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        if err.get("type") == "extra_forbidden":
            msg = "unknown setting"
        source = ""
        top = str(err.get("loc", ("",))[0]) if err.get("loc") else loc
        if top in flags:
            source = f" (from --{top.replace('_', '-')})"
        elif (ENV_PREFIX + top).lower() in lowered_env:
            source = f" (from {ENV_PREFIX}{top.upper()})"
        elif config_file and top in FileSource.values:
            source = f" (from {config_file})"
        if loc == "config":
            parts.append(msg)
        else:
            parts.append(f"{loc}{source}: {msg}")
    more = len(exc.errors()) - 3
    tail = f"; and {more} more" if more > 0 else ""
    return "invalid config: " + "; ".join(parts) + tail
