"""Obstacles through the real API on a real rover: list, add, replace, delete, refuse, persist."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import pymap3d
import pytest

from tests.api.conftest import AUTH, Live

SW = (40.08, -88.22)
SHED = [[10.0, 10.0], [16.0, 10.0], [16.0, 16.0], [10.0, 16.0]]


def geo(x: float, y: float) -> list[float]:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, SW[0], SW[1], 0.0)
    return [float(lat), float(lon)]


def configured() -> list[dict[str, Any]]:
    return [{"id": "hangar", "polygon": [geo(40, 25), geo(48, 25), geo(48, 32), geo(40, 32)]}]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Any:
    server = Live(tmp_path_factory.mktemp("rover"), obstacles=configured()).start()
    try:
        yield server
    finally:
        server.stop()


def ids(http: httpx.Client) -> list[str]:
    return [o["id"] for o in http.get("/api/obstacles").json()["obstacles"]]


def set_key(live: Live) -> tuple[Any, ...]:
    """What must stay the same when an edit is refused."""
    s = live.rover.state
    return (s.obstacles_version, s.obstacles, (live.rover.state_dir / "state.json").read_bytes())


def test_configured_obstacles_are_listed_and_in_status(http: httpx.Client) -> None:
    doc = http.get("/api/obstacles").json()
    assert doc["source"] == "config" and doc["version"] == 0
    (hangar,) = doc["obstacles"]
    assert hangar["id"] == "hangar"
    xs = sorted(round(p[0]) for p in hangar["polygon"])
    assert xs == [40, 40, 48, 48]
    assert hangar["latlon"][0] == pytest.approx(configured()[0]["polygon"][0], abs=1e-7)
    status = http.get("/api/status").json()
    assert len(status["obstacles"]) == 1 and len(status["obstacles"][0]) == 4
    assert status["obstacle_set"]["items"][0]["id"] == "hangar"
    assert status["planner"]["state"] in ("idle", "clear", "detouring", "blocked", "inside")
    metrics = http.get("/metrics").text
    assert 'rover_obstacles{rover="r1"} 1.0' in metrics and "rover_planner_state{" in metrics


def test_add_in_metres_and_latlon_replace_and_delete(live: Live, http: httpx.Client) -> None:
    r = http.post("/api/obstacles", json={"id": "shed", "polygon": SHED}, headers=AUTH)
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["applied"] and first["obstacle_id"] == "shed" and first["origin"] == "r1"
    assert ids(http) == ["hangar", "shed"]
    assert http.get("/api/obstacles").json()["source"] == "edited"

    r = http.post("/api/obstacles", json={"latlon": [geo(2, 30), geo(6, 30), geo(4, 36)]}, headers=AUTH)
    assert r.status_code == 201, r.text
    made = r.json()["obstacle_id"]
    assert made in ids(http) and r.json()["version"] > first["version"]
    tri = next(o for o in http.get("/api/obstacles").json()["obstacles"] if o["id"] == made)
    assert tri["polygon"][2] == pytest.approx([4.0, 36.0], abs=0.01)

    bigger = [[10.0, 10.0], [18.0, 10.0], [18.0, 18.0], [10.0, 18.0]]
    r = http.put("/api/obstacles/shed", json={"polygon": bigger}, headers=AUTH)
    assert r.status_code == 200, r.text
    shed = next(o for o in http.get("/api/obstacles").json()["obstacles"] if o["id"] == "shed")
    assert shed["polygon"] == bigger

    r = http.delete(f"/api/obstacles/{made}", headers=AUTH)
    assert r.status_code == 200 and r.json()["applied"]
    assert made not in ids(http)
    # The planner steers by the edited set: its map now has the two remaining buildings.
    assert live.rover.control.steering.raw.n_polygons == 2


@pytest.mark.parametrize(
    ("body", "status", "expect"),
    [
        ({"polygon": [[1, 1], [5, 1]]}, 422, "polygon"),
        ({"polygon": [[1, 1], [5, 5], [5, 1], [1, 5]]}, 422, "crosses itself"),
        ({"polygon": [[50, 30], [70, 30], [70, 35]]}, 422, "outside"),
        ({"polygon": [[1, 1], [2, 2], [3, 3]]}, 422, "zero area"),
        ({"polygon": [[1, 1], [1, 1], [5, 1], [5, 5]]}, 422, "vertex 1 repeats vertex 0"),
        ({"polygon": [[1, 1], [5, 1], [5, 5]], "latlon": [geo(1, 1), geo(5, 1), geo(5, 5)]}, 422, "not both"),
        ({"polygon": [[1, 1], [5, 1], ["x", 5]]}, 422, "polygon"),
        ({"id": "bad id!", "polygon": [[1, 1], [5, 1], [5, 5]]}, 422, "id"),
        ({"id": "hangar", "polygon": [[1, 1], [5, 1], [5, 5]]}, 409, "exists"),
        ({"polygon": [[25, 15], [35, 15], [35, 25], [25, 25]]}, 422, "home point"),
        ({"polygon": [[1, 1], [5, 1], [5, 5]], "shape": "box"}, 422, "shape"),
        # Strict numbers: a numeric string or a boolean is not a coordinate.
        ({"polygon": [[1, 1], [5, 1], ["5", 5]]}, 422, "polygon.2.0"),
        ({"polygon": [[1, 1], [5, 1], [5, True]]}, 422, "polygon.2.1"),
        ({"latlon": [geo(1, 1), geo(5, 1), [str(geo(5, 5)[0]), geo(5, 5)[1]]]}, 422, "latlon.2.0"),
    ],
)
def test_bad_input_is_refused_and_changes_nothing(live: Live, http: httpx.Client, body: dict[str, Any],
                                                  status: int, expect: str) -> None:
    before = set_key(live)
    r = http.post("/api/obstacles", json=body, headers=AUTH)
    assert r.status_code == status, r.text
    assert expect in r.json()["detail"]
    assert set_key(live) == before


def test_a_set_too_large_for_one_datagram_is_refused(live: Live, http: httpx.Client) -> None:
    before = set_key(live)
    grid = [[[x, y], [x + 1.0, y], [x + 1.0, y + 1.0], [x, y + 1.0]]
            for x in range(2, 58, 3) for y in (2.0, 6.0, 34.0)]
    refused = None
    for n, poly in enumerate(grid):
        r = http.post("/api/obstacles", json={"id": f"box-{n}", "polygon": poly}, headers=AUTH)
        if r.status_code != 201:
            refused = r
            break
    assert refused is not None and refused.status_code == 422
    assert "does not fit" in refused.json()["detail"]
    kept = ids(http)
    for oid in kept:
        if oid.startswith("box-"):
            assert http.delete(f"/api/obstacles/{oid}", headers=AUTH).status_code == 200
    assert live.rover.state.obstacles == before[1]


def test_edits_need_the_token_and_unknown_ids_are_404(live: Live, http: httpx.Client) -> None:
    before = set_key(live)
    assert http.post("/api/obstacles", json={"polygon": SHED}).status_code == 401
    assert http.delete("/api/obstacles/hangar").status_code == 401
    assert http.put("/api/obstacles/hangar", json={"polygon": SHED}).status_code == 401
    assert http.post("/api/obstacles", json={"polygon": SHED},
                     headers={"Authorization": "Bearer wrong-token-000000"}).status_code == 401
    assert http.delete("/api/obstacles/nope", headers=AUTH).status_code == 404
    assert http.put("/api/obstacles/nope", json={"polygon": SHED}, headers=AUTH).status_code == 404
    assert http.put("/api/obstacles/hangar", json={"id": "other", "polygon": SHED}, headers=AUTH).status_code == 422
    assert set_key(live) == before


def test_websocket_adds_and_removes(live: Live) -> None:
    from websockets.sync.client import connect

    with connect(live.ws_url) as ws:
        ws.send(json.dumps({"type": "auth", "id": 1, "token": AUTH["Authorization"].split()[1]}))
        for _ in range(20):
            if json.loads(ws.recv(timeout=5)).get("id") == 1:
                break
        ws.send(json.dumps({"type": "obstacle", "id": 2, "obstacle_id": "tent",
                            "polygon": [[50, 5], [55, 5], [55, 9]]}))
        ack = _answer(ws, 2)
        assert ack["type"] == "ack" and ack["obstacle_id"] == "tent"
        assert any(o.id == "tent" for o in live.rover.obstacles)
        ws.send(json.dumps({"type": "obstacle", "id": 3, "action": "remove", "obstacle_id": "tent"}))
        assert _answer(ws, 3)["type"] == "ack"
        assert not any(o.id == "tent" for o in live.rover.obstacles)


def _answer(ws: Any, mid: int) -> dict[str, Any]:
    for _ in range(50):
        doc = json.loads(ws.recv(timeout=5))
        if doc.get("id") == mid:
            return doc  # type: ignore[no-any-return]
    raise AssertionError(f"no answer to message {mid}")


def test_edited_obstacles_survive_a_restart(tmp_path: Path) -> None:
    first = Live(tmp_path, obstacles=configured()).start()
    try:
        with httpx.Client(base_url=first.url, timeout=10) as http:
            assert http.post("/api/obstacles", json={"id": "shed", "polygon": SHED}, headers=AUTH).status_code == 201
            assert http.delete("/api/obstacles/hangar", headers=AUTH).status_code == 200
            version = http.get("/api/obstacles").json()["version"]
    finally:
        first.stop()
    again = Live(tmp_path, obstacles=configured()).start()
    try:
        with httpx.Client(base_url=again.url, timeout=10) as http:
            doc = http.get("/api/obstacles").json()
            # The edited set wins over the config it started from: the hangar stays deleted.
            assert [o["id"] for o in doc["obstacles"]] == ["shed"]
            assert doc["version"] == version and doc["source"] == "edited"
            assert http.get("/api/status").json()["obstacles"] == [SHED]
    finally:
        again.stop()
