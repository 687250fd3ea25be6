"""The REST endpoints against a live rover over real HTTP: happy paths, bad input, auth."""

from __future__ import annotations

import json
import struct
from typing import Any

import httpx
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from rover_agent.testing import drawing, wait_for
from tests.api.conftest import AUTH, TOKEN, Live


def put_target(http: httpx.Client, body: Any, **kw: Any) -> httpx.Response:
    return http.put("/api/target", json=body, headers=AUTH, **kw)


def active_grid(http: httpx.Client) -> np.ndarray:
    doc = http.get("/api/target").json()
    g = doc["grid"]
    return np.asarray(g["data"]).reshape(g["height"], g["width"])


# ----------------------------------------------------------------------------- health, docs


def test_health_and_readiness_are_open(live: Live, http: httpx.Client) -> None:
    assert http.get("/healthz").json()["ok"] is True
    wait_for(lambda: http.get("/readyz").status_code == 200, 5, "ready")
    doc = http.get("/readyz").json()
    assert doc == {"ready": True, "driver": "up", "control_loop": "running", "detail": ""}


def test_schema_serves_the_limits_every_reader_enforces(http: httpx.Client) -> None:
    """The app keeps no copy of the limits: what ``/api/schema`` says is what a target is held to."""
    limits = http.get("/api/schema").json()["limits"]
    assert limits["K"] == 16 and limits["grid_side"] == 1024
    side = limits["grid_side"] + 1
    r = put_target(http, {"grid": {"width": side, "height": 1, "data": [1.0] * side}})
    assert r.status_code == 422 and str(limits["grid_side"]) in r.text


def test_openapi_and_docs(http: httpx.Client) -> None:
    spec = http.get("/openapi.json").json()
    for path in ("/api/status", "/api/target", "/api/markers", "/api/commands/{kind}", "/api/reconstruction",
                 "/api/metric-history", "/api/detections", "/metrics", "/healthz", "/readyz"):
        assert path in spec["paths"], path
    assert "TargetBody" in spec["components"]["schemas"]
    assert "bearer" in json.dumps(spec["components"]["securitySchemes"]).lower()
    assert http.get("/docs").status_code == 200


# ----------------------------------------------------------------------------- status


def test_status_has_the_design_fields(live: Live, http: httpx.Client) -> None:
    wait_for(lambda: http.get("/api/status").json()["position"] is not None, 5, "a position")
    s = http.get("/api/status").json()
    for key in ("id", "team", "role", "position", "heading_deg", "speed", "battery", "mode", "link", "ip",
                "target", "metric", "command", "peers"):
        assert key in s, key
    assert s["id"] == "r1" and s["team"] == "blue" and s["link"] == "up"
    assert set(s["position"]) >= {"lat", "lon", "x", "y"}
    assert set(s["target"]) >= {"version", "origin", "time", "kind"}
    assert set(s["metric"]) == {"value", "normalized", "K", "K_for_team", "K_max", "largest_team"}
    assert s["metric"]["K"] == 16 and s["metric"]["K_for_team"] == 4  # a lone rover needs far fewer modes
    assert s["metric"]["K_max"] == 16 and s["metric"]["largest_team"] == 63  # what 16 modes serve
    assert s["command"] in ("run", "stop", "recall") and isinstance(s["peers"], list)


# ----------------------------------------------------------------------------- target


def test_put_grid_then_get_it_back_normalised(live: Live, http: httpx.Client) -> None:
    before = live.rover.state.target_version.counter
    data = [float(i % 5) + 0.5 for i in range(6 * 4)]
    r = put_target(http, {"grid": {"width": 6, "height": 4, "data": data}})
    assert r.status_code == 200, r.text
    ack = r.json()
    assert ack["applied"] and ack["version"] == before + 1 and ack["origin"] == "r1"
    doc = http.get("/api/target").json()
    assert doc["version"] == ack["version"] and doc["origin"] == "r1" and doc["kind"] == "grid"
    g = doc["grid"]
    assert (g["width"], g["height"]) == (6, 4)
    np.testing.assert_allclose(g["data"], np.array(data) / sum(data))
    assert live.rover.state.target.kind == "grid"


def test_drawing_attract_upper_left_puts_the_mass_there(http: httpx.Client) -> None:
    assert put_target(http, drawing("nw")).status_code == 200
    g = active_grid(http)
    assert g.shape == (12, 20)
    assert g.sum() == pytest.approx(1.0)
    # Row 0 is north, column 0 west: the upper-left quarter of the grid is the NW field corner.
    assert g[:6, :10].sum() > 0.99


