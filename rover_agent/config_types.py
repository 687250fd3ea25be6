"""The value types of a rover's settings: each setting's own format, checked where it is declared.

A type here is a pydantic constrained type (``Annotated`` with its validator), so the check runs
whichever source the value comes from (flag, environment, file) and its ValueError is the
message an operator reads under the setting's name. ``config.RoverConfig`` declares its fields
with them and keeps only the checks that need more than one field. The origins and detection
rules are kept as the text given and parsed where they are used, by the functions here.
"""

from __future__ import annotations

import ipaddress
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, SecretStr

from . import maps
from .control import geometry
from .vocabulary import MAX_OBSTACLE_VERTICES, MAX_OBSTACLES, MIN_TOKEN, OBSTACLE_ID
from .vocabulary import NAME as _NAME

_HEX64 = re.compile(r"^[0-9a-fA-F]{64}$")
# A DNS name (RFC 1123 labels): in --gossip-peers it stands for every IPv4 address it gives.
_HOSTNAME = re.compile(r"^(?=.{1,253}\.?$)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*\.?$")
_ORIGIN = re.compile(r"^https?://[A-Za-z0-9.\-\[\]:]+$")
# Linux interface names: at most 15 characters (IFNAMSIZ less the terminating NUL).
_INTERFACE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,14}$")
_MAVLINK_URL = re.compile(r"^(udpin|udpout|udp|tcpin|tcpout|tcp|serial)://\S+$")


# ---------------------------------------------------------------------------- names


def _simple_name(value: str) -> str:
    if not _NAME.match(value):
        raise ValueError("must be 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit")
    return value


SimpleName = Annotated[str, AfterValidator(_simple_name)]
"""A rover id or team name: 1-64 letters, digits, ``.``, ``_`` or ``-``, starting with a letter
or digit, the alphabet every swarm message carries names in (``vocabulary.NAME``)."""


# ---------------------------------------------------------------------------- operator API


def parse_origins(text: str) -> tuple[str, ...]:
    """``"https://a, http://b:8000/"`` -> ``("https://a", "http://b:8000")``."""
    return tuple(o.strip().rstrip("/") for o in text.split(",") if o.strip())


def _origins(value: str) -> str:
    for origin in parse_origins(value):
        if origin != "*" and not _ORIGIN.match(origin):
            raise ValueError(f"{origin!r} is not an origin: expected scheme://host[:port], e.g. https://tablet.local")
    return value


Origins = Annotated[str, AfterValidator(_origins)]
"""Comma-separated browser origins (``scheme://host[:port]``, or ``*``) allowed on the operator
websocket. Kept as the text given, so ``--print-config`` shows it as written; ``parse_origins``
gives the list."""


def parse_detection_rules(text: str) -> dict[str, str]:
    """``"ied=dd,hvt=ee"`` -> ``{"ied": "dd", "hvt": "ee"}``; ValueError naming a bad rule."""
    rules: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        kind, sep, marker = item.partition("=")
        if not sep or marker.strip() not in ("ee", "dd") or not kind.strip():
            raise ValueError(f"detection rule {item!r}: expected KIND=ee or KIND=dd")
        rules[kind.strip()] = marker.strip()
    return rules


def _detection_rules(value: str) -> str:
    parse_detection_rules(value)
    return value


DetectionRules = Annotated[str, AfterValidator(_detection_rules)]
"""Comma-separated ``KIND=ee`` or ``KIND=dd``: a detection of that kind becomes that marker.
Kept as the text given, like ``Origins``; ``parse_detection_rules`` gives the mapping."""


def _token(value: SecretStr | None) -> SecretStr | None:
    if value is not None and len(value.get_secret_value()) < MIN_TOKEN:
        raise ValueError(f"must be at least {MIN_TOKEN} characters")
    return value


Token = Annotated[SecretStr | None, AfterValidator(_token)]
"""The operator API's bearer token: at least ``MIN_TOKEN`` characters, so it cannot be guessed by trying;
None for none (the API then listens on loopback only, unless ``insecure``)."""


# ---------------------------------------------------------------------------- swarm


def _multicast_group(value: str) -> str:
    try:
        address = ipaddress.IPv4Address(value)
    except ValueError:
        raise ValueError("must be an IPv4 address") from None
    if not address.is_multicast:
        raise ValueError("must be an IPv4 multicast address (224.0.0.0/4)")
    return value


MulticastGroup = Annotated[str, AfterValidator(_multicast_group)]
"""The swarm's UDP group: an IPv4 multicast address (224.0.0.0/4); any other address would
have the heartbeats sent to one host, or nowhere."""


def _interface(value: str) -> str:
    try:
        ipaddress.IPv4Address(value)
    except ValueError:
        if not _INTERFACE_NAME.match(value):
            raise ValueError("must be an IPv4 address of an interface or an interface name (eth0, wlan0)") from None
    return value


Interface = Annotated[str, AfterValidator(_interface)]
"""The network interface the swarm is on: its IPv4 address (0.0.0.0: the one the routing table
picks), or its name (``eth0``, ``wlan0``)."""


