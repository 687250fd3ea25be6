"""The domain's words, shared by config, wire format, state, rover, API and app.

One place for what several packages must agree on: the logical clock (``Version``), the
operator's command words, the marker kinds, the id alphabet and the limits that let every
change fit one swarm datagram. The wire format encodes these; it does not define them. The
app receives them from the server (``GET /api/schema``) instead of keeping its own copy.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final, Literal, TypeAlias

# ----------------------------------------------------------------------------- the clock


@dataclass(frozen=True, order=True)
class Version:
    """A Lamport version: counter first, the origin rover's id breaking ties between rovers
    that issued the same counter concurrently. Totally ordered, identical on every rover."""

    counter: int = 0
    origin: str = ""

    def next(self, origin: str) -> Version:
        """The version a rover that knows ``self`` issues for its next change."""
        return Version(self.counter + 1, origin)

    def __str__(self) -> str:
        return f"v{self.counter}@{self.origin or '-'}"


def next_version(current: Version | None, origin: str) -> Version:
    """The Lamport version for a change this rover originates, given the newest one it knows."""
    return (current or Version()).next(origin)


# ----------------------------------------------------------------------------- commands

# What an operator sends: STOP holds, RECALL drives home, RESUME follows the target again.
CommandWord: TypeAlias = Literal["stop", "recall", "resume"]
# What is in force on a rover: RESUME puts it back to "run".
CommandKind: TypeAlias = Literal["run", "recall", "stop"]
COMMAND_WORDS: Final[tuple[CommandWord, ...]] = ("stop", "recall", "resume")
COMMAND_KINDS: Final[tuple[CommandKind, ...]] = ("run", "recall", "stop")
# Priority between concurrent commands of the same counter: the safer one wins a tie. The
# values are the wire codes of the command words (RESUME 1, RECALL 2, STOP 3).
COMMAND_PRIORITY: Final[dict[str, int]] = {"run": 1, "resume": 1, "recall": 2, "stop": 3}


def kind_after(word: CommandWord) -> CommandKind:
    """The command in force after an operator's word."""
    return "run" if word == "resume" else word


def word_for(kind: CommandKind) -> CommandWord:
    """The word that puts a rover into ``kind`` (what it gossips to re-announce it)."""
    return "resume" if kind == "run" else kind


# ----------------------------------------------------------------------------- markers

MarkerKind: TypeAlias = Literal["ee", "dd"]  # easter egg (attract), disabling device (repel)
MARKER_KINDS: Final[tuple[MarkerKind, ...]] = ("ee", "dd")


def marker_kind_of(kind: str, marker_kind: str | None) -> str | None:
    """The marker a detection makes: the one it names, else its own kind when that is ee or dd."""
    return marker_kind if marker_kind is not None or kind not in MARKER_KINDS else kind

# A heartbeat's mode while its rover has no position to tell (its lat/lon/x/y mean nothing).
NO_FIX: Final = "no-fix"

# ----------------------------------------------------------------------------- names and limits

MAX_NAME: Final = 64  # rover ids and team names
MAX_SHORT: Final = 16  # role and mode words
MAX_MARKER_ID: Final = 32
MAX_OBSTACLE_ID: Final = 32  # as a marker id: it travels in the same alphabet
MAX_K: Final = 16  # K * K 16-bit coefficients must fit one datagram beside the longest names
MAX_OBSTACLES: Final = 64
MAX_OBSTACLE_VERTICES: Final = 64
MAX_DATAGRAM: Final = 1200
MAX_DETECTION_KIND: Final = 32  # "ied", "hvt", "ee", ...: what an onboard detector says it saw
MAX_DETECTIONS: Final = 1000  # detections a rover keeps (the oldest go first)
MAX_GRID_SIDE: Final = 1024  # cells per side of a target grid or drawing, wherever one is read
MIN_TOKEN: Final = 16  # characters of the operator's bearer token, so it cannot be guessed by trying


def name_pattern(max_len: int) -> re.Pattern[str]:
    """Ids and names: a letter or digit, then letters, digits, '.', '_' or '-'."""
    return re.compile(rf"^[A-Za-z0-9][A-Za-z0-9._-]{{0,{max_len - 1}}}$")


NAME: Final = name_pattern(MAX_NAME)
MARKER_ID: Final = name_pattern(MAX_MARKER_ID)
OBSTACLE_ID: Final = name_pattern(MAX_OBSTACLE_ID)
DETECTION_KIND: Final = name_pattern(MAX_DETECTION_KIND)


def schema() -> dict[str, object]:
    """The vocabulary as JSON, for clients (the app) that must not keep their own copy."""
    return {
        "commands": list(COMMAND_WORDS),
        "command_kinds": list(COMMAND_KINDS),
        "command_kind_after": {w: kind_after(w) for w in COMMAND_WORDS},
        "marker_kinds": list(MARKER_KINDS),
        "limits": {
            "name": MAX_NAME, "marker_id": MAX_MARKER_ID, "obstacle_id": MAX_OBSTACLE_ID, "K": MAX_K,
            "obstacles": MAX_OBSTACLES, "obstacle_vertices": MAX_OBSTACLE_VERTICES,
            "detection_kind": MAX_DETECTION_KIND, "detections": MAX_DETECTIONS, "grid_side": MAX_GRID_SIDE,
        },
        "id_pattern": r"^[A-Za-z0-9][A-Za-z0-9._-]*$",
    }
