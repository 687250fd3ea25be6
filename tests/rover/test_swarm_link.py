"""The Rover as the gossip layer's host (``rover.link``), in one process: what it adopts, what it refuses,
what it keeps across a restart, and the one-line refusal of an unauthenticated swarm."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rover_agent.comms import next_version
from rover_agent.comms.wire import (
    CommandAction,
    CommandMsg,
    MarkerAction,
    MarkerMsg,
    StateMsg,
    TargetMsg,
)
from rover_agent.safety import CommandState, apply_command
from rover_agent.testing import drawing
from rover_agent.vocabulary import Version
from tests.conftest import run_cli
from tests.rover.conftest import MakeRover

TEAM = "blue"


@pytest.fixture
def rover_settings() -> dict[str, Any]:
    """The daemon's defaults (its demonstration field), alone: no gossip endpoint."""
    return dict(id="r1", team=TEAM, gossip="off")


def command(action: CommandAction, counter: int, origin: str) -> CommandMsg:
    return CommandMsg(sender=origin, team=TEAM, version=Version(counter, origin), action=action)


@pytest.mark.asyncio
async def test_stop_is_never_lost_to_a_concurrent_resume(make_rover: MakeRover) -> None:
    rover = make_rover()
    assert await rover.on_command(command(CommandAction.STOP, 4, "a"))
    # Issued concurrently (same counter) by a rover whose id sorts higher: STOP still wins.
    assert not await rover.on_command(command(CommandAction.RESUME, 4, "zz"))
    assert rover.state.command.kind == "stop"
    # A RESUME issued after seeing the STOP (higher counter) does resume.
    assert await rover.on_command(command(CommandAction.RESUME, 5, "zz"))
    assert rover.state.command.kind == "run"
    msg = rover.current_command()
    assert msg is not None and msg.order == (5, int(CommandAction.RESUME), "zz")
    # The same order in the safety layer, with no messages involved.
    stop = CommandState("stop", 4, "a")
    assert apply_command(stop, "resume", 4, "zz") is None
    assert apply_command(CommandState("run", 4, "zz"), "stop", 4, "a") == stop


@pytest.mark.asyncio
async def test_a_gossiped_target_is_adopted_from_coefficients_and_survives_restart(tmp_path: Path,
                                                                                 make_rover: MakeRover) -> None:
    origin = make_rover(tmp_path / "origin", id="r0")
    rover = make_rover(tmp_path / "r1")
    result = await origin.apply_target(drawing("ne"))
    assert result.applied and (result.version, result.origin) == (1, "r0")
    msg = origin.current_target()
    assert msg is not None and msg.version == Version(1, "r0") and len(msg.phik) == origin.config.K ** 2 == 256
    assert await rover.on_target(msg)
    assert rover.state.target is not None and rover.state.target.kind == "coefficients"
    assert rover.state.target.source == "gossip:r0"
    assert np.allclose(rover.phik, origin.phik, atol=1e-5)  # 16-bit steps of the largest on the wire
    assert not await rover.on_target(msg)  # not newer: ignored
    # An operator change on this rover takes the next Lamport version after the adopted one.
    assert (await rover.apply_target(drawing("sw"))).version == 2
    origin.log.close()
    rover.log.close()
    again = make_rover(tmp_path / "origin", id="r0")
    assert again.state.target is not None and again.state.target.kind == "drawing"  # the grid as drawn
    assert again.current_target() == msg


