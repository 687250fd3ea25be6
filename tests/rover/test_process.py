"""``rover-agent run`` as a real process: signals, crash recovery, and where the rover goes."""

from __future__ import annotations

import json
import signal
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from rover_agent.state import StateStore
from rover_agent.testing import drawing, wait_for
from tests.conftest import read_status
from tests.rover.conftest import Daemons, drop, field_flags

FIELD_W, FIELD_H = 60.0, 40.0


def test_sigterm_exits_0_within_2_s_with_json_logs(daemons: Daemons, tmp_path: Path) -> None:
    st = tmp_path / "st"
    target = tmp_path / "t.json"
    target.write_text(json.dumps(drawing()))
    proc = daemons.start("--state-dir", str(st), "--target-file", str(target), "--log-format", "json")
    wait_for(lambda: (s := read_status(st)) and s["safety"]["action"] == "drive", 15, "the rover driving")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5) == 0
    assert time.monotonic() - t0 < 2.0
    lines = daemons.log_of(proc).strip().splitlines()
    docs = [json.loads(line) for line in lines]  # every line is one JSON object
    assert docs[-1]["msg"] == "stopped" and all(d["rover"] == "rover-1" for d in docs)
    status = read_status(st)
    assert status is not None and status["safety"]["reason"] == "stopped"


def test_second_daemon_on_the_same_state_dir_is_refused(daemons: Daemons, tmp_path: Path) -> None:
    st = tmp_path / "st"
    daemons.start("--state-dir", str(st))
    wait_for(lambda: read_status(st), 15, "first daemon up")
    second = daemons.start("--state-dir", str(st))
    assert second.wait(timeout=15) == 2
    assert "in use by another rover-agent" in daemons.log_of(second)


def test_kill_9_right_after_a_target_change_keeps_target_and_version(daemons: Daemons, tmp_path: Path) -> None:
    st = tmp_path / "st"
    first = tmp_path / "first.json"
    first.write_text(json.dumps(drawing("ne")))
    proc = daemons.start("--state-dir", str(st), "--target-file", str(first))
    wait_for(lambda: (s := read_status(st)) and s["target"]["version"] == 1, 15, "first target")
    dropped = drop(st, "change.json", {"grid": {"width": 3, "height": 2, "data": [0, 0, 5, 0, 0, 1]}})
    wait_for(lambda: not dropped.exists(), 10, "the change acknowledged", interval=0.002)
    proc.send_signal(signal.SIGKILL)  # immediately after the acknowledgement
    proc.wait(timeout=5)

    restarted = daemons.start("--state-dir", str(st))
    status = wait_for(lambda: (s := read_status(st)) and s["uptime_s"] < 5 and s["target"]["version"] == 2 and s, 15,
                      "restarted rover reporting")
    assert status["target"]["kind"] == "grid" and status["target"]["source"] == "inbox"
    assert status["target"]["origin"] == "rover-1"  # the Lamport origin: the rover that issued it
    saved = StateStore(st).load().target
    assert saved is not None and saved.version == 2 and saved.digest == status["target"]["digest"]
    assert saved.body()["grid"]["data"] == [0, 0, 5, 0, 0, 1]
    restarted.send_signal(signal.SIGTERM)
    assert restarted.wait(timeout=5) == 0
    conn = sqlite3.connect(st / "mission.sqlite")
    versions = [r[0] for r in conn.execute("SELECT version FROM targets WHERE applied = 1 ORDER BY id")]
    conn.close()
    assert versions == [1, 2]


@pytest.mark.slow
def test_rover_covers_the_drawn_corner_and_stays_in_the_field(daemons: Daemons, tmp_path: Path) -> None:
    """About 80 simulated seconds on a 60 m x 40 m field, run 10x faster than real time."""
    st = tmp_path / "st"
    target = tmp_path / "ne.json"
    target.write_text(json.dumps(drawing("ne")))
    proc = daemons.start(
        "--state-dir", str(st), "--target-file", str(target), *field_flags(FIELD_W, FIELD_H),
        "--sim-time-scale", "10", "--control-rate-hz", "20", "--trajectory-hz", "10",
    )
    wait_for(lambda: (s := read_status(st)) and s["safety"]["action"] == "drive", 15, "driving")
    time.sleep(8.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5) == 0
    conn = sqlite3.connect(st / "mission.sqlite")
    xy = np.array(conn.execute("SELECT x, y FROM trajectory ORDER BY id").fetchall(), dtype=float)
    conn.close()
    # Rows at 10 a second for the 8 s (a loaded machine may miss a few looks); they came at
    # about two thirds of that rate when a look a hair short of due waited for the next.
    print(f"trajectory rows in 8 s at 10 Hz: {len(xy)}")
    assert len(xy) > 60, len(xy)
    assert np.all(xy >= -0.5) and np.all(xy[:, 0] <= FIELD_W + 0.5) and np.all(xy[:, 1] <= FIELD_H + 0.5)
    in_corner = (xy[:, 0] > FIELD_W / 2) & (xy[:, 1] > FIELD_H / 2)
    assert in_corner.mean() > 0.6, f"only {in_corner.mean():.0%} of the time in the drawn corner"
