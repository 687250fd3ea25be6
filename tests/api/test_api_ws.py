"""The operator websocket against a real uvicorn server, with the ``websockets`` client."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from rover_agent.api import ApiSettings
from rover_agent.testing import drawing, wait_for
from tests.api.conftest import TOKEN, Live


def recv_until(ws: ClientConnection, kind: str, timeout: float = 5.0, **match: Any) -> dict[str, Any]:
    """The next message of ``type == kind`` (and matching fields), skipping pushes in between."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"no {kind} message {match} within {timeout} s")
        msg = json.loads(ws.recv(timeout=left))
        if msg.get("type") == kind and all(msg.get(k) == v for k, v in match.items()):
            return msg


@pytest.fixture
def ws(live: Live) -> Iterator[ClientConnection]:
    with connect(f"{live.ws_url}?token={TOKEN}", open_timeout=5) as conn:
        recv_until(conn, "hello")
        yield conn


def test_pushes_snapshots_and_reconstruction(live: Live, ws: ClientConnection) -> None:
    live.call(live.rover.apply_target(drawing("nw")))
    version = live.rover.state.target_version.counter
    snap = recv_until(ws, "snapshot")
    while snap["target"]["version"] != version:  # the one sent on connect may predate the deploy
        snap = recv_until(ws, "snapshot")
    assert snap["rover"]["id"] == "r1" and "peers" in snap and "metric" in snap
    assert snap["rover"]["position"] is not None and snap["target"]["origin"] == "r1"
    t0 = time.monotonic()
    recv_until(ws, "snapshot")
    recv_until(ws, "snapshot")
    assert time.monotonic() - t0 < 1.5  # about 5 Hz
    recon = recv_until(ws, "reconstruction", timeout=5)
    assert recon["width"] * recon["height"] == len(recon["data"] or [0] * recon["width"] * recon["height"])


def test_deploy_is_acked_with_the_version_and_applied(live: Live, ws: ClientConnection) -> None:
    before = live.rover.state.target_version.counter
    ws.send(json.dumps({"type": "deploy", "id": "d1", "target": drawing("se")}))
    ack = recv_until(ws, "ack", id="d1")
    assert ack["op"] == "deploy" and ack["applied"] and ack["version"] == before + 1 and ack["origin"] == "r1"
    rec = live.rover.state.target
    assert rec.version == before + 1 and rec.kind == "drawing" and rec.attract[-1, -1]  # SE corner drawn
    # The body's keys inline work too.
    ws.send(json.dumps({"type": "deploy", "id": "d2", **drawing("nw")}))
    assert recv_until(ws, "ack", id="d2")["version"] == before + 2


def test_bad_messages_get_errors_and_the_connection_stays(live: Live, ws: ClientConnection) -> None:
    before = live.target_key()
    ws.send("{not json")
    assert "malformed JSON" in recv_until(ws, "error")["reason"]
    ws.send(json.dumps({"type": "launch", "id": 1}))
    assert "type" in recv_until(ws, "error", id=1)["reason"]
    ws.send(json.dumps({"type": "deploy", "id": 2, "target": {"grid": {"width": 2, "height": 1, "data": [1, -1]}}}))
    err = recv_until(ws, "error", id=2)
    assert "grid.data.1" in err["reason"] and err["status"] == 422
    ws.send(b"\x00\x01binary")
    assert "text" in recv_until(ws, "error")["reason"]
    assert live.target_key() == before
    ws.send(json.dumps({"type": "ping", "id": 3}))
    assert recv_until(ws, "ack", id=3)["op"] == "ping"


@pytest.mark.parametrize(("message", "names"), [
    ({"type": "deploy", "target": {"grid": {"width": 2, "height": 1, "data": [True, False]}}}, "grid.data.0"),
    ({"type": "deploy", "target": {"grid": {"width": 2, "height": 1, "data": [1, "1"]}}}, "grid.data.1"),
    ({"type": "deploy", "grid": {"width": "2", "height": 1, "data": [1, 1]}}, "grid.width"),
    ({"type": "deploy", "target": {"drawing": {"width": 2, "height": 1, "attract": [True, 1]}}}, "drawing.attract.0"),
    ({"type": "marker", "kind": "ee", "x": "5", "y": 5}, "x"),
    ({"type": "marker", "kind": "dd", "x": 5, "y": True}, "y"),
    ({"type": "obstacle", "polygon": [[1, 1], [5, 1], [5, "5"]]}, "polygon.2.1"),
])
def test_numbers_that_are_not_numbers_are_refused_over_the_websocket(
    live: Live, ws: ClientConnection, message: dict[str, Any], names: str
) -> None:
    before = (live.target_key(), live.rover.state.markers)
    ws.send(json.dumps({**message, "id": "strict"}))
    err = recv_until(ws, "error", id="strict")
    assert err["status"] == 422 and names in err["reason"] and "valid" in err["reason"], err
    assert (live.target_key(), live.rover.state.markers) == before