@pytest.mark.asyncio
async def test_after_the_swarms_k_changes_a_rover_takes_the_same_target_again(tmp_path: Path,
                                                                          make_rover: MakeRover) -> None:
    """A rover that adopted a teammate's coefficients restarts with another K: it cannot use
    them, keeps their version (Lamport order), runs nothing, reports no target in force so the
    teammate that holds the drawing re-sends it, and takes that same version again."""
    origin = make_rover(tmp_path / "origin", id="r0", K=10)
    rover = make_rover(tmp_path / "r1", K=10)
    await origin.apply_target(drawing("ne"))
    msg = origin.current_target()
    assert msg is not None and await rover.on_target(msg)
    origin.log.close()
    rover.log.close()
    origin, rover = make_rover(tmp_path / "origin", id="r0", K=16), make_rover(tmp_path / "r1", K=16)
    assert rover.state.target is None and rover.state.target_version == msg.version
    assert rover.current_target() is None  # nothing to offer: not a "cleared" at that version
    assert rover.local_state().target_version == Version()  # so the origin's catch-up re-sends
    assert origin.local_state().target_version == msg.version  # the drawing, at the new K
    again = origin.current_target()
    assert again is not None and again.version == msg.version and again.K == 16
    assert not await rover.on_target(dataclasses.replace(again, phik=(), cleared=True))
    assert await rover.on_target(again)
    assert rover.state.target is not None and np.allclose(rover.phik, origin.phik, atol=1e-5)
    assert rover.local_state().target_version == msg.version and rover.current_target() is not None
    assert not await rover.on_target(again)  # in force now: the same version is old news


@pytest.mark.asyncio
async def test_targets_for_another_basis_or_field_are_refused(make_rover: MakeRover) -> None:
    rover = make_rover()
    L, K = rover.field.lengths, rover.config.K
    wrong_k = TargetMsg(sender="r0", team=TEAM, version=Version(1, "r0"), K=8, lengths=L, phik=(0.1,) * 64)
    wrong_field = TargetMsg(sender="r0", team=TEAM, version=Version(1, "r0"), K=K, lengths=(L[0] * 2, L[1]),
                            phik=(0.1,) * K**2)
    assert not await rover.on_target(wrong_k) and not await rover.on_target(wrong_field)
    assert rover.state.target is None and rover.status()["gossip"] == {"enabled": False}
    assert rover.swarm_counts["target_mismatch"] == 2
    cleared = TargetMsg(sender="r0", team=TEAM, version=Version(3, "r0"), K=K, lengths=L, cleared=True)
    assert await rover.on_target(cleared) and rover.state.target_version == Version(3, "r0")
    assert rover.current_target() is not None and rover.current_target().cleared  # type: ignore[union-attr]


@pytest.mark.asyncio
async def test_marker_tombstones_outrank_older_adds(make_rover: MakeRover) -> None:
    rover = make_rover()
    add = MarkerMsg(sender="r0", team=TEAM, version=Version(2, "r0"), action=MarkerAction.ADD, id="m1",
                    kind="dd", x=20.0, y=20.0)
    remove = MarkerMsg(sender="r2", team=TEAM, version=Version(3, "r2"), action=MarkerAction.REMOVE, id="m1")
    assert await rover.on_marker(remove)  # the removal arrives first
    assert not await rover.on_marker(add)  # the older add must not bring it back
    assert rover.state.live_markers == () and [m.version for m in rover.current_markers()] == [Version(3, "r2")]
    readd = MarkerMsg(sender="r0", team=TEAM, version=Version(4, "r0"), action=MarkerAction.ADD, id="m1",
                      kind="ee", x=30.0, y=20.0)
    assert await rover.on_marker(readd) and [m.kind for m in rover.state.live_markers] == ["ee"]
    # A local marker takes the next version after every marker version known.
    assert (await rover.add_marker("dd", 10.0, 10.0)).version == 5