def test_csv_in_and_out(live: Live, http: httpx.Client) -> None:
    text = "1, 2, 3\n4, 5, 6\n"
    r = http.put("/api/target", content=text, headers={**AUTH, "content-type": "text/csv"})
    assert r.status_code == 200, r.text
    out = http.get("/api/target", params={"format": "csv"})
    assert out.headers["content-type"].startswith("text/csv")
    assert out.headers["x-target-version"] == str(r.json()["version"])
    back = np.loadtxt(out.text.splitlines(), delimiter=",")
    np.testing.assert_allclose(back, np.array([[1, 2, 3], [4, 5, 6]]) / 21.0)
    # Whitespace-separated, with a comment and a blank line, for a team.
    ws_text = "# two rows\n0 1\n\n2\t3\n"
    r = http.put("/api/target", content=ws_text, params={"team": "blue"}, headers={**AUTH, "content-type": "text/csv"})
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(active_grid(http), np.array([[0, 1], [2, 3]]) / 6.0)
    assert live.rover.state.target.team == "blue"


def test_png_is_the_target_over_the_field(http: httpx.Client) -> None:
    assert put_target(http, drawing("nw")).status_code == 200
    r = http.get("/api/target", params={"format": "png", "size": 300})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    png = r.content
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR"
    width, height = struct.unpack(">II", png[16:24])
    assert (width, height) == (300, 200)  # the 60 m x 40 m field's aspect


def test_delete_target_returns_to_uniform_exploration(live: Live, http: httpx.Client) -> None:
    assert put_target(http, drawing("nw")).status_code == 200
    v = live.rover.state.target_version.counter
    r = http.delete("/api/target", headers=AUTH)
    assert r.status_code == 200 and r.json()["applied"] and r.json()["version"] == v + 1
    doc = http.get("/api/target").json()
    assert doc["active"] is True and doc["version"] == v + 1
    data = doc["grid"]["data"]
    assert max(data) == min(data)  # flat: no place favoured
    # The safety reason is the last control tick's, and the calls above can all fall between
    # two ticks: a tick after the delete must not find the rover without a target.
    wait_for(lambda: live.rover.status()["safety"]["reason"] != "no target", 5, "a tick exploring the flat target")
    assert put_target(http, drawing("nw")).status_code == 200


def _grid(w: int, h: int, data: Any) -> dict[str, Any]:
    return {"grid": {"width": w, "height": h, "data": data}}


BAD_BODIES: list[tuple[str, bytes, int, str]] = [
    ("nan", b'{"grid": {"width": 2, "height": 1, "data": [1, NaN]}}', 422, "grid.data.1"),
    ("infinity", b'{"grid": {"width": 2, "height": 1, "data": [1, Infinity]}}', 422, "grid.data.1"),
    ("negative", json.dumps(_grid(2, 1, [1, -0.5])).encode(), 422, "grid.data.1"),
    ("all zero", json.dumps(_grid(2, 1, [0, 0])).encode(), 422, "all zero"),
    ("wrong length", json.dumps(_grid(3, 2, [1, 2, 3])).encode(), 422, "grid.data has 3 values"),
    ("not numbers", json.dumps(_grid(2, 1, ["a", 1])).encode(), 422, "grid.data.0"),
    ("oversize", json.dumps(_grid(2000, 1, [1.0] * 2000)).encode(), 422, "grid.width"),
    ("zero width", json.dumps(_grid(0, 1, [])).encode(), 422, "grid.width"),
    ("masks differ", json.dumps({"drawing": {"width": 3, "height": 2, "attract": [1, 0, 0, 0, 0, 0],
                                              "repel": [0, 1, 0]}}).encode(), 422, "drawing.repel has 3 values"),
    ("mask not 0/1", json.dumps({"drawing": {"width": 2, "height": 1, "attract": [2, 0]}}).encode(), 422,
     "drawing.attract.0"),
    ("no mask", json.dumps({"drawing": {"width": 2, "height": 1}}).encode(), 422, "attract"),
    ("both kinds", json.dumps({**_grid(1, 1, [1]), **drawing("nw", 2, 2)}).encode(), 422, "exactly one"),
    ("neither kind", b'{"team": "blue"}', 422, "exactly one"),
    ("unknown key", json.dumps({**_grid(1, 1, [1]), "colour": "red"}).encode(), 422, "colour"),
    ("bad team", json.dumps({**_grid(1, 1, [1]), "team": 5}).encode(), 422, "team"),
    ("not an object", b"[1, 2, 3]", 422, "body"),
    # Strict numbers: booleans and numeric strings are not densities, sizes or stroke cells.
    ("boolean densities", json.dumps(_grid(2, 1, [True, False])).encode(), 422, "grid.data.0"),
    ("one boolean density", json.dumps(_grid(2, 1, [1, True])).encode(), 422, "grid.data.1"),
    ("numeric strings", json.dumps(_grid(2, 1, ["1", "0.5"])).encode(), 422, "grid.data.0"),
    ("string width", json.dumps(_grid("2", 1, [1, 1])).encode(), 422, "grid.width"),
    ("boolean height", json.dumps(_grid(1, True, [1])).encode(), 422, "grid.height"),
    ("fractional width", json.dumps(_grid(2.0, 1, [1, 1])).encode(), 422, "grid.width"),
    ("boolean stroke", json.dumps({"drawing": {"width": 2, "height": 1, "attract": [True, 0]}}).encode(), 422,
     "drawing.attract.0"),
    ("string stroke", json.dumps({"drawing": {"width": 2, "height": 1, "repel": [0, "1"]}}).encode(), 422,
     "drawing.repel.1"),
    ("malformed json", b'{"grid": {"width": 2,', 400, "malformed JSON"),
    ("empty body", b"", 400, "malformed JSON"),
]


