"""The mission log: committed rows survive kill -9; export writes one CSV per table."""

from __future__ import annotations

import csv
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

from rover_agent.missionlog import TABLES, MissionLog
from tests.conftest import run_cli

WRITER = textwrap.dedent(
    """
    import sys, time
    from rover_agent.missionlog import MissionLog
    log = MissionLog(sys.argv[1])
    i = 0
    while True:
        i += 1
        log.add_trajectory((time.time(), i, 0, 0, 0, 0, 0, 1, "m", "up", "drive"))
        log.record_command(kind="stop", version=i, origin="t", applied=True).result()
        if i % 5 == 0:
            n = log.flush().result()
            print(f"flushed {i}", flush=True)
        print(f"command {i}", flush=True)
    """
)


def test_kill_9_loses_no_committed_row(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        committed_cmd = committed_traj = 0
        assert proc.stdout is not None
        for line in proc.stdout:
            what, n = line.split()
            if what == "command":
                committed_cmd = int(n)
            else:
                committed_traj = int(n)
            if committed_cmd >= 200:
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    conn = sqlite3.connect(tmp_path / "mission.sqlite")
    cmd_rows = conn.execute("SELECT COUNT(*), MAX(version) FROM commands").fetchone()
    traj_rows = conn.execute("SELECT COUNT(*) FROM trajectory").fetchone()[0]
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.close()
    assert cmd_rows[0] >= committed_cmd and cmd_rows[1] >= committed_cmd
    assert traj_rows >= committed_traj


def test_export_writes_every_table(tmp_path: Path) -> None:
    state = tmp_path / "st"
    state.mkdir()
    log = MissionLog(state)
    log.record_command(kind="recall", version=1, origin="op", applied=True).result()
    log.record_detection(action="add", marker_id="m1", kind="ee", x=1.0, y=2.0, lat=40.0, lon=-88.0, weight=1.0,
                         origin="op").result()
    for i in range(3):
        log.add_metric((float(i), 1, 0.5, 0.25, 1, 1.0, 0.5))
    log.close()
    res = run_cli("log", "export", "--state-dir", str(state), "--out", str(tmp_path / "csv"))
    assert res.returncode == 0, res.stderr
    for table in TABLES:
        assert (tmp_path / "csv" / f"{table}.csv").exists()
    rows = list(csv.DictReader(open(tmp_path / "csv" / "metrics.csv")))
    assert len(rows) == 3 and rows[0]["normalized"] == "0.25"
    cmds = list(csv.DictReader(open(tmp_path / "csv" / "commands.csv")))
    assert cmds[0]["kind"] == "recall"
    missing = run_cli("log", "export", "--state-dir", str(tmp_path / "nope"), "--out", str(tmp_path / "o"))
    assert missing.returncode == 1 and "no mission log" in missing.stderr
