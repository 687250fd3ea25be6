"""One rover's configuration, validated before anything starts.

Every field can come from four places. When a field is given in more than one, the first of
these wins:

1. a command-line flag of ``rover-agent run`` (``--http-port 8081``; ``_`` becomes ``-``),
2. an environment variable ``ROVER_AGENT_<FIELD>`` (``ROVER_AGENT_HTTP_PORT=8081``; the
   name is not case-sensitive),
3. the config file named by ``--config FILE`` (or ``ROVER_AGENT_CONFIG``): TOML when the
   name ends in ``.toml``, YAML when it ends in ``.yaml`` or ``.yml``; keys are the field
   names, all at the top level,
4. the defaults below (an embedded 200 m x 120 m field, the simulated driver).

So a file describes the mission, the environment adapts it to one machine (a container's
id, its port), and a flag overrides both for one run. ``examples/rover.toml`` lists every
field with its meaning.

An invalid value stops the start with one line naming the field, where it came from and
what is wrong; unknown keys in a config file are errors too, since a misspelt safety limit
silently falling back to its default is worse than refusing to start. Each field's own format
is checked by its type (``config_types``); the checks here are those that need several fields.
Reading the file and merging the sources is ``config_file.load_config``; each field's one line
of help for the flags is ``config_help.FIELD_HELP``.
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field as PydanticField
from pydantic import ValidationInfo, field_validator, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from .comms import fanout as gossip_fanout
from .comms.settings import DEFAULT_GROUP, DEFAULT_JITTER, DEFAULT_PORT, DEFAULT_RECEIVE_INTERVAL_S
from .config_types import (
    DetectionRules,
    Interface,
    MapImagePath,
    MapTilesPath,
    MavlinkUrl,
    MulticastGroup,
    ObstacleConfig,
    Obstacles,
    Origins,
    PeerList,
    SimpleName,
    SwarmKey,
    Token,
    parse_detection_rules,
    parse_origins,
    polygon_problem,
)
from .control import ROVER_K, Field, PlannerConfig, geometry
from .vocabulary import MAX_K as MAX_GOSSIP_K

ENV_PREFIX = "ROVER_AGENT_"

# The embedded demonstration field: 200 m east by 120 m north of farmland in central Illinois.
DEFAULT_FIELD = {"sw_lat": 40.0800, "sw_lon": -88.2200, "ne_lat": 40.0810807, "ne_lon": -88.2176551}


class ConfigError(ValueError):
    """A configuration a rover must not start with; ``str()`` is the one line to show."""


def _default_state_dir(rover_id: str) -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "rover-agent" / rover_id


class RoverConfig(BaseSettings):
    """Everything one rover needs to know before it starts; immutable once loaded."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, case_sensitive=False, extra="forbid", frozen=True
    )

    # Identity.
    id: SimpleName = "rover-1"
    team: SimpleName = "default"
    role: Literal["explorer", "dd_blocker"] = "explorer"

    # The field (exploration space and geofence) and the rally point.
    sw_lat: float = DEFAULT_FIELD["sw_lat"]
    sw_lon: float = DEFAULT_FIELD["sw_lon"]
    ne_lat: float = DEFAULT_FIELD["ne_lat"]
    ne_lon: float = DEFAULT_FIELD["ne_lon"]
    home_lat: float | None = None
    home_lon: float | None = None

    # Control.
    control_rate_hz: float = PydanticField(10.0, gt=0, le=200)
    K: int = PydanticField(ROVER_K, ge=2, le=64)
    horizon: int = PydanticField(15, ge=1, le=1000)
    max_speed: float = PydanticField(2.0, gt=0, le=20)
    dropout_s: float = PydanticField(60.0, gt=0)
    telemetry_timeout_s: float = PydanticField(1.0, gt=0, le=60)
    target_ttl_s: float | None = PydanticField(None, gt=0)
    fence_lookahead_s: float = PydanticField(2.0, gt=0, le=30)
    home_tolerance_m: float = PydanticField(1.5, gt=0)

    # Obstacles: buildings the local planner keeps the rover out of, and other rovers.
    obstacles: Obstacles = ()
    safety_radius: float = PydanticField(2.0, ge=0, le=100)
    obstacle_clearance: float = PydanticField(1.0, ge=0, le=50)

    # The vehicle.
    driver: Literal["sim", "mavsdk"] = "sim"
    mavlink_url: MavlinkUrl = "udpin://0.0.0.0:14540"
    mavlink_set_rates: bool = True  # ask the vehicle for positions at the control rate, the unread streams at 1 Hz
    sim_time_scale: float = PydanticField(1.0, gt=0, le=50)

    # Operator API and swarm communication.
    http_host: str = "127.0.0.1"
    http_port: int = PydanticField(8080, ge=1, le=65535)
    gossip: Literal["auto", "on", "off"] = "auto"
    gossip_group: MulticastGroup = DEFAULT_GROUP
    gossip_port: int = PydanticField(DEFAULT_PORT, ge=1, le=65535)
    # 0.0.0.0: the interface the routing table picks for the group (the radio on a rover).
    gossip_interface: Interface = "0.0.0.0"
    gossip_ttl: int = PydanticField(1, ge=0, le=255)
    gossip_peers: PeerList = ""  # "HOST:PORT,HOST:PORT": unicast instead of multicast; a name = all its addresses
    gossip_fanout: int = PydanticField(0, ge=0, le=4096)  # unicast: STATE to near peers + this many in turn (0: all)
    gossip_fanout_near_m: float | None = PydanticField(None, ge=0, le=100_000)  # None: from the planner's reach
    gossip_rate_hz: float = PydanticField(2.0, gt=0, le=50)
    # Heartbeats read in batches this often while they keep coming (0: each as it arrives).
    gossip_receive_interval_s: float = PydanticField(DEFAULT_RECEIVE_INTERVAL_S, ge=0, le=1)
    swarm_key: SwarmKey = None
    token: Token = None
    insecure: bool = False
    tls: Literal["off", "self-signed"] = "off"  # self-signed: a key and certificate made in state_dir
    tls_cert: Path | None = None  # PEM certificate (chain) for HTTPS/WSS, with tls_key
    tls_key: Path | None = None
    allowed_origins: Origins = ""  # "https://a.example,http://b:8000": browsers allowed on /ws (empty: same host)
    detection_rules: DetectionRules = ""  # "ied=dd,hvt=ee": a detection of that kind becomes a marker

    # The field's map under the operator's drawing, served by this rover (gossip does not carry it).
    map_image: MapImagePath = None
    map_tiles: MapTilesPath = None

    # Files and logs.
    state_dir: Path | None = None
    log_format: Literal["text", "json"] = "text"
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    trajectory_hz: float = PydanticField(1.0, gt=0, le=50)

    @model_validator(mode="after")
    def _tls_pair(self) -> RoverConfig:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key: give both, or neither")
        if self.tls_cert is not None and self.tls == "self-signed":
            raise ValueError("tls: self-signed makes its own certificate; drop it or drop tls_cert/tls_key")
        for name, path in (("tls_cert", self.tls_cert), ("tls_key", self.tls_key)):
            if path is not None and not path.is_file():
                raise ValueError(f"{name}: {path} is not a readable file")
        return self

    @field_validator("obstacles")
    @classmethod
    def _obstacle_geometry(cls, value: tuple[ObstacleConfig, ...], info: ValidationInfo) -> tuple[ObstacleConfig, ...]:
        """Each building's vertices are [lat, lon] in degrees and its outline is usable in this
        field. It needs the corners, read from ``info.data`` (declared, so validated, before
        ``obstacles``); as a field validator, not in ``_geometry``, its error keeps the setting's
        name and source."""
        corners = [info.data.get(k) for k in ("sw_lat", "sw_lon", "ne_lat", "ne_lon")]
        if any(c is None for c in corners):
            return value  # the corners' own error is the one to show
        try:
            field = Field(*corners)  # type: ignore[arg-type]
        except ValueError:
            return value
        for ob in value:
            for i, (lat, lon) in enumerate(ob.polygon):
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    raise ValueError(f"{ob.id}: vertex {i} is not a [lat, lon] pair in degrees")
            xy = field.to_local([p[0] for p in ob.polygon], [p[1] for p in ob.polygon]).tolist() if ob.polygon else []
            problem = polygon_problem(xy, field.lengths)
            if problem is not None:
                raise ValueError(f"{ob.id}: {problem}")
        return value

    @model_validator(mode="after")
    def _geometry(self) -> RoverConfig:
        try:
            field = Field(self.sw_lat, self.sw_lon, self.ne_lat, self.ne_lon)
        except ValueError as exc:
            raise ValueError(f"field corners: {exc}") from None
        if (self.home_lat is None) != (self.home_lon is None):
            raise ValueError("home_lat and home_lon: give both or neither")
        if (
            self.home_lat is not None
            and self.home_lon is not None
            and not bool(field.contains(field.to_local(self.home_lat, self.home_lon)))
        ):
            raise ValueError("home_lat/home_lon: the home point must lie inside the field")
        home_xy = field.to_local(*self.home)
        for ob, poly in zip(self.obstacles, self.obstacle_polygons):
            if bool(geometry.inside_polygon(home_xy, poly)):
                raise ValueError(f"obstacles: the home point lies inside {ob.id!r} (RECALL could never get there); "
                                 "move home_lat/home_lon")
        if self.gossip_enabled:
            why = gossip_fanout.config_problem(self.gossip_fanout, self.gossip_peer_addresses, self.dropout_s,
                                               self.gossip_rate_hz, DEFAULT_JITTER)
            if why is not None:
                raise ValueError(f"gossip_fanout: {why}")
            if self.K > MAX_GOSSIP_K:
                raise ValueError(f"K: the swarm's messages carry at most K = {MAX_GOSSIP_K} (or set gossip = off)")
            if self.swarm_key is None and not self.insecure and not self.gossip_loopback_only:
                where = f"peers {self.gossip_peers}" if self.gossip_peers else f"interface {self.gossip_interface}"
                raise ValueError(
                    f"swarm_key: required for gossip on a non-loopback network ({where}); "
                    "give one, or --insecure on a bench, or --gossip off"
                )
        return self

    # ------------------------------------------------------------------ derived values

    @property
    def tls_enabled(self) -> bool:
        return self.tls == "self-signed" or self.tls_cert is not None

    @property
    def origins(self) -> tuple[str, ...] | None:
        """The websocket Origin allow-list (None: pages served by this rover only)."""
        return parse_origins(self.allowed_origins) or None

    @property
    def rules(self) -> dict[str, str]:
        """Detection kind -> marker kind (``ee`` or ``dd``)."""
        return parse_detection_rules(self.detection_rules)

    @property
    def field(self) -> Field:
        return Field(self.sw_lat, self.sw_lon, self.ne_lat, self.ne_lon)

    @property
    def home(self) -> tuple[float, float]:
        """(lat, lon) of the rally point; the field's centre unless configured."""
        if self.home_lat is not None and self.home_lon is not None:
            return self.home_lat, self.home_lon
        f = self.field
        lat, lon = f.to_geodetic([f.lengths[0] / 2.0, f.lengths[1] / 2.0])
        return float(lat), float(lon)

    @property
    def obstacle_polygons(self) -> list[list[tuple[float, float]]]:
        """The configured buildings in field metres (east, north of the SW corner)."""
        f = self.field
        out = []
        for ob in self.obstacles:
            xy = f.to_local([p[0] for p in ob.polygon], [p[1] for p in ob.polygon])
            out.append([(float(x), float(y)) for x, y in xy])
        return out

    @property
    def resolved_state_dir(self) -> Path:
        return self.state_dir if self.state_dir is not None else _default_state_dir(self.id)

    @property
    def gossip_enabled(self) -> bool:
        """Whether this rover joins the swarm.

        ``on``/``off`` say so. ``auto`` (the default) joins when a swarm is configured: a
        swarm key, ``insecure``, or a ``gossip_interface`` or ``gossip_peers`` given. A rover
        started with none of them (a bench, a single vehicle) runs alone rather than
        refusing to start; one that names a network but no key is refused instead, since it
        would otherwise trust anyone on that network.
        """
        if self.gossip != "auto":
            return self.gossip == "on"
        asked = {"gossip_interface", "gossip_peers"} & self.model_fields_set
        return self.swarm_key is not None or self.insecure or bool(asked)

    @property
    def gossip_peer_addresses(self) -> tuple[tuple[str, int], ...]:
        out = []
        for item in filter(None, self.gossip_peers.split(",")):
            host, _, port = item.rpartition(":")
            out.append((host, int(port)))
        return tuple(out)

    @property
    def wall_speed_mps(self) -> float:
        """The top speed in metres per wall-clock second (the simulated rover runs faster)."""
        return self.max_speed * (self.sim_time_scale if self.driver == "sim" else 1.0)

    @property
    def fanout_near_m(self) -> float:
        """The radius within which this rover's STATE goes to a peer every period under a
        unicast fan-out: as given, or the local planner's reach. The planner needs the fresh
        position of every rover that could come within ``safety_radius`` plus one control
        step during its 3 s look-ahead (``PlannerConfig.time_horizon``), both rovers driving
        at the top speed toward each other, and a heartbeat period more (the first fresh
        STATE takes up to that to arrive): r + 2 v (dt + 3 s + period). 16.8 m by default."""
        if self.gossip_fanout_near_m is not None:
            return self.gossip_fanout_near_m
        closing = 2.0 * self.wall_speed_mps
        period = gossip_fanout.period_s(self.gossip_rate_hz, DEFAULT_JITTER)
        return self.safety_radius + closing * (1.0 / self.control_rate_hz + PlannerConfig().time_horizon + period)

    @property
    def gossip_loopback_only(self) -> bool:
        """True when every gossip datagram stays on this host (no key needed there)."""
        try:
            here = ipaddress.IPv4Address(self.gossip_interface).is_loopback
        except ValueError:
            here = self.gossip_interface == "lo"
        # In unicast mode the interface address is also what the socket binds. A name other
        # than localhost may resolve anywhere, so it counts as the network.
        return here and all(_loopback_host(h) for h, _ in self.gossip_peer_addresses)

    @property
    def swarm_key_bytes(self) -> bytes | None:
        return bytes.fromhex(self.swarm_key.get_secret_value()) if self.swarm_key else None

    # ------------------------------------------------------------------ sources

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (init_settings, env_settings, FileSource(settings_cls))


def _loopback_host(host: str) -> bool:
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return host.rstrip(".").lower() == "localhost"


class FileSource(PydanticBaseSettingsSource):
    """The values of the config file being loaded (set by ``load_config``), lowest but defaults."""

    values: Mapping[str, Any] = {}

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return self.values.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(self.values)


FIELD_NAMES: tuple[str, ...] = tuple(RoverConfig.model_fields)
