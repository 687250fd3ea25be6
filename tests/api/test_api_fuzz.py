"""No input yields a server error: random and near-valid bodies against the live API.

A bounded stand-in for running schemathesis on ``/openapi.json``: every state-changing
endpoint, the query parameters of the reads, and the websocket's message handler.
"""

from __future__ import annotations

import json
from typing import Any

import httpx
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.api.conftest import AUTH, Live

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
                derandomize=True)

scalars = st.none() | st.booleans() | st.integers(-3, 2**40) | st.floats() | st.text(max_size=8)
json_values = st.recursive(scalars, lambda c: st.lists(c, max_size=6) | st.dictionaries(st.text(max_size=8), c,
                                                                                        max_size=4), max_leaves=24)
sides = st.integers(-1, 6) | st.sampled_from([0, 1025, 10**9]) | scalars
cells = st.lists(st.floats() | st.integers(-2, 3) | scalars, max_size=40)
grid_bodies = st.fixed_dictionaries({"grid": st.fixed_dictionaries({"width": sides, "height": sides, "data": cells})})
drawing_bodies = st.fixed_dictionaries({"drawing": st.fixed_dictionaries(
    {"width": sides, "height": sides}, optional={"attract": cells, "repel": cells})})
target_bodies = grid_bodies | drawing_bodies | json_values
marker_bodies = st.fixed_dictionaries({}, optional={
    "kind": st.sampled_from(["ee", "dd", "x"]) | scalars, "x": st.floats() | scalars, "y": st.floats() | scalars,
    "lat": st.floats() | scalars, "lon": st.floats() | scalars, "weight": st.floats() | scalars,
    "id": st.text(max_size=40) | scalars}) | json_values
detection_bodies = st.fixed_dictionaries({}, optional={
    "tag_id": st.integers(-5, 2**40) | scalars, "kind": st.text(max_size=10) | scalars,
    "x": st.floats() | scalars, "y": st.floats() | scalars, "detector": st.text(max_size=20) | scalars}) | json_values


def send(http: httpx.Client, method: str, path: str, body: Any) -> httpx.Response:
    raw = json.dumps(body, allow_nan=True)  # NaN/Infinity literals on purpose
    return http.request(method, path, content=raw, headers={**AUTH, "content-type": "application/json"})


@FUZZ
@given(body=target_bodies)
def test_put_target_never_5xx(live: Live, http: httpx.Client, body: Any) -> None:
    r = send(http, "PUT", "/api/target", body)
    assert r.status_code < 500, r.text
    if r.status_code >= 400:
        assert r.json()["detail"]


@FUZZ
@given(body=marker_bodies)
def test_post_marker_never_5xx(live: Live, http: httpx.Client, body: Any) -> None:
    r = send(http, "POST", "/api/markers", body)
    assert r.status_code < 500, r.text


@FUZZ
@given(body=detection_bodies)
def test_post_detection_never_5xx(live: Live, http: httpx.Client, body: Any) -> None:
    r = send(http, "POST", "/api/detections", body)
    assert r.status_code < 500, r.text


@FUZZ
@given(fmt=st.text(max_size=6) | st.sampled_from(["json", "csv", "png"]), res=st.text(max_size=6),
       size=st.text(max_size=6), csv=st.text(max_size=60))
def test_reads_and_csv_never_5xx(live: Live, http: httpx.Client, fmt: str, res: str, size: str, csv: str) -> None:
    assert http.get("/api/target", params={"format": fmt, "resolution": res, "size": size}).status_code < 500
    assert http.get("/api/reconstruction", params={"resolution": res}).status_code < 500
    r = http.put("/api/target", content=csv.encode("utf-8", "surrogatepass"),
                 headers={**AUTH, "content-type": "text/csv"})
    assert r.status_code < 500, r.text


@FUZZ
@given(msg=json_values | st.fixed_dictionaries(
    {"type": st.sampled_from(["deploy", "marker", "clear", "stop", "ping", "auth", "nope"])},
    optional={"target": target_bodies, "action": st.sampled_from(["add", "remove"]) | scalars,
              "kind": scalars, "x": scalars, "y": scalars, "marker_id": scalars, "id": scalars}))
def test_ws_answers_every_message(live: Live, msg: Any) -> None:
    text = json.dumps(msg, allow_nan=True)
    reply = json.loads(live.call(live.services.hub.answer(text)))
    assert reply["type"] in ("ack", "error")
    assert "internal error" not in reply.get("reason", ""), reply