def test_commands_markers_and_clear(live: Live, ws: ClientConnection) -> None:
    ws.send(json.dumps({"type": "stop", "id": "s"}))
    assert recv_until(ws, "ack", id="s")["applied"] and live.rover.state.command.kind == "stop"
    ws.send(json.dumps({"type": "resume", "id": "r"}))
    assert recv_until(ws, "ack", id="r")["applied"] and live.rover.state.command.kind == "run"
    ws.send(json.dumps({"type": "marker", "id": "m", "action": "add", "kind": "dd", "x": 30, "y": 20,
                        "marker_id": "ws-dd"}))
    assert recv_until(ws, "ack", id="m")["marker_id"] == "ws-dd"
    assert any(m.id == "ws-dd" for m in live.rover.state.live_markers)
    ws.send(json.dumps({"type": "marker", "id": "m2", "action": "remove", "marker_id": "ws-dd"}))
    assert recv_until(ws, "ack", id="m2")["applied"]
    assert not any(m.id == "ws-dd" for m in live.rover.state.live_markers)
    ws.send(json.dumps({"type": "marker", "id": "m3", "action": "add", "kind": "ee", "x": 999, "y": 1}))
    assert "outside" in recv_until(ws, "error", id="m3")["reason"]
    ws.send(json.dumps({"type": "clear", "id": "c"}))
    ack = recv_until(ws, "ack", id="c")
    assert ack["applied"] and live.rover.state.target is not None
    assert live.rover.state.target.shape == (1, 1)  # uniform exploration
    live.call(live.rover.apply_target(drawing("nw")))


def test_auth_by_first_message(live: Live) -> None:
    with connect(live.ws_url, open_timeout=5) as conn:
        conn.send(json.dumps({"type": "auth", "token": TOKEN}))
        assert recv_until(conn, "ack")["op"] == "auth"
        recv_until(conn, "hello")
        conn.send(json.dumps({"type": "ping", "id": 1}))
        assert recv_until(conn, "ack", id=1)


@pytest.mark.parametrize("how", ["query", "first message", "no auth"])
def test_wrong_or_missing_token_is_refused_and_nothing_changes(live: Live, how: str) -> None:
    before = live.target_key()
    url = f"{live.ws_url}?token=wrong-token-0123456789" if how == "query" else live.ws_url
    with connect(url, open_timeout=5) as conn:
        if how == "first message":
            conn.send(json.dumps({"type": "auth", "token": "wrong-token-0123456789"}))
        elif how == "no auth":
            conn.send(json.dumps({"type": "deploy", "target": drawing("sw")}))
        # With a wrong ?token= the server refuses at once, before any message.
        err = recv_until(conn, "error")
        assert "unauthorized" in err["reason"]
        with pytest.raises(ConnectionClosed) as closed:
            conn.recv(timeout=3)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    assert live.target_key() == before


def test_foreign_origin_is_refused(live: Live) -> None:
    with pytest.raises((InvalidStatus, ConnectionClosed)):
        with connect(f"{live.ws_url}?token={TOKEN}", origin="http://evil.example", open_timeout=5) as conn:
            conn.recv(timeout=3)
    same = f"http://127.0.0.1:{live.port}"
    with connect(f"{live.ws_url}?token={TOKEN}", origin=same, open_timeout=5) as conn:  # type: ignore[arg-type]
        recv_until(conn, "hello")


class TickGaps:
    """Watches a rover's tick counter from a thread and keeps the longest pause between ticks.

    A loop that waited on a slow client would pause for the send timeout; the longest gap
    tells that apart from the scheduling noise of a loaded machine, which only delays a tick.
    """

    def __init__(self, loop_stats: Any) -> None:
        self._stats, self.longest, self._stop = loop_stats, 0.0, threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)

    def _watch(self) -> None:
        last_ticks, last_t = self._stats.ticks, time.monotonic()
        while not self._stop.wait(0.01):
            now, ticks = time.monotonic(), self._stats.ticks
            if ticks != last_ticks:
                last_ticks, last_t = ticks, now
            self.longest = max(self.longest, now - last_t)

    def __enter__(self) -> TickGaps:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def test_slow_client_is_dropped_and_the_loop_keeps_ticking(tmp_path: Path) -> None:
    """A client that never reads: its queue fills, it is dropped; ticks go on meanwhile."""
    send_timeout = 2.0  # a loop waiting on the slow client would pause this long; a loaded machine, well under half
    settings = ApiSettings(token=TOKEN, snapshot_interval_s=0.01, reconstruction_interval_s=0.05,
                           reconstruction_resolution=160, ws_queue_size=8, ws_send_timeout_s=send_timeout)
    live = Live(tmp_path, settings=settings).start()
    try:
        live.call(live.rover.apply_target(drawing("nw")))
        loop = live.rover.loop_stats
        ticks0 = loop.ticks
        with TickGaps(loop) as gaps:
            sock = socket.create_connection(("127.0.0.1", live.port))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            slow = connect(f"{live.ws_url}?token={TOKEN}", sock=sock, open_timeout=5, max_queue=1)
            with connect(f"{live.ws_url}?token={TOKEN}", open_timeout=5) as good:
                hub = live.services.hub
                wait_for(lambda: hub.dropped >= 1, 20, "the slow client dropped")
                assert "too slow" in hub.last_drop
                assert len(hub.clients) == 1  # the good client stays
                good.send(json.dumps({"type": "ping", "id": "still-here"}))
                assert recv_until(good, "ack", id="still-here", timeout=10)
            slow.close_socket() if hasattr(slow, "close_socket") else sock.close()
            time.sleep(0.5)
        assert loop.ticks - ticks0 > 0
        assert gaps.longest < send_timeout / 2, f"the control loop paused {gaps.longest:.2f} s"
    finally:
        live.stop()


def test_message_over_4_mib_closes_the_connection(live: Live) -> None:
    before = live.target_key()
    with connect(f"{live.ws_url}?token={TOKEN}", open_timeout=5, max_size=None) as conn:
        recv_until(conn, "hello")
        with pytest.raises(ConnectionClosed) as closed:
            conn.send(json.dumps({"type": "deploy", "pad": "x" * (5 * 1024 * 1024)}))
            while True:
                conn.recv(timeout=5)
        # 1009 "message too big" -- unless the server's close overtook the client's upload.
        assert closed.value.rcvd is None or closed.value.rcvd.code == 1009
    assert live.target_key() == before
