"""The mission log: one SQLite database (WAL mode) per rover, ``mission.sqlite`` in its state dir.

Tables: ``targets`` received, operator ``commands``, ``detections`` (markers added or
removed), ``events`` (faults, link changes), a downsampled ``trajectory`` and the
``metrics`` series. Every write runs on one background thread that owns the connection, so
the control loop only appends to a list: operator actions (targets, commands, detections,
events) are committed at once and their future resolves when the row is on disk; the
high-rate rows (trajectory, metrics) are buffered and committed together when the daemon
calls ``flush``, about once a second. With ``synchronous=FULL`` a committed row survives a
kill -9 and a power cut.

``rover-agent log export --state-dir DIR --out OUT`` writes ``OUT/<table>.csv`` for every
table; it reads through WAL, so it works while the rover runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import sqlite3
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

FILENAME = "mission.sqlite"

SCHEMA = """
CREATE TABLE IF NOT EXISTS targets (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, version INTEGER NOT NULL, origin TEXT NOT NULL,
    team TEXT, kind TEXT NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL,
    digest TEXT NOT NULL, applied INTEGER NOT NULL, body TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS commands (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, kind TEXT NOT NULL, version INTEGER NOT NULL,
    origin TEXT NOT NULL, applied INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS detections (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, action TEXT NOT NULL, marker_id TEXT NOT NULL,
    kind TEXT, x REAL, y REAL, lat REAL, lon REAL, weight REAL, origin TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, level TEXT NOT NULL, kind TEXT NOT NULL,
    message TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS trajectory (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, x REAL, y REAL, lat REAL, lon REAL,
    heading_deg REAL, speed REAL, battery REAL, mode TEXT, link TEXT, action TEXT
);
CREATE TABLE IF NOT EXISTS metrics (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, target_version INTEGER NOT NULL, value REAL,
    normalized REAL, team_size INTEGER, tick_p99_ms REAL, jitter_p99_ms REAL
);
"""
TABLES = ("targets", "commands", "detections", "events", "trajectory", "metrics")
TRAJECTORY_COLUMNS = ("t", "x", "y", "lat", "lon", "heading_deg", "speed", "battery", "mode", "link", "action")
METRIC_COLUMNS = ("t", "target_version", "value", "normalized", "team_size", "tick_p99_ms", "jitter_p99_ms")


def _insert_sql(table: str, columns: Sequence[str]) -> str:
    return f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({', '.join('?' * len(columns))})"


class MissionLog:
    """Append-only mission records; safe to call from the event loop (never blocks on disk)."""

    def __init__(self, state_dir: Path) -> None:
        self.path = Path(state_dir) / FILENAME
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="missionlog")
        self._conn: sqlite3.Connection | None = None
        self._lock = threading.Lock()
        self._buffer: list[tuple[str, tuple[Any, ...]]] = []
        self._closed = False
        self.rows_committed = 0
        self._pool.submit(self._open).result()

    # ------------------------------------------------------------------ worker-thread side

    def _open(self) -> None:
        conn = sqlite3.connect(self.path, isolation_level=None)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=FULL")
        conn.executescript(SCHEMA)
        self._conn = conn

    def _write(self, rows: Sequence[tuple[str, tuple[Any, ...]]]) -> int:
        conn = self._conn
        assert conn is not None
        if not rows:
            return 0
        conn.execute("BEGIN")
        try:
            for sql, params in rows:
                conn.execute(sql, params)
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        self.rows_committed += len(rows)
        return len(rows)

    def _close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    # ------------------------------------------------------------------ caller side

    def _now(self, sql: str, params: tuple[Any, ...]) -> Future[int]:
        if self._closed:
            raise RuntimeError("mission log is closed")
        return self._pool.submit(self._write, [(sql, params)])

    def record_target(self, *, version: int, origin: str, team: str | None, kind: str, width: int,
                      height: int, digest: str, applied: bool, body: dict[str, Any]) -> Future[int]:
        """A target as received (applied or not); committed immediately."""
        cols = ("t", "version", "origin", "team", "kind", "width", "height", "digest", "applied", "body")
        vals = (time.time(), version, origin, team, kind, width, height, digest, int(applied), json.dumps(body))
        return self._now(_insert_sql("targets", cols), vals)

    def has_target(self, version: int, origin: str) -> bool:
        """Whether an applied target of this version is recorded. A rover asks at start about
        the target it restored: killed between saving a change and logging it, it has none."""

        def query() -> bool:
            assert self._conn is not None
            sql = "SELECT 1 FROM targets WHERE version = ? AND origin = ? AND applied = 1 LIMIT 1"
            return self._conn.execute(sql, (version, origin)).fetchone() is not None

        return self._pool.submit(query).result()

    def record_command(self, *, kind: str, version: int, origin: str, applied: bool) -> Future[int]:
        cols = ("t", "kind", "version", "origin", "applied")
        return self._now(_insert_sql("commands", cols), (time.time(), kind, version, origin, int(applied)))

    def record_detection(self, *, action: str, marker_id: str, kind: str | None, x: float | None,
                         y: float | None, lat: float | None, lon: float | None, weight: float | None,
                         origin: str) -> Future[int]:
        cols = ("t", "action", "marker_id", "kind", "x", "y", "lat", "lon", "weight", "origin")
        return self._now(_insert_sql("detections", cols), (time.time(), action, marker_id, kind, x, y, lat, lon, weight, origin))

    def record_event(self, level: str, kind: str, message: str) -> Future[int]:
        cols = ("t", "level", "kind", "message")
        return self._now(_insert_sql("events", cols), (time.time(), level, kind, message))

    def add_trajectory(self, row: Sequence[Any]) -> None:
        """Buffer one trajectory sample (``TRAJECTORY_COLUMNS``); committed by the next flush."""
        with self._lock:
            self._buffer.append((_TRAJ_SQL, tuple(row)))

    def add_metric(self, row: Sequence[Any]) -> None:
        """Buffer one metric sample (``METRIC_COLUMNS``); committed by the next flush."""
        with self._lock:
            self._buffer.append((_METRIC_SQL, tuple(row)))

    def flush(self) -> Future[int]:
        """Commit every buffered row in one transaction; the future gives how many."""
        with self._lock:
            rows, self._buffer = self._buffer, []
        return self._pool.submit(self._write, rows)

    def close(self, timeout: float = 1.0) -> None:
        """Commit what is buffered and close; waits at most ``timeout`` seconds for the disk."""
        if self._closed:
            return
        fut = self.flush()
        self._closed = True
        self._pool.submit(self._close)
        try:
            fut.result(timeout=timeout)
        finally:
            self._pool.shutdown(wait=False)


_TRAJ_SQL = _insert_sql("trajectory", TRAJECTORY_COLUMNS)
_METRIC_SQL = _insert_sql("metrics", METRIC_COLUMNS)


def export_csv(state_dir: Path, out_dir: Path) -> dict[str, int]:
    """Write ``out_dir/<table>.csv`` for every table; returns the row count per table."""
    db = Path(state_dir) / FILENAME
    if not db.exists():
        raise FileNotFoundError(f"no mission log at {db}")
    out_dir.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        for table in TABLES:
            cur = conn.execute(f"SELECT * FROM {table} ORDER BY id")
            header = [d[0] for d in cur.description]
            n = 0
            with open(out_dir / f"{table}.csv", "w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(header)
                for row in cur:
                    writer.writerow(row)
                    n += 1
            counts[table] = n
    finally:
        conn.close()
    return counts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="ACTION")
    exp = sub.add_parser("export", help="write one CSV file per mission-log table")
    exp.add_argument("--state-dir", required=True, type=Path, help="the rover's state directory")
    exp.add_argument("--out", required=True, type=Path, help="directory for the CSV files")


def main(args: argparse.Namespace) -> int:
    if getattr(args, "log_command", None) != "export":
        print("rover-agent log: choose an action: export", file=sys.stderr)
        return 2
    try:
        counts = export_csv(args.state_dir, args.out)
    except (FileNotFoundError, sqlite3.Error) as exc:
        print(f"rover-agent log export: {exc}", file=sys.stderr)
        return 1
    for table, n in counts.items():
        print(f"{table}: {n} rows -> {args.out / (table + '.csv')}")
    return 0