def _peer_list(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        value = ",".join(str(v) for v in value)
    if not isinstance(value, str):
        return value  # the str check after this one names the wrong type
    items = [v.strip() for v in value.split(",") if v.strip()]
    for item in items:
        host, sep, port = item.rpartition(":")
        if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"{item!r}: expected HOST:PORT")
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            if not _HOSTNAME.match(host) or host.replace(".", "").isdigit():
                raise ValueError(f"{item!r}: HOST must be an IPv4 address or a DNS name") from None
    return ",".join(items)


PeerList = Annotated[str, BeforeValidator(_peer_list)]
"""Unicast gossip peers, ``HOST:PORT,HOST:PORT``, with HOST an IPv4 address or a DNS name (all
the addresses it resolves to). A list from a YAML or TOML file is accepted too; either way the
value kept is the comma-joined text without blanks, which ``RoverConfig.gossip_peer_addresses``
splits."""


def _swarm_key(value: SecretStr | None) -> SecretStr | None:
    if value is not None and not _HEX64.match(value.get_secret_value()):
        raise ValueError("must be 64 hex digits (32 bytes)")
    return value


SwarmKey = Annotated[SecretStr | None, AfterValidator(_swarm_key)]
"""The key sealing swarm messages: 64 hex digits, the 32 bytes of a ChaCha20-Poly1305 key
(``comms.wire``); None for none (gossip then needs a loopback network or ``insecure``)."""


# ---------------------------------------------------------------------------- the vehicle


def _mavlink_url(value: str) -> str:
    if not _MAVLINK_URL.match(value):
        raise ValueError("must look like udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/X:BAUD")
    return value


MavlinkUrl = Annotated[str, AfterValidator(_mavlink_url)]
"""A MAVSDK connection URL (``udpin://``, ``udpout://``, ``udp://``, ``tcpin://``, ``tcpout://``,
``tcp://``, ``serial://``), refused at start rather than by MAVSDK once the driver connects."""


# ---------------------------------------------------------------------------- map files


def _blank_is_unset(value: Any) -> Any:
    return None if isinstance(value, str) and not value.strip() else value


def _map_image(value: Path | None) -> Path | None:
    return None if value is None else maps.read_image(value).path


def _map_tiles(value: Path | None) -> Path | None:
    return None if value is None else maps.check_tiles(value)


MapImagePath = Annotated[Path | None, BeforeValidator(_blank_is_unset), AfterValidator(_map_image)]
"""The field's map image: a PNG or JPEG ``maps.read_image`` accepts, kept as its resolved path,
the one the API later reads; None when unset or blank (an empty ``ROVER_AGENT_MAP_IMAGE``)."""

MapTilesPath = Annotated[Path | None, BeforeValidator(_blank_is_unset), AfterValidator(_map_tiles)]
"""The field's map tile archive (MBTiles or PMTiles) ``maps.check_tiles`` accepts, kept as its
resolved path; None when unset or blank."""


# ---------------------------------------------------------------------------- obstacles


def polygon_problem(points: Sequence[Sequence[float]], lengths: Sequence[float]) -> str | None:
    """What makes a building outline unusable in a field of ``lengths`` metres, or None
    (``control.geometry.polygon_problem`` with the obstacle vertex limit)."""
    return geometry.polygon_problem(points, lengths, MAX_OBSTACLE_VERTICES)


def _obstacle_id(value: str) -> str:
    if not OBSTACLE_ID.match(value):
        raise ValueError("obstacle id must be 1-32 letters, digits, '.', '_' or '-'")
    return value


ObstacleId = Annotated[str, AfterValidator(_obstacle_id)]
"""A building's id: 1-32 letters, digits, ``.``, ``_`` or ``-``, the alphabet of marker ids,
since obstacles travel in the same messages (``vocabulary.OBSTACLE_ID``)."""


class ObstacleConfig(BaseModel):
    """A building: an id and its outline as [lat, lon] vertices in degrees, in either order."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: ObstacleId
    polygon: tuple[tuple[float, float], ...]


def _json_list(value: Any) -> Any:
    if isinstance(value, str):
        try:
            value = json.loads(value) if value.strip() else []
        except json.JSONDecodeError:
            raise ValueError('must be a JSON list like [{"id": "hangar", "polygon": [[lat, lon], ...]}]') from None
    return value


def _obstacle_limits(value: tuple[ObstacleConfig, ...]) -> tuple[ObstacleConfig, ...]:
    if len(value) > MAX_OBSTACLES:
        raise ValueError(f"at most {MAX_OBSTACLES} obstacles, got {len(value)}")
    vertices = sum(len(ob.polygon) for ob in value)
    if vertices > 4 * MAX_OBSTACLE_VERTICES:
        raise ValueError(f"at most {4 * MAX_OBSTACLE_VERTICES} vertices in all, got {vertices}")
    seen: set[str] = set()
    for ob in value:
        if ob.id in seen:
            raise ValueError(f"{ob.id}: the id is used twice")
        seen.add(ob.id)
    return value


Obstacles = Annotated[tuple[ObstacleConfig, ...], BeforeValidator(_json_list), AfterValidator(_obstacle_limits)]
"""The team's initial buildings: a list of ``ObstacleConfig``, or its JSON text (a flag gives
that), with distinct ids and no more obstacles and vertices than a swarm message carries.
Whether each outline is usable depends on the field's corners, so ``RoverConfig`` checks that."""