@pytest.mark.parametrize(("name", "body", "status", "names"), BAD_BODIES, ids=[b[0] for b in BAD_BODIES])
def test_bad_target_is_refused_and_the_target_unchanged(
    live: Live, http: httpx.Client, name: str, body: bytes, status: int, names: str
) -> None:
    before = live.target_key()
    r = http.put("/api/target", content=body, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == status, r.text
    doc = r.json()
    assert names in doc["detail"], doc
    assert live.target_key() == before


def test_bad_csv_names_the_line(live: Live, http: httpx.Client) -> None:
    before = live.target_key()
    for text, names in (("1,2\n3\n", "line 2"), ("1,x\n", "line 1"), ("1,nan\n", "NaN"), ("1,-2\n", "negative"),
                        ("", "no grid rows")):
        r = http.put("/api/target", content=text, headers={**AUTH, "content-type": "text/csv"})
        assert r.status_code == 422 and names in r.json()["detail"], (text, r.text)
    assert live.target_key() == before


def test_body_over_the_limit_is_413(live: Live, http: httpx.Client) -> None:
    before = live.target_key()
    big = b'{"grid": {"width": 1, "height": 1, "data": [1' + b" " * (5 * 1024 * 1024) + b"]}}"
    r = http.put("/api/target", content=big, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 413 and "exceeds" in r.json()["detail"]
    assert live.target_key() == before


def test_other_team_target_is_declined(live: Live, http: httpx.Client) -> None:
    before = live.target_key()
    r = put_target(http, {**drawing("nw"), "team": "red"})
    assert r.status_code == 409 and "team" in r.json()["detail"]
    assert live.target_key() == before


# ----------------------------------------------------------------------------- auth


STATE_CHANGES: list[tuple[str, str, Any]] = [
    ("PUT", "/api/target", drawing("nw")),
    ("DELETE", "/api/target", None),
    ("POST", "/api/markers", {"kind": "dd", "x": 5, "y": 5}),
    ("DELETE", "/api/markers", None),
    ("POST", "/api/commands/stop", None),
    ("POST", "/api/detections", {"tag_id": 1, "kind": "ied", "x": 3, "y": 3}),
]


@pytest.mark.parametrize("header", [None, "Bearer wrong-token-0123456789", f"Basic {TOKEN}", "Bearer"])
def test_state_changes_need_the_token(live: Live, http: httpx.Client, header: str | None) -> None:
    before = (live.target_key(), live.rover.state.command, live.rover.state.markers, live.rover.state.markers_version)
    for method, path, body in STATE_CHANGES:
        headers = {} if header is None else {"Authorization": header}
        r = http.request(method, path, json=body, headers=headers)
        assert r.status_code == 401, (method, path, r.text)
        assert "token" in r.json()["detail"]
        assert r.headers.get("www-authenticate") == "Bearer"
    after = (live.target_key(), live.rover.state.command, live.rover.state.markers, live.rover.state.markers_version)
    assert after == before


def test_reads_stay_open(http: httpx.Client) -> None:
    for path in ("/healthz", "/api/status", "/api/target", "/api/markers", "/api/reconstruction",
                 "/api/metric-history", "/api/detections", "/metrics", "/openapi.json"):
        assert http.get(path).status_code == 200, path


# ----------------------------------------------------------------------------- markers


def test_markers_add_list_move_remove(live: Live, http: httpx.Client) -> None:
    r = http.post("/api/markers", json={"kind": "ee", "x": 12.5, "y": 30.0, "weight": 2.0}, headers=AUTH)
    assert r.status_code == 201, r.text
    mid = r.json()["marker_id"]
    s = live.rover.status()
    lat, lon = s["position"]["lat"], s["position"]["lon"]  # somewhere inside the field
    r2 = http.post("/api/markers", json={"kind": "dd", "lat": lat, "lon": lon, "id": "dd-1"}, headers=AUTH)
    assert r2.status_code == 201, r2.text
    assert r2.json()["x"] == pytest.approx(s["position"]["x"], abs=0.01)
    listed = {m["id"]: m for m in http.get("/api/markers").json()["markers"]}
    assert listed[mid]["kind"] == "ee" and listed[mid]["x"] == 12.5 and listed[mid]["weight"] == 2.0
    assert listed["dd-1"]["lat"] == pytest.approx(lat)
    # Moving: the same id again.
    assert http.post("/api/markers", json={"kind": "dd", "x": 1, "y": 2, "id": "dd-1"}, headers=AUTH).status_code == 201
    assert {m["id"]: m for m in http.get("/api/markers").json()["markers"]}["dd-1"]["x"] == 1.0
    assert http.delete(f"/api/markers/{mid}", headers=AUTH).json()["applied"]
    assert http.delete(f"/api/markers/{mid}", headers=AUTH).status_code == 404
    r = http.delete("/api/markers", headers=AUTH)
    assert r.status_code == 200 and [x["marker_id"] for x in r.json()["removed"]] == ["dd-1"]
    assert http.get("/api/markers").json()["markers"] == []


@pytest.mark.parametrize(("body", "names"), [
    ({"kind": "ee", "x": 500, "y": 5}, "outside the field"),
    ({"kind": "xx", "x": 5, "y": 5}, "kind"),
    ({"kind": "ee", "x": 5}, "x and y"),
    ({"kind": "ee", "x": 5, "y": 5, "lat": 40.08, "lon": -88.22}, "not both"),
    ({"kind": "ee", "x": 5, "y": 5, "weight": -1}, "weight"),
    ({"kind": "ee", "x": 5, "y": 5, "id": "bad id!"}, "id"),
    ({"kind": "ee", "x": "5", "y": 5}, "x: Input should be a valid number"),
    ({"kind": "ee", "x": 5, "y": False}, "y: Input should be a valid number"),
    ({"kind": "dd", "lat": "40.0801", "lon": -88.2188}, "lat: Input should be a valid number"),
    ({"kind": "dd", "lat": 40.0801, "lon": True}, "lon: Input should be a valid number"),
    ({"kind": "ee", "x": 5, "y": 5, "weight": "2"}, "weight: Input should be a valid number"),
    ({"kind": "ee", "x": 5, "y": 5, "weight": True}, "weight: Input should be a valid number"),
])
def test_bad_marker_is_refused(live: Live, http: httpx.Client, body: dict[str, Any], names: str) -> None:
    before = live.rover.state.markers
    r = http.post("/api/markers", json=body, headers=AUTH)
    assert r.status_code == 422 and names in r.json()["detail"], r.text
    assert live.rover.state.markers == before


# ----------------------------------------------------------------------------- commands


def test_stop_recall_resume(live: Live, http: httpx.Client) -> None:
    for kind, state in (("stop", "stop"), ("recall", "recall"), ("resume", "run")):
        r = http.post(f"/api/commands/{kind}", headers=AUTH)
        assert r.status_code == 200 and r.json()["applied"], r.text
        assert http.get("/api/status").json()["command"] == state
    assert http.post("/api/commands/explode", headers=AUTH).status_code == 422


# ----------------------------------------------------------------------------- coverage


def test_reconstruction_and_metric_history(live: Live, http: httpx.Client) -> None:
    assert put_target(http, drawing("nw")).status_code == 200
    version = live.rover.state.target_version.counter
    wait_for(lambda: http.get("/api/reconstruction").json()["data"] is not None, 5, "coverage")
    doc = http.get("/api/reconstruction", params={"resolution": 30}).json()
    assert (doc["width"], doc["height"]) == (30, 20) and len(doc["data"]) == 600
    assert doc["team_size"] == 1 and doc["target_version"] == version
    assert all(np.isfinite(doc["data"]))
    assert http.get("/api/reconstruction", params={"resolution": 0}).status_code == 422
    assert http.get("/api/reconstruction", params={"resolution": 10_000}).status_code == 422
    wait_for(lambda: len(http.get("/api/metric-history").json()["points"]) >= 3, 6, "metric samples")
    hist = http.get("/api/metric-history").json()
    assert hist["target_version"] == version
    ts = [p["t"] for p in hist["points"]]
    assert ts == sorted(ts) and all(p["normalized"] is None or 0 <= p["normalized"] <= 1 for p in hist["points"])


# ----------------------------------------------------------------------------- detections


def test_detections_rules_off_by_default(live: Live, http: httpx.Client) -> None:
    markers = live.rover.state.live_markers
    r = http.post("/api/detections", json={"tag_id": 7, "kind": "ied", "x": 20, "y": 10}, headers=AUTH)
    assert r.status_code == 201, r.text
    assert r.json()["marker"] is None
    doc = http.get("/api/detections").json()
    assert doc["rules"] == {}
    assert any(d["tag_id"] == 7 and d["kind"] == "ied" for d in doc["detections"])
    assert live.rover.state.live_markers == markers
    bad = http.post("/api/detections", json={"tag_id": 7, "kind": "ied", "x": 200, "y": 10}, headers=AUTH)
    assert bad.status_code == 422 and "outside" in bad.json()["detail"]


@pytest.mark.parametrize(("body", "names"), [
    ({"tag_id": "7", "kind": "ied", "x": 20, "y": 10}, "tag_id: Input should be a valid integer"),
    ({"tag_id": True, "kind": "ied", "x": 20, "y": 10}, "tag_id: Input should be a valid integer"),
    ({"tag_id": 7.5, "kind": "ied", "x": 20, "y": 10}, "tag_id"),
    ({"tag_id": 7, "kind": "ied", "x": "20", "y": 10}, "x: Input should be a valid number"),
    ({"tag_id": 7, "kind": "ied", "lat": 40.0801, "lon": "-88.2188"}, "lon: Input should be a valid number"),
])
def test_detection_with_a_number_that_is_not_a_number_is_refused(live: Live, http: httpx.Client,
                                                                 body: dict[str, Any], names: str) -> None:
    before = http.get("/api/detections").json()["detections"]
    r = http.post("/api/detections", json=body, headers=AUTH)
    assert r.status_code == 422 and names in r.json()["detail"], r.text
    assert http.get("/api/detections").json()["detections"] == before


def test_detection_rule_makes_a_marker(live: Live) -> None:
    """A second app on the same rover, with rules on: ied -> dd, hvt -> ee."""
    from rover_agent.api import ApiSettings, create_app

    app = create_app(live.rover, token=TOKEN, settings=ApiSettings(detection_rules={"ied": "dd", "hvt": "ee"}))

    async def post() -> httpx.Response:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://api") as c:
            return await c.post("/api/detections", json={"tag_id": 3, "kind": "hvt", "x": 40, "y": 30}, headers=AUTH)

    r = live.call(post())
    assert r.status_code == 201, r.text
    doc = r.json()
    assert doc["marker"]["applied"] and doc["detection"]["marker_id"] == "det-r1-3"
    assert doc["detection"]["shared"] is True
    m = next(m for m in live.rover.state.live_markers if m.id == "det-r1-3")
    assert (m.kind, m.x, m.y) == ("ee", 40.0, 30.0)
    assert any(d.tag_id == 3 and d.kind == "hvt" and d.marker_kind == "ee" for d in live.rover.state.detections)


# ----------------------------------------------------------------------------- metrics


def test_metrics_parse_as_prometheus_text(http: httpx.Client) -> None:
    r = http.get("/metrics")
    assert r.headers["content-type"].startswith("text/plain")
    families = {f.name: f for f in text_string_to_metric_families(r.text)}
    for name in ("rover_control_tick_duration_seconds", "rover_control_ticks", "rover_control_missed_ticks",
                 "rover_ergodic_metric", "rover_peers", "rover_ws_clients", "rover_target_version"):
        assert name in families, sorted(families)
    hist = families["rover_control_tick_duration_seconds"]
    count = next(s.value for s in hist.samples if s.name.endswith("_count"))
    assert count > 0
    states = {s.labels["state"] for s in families["rover_peers"].samples}
    assert states == {"alive", "lost"}
