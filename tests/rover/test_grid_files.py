"""The inbox and ``--target-file`` read targets with the one grid reader (the tablet's files too)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import clean_env
from tests.rover.conftest import MakeRover


def tablet_grid(path: Path) -> np.ndarray:
    """225 rows x 450 columns, space-separated, scientific notation: mass in the east half."""
    grid = np.full((225, 450), 1e-4)
    grid[:, 225:] = 1.0
    np.savetxt(path, grid, fmt="%.18e", delimiter=" ")
    return grid


@pytest.mark.asyncio
async def test_a_tablet_grid_dropped_in_the_inbox_becomes_the_target(tmp_path: Path,
                                                                     make_rover: MakeRover) -> None:
    rover = make_rover()
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    path = inbox / "tablet.csv"
    tablet_grid(path)
    await rover.inbox.apply_file(path)
    rec = rover.state.target
    assert rec is not None and rec.kind == "grid" and (rec.width, rec.height) == (450, 225)
    assert rec.source == "inbox" and not path.exists()
    east = rec.data[:, 225:].sum() / rec.data.sum()  # type: ignore[index,union-attr]
    assert east > 0.99
    bad = inbox / "bad.csv"
    bad.write_text("1 2 3\n4 5\n")  # ragged: refused, nothing changes
    await rover.inbox.apply_file(bad)
    assert rover.state.target is rec and (inbox / "bad.rejected").exists()


def test_target_file_takes_a_csv_grid(tmp_path: Path) -> None:
    path = tmp_path / "tablet.csv"
    tablet_grid(path)
    env = clean_env()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    argv = [sys.executable, "-m", "rover_agent.cli", "run", "--gossip", "off", "--http-port", str(port)]
    bad = subprocess.run([*argv, "--state-dir", str(tmp_path / "bad"), "--target-file", str(tmp_path / "missing.csv")],
                         capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "--target-file" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    state = tmp_path / "st"
    proc = subprocess.Popen([*argv, "--state-dir", str(state), "--target-file", str(path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while True:
            assert proc.poll() is None, "the daemon exited"
            saved = state / "state.json"
            if saved.exists():
                target = json.loads(saved.read_text())["target"]
                if target is not None:
                    break
            assert time.monotonic() < deadline, "the target file was not applied"
            time.sleep(0.2)
        assert (target["kind"], target["width"], target["height"], target["source"]) == ("grid", 450, 225,
                                                                                        "target-file")
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
