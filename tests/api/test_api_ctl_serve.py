"""``rover-agent ctl`` against a live rover, and how the API is served inside the daemon."""

from __future__ import annotations

import argparse
import json
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI

from rover_agent.api import attach, check_bind, ctl, parse_rules, serve
from rover_agent.rover import Rover, make_driver
from rover_agent.testing import drawing, wait_for
from tests.api.conftest import TOKEN, Live, Served
from tests.conftest import RunningRovers


def run_ctl(live: Live, *argv: str, token: str | None = TOKEN) -> int:
    parser = argparse.ArgumentParser()
    ctl.add_arguments(parser)
    args = parser.parse_args(["--url", live.url, *(["--token", token] if token else []), *argv])
    return ctl.main(args)


def test_ctl_status_target_markers_commands(live: Live, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run_ctl(live, "status") == 0
    assert "rover" in capsys.readouterr().out
    assert run_ctl(live, "--json", "status") == 0
    assert json.loads(capsys.readouterr().out)["id"] == "r1"

    csv = tmp_path / "g.csv"
    csv.write_text("1 2\n3 4\n")
    assert run_ctl(live, "target", "put", str(csv)) == 0
    assert "version" in capsys.readouterr().out
    assert run_ctl(live, "target", "get", "--format", "csv") == 0
    np.testing.assert_allclose(np.loadtxt(capsys.readouterr().out.splitlines(), delimiter=","),
                               np.array([[1, 2], [3, 4]]) / 10)
    npy = tmp_path / "g.npy"
    np.save(npy, np.ones((3, 5)))
    assert run_ctl(live, "target", "put", str(npy)) == 0
    assert live.rover.state.target.shape == (3, 5)
    body = tmp_path / "d.json"
    body.write_text(json.dumps(drawing("nw")))
    assert run_ctl(live, "target", "put", str(body)) == 0
    assert live.rover.state.target.kind == "drawing"
    png = tmp_path / "t.png"
    assert run_ctl(live, "target", "get", "--format", "png", "--out", str(png)) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert run_ctl(live, "target", "put", str(png)) == 0  # an image is a density too
    capsys.readouterr()

    assert run_ctl(live, "marker", "add", "dd", "10", "10", "--id", "ctl-dd") == 0
    assert run_ctl(live, "marker", "list") == 0
    assert "ctl-dd" in capsys.readouterr().out
    assert run_ctl(live, "marker", "rm", "ctl-dd") == 0
    for kind, state in (("stop", "stop"), ("resume", "run")):
        assert run_ctl(live, kind) == 0
        assert live.rover.state.command.kind == state
    assert run_ctl(live, "target", "clear") == 0 and live.rover.state.target.shape == (1, 1)  # uniform
    assert run_ctl(live, "target", "put", str(body)) == 0


def test_ctl_errors_are_one_line_and_non_zero(live: Live, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert run_ctl(live, "stop", token=None) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "401" in err
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\n3\n")
    before = live.target_key()
    assert run_ctl(live, "target", "put", str(bad)) == 2  # read and refused here, nothing sent
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{bad} line 2" in err
    assert live.target_key() == before
    drawing = tmp_path / "drawing.json"
    drawing.write_text('{"drawing": {"width": 2, "height": 1, "attract": [true, 0]}}')
    assert run_ctl(live, "target", "put", str(drawing)) == 1  # the rover's strict numbers refuse it
    assert "drawing.attract.0" in capsys.readouterr().err
    assert live.target_key() == before
    assert run_ctl(live, "target", "put", str(tmp_path / "missing.csv")) == 2
    capsys.readouterr()
    parser = argparse.ArgumentParser()
    ctl.add_arguments(parser)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert ctl.main(parser.parse_args(["--url", f"http://127.0.0.1:{port}", "status"])) == 2
    assert capsys.readouterr().err.startswith("rover-agent ctl:")


@pytest.mark.asyncio
async def test_serve_reports_a_taken_port_as_oserror() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(OSError, match="could not start"):
            await serve(FastAPI(), "127.0.0.1", s.getsockname()[1])


def test_bind_and_rules_checks() -> None:
    check_bind("127.0.0.1", None, False)
    check_bind("0.0.0.0", TOKEN, False)
    check_bind("0.0.0.0", None, True)
    with pytest.raises(ValueError, match="token"):
        check_bind("0.0.0.0", None, False)
    assert parse_rules("ied=dd, hvt=ee") == {"ied": "dd", "hvt": "ee"}
    with pytest.raises(ValueError, match="KIND=ee"):
        parse_rules("ied=boom")


@pytest.mark.asyncio
async def test_attach_wires_the_api_into_the_rovers_task_group(tmp_path: Path, served: Served,
                                                              rovers: RunningRovers) -> None:
    """What the daemon does: ``attach(rover)`` then ``rover.run()``; the API answers, and stops with it."""
    import httpx

    (tmp_path / "open").mkdir()
    config = served.rover.config
    exposed = Rover(config.model_copy(update={"http_host": "0.0.0.0", "token": None}), make_driver(config),
                    tmp_path / "open")
    with pytest.raises(ValueError, match="token"):
        attach(exposed)
    exposed.log.close()

    async with httpx.AsyncClient(base_url=served.url) as c:
        r = await c.put("/api/target", json=drawing("nw"), headers={"Authorization": f"Bearer {TOKEN}"})
    ack = r.json()
    await rovers.stop(served.rover)
    assert ack["applied"] and served.rover.state.target is not None
    with socket.socket() as s:  # the port is free again once the rover stopped
        s.bind(("127.0.0.1", served.port))


def _asgi_get(live: Live, app: FastAPI, path: str) -> Any:
    import httpx

    async def get() -> httpx.Response:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://api") as c:
            return await c.get(path)

    return live.call(get())


def test_static_ui_is_served_at_the_root(live: Live, tmp_path: Path) -> None:
    from rover_agent.api import ApiSettings, create_app

    (tmp_path / "index.html").write_text("<title>operator</title>")
    app = create_app(live.rover, token=TOKEN, settings=ApiSettings(web_dir=tmp_path))
    r = _asgi_get(live, app, "/")
    assert r.status_code == 200 and "operator" in r.text
    assert _asgi_get(live, app, "/api/status").json()["id"] == "r1"  # the API still wins over the mount


def test_gossip_counters_reach_metrics(live: Live, monkeypatch: pytest.MonkeyPatch) -> None:
    from collections import Counter
    from types import SimpleNamespace

    from prometheus_client.parser import text_string_to_metric_families

    from rover_agent.api import create_app
    from rover_agent.comms.gossip import GossipStats

    stats = GossipStats(packets_in=5, packets_out=7, rejected=Counter({"auth_failed": 2, "replay": 1}))
    monkeypatch.setattr(live.rover.link, "gossip", SimpleNamespace(stats=stats))  # the endpoint's counters
    app = create_app(live.rover, token=TOKEN)
    fams = {f.name: f for f in text_string_to_metric_families(_asgi_get(live, app, "/metrics").text)}
    assert fams["rover_gossip_packets_in"].samples[0].value == 5
    assert fams["rover_gossip_packets_out"].samples[0].value == 7
    rejected = {s.labels["reason"]: s.value for s in fams["rover_gossip_packets_rejected"].samples}
    assert rejected == {"auth_failed": 2, "replay": 1}


def test_script_shortcuts_reach_ctl(live: Live, capsys: pytest.CaptureFixture[str]) -> None:
    """``rover-agent status|target|marker|command ... --url`` as the operator's scripts write it."""
    from rover_agent.cli import main as cli_main

    assert cli_main(["status", "--url", live.url, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["id"] == "r1"
    assert cli_main(["command", "stop", f"--url={live.url}", "--token", TOKEN]) == 0
    wait_for(lambda: live.rover.status()["command"] == "stop", 5, "stop")
    assert cli_main(["command", "resume", "--url", live.url, "--token", TOKEN]) == 0
    wait_for(lambda: live.rover.status()["command"] == "run", 5, "resume")
    assert cli_main(["marker", "list", "--url", live.url]) == 0
