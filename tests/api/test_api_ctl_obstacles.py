"""``rover-agent obstacle list|add|remove`` (and ``ctl obstacle ...``) against a live rover."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pymap3d
import pytest

from rover_agent.api import ctl
from rover_agent.cli import main as cli_main
from tests.api.conftest import TOKEN, Live

SW = (40.08, -88.22)  # the live rover's south-west corner (``tests.api.conftest.Live``: 60 m x 40 m)


def geo(x: float, y: float) -> tuple[float, float]:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, SW[0], SW[1], 0.0)
    return float(lat), float(lon)


def run_ctl(live: Live, *argv: str, token: str | None = TOKEN) -> int:
    parser = argparse.ArgumentParser()
    ctl.add_arguments(parser)
    args = parser.parse_args(["--url", live.url, *(["--token", token] if token else []), *argv])
    return ctl.main(args)


def outlines(live: Live) -> dict[str, list[tuple[float, float]]]:
    return {o.id: list(o.polygon) for o in live.rover.obstacles}


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rover-agent ctl:"), err
    return err


def test_add_list_remove_in_metres_latlon_and_from_a_file(live: Live, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert run_ctl(live, "obstacle", "add", "--id", "shed", "--xy", "5,5 10,5 10,9 5,9") == 0
    assert capsys.readouterr().out.strip() == "shed"
    assert outlines(live)["shed"] == [(5.0, 5.0), (10.0, 5.0), (10.0, 9.0), (5.0, 9.0)]

    corners = [geo(45, 5), geo(52, 5), geo(52, 12), geo(45, 12)]
    latlon = " ".join(f"{lat!r},{lon!r}" for lat, lon in corners)
    assert run_ctl(live, "obstacle", "add", "--id", "barn", "--latlon", latlon) == 0
    assert capsys.readouterr().out.strip() == "barn"
    barn = [c for p in outlines(live)["barn"] for c in p]
    assert barn == pytest.approx([45, 5, 52, 5, 52, 12, 45, 12], abs=1e-3)

    body = tmp_path / "silo.json"
    body.write_text(json.dumps({"id": "ignored", "polygon": [[5, 30], [9, 30], [9, 35]]}))
    assert run_ctl(live, "--json", "obstacle", "add", "--id", "silo", "--file", str(body)) == 0
    ack = json.loads(capsys.readouterr().out)
    assert ack["applied"] and ack["obstacle_id"] == "silo"  # --id wins over the file's
    version = ack["version"]
    assert live.rover.state.obstacles_version.counter == version

    assert run_ctl(live, "obstacle", "list") == 0
    out = capsys.readouterr().out
    assert f"v{version}@" in out and "edited" in out
    for oid in ("shed", "barn", "silo"):
        assert oid in out
    assert "5.0,5.0 10.0,5.0 10.0,9.0 5.0,9.0" in out
    assert run_ctl(live, "--json", "obstacle", "list") == 0
    assert {o["id"] for o in json.loads(capsys.readouterr().out)["obstacles"]} >= {"shed", "barn", "silo"}

    assert run_ctl(live, "obstacle", "remove", "shed") == 0
    assert capsys.readouterr().out.strip() == "removed shed"
    assert run_ctl(live, "obstacle", "rm", "barn") == 0
    capsys.readouterr()
    assert set(outlines(live)) == {"silo"}
    assert live.rover.state.obstacles_version.counter == version + 2
    saved = json.loads((live.rover.state_dir / "state.json").read_text())
    assert [o["id"] for o in saved["obstacles"]] == ["silo"]  # durable before the answer
    assert run_ctl(live, "obstacle", "remove", "silo") == 0
    capsys.readouterr()


def test_the_script_shortcut_reaches_ctl(live: Live, capsys: pytest.CaptureFixture[str]) -> None:
    """``rover-agent obstacle ... --url URL --token T`` as an operator's script writes it."""
    capsys.readouterr()
    assert cli_main(["obstacle", "add", "--id", "kiosk", "--xy", "50,30 55,30 55,35", "--url", live.url,
                     "--token", TOKEN]) == 0
    assert "kiosk" in outlines(live)
    assert cli_main(["obstacle", "list", f"--url={live.url}", "--json"]) == 0
    assert "kiosk" in {o["id"] for o in json.loads(capsys.readouterr().out.splitlines()[-1])["obstacles"]}
    assert cli_main(["obstacle", "remove", "kiosk", "--url", live.url, "--token", TOKEN]) == 0
    assert "kiosk" not in outlines(live)


@pytest.mark.parametrize("argv, code, says", [
    (("add", "--id", "x", "--xy", "1,1 4,1 4"), 2, "--xy: '4'"),
    (("add", "--id", "x", "--xy", "1,1 a,1 4,4"), 2, "two numbers"),
    (("add", "--id", "x", "--latlon", "  "), 2, "no vertices"),
    (("add", "--id", "x", "--file", "missing.json"), 2, "missing.json"),
    (("add", "--id", "x", "--file", "list.json"), 2, "JSON object"),
    (("add", "--id", "x", "--xy", "1,1 4,1"), 1, "422"),  # two vertices: the rover refuses
    (("add", "--id", "x", "--xy", "50,1 70,1 70,5"), 1, "422"),  # outside the 60 m field
    (("add", "--id", "x", "--xy", "25,15 35,15 35,25 25,25"), 1, "home"),  # over the home point
    (("add", "--id", "bad id!", "--xy", "1,1 4,1 4,4"), 1, "422"),
    (("remove", "nope"), 1, "404"),
])
def test_bad_input_is_one_line_and_a_non_zero_code_and_changes_nothing(
        live: Live, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        argv: tuple[str, ...], code: int, says: str) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "list.json").write_text("[[1, 1], [4, 1], [4, 4]]")
    before: Any = (live.rover.state.obstacles_version, outlines(live))
    capsys.readouterr()
    assert run_ctl(live, "obstacle", *argv) == code
    assert says in one_error_line(capsys)
    assert (live.rover.state.obstacles_version, outlines(live)) == before


def test_a_taken_id_and_a_missing_token_are_refused(live: Live, capsys: pytest.CaptureFixture[str]) -> None:
    assert run_ctl(live, "obstacle", "add", "--id", "twin", "--xy", "1,20 4,20 4,24") == 0
    capsys.readouterr()
    assert run_ctl(live, "obstacle", "add", "--id", "twin", "--xy", "1,30 4,30 4,34") == 1
    assert "409" in one_error_line(capsys)
    assert run_ctl(live, "obstacle", "remove", "twin", token=None) == 1
    assert "401" in one_error_line(capsys)
    assert "twin" in outlines(live)
    assert run_ctl(live, "obstacle", "remove", "twin") == 0


def test_an_outline_is_required_and_only_one(live: Live, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (("add", "--id", "x"), ("add", "--xy", "1,1 2,1 2,2", "--latlon", "1,1 2,1 2,2")):
        with pytest.raises(SystemExit) as exc:
            run_ctl(live, "obstacle", *argv)
        assert exc.value.code == 2
    capsys.readouterr()
