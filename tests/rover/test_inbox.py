"""The inbox applies each file exactly once, even when the rover is killed after it saved the
change but before it deleted the file."""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from rover_agent.rover import Rover
from rover_agent.state import InboxStamp, RoverState, StateStore, parse_target
from rover_agent.testing import drawing, wait_for
from rover_agent.vocabulary import Version
from tests.conftest import RunningRovers, read_status, until
from tests.rover.conftest import Daemons, MakeRover, drop, field_flags


@pytest.fixture
def rover_settings(rover_settings: dict[str, Any]) -> dict[str, Any]:
    return {**rover_settings, "sim_time_scale": 4.0}


def killed_before_the_delete(monkeypatch: pytest.MonkeyPatch, rover: Rover) -> list[Path]:
    """Make the rover "die" at the worst moment: when it is about to delete an inbox file,
    the file stays and the rover stops. Its state is on disk already, as after a kill."""
    real_unlink = Path.unlink
    kept: list[Path] = []

    def unlink(self: Path, missing_ok: bool = False) -> None:
        if self.parent.name == "inbox" and self.parent.parent == rover.state_dir:
            kept.append(self)
            rover.request_stop()
            return
        real_unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(Path, "unlink", unlink)
    return kept


def applied_targets(state_dir: Path) -> list[tuple[int, str]]:
    with sqlite3.connect(state_dir / "mission.sqlite") as db:
        return [tuple(r) for r in db.execute("SELECT version, origin FROM targets WHERE applied = 1")]


@pytest.mark.asyncio
async def test_a_target_left_behind_by_a_kill_is_deleted_not_applied_again(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, make_rover: MakeRover, rovers: RunningRovers) -> None:
    st = tmp_path / "st"
    first = make_rover(st)
    kept = killed_before_the_delete(monkeypatch, first)
    path = drop(st, "draw.json", drawing("ne"))
    rovers.start(first)
    await until(lambda: bool(kept), 10.0, "the inbox file applied")
    await rovers.stop(first)
    monkeypatch.undo()
    assert path.exists(), "the kill left the file behind"
    saved = StateStore(st).load()
    assert saved.target is not None and saved.target_version == Version(1, "r1")
    assert saved.inbox is not None and saved.inbox.name == "draw.json"  # in the same write as the target
    digest = saved.target.digest

    second = rovers.start(make_rover(st))
    await until(lambda: not path.exists(), 10.0, "the leftover deleted")
    await rovers.stop(second)
    after = StateStore(st).load()
    assert after.target_version == Version(1, "r1") and after.target is not None and after.target.digest == digest
    assert second.status()["target"]["version"] == 1
    assert applied_targets(st) == [(1, "r1")]  # one version of the drawing, one coverage restart


@pytest.mark.asyncio
async def test_the_same_file_dropped_again_later_is_applied(tmp_path: Path, make_rover: MakeRover,
                                                            rovers: RunningRovers) -> None:
    """The stamp only recognises the very file left behind: a new drop of the same name and
    the same bytes (a later moment) is a new operator action."""
    st = tmp_path / "st"
    rover = rovers.start(make_rover(st))
    for version in (1, 2):
        path = drop(st, "draw.json", drawing("sw"))
        os.utime(path, ns=(version * 10**18, version * 10**18))  # two distinct moments
        await until(lambda p=path, v=version: not p.exists() and rover.state.target_version.counter == v,
                    10.0, f"drop {version} applied")
    await rovers.stop(rover)
    assert rover.state.target_version == Version(2, "r1")


@pytest.mark.parametrize("body, check", [
    ({"command": "stop"}, lambda s: (s.command.kind, s.command.version) == ("stop", 1)),
    ({"marker": {"kind": "dd", "x": 10, "y": 10, "id": "m1"}}, lambda s: s.markers_version.counter == 1),
    # Clear is uniform exploration: a new flat target, as DELETE /api/target.
    ({"clear_target": True}, lambda s: s.target is not None and s.target.kind == "grid" and s.target.width == 1
     and s.target_version.counter == 1),
])
@pytest.mark.asyncio
async def test_every_kind_of_inbox_change_is_exactly_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, make_rover: MakeRover, rovers: RunningRovers,
        body: dict[str, Any], check: Callable[[RoverState], bool]) -> None:
    st = tmp_path / "st"
    first = make_rover(st)
    kept = killed_before_the_delete(monkeypatch, first)
    path = drop(st, "change.json", body)
    rovers.start(first)
    await until(lambda: bool(kept), 10.0, "the inbox file applied")
    await rovers.stop(first)
    monkeypatch.undo()
    assert path.exists() and check(StateStore(st).load())

    second = rovers.start(make_rover(st))
    await until(lambda: not path.exists(), 10.0, "the leftover deleted")
    await rovers.stop(second)
    assert check(StateStore(st).load()), "applied a second time"


def test_the_stamp_survives_the_state_file_and_old_files_load(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    stamp = InboxStamp.of("a.json", b'{"command": "stop"}', 123)
    store.save(RoverState(inbox=stamp))
    assert store.load().inbox == stamp
    doc = json.loads((tmp_path / "state.json").read_text())
    del doc["inbox"]  # a state file from before the stamp
    (tmp_path / "state.json").write_text(json.dumps(doc))
    assert store.load() == RoverState()


def test_a_real_daemon_restarted_after_the_kill_deletes_the_leftover(daemons: Daemons, tmp_path: Path) -> None:
    """The kill simulated on disk: the state a rover saved for an inbox target, its stamp,
    and the file still in the inbox. ``rover-agent run`` deletes it and keeps version 1."""
    st = tmp_path / "st"
    path = drop(st, "draw.json", drawing("nw"))
    stat = path.stat()
    target = parse_target(json.loads(path.read_bytes()), version=1, origin="rover-1", source="inbox")
    StateStore(st).save(RoverState(target=target, target_version=Version(1, "rover-1"),
                                   inbox=InboxStamp.of(path.name, path.read_bytes(), stat.st_mtime_ns)))
    daemons.start("--state-dir", str(st), *field_flags())
    wait_for(lambda: not path.exists(), 20, "the leftover deleted")
    after = StateStore(st).load()  # a re-apply would be saved before the delete
    assert after.target_version == Version(1, "rover-1") and after.target is not None
    assert after.target.digest == target.digest
    status = wait_for(lambda: (s := read_status(st)) and s, 15, "status")
    assert status["target"]["version"] == 1 and status["target"]["digest"] == target.digest
