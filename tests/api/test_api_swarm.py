"""Two rovers gossiping on loopback, each with its API: what one operator does reaches both."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from rover_agent.testing import drawing, wait_for
from tests.api.conftest import AUTH, Live, free_port


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Live, Live]]:
    port = free_port()
    key = secrets.token_hex(32)
    swarm = dict(gossip="on", gossip_interface="127.0.0.1", gossip_port=port, swarm_key=key, gossip_rate_hz=10.0)
    a = Live(Path(tmp_path_factory.mktemp("a")), id="ra", **swarm).start()
    b = Live(Path(tmp_path_factory.mktemp("b")), id="rb", **swarm).start()
    try:
        yield a, b
    finally:
        a.stop()
        b.stop()


def test_target_and_command_reach_the_team(pair: tuple[Live, Live]) -> None:
    a, b = pair
    with httpx.Client(base_url=a.url, timeout=10) as ca, httpx.Client(base_url=b.url, timeout=10) as cb:
        wait_for(lambda: any(p["id"] == "rb" for p in ca.get("/api/status").json()["peers"]), 10, "a hears b")
        ack = ca.put("/api/target", json=drawing("nw"), headers=AUTH).json()
        assert ack["applied"]
        wait_for(lambda: cb.get("/api/target").json()["version"] == ack["version"], 10, "b adopts the target")
        doc = cb.get("/api/target").json()
        assert doc["origin"] == "ra" and doc["kind"] == "coefficients" and doc["grid"] is not None
        g = doc["grid"]
        # Adopted as phi_k and reconstructed: still mostly in the NW quarter.
        import numpy as np

        grid = np.asarray(g["data"]).reshape(g["height"], g["width"])
        assert grid[: g["height"] // 2, : g["width"] // 2].sum() > 0.6
        assert ca.post("/api/commands/stop", headers=AUTH).json()["applied"]
        wait_for(lambda: cb.get("/api/status").json()["command"] == "stop", 10, "b stops")
        assert ca.post("/api/commands/resume", headers=AUTH).json()["applied"]
        wait_for(lambda: cb.get("/api/status").json()["command"] == "run", 10, "b resumes")
        # Team coverage fuses both rovers once they steer by the same target.
        wait_for(lambda: ca.get("/api/reconstruction").json()["team_size"] == 2, 10, "team of two")
        fams = {f.name: f for f in text_string_to_metric_families(ca.get("/metrics").text)}
        assert fams["rover_gossip_packets_in"].samples[0].value > 0
        alive = {s.labels["state"]: s.value for s in fams["rover_peers"].samples}
        assert alive["alive"] == 1


def test_a_detection_of_any_kind_reaches_every_rovers_panel(pair: tuple[Live, Live]) -> None:
    """Not only ee/dd: an operator on another rover's app sees what this rover's detector saw."""
    a, b = pair
    with httpx.Client(base_url=a.url, timeout=10) as ca, httpx.Client(base_url=b.url, timeout=10) as cb:
        wait_for(lambda: any(p["id"] == "rb" for p in ca.get("/api/status").json()["peers"]), 10, "a hears b")
        posted = ca.post("/api/detections", json={"tag_id": 41, "kind": "ied", "x": 12.0, "y": 9.0}, headers=AUTH)
        assert posted.status_code == 201 and posted.json()["detection"]["marker_kind"] is None

        def seen_on_b() -> list[dict[str, object]]:
            return [d for d in cb.get("/api/detections").json()["detections"] if d["tag_id"] == 41]

        wait_for(lambda: bool(seen_on_b()), 10, "b lists a's detection")
        d = seen_on_b()[0]
        assert (d["detector"], d["kind"], d["marker_kind"]) == ("ra", "ied", None)
        assert abs(float(d["x"]) - 12.0) < 0.01 and abs(float(d["y"]) - 9.0) < 0.01  # type: ignore[arg-type]
        assert not cb.get("/api/markers").json()["markers"]  # no rule here: no marker made of it