@pytest.mark.asyncio
async def test_peer_states_feed_fusion_forecast_and_status(make_rover: MakeRover) -> None:
    rover = make_rover(dropout_s=5.0, K=10)  # the paper's basis: 100 coefficients a STATE
    await rover.apply_target(drawing("ne"))
    tv = rover.state.target_version
    now = time.monotonic()
    ck = tuple(float(v) for v in np.full(100, 0.01))
    mate = StateMsg(sender="r2", team=TEAM, role="explorer", x=10.0, y=20.0, lat=40.0801, lon=-88.2199, vx=1.0,
                    vy=0.0, battery=0.8, mode="drive", target_version=tv, coverage_s=30.0, K=10, ck=ck)
    other_team = StateMsg(sender="x9", team="red", x=5.0, y=5.0, target_version=tv, K=10, ck=ck)
    stale_target = StateMsg(sender="r3", team=TEAM, x=5.0, y=5.0, target_version=next_version(tv, "r3"),
                            K=10, ck=ck)
    for m in (mate, other_team, stale_target):
        rover.on_peer_state(m, now)
    own = np.zeros((10, 10))

    def team_size(at: float) -> int:
        return int(rover.peers.team_view(own, at, tv).size[0])

    view = rover.peers.team_view(own, now + 1.0, tv)
    assert team_size(now + 1.0) == 2 and np.allclose(view.ck[0], np.array(ck).reshape(10, 10) / 2)
    assert view.forecast is not None and view.forecast[0].shape == (10, 10)
    assert team_size(now + 10.0) == 1  # silent > dropout: out of fusion
    rover.on_peer_lost("r2")  # what gossip says once it is silent > dropout
    assert team_size(now + 1.0) == 1
    assert {p["id"]: p["lost"] for p in rover.status()["peers"]} == {"r2": True, "r3": False, "x9": False}
    rover.on_peer_state(mate, now + 10.0)  # heard again: back in
    assert team_size(now + 10.5) == 2


@pytest.mark.parametrize(
    ("args", "ok"),
    [
        (["--gossip-interface", "10.1.2.3"], False),
        (["--gossip-peers", "10.1.2.3:47474"], False),
        (["--gossip", "on"], False),
        (["--gossip-interface", "10.1.2.3", "--insecure"], True),
        (["--gossip-interface", "127.0.0.1"], True),
        (["--gossip-interface", "10.1.2.3", "--swarm-key", "ab" * 32], True),
        ([], True),  # no swarm configured: the rover runs alone
    ],
)
def test_a_swarm_without_a_key_off_loopback_is_refused_in_one_line(tmp_path: Path, args: list[str], ok: bool) -> None:
    res = run_cli("run", *args, "--state-dir", str(tmp_path / "st"), "--print-config", timeout=60)
    if ok:
        assert res.returncode == 0, res.stderr
        return
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "swarm_key: required for gossip on a non-loopback network" in lines[0], res.stderr


@pytest.mark.asyncio
async def test_an_operator_change_outranks_versions_teammates_already_hold(make_rover: MakeRover) -> None:
    """Lamport: the next version is after the newest this rover knows, heartbeats included, so
    the operator's latest action is not overruled by an older change still on its way."""
    rover = make_rover()
    held = StateMsg(sender="r2", team=TEAM, target_version=Version(7, "r2"), command_version=Version(4, "r2"))
    rover.on_peer_state(held, time.monotonic())
    assert (await rover.apply_target(drawing("ne"))).version == 8
    assert (await rover.command("stop")).version == 5
    # Another team's versions are not this team's clock.
    rover.on_peer_state(StateMsg(sender="x1", team="red", target_version=Version(50, "x1")), time.monotonic())
    assert (await rover.apply_target(drawing("sw"))).version == 9


def test_the_gossip_reads_on_the_control_tick_s_grid(make_rover: MakeRover) -> None:
    """The endpoint's looks, the heartbeat, the peer sweep, the background tasks and the control ticks share one
    phase (``pulse``), so a rover reads its teammates' heartbeats in the wakeup of a tick, just
    before it, and its tasks wake with the ticks."""
    rover = make_rover()
    period = rover.control.period
    assert 0.0 <= rover.control.phase < period
    config = rover.link.gossip_config()
    assert config.wake_phase_s == rover.control.phase
    assert config.receive_interval_s == pytest.approx(period)  # the defaults: 10 Hz, a look every 0.1 s
    assert config.wake_interval_s == period  # the heartbeat goes out on the ticks' grid too
    assert rover.wake_phase == rover.control.phase  # what the API's sampler and websocket pushes wake on
    for task in (rover.inbox, rover.status_file, rover.driver_link):
        assert task.phase == rover.control.phase, task
