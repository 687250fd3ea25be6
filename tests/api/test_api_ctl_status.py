"""``rover-agent ctl status``'s summary: what an operator at a terminal reads."""

from __future__ import annotations

import pytest

from rover_agent.api import ctl


def status(team_size: int, K: int, needed: int) -> dict[str, object]:
    return {"id": "r1", "team": "blue", "role": "explorer", "link": "up", "command": "run", "team_size": team_size,
            "target": {"version": 3, "origin": "op", "kind": "drawing"}, "peers": [],
            "metric": {"value": 0.5, "normalized": 0.25, "K": K, "K_for_team": needed, "K_max": 16,
                       "largest_team": 63}}


def test_a_team_too_large_for_its_basis_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    ctl._print_status(status(30, 10, 12))
    out = capsys.readouterr().out
    assert "metric    0.250 (normalized)" in out
    assert "basis     K 10: a team of 30 needs K 12 on every rover" in out
    ctl._print_status(status(5, 10, 10))
    assert "basis" not in capsys.readouterr().out
    ctl._print_status(status(100, 16, 22))  # past what a message carries: K cannot follow
    assert "basis     K 16: a team of 100 needs K 22, more than a message carries (16): run it as teams of at most 63" \
        in capsys.readouterr().out
    old = status(100, 16, 22)
    del old["metric"]["largest_team"]  # type: ignore[attr-defined]  # a rover from before the status named it
    ctl._print_status(old)
    assert "more than a message carries (16): run it as smaller teams" in capsys.readouterr().out
