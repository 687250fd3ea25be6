"""``rover-agent swarm``: N real daemons that find each other, and a clean Ctrl-C."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from rover_agent.testing import wait_for
from tests.conftest import read_status

from .conftest import REPO


def launch(tmp_path: Path, n: int, *extra: str) -> subprocess.Popen[str]:
    port = random.randint(20000, 40000)
    gport = random.randint(40001, 49000)
    return subprocess.Popen(
        [sys.executable, "-m", "rover_agent.cli", "swarm", "-n", str(n), "--state-root", str(tmp_path),
         "--base-port", str(port), "--gossip-port", str(gport),
         "--gossip-group", f"239.255.{random.randint(1, 254)}.{random.randint(1, 254)}", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


@pytest.mark.parametrize("driver, n", [("sim", 3), ("mavsdk", 2)])
def test_swarm_rovers_list_each_other_and_ctrl_c_stops_all(tmp_path: Path, driver: str, n: int) -> None:
    mav_port = random.randint(50000, 60000)
    proc = launch(tmp_path, n, "--driver", driver, "--mavlink-base-port", str(mav_port))
    try:
        ids = [f"rover-{i + 1}" for i in range(n)]

        def all_see_all() -> bool:
            for rid in ids:
                st = read_status(tmp_path / rid)
                if st is None or st.get("link") != "up":
                    return False
                if {p["id"] for p in st.get("peers", []) if not p.get("lost")} != set(ids) - {rid}:
                    return False
            return True

        wait_for(all_see_all, 45, f"{n} rovers with the {driver} driver to be up and list each other")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "operator UI: http://127.0.0.1:" in out and "swarm stopped" in out
    for pattern in (str(tmp_path), f"udpout://127.0.0.1:{mav_port}"):
        leftover = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()
        assert leftover == [], f"processes left running: {leftover}"


def test_swarm_rejects_bad_arguments(tmp_path: Path) -> None:
    for args in (["-n", "0"], ["--swarm-key", "abc"], ["--base-port", "65535", "-n", "5"]):
        proc = subprocess.run([sys.executable, "-m", "rover_agent.cli", "swarm", "--state-root", str(tmp_path), *args],
                              cwd=REPO, capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and "rover-agent swarm:" in proc.stderr, args


def test_the_launchers_k_reaches_every_rover_and_is_otherwise_left_to_them(tmp_path: Path) -> None:
    """``--K`` starts every rover with that basis; without it the rovers take K from the config
    file, ROVER_AGENT_K or their own default (16), the same for all of them."""
    from rover_agent.swarm import plan_children, swarm_args

    def started_with(**given: object) -> list[str | None]:
        argvs = [c.argv for c in plan_children(swarm_args(**given)) if c.name.startswith("rover-")]
        return [a[a.index("--K") + 1] if "--K" in a else None for a in argvs]

    (tmp_path / "k14.toml").write_text("K = 14\n")
    assert started_with(n=5) == [None] * 5
    assert started_with(n=30, config=tmp_path / "k14.toml") == [None] * 30
    assert started_with(n=30, config=tmp_path / "k14.toml", K=12) == ["12"] * 30


def test_a_token_that_begins_with_a_dash_reaches_every_rover(tmp_path: Path) -> None:
    """``scripts/start`` draws a random URL-safe token, and one in 64 begins with "-": the
    launcher and every rover must read it as the token, not as an option."""
    from rover_agent.swarm import plan_children, swarm_args
    from tests.conftest import run_cli

    token = "-dash-first-token"
    rover = next(c for c in plan_children(swarm_args(n=1, token=token, state_root=tmp_path)) if c.name == "rover-1")
    assert f"--token={token}" in rover.argv
    args = rover.argv[rover.argv.index("run"):]
    done = run_cli(*args, "--print-config")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["token"] not in (None, "")  # set (printed redacted)
    start = (REPO / "scripts" / "start").read_text()
    assert '--token="$token"' in start
