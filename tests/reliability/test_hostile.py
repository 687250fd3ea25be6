"""Hostile input against a live daemon: fuzzed, forged, replayed and foreign datagrams, the
OpenAPI under schemathesis, and websocket abuse.

Every test attacks a real ``rover-agent run`` process (``live_daemon``) over real sockets and
asserts what the issue asks of it: the daemon stays up, its target does not change, every
refused datagram is counted by reason (and every datagram sent is accounted for: counted by
the daemon or dropped by the kernel, enough of it reaching the daemon), and the control
tick's p99 during the attack stays inside its period. The attack's p99 against idle's is
printed, not asserted: a loaded machine inflates both.

How that comparison is made meaningful on a shared 2-core machine: idle and attack blocks
alternate on the *same* daemon (a few seconds each), the ticks of each block are taken from
the daemon's cumulative tick histogram at the block's edges, and each phase gets 250 ticks
or more (the test daemon runs at 40 Hz for that). The attacker is rate-limited (5,000
datagrams a second, built between the measured blocks; websocket floods paced) so the
attack is the daemon's work, not an attacker starving the daemon's core.

Bounded by default; ``--soak`` sends ten times as many datagrams and runs more examples.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import random
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from rover_agent.comms import wire
from rover_agent.comms.wire import Codec, CommandAction, CommandMsg, Rejected, StateMsg, TargetMsg, Version
from tests.comms.test_fuzz import mutate, reseal_plain, seal_body, valid_packets
from tests.comms.test_wire import samples
from tests.swarm.conftest import Recorder

from .live_daemon import AUTH, HALF_DRAWING, KEY, TEAM, TOKEN, LiveDaemon, check_p99, live_daemon, print_table, udp_drops

RATE = 5000.0  # datagrams a second: well above any real swarm's, well below a core
BLOCK_S = 2.5  # one attack block; an idle block of the same length follows each
MIN_TICKS = 250  # in each phase, for a p99 that rests on more than a couple of ticks
WRONG_KEY = bytes(range(100, 132))


@pytest.fixture
def victim(tmp_path: Path) -> Iterator[tuple[LiveDaemon, Any]]:
    with live_daemon(tmp_path, "v1") as (d, swarm):
        d.put_target(HALF_DRAWING)
        yield d, swarm


# ----------------------------------------------------------------------------- datagrams


def fuzz_datagrams(n: int, seed: int) -> Iterator[bytes]:
    """Random and structure-aware datagrams for a rover of team blue holding ``KEY``.

    Structure-aware ones are sealed with the swarm's real key (what an insider of another
    team could send), so the body parser itself is attacked, not just the seal; they are of
    teams "a" and "b", so none of them may ever steer a blue rover.
    """
    rng = random.Random(seed)
    sealed, wrong, plain = Codec(KEY), Codec(WRONG_KEY), Codec(None)
    valid_s, valid_w, valid_p = (valid_packets(c, rng) for c in (sealed, wrong, plain))
    bodies = [wire.encode_body(m) for m in samples()]
    for i in range(n):
        r = i % 10
        if r == 0:
            yield rng.randbytes(rng.randint(0, 1300))
        elif r == 1:
            yield wire.MAGIC + bytes([1]) + rng.randbytes(rng.randint(0, 200))
        elif r in (2, 3):
            yield mutate(rng.choice(valid_s), rng, valid_s)
        elif r == 4:
            yield mutate(rng.choice(valid_w), rng, valid_w)
        elif r == 5:
            yield reseal_plain(mutate(rng.choice(valid_p), rng, valid_p))
        elif r in (6, 7, 8):
            yield seal_body(sealed, mutate(rng.choice(bodies), rng, bodies), rng)
        else:
            yield rng.choice(valid_s)  # authentic, then replayed


def blue_takeover(sender: str, K: int = 10, lengths: tuple[float, float] = (200.0, 120.0)) -> list[Any]:
    """Messages that *would* steer a blue rover if believed: a far newer target, a STOP."""
    v = Version(10**6, sender)
    phik = tuple(1.0 / (1 + i) for i in range(K * K))
    return [
        TargetMsg(sender=sender, team=TEAM, version=v, K=K, lengths=lengths, phik=phik),
        TargetMsg(sender=sender, team=TEAM, version=v.next(sender), K=K, lengths=lengths, cleared=True),
        CommandMsg(sender=sender, team=TEAM, version=v, action=CommandAction.STOP),
        StateMsg(sender=sender, team=TEAM, x=5.0, y=5.0, K=K, ck=tuple(0.0 for _ in range(K * K)),
                 target_version=v),
    ]


def sequenced(codec: Codec, msgs: Sequence[Any], n: int, senders: int, team: str | None = None) -> list[bytes]:
    """``n`` encodings of ``msgs`` (cycled), each sender with its own boot id and rising seq,
    so the replay guard cannot be what refuses them."""
    out = []
    seqs: Counter[str] = Counter()
    for i in range(n):
        m = msgs[i % len(msgs)]
        sender = f"{m.sender}{i % senders}"
        seqs[sender] += 1
        fields: dict[str, Any] = {"sender": sender, "boot_id": 1000 + i % senders, "seq": seqs[sender]}
        if team is not None:
            fields["team"] = team
        out.append(codec.encode(dataclasses.replace(m, **fields)))
    return out


class Sender:
    """Paced datagrams to the swarm's group from a socket of the test process."""

    def __init__(self, group: str, port: int, rate: float = RATE) -> None:
        self.addr = (group, port)
        self.rate = rate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        self.sent = 0

    def send(self, datagrams: Sequence[bytes]) -> None:
        """Send all of them at ``rate``, in bursts of 20 (one sleep per burst)."""
        t0 = time.perf_counter()
        for i in range(0, len(datagrams), 20):
            for data in datagrams[i:i + 20]:
                try:
                    self.sock.sendto(data, self.addr)
                except OSError:
                    continue
                self.sent += 1
            delay = t0 + (i + 20) / self.rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def close(self) -> None:
        self.sock.close()


def counted(g: dict[str, Any]) -> int:
    """Datagrams the daemon has accounted for: own looped-back, refused by reason, accepted."""
    return int(g["own"]) + sum(g["rejected"].values()) + sum(g["accepted"].values())


def delta(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    return {k: v - before.get(k, 0) for k, v in after.items() if v != before.get(k, 0)}


# ----------------------------------------------------------------------------- gossip


@pytest.mark.timeout(1500)  # the --soak run: a million datagrams, paced, then as long idle
def test_fuzzed_forged_replayed_and_foreign_datagrams(victim: tuple[LiveDaemon, Any], soak: bool) -> None:
    d, swarm = victim
    n_fuzz = 1_000_000 if soak else 30_000  # 6 s at RATE: with the rest, 250 ticks and more
    n_other = 20_000 if soak else 2_000

    # A real teammate joins for a few seconds; its authentic datagrams are recorded to replay.
    rec = Recorder(swarm.group, swarm.port)
    try:
        peer = LiveDaemon(swarm, "p1").wait_up()
        try:
            rec.record(4.0)
            assert d.status()["team_size"] == 2, "the teammate never joined"
        finally:
            peer.close()
            peer.daemon.kill()
        rec.drain()
    finally:
        rec.close()
    recorded = [p for p in rec.packets if sender_of(p) == "p1"]
    assert len(recorded) >= 5, f"only {len(recorded)} datagrams of the teammate recorded"
    wait_for_team_of_one(d)

    # Built block by block, between the measured blocks (a million datagrams would not fit in
    # memory, and building them while sending would make the sender compete with the daemon).
    attacks: dict[str, Iterable[bytes]] = {
        "fuzz": fuzz_datagrams(n_fuzz, seed=10),
        "forged (wrong key)": sequenced(Codec(WRONG_KEY), blue_takeover("evil"), n_other, senders=8),
        "replayed (recorded teammate)": [recorded[i % len(recorded)] for i in range(n_other)],
        "other team (real key)": sequenced(Codec(KEY), blue_takeover("red"), n_other, senders=8, team="red"),
        "unsealed": sequenced(Codec(None), blue_takeover("plain"), n_other // 4, senders=4),
    }
    # What each kind of attack may be counted as (besides the daemon's own looped-back packets).
    allowed: dict[str, set[str] | None] = {
        "fuzz": None,  # anything, as long as it is counted
        "forged (wrong key)": {"rejected:auth_failed"},
        "replayed (recorded teammate)": {"rejected:replay"},
        "other team (real key)": {"rejected:wrong_team", "accepted:StateMsg"},
        "unsealed": {"rejected:unsealed"},
    }
    key0 = d.target_key()
    sender = Sender(swarm.group, swarm.port)
    phases = d.phases()
    rows: dict[str, Any] = {}
    seen: dict[str, dict[str, int]] = {}
    try:
        phases.idle(BLOCK_S)
        for name, datagrams in attacks.items():
            before, drops0 = d.gossip(), udp_drops(swarm.group, swarm.port)
            sent0 = sender.sent
            stream = iter(datagrams)
            while block := list(itertools.islice(stream, int(RATE * BLOCK_S))):
                phases.restart()  # building the block is neither attack nor idle
                t0 = time.monotonic()
                sender.send(block)
                phases.mark("attack")
                phases.idle(max(1.0, time.monotonic() - t0))  # as long; lets the daemon drain too
            after, drops = d.gossip(), udp_drops(swarm.group, swarm.port)
            sent = sender.sent - sent0
            dropped = drops - drops0
            # The daemon reports the kernel's drops on its socket itself (status and /metrics).
            assert after["kernel_drops"] - before["kernel_drops"] == dropped, (name, dropped, after["kernel_drops"])
            own = after["own"] - before["own"]
            got = counted(after) - counted(before)
            assert after["packets_in"] - before["packets_in"] == got, f"{name}: a datagram was not counted"
            # The kernel's drops on this socket may include the daemon's own looped-back datagrams.
            own_sent = after["packets_out"] - before["packets_out"]
            assert sent <= got - own + dropped <= sent + own_sent, (
                f"{name}: sent {sent}, counted {got - own}, kernel dropped {dropped}, own datagrams sent {own_sent}")
            # Enough of each attack reaches the daemon to make it meaningful (how much the kernel
            # drops depends on how busy the machine is: printed, not bounded).
            assert got - own >= 0.1 * sent, f"{name}: the kernel dropped {dropped} of {sent}"
            kinds = {f"rejected:{k}": v for k, v in delta(after["rejected"], before["rejected"]).items()}
            kinds |= {f"accepted:{k}": v for k, v in delta(after["accepted"], before["accepted"]).items()}
            assert after["host_errors"] == before["host_errors"] and "rejected:internal" not in kinds, (name, kinds)
            if allowed[name] is not None:
                assert set(kinds) <= allowed[name], (name, kinds)  # type: ignore[operator]
            assert d.target_key() == key0, f"{name} changed the target"
            seen[name] = kinds
            rows[name] = f"sent {sent}, counted {got - own} ({', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))})"
            rows[f"  kernel drops, {name}"] = dropped
        for reason in ("bad_magic", "truncated", "auth_failed", "bad_field", "unsealed", "oversize", "replay",
                       "wrong_team"):
            assert seen["fuzz"].get(f"rejected:{reason}", 0) > 0, (reason, seen["fuzz"])
    finally:
        sender.close()

    status = d.status()
    assert d.healthy(), d.daemon.tail()
    assert d.target_key(status) == key0
    assert status["team_size"] == 1 and status["command"] == "run", "a forged or foreign message was believed"
    assert status["loop"]["errors"] == 0 and not status["faults"], status["faults"]
    # Every rejection the status counts, /metrics exports under the same reason.
    g = status["gossip"]
    exported = d.rejected_in_metrics()
    for reason, n in g["rejected"].items():
        assert exported.get(reason, 0) >= n, (reason, n, exported)
    kernel = d.metric_families()["rover_gossip_kernel_drops"].samples[0].value
    assert kernel >= g["kernel_drops"], (kernel, g["kernel_drops"])
    # The attacks last about 7 s, 290 ticks at the test daemon's rate; a loaded machine's missed
    # ticks may take some of them (the websocket test repeats its rounds instead).
    figures = check_p99(phases, "attack", min_ticks=200)
    rows["tick p99 idle / attack (ms)"] = f"{figures['idle']['p99_ms']} / {figures['attack']['p99_ms']}"
    rows["tick p50 idle / attack (ms)"] = f"{figures['idle']['p50_ms']} / {figures['attack']['p50_ms']}"
    rows["ticks idle / attack"] = f"{figures['idle']['ticks']} / {figures['attack']['ticks']}"
    rows["missed ticks idle / attack"] = f"{figures['idle']['missed']} / {figures['attack']['missed']}"
    rows["datagrams sent"] = sender.sent
    print_table("Hostile datagrams against a live daemon", rows)


def sender_of(datagram: bytes) -> str | None:
    try:
        return Codec(KEY).decode(datagram).sender
    except Rejected:
        return None


def wait_for_team_of_one(d: LiveDaemon, timeout: float = 15.0) -> None:
    """Until the departed teammate has dropped out of the team (silent past the dropout time)."""
    deadline = time.monotonic() + timeout
    while d.status()["team_size"] != 1:
        assert time.monotonic() < deadline, "the killed teammate never dropped out"
        time.sleep(0.2)


# ----------------------------------------------------------------------------- websocket


class Observer:
    """An honest operator's websocket, reading every push in a thread: its longest silence."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect

        self.conn = connect(f"{url}?token={TOKEN}", open_timeout=10)
        self.pushes = 0
        self.longest_gap = 0.0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        last = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    self.conn.recv(timeout=0.5)
                except TimeoutError:
                    pass
                else:
                    self.pushes += 1
                    now = time.monotonic()
                    self.longest_gap = max(self.longest_gap, now - last)
                    last = now
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            if not self._stop.is_set():
                self.error = exc

    def ping(self) -> None:
        self.conn.send(json.dumps({"type": "ping", "id": "observer"}))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.conn.close()


# Each of these must be answered with an error, and the connection must stay open.
MALFORMED: list[str | bytes] = [
    "{", "}", "nul", "[" * 200_000, "{\"a\":" * 50_000, "1" * 100_000, "\"just a string\"", "null", "[]", "NaN",
    "{\"type\": 5}", "{\"type\": \"nope\"}", "{\"type\": \"deploy\"}", "{\"type\": \"deploy\", \"target\": []}",
    "{\"type\": \"deploy\", \"target\": {\"grid\": {\"width\": 1000000000, \"height\": 1, \"data\": [1]}}}",
    "{\"type\": \"deploy\", \"target\": {\"drawing\": {\"width\": 2, \"height\": 2, \"attract\": [NaN, 1, 1, 1]}}}",
    "{\"type\": \"marker\", \"kind\": \"ee\", \"x\": 1e308, \"y\": -1e308}",
    "{\"type\": \"marker\", \"action\": \"remove\", \"marker_id\": {\"$ne\": 1}}",
    # Lax numbers: booleans and numeric strings where numbers belong.
    "{\"type\": \"deploy\", \"target\": {\"grid\": {\"width\": 2, \"height\": 1, \"data\": [true, false]}}}",
    "{\"type\": \"deploy\", \"target\": {\"grid\": {\"width\": 2, \"height\": 1, \"data\": [\"1\", \"1\"]}}}",
    "{\"type\": \"deploy\", \"target\": {\"drawing\": {\"width\": \"2\", \"height\": 1, \"attract\": [1, 1]}}}",
    "{\"type\": \"marker\", \"kind\": \"ee\", \"x\": \"10\", \"y\": true}",
    "{\"type\": \"obstacle\", \"polygon\": [[\"1\", 1], [5, 1], [5, 5]]}",
    b"\x00\xff binary frame", "x" * (3 * 1024 * 1024),
]


async def ws_abuse_round(url: str, rounds_seen: Counter[str]) -> None:
    """One round of abuse, all at once: 200 silent connections without a token, oversized
    frames, malformed messages, a flood from a client that reads and one that never reads,
    and wrong tokens. Raises AssertionError on any answer the protocol does not allow."""
    import asyncio

    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    async def silent() -> int | None:
        async with connect(url, open_timeout=20, max_size=None) as ws:
            try:
                while True:
                    await asyncio.wait_for(ws.recv(), 15)
            except ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd else None
            except TimeoutError:
                return None

    async def oversized(data: str | bytes) -> int | None:
        async with connect(f"{url}?token={TOKEN}", open_timeout=20, max_size=None) as ws:
            await ws.recv()  # hello
            try:
                await ws.send(data)
                while True:
                    await asyncio.wait_for(ws.recv(), 10)
            except ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd else None
            except TimeoutError:
                return None

    async def malformed() -> None:
        async with connect(f"{url}?token={TOKEN}", open_timeout=20, max_size=None) as ws:
            for i, text in enumerate(MALFORMED):
                await ws.send(text)
                while True:  # skip pushes until this message's answer
                    reply = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    if reply.get("type") in ("error", "ack"):
                        break
                assert reply["type"] == "error", (i, str(text)[:60], reply)
                assert "internal error" not in reply.get("reason", ""), (i, reply)
            await ws.send(json.dumps({"type": "ping", "id": "after"}))
            while (json.loads(await asyncio.wait_for(ws.recv(), 10))).get("id") != "after":
                pass
            rounds_seen["malformed answered"] += len(MALFORMED)

    async def flood(read: bool) -> str:
        async with connect(f"{url}?token={TOKEN}", open_timeout=20, max_size=None) as ws:
            got = 0

            async def reader() -> None:
                nonlocal got
                with contextlib.suppress(ConnectionClosed):
                    while True:
                        await ws.recv()
                        got += 1

            task = asyncio.create_task(reader()) if read else None
            try:
                for i in range(2000):  # 2,000 a second, ten times what an operator's app sends at most
                    await ws.send(MALFORMED[i % 3] if i % 2 else json.dumps({"type": "ping", "id": i}))
                    if i % 100 == 99:
                        await asyncio.sleep(0.05)
            except ConnectionClosed as exc:
                return f"closed {exc.rcvd.code if exc.rcvd else None}"
            finally:
                if task is not None:
                    await asyncio.sleep(1.0)
                    task.cancel()
            return f"read {got}"

    async def wrong_token() -> list[int | None]:
        codes = []
        for first in (None, {"type": "auth", "token": "wrong-token-0123456789"}, {"type": "auth", "token": ["x"]},
                      {"type": "deploy", **HALF_DRAWING}, "[" * 100_000):
            u = f"{url}?token=wrong-token-0123456789" if first is None else url
            async with connect(u, open_timeout=20) as ws:
                if first is not None:
                    await ws.send(first if isinstance(first, str) else json.dumps(first))
                try:
                    while True:
                        await asyncio.wait_for(ws.recv(), 10)
                except ConnectionClosed as exc:
                    codes.append(exc.rcvd.code if exc.rcvd else None)
        return codes

    silent_tasks = []
    for i in range(200):  # 200 connections over about half a second
        silent_tasks.append(asyncio.create_task(silent()))
        if i % 20 == 19:
            await asyncio.sleep(0.05)
    too_big = await asyncio.gather(oversized("x" * (5 * 1024 * 1024)), oversized(bytes(5 * 1024 * 1024)))
    assert all(code in (1009, None) for code in too_big), too_big
    await malformed()
    flooded = await asyncio.gather(flood(read=True), flood(read=False))
    rounds_seen.update(f"flood {f.split()[0]}" for f in flooded)
    assert await wrong_token() == [1008] * 5
    codes = await asyncio.gather(*silent_tasks)
    assert codes == [1008] * 200, Counter(codes)  # every silent connection refused at the auth timeout
    rounds_seen["silent connections refused"] += 200


@pytest.mark.timeout(900)  # the --soak run: twelve rounds
def test_websocket_abuse(victim: tuple[LiveDaemon, Any], soak: bool) -> None:
    import asyncio

    d, _ = victim
    key0 = d.target_key()
    observer = Observer(d.ws_url)
    phases = d.phases()
    seen: Counter[str] = Counter()
    try:
        phases.idle(BLOCK_S)
        rounds = 0
        # As many rounds as give the attack phase its MIN_TICKS ticks (twelve with --soak).
        while rounds < (12 if soak else 1) or (phases.windows["attack"].count < MIN_TICKS and rounds < 8):
            rounds += 1
            t0 = time.monotonic()
            asyncio.run(ws_abuse_round(d.ws_url, seen))
            phases.mark("attack")
            assert d.target_key() == key0
            phases.idle(time.monotonic() - t0)
        assert observer.error is None, observer.error
        observer.ping()
        time.sleep(0.5)
    finally:
        observer.close()
    status = d.status()
    assert d.healthy(), d.daemon.tail()
    assert d.target_key(status) == key0
    assert observer.pushes > 0 and observer.longest_gap < 2.0, (observer.pushes, observer.longest_gap)
    assert not status["faults"] and status["loop"]["errors"] == 0
    figures = check_p99(phases, "attack", min_ticks=MIN_TICKS)
    print_table("Websocket abuse against a live daemon", {
        **{k: v for k, v in sorted(seen.items())},
        "rounds": rounds,
        "operator's longest push gap (s)": round(observer.longest_gap, 2),
        "tick p99 idle / attack (ms)": f"{figures['idle']['p99_ms']} / {figures['attack']['p99_ms']}",
        "ticks idle / attack": f"{figures['idle']['ticks']} / {figures['attack']['ticks']}",
    })


# ----------------------------------------------------------------------------- lax numbers


def _grid(data: list[Any], width: Any = 2, height: Any = 1) -> dict[str, Any]:
    return {"grid": {"width": width, "height": height, "data": data}}


# (method, path, body, what the 422 must name): every place an operator or a script sends numbers.
LAX_NUMBERS: list[tuple[str, str, dict[str, Any], str]] = [
    ("PUT", "/api/target", _grid([True, False]), "grid.data.0"),
    ("PUT", "/api/target", _grid([True, True]), "grid.data.0"),
    ("PUT", "/api/target", _grid([1, "1"]), "grid.data.1"),
    ("PUT", "/api/target", _grid(["0.5", "0.5"]), "grid.data.0"),
    ("PUT", "/api/target", _grid([1, 1], width="2"), "grid.width"),
    ("PUT", "/api/target", _grid([1, 1], height=True), "grid.height"),
    ("PUT", "/api/target", {"drawing": {"width": 2, "height": 1, "attract": [True, False]}}, "drawing.attract.0"),
    ("PUT", "/api/target", {"drawing": {"width": 2, "height": 1, "repel": ["1", 0]}}, "drawing.repel.0"),
    ("POST", "/api/markers", {"kind": "ee", "x": "10", "y": 10}, "x"),
    ("POST", "/api/markers", {"kind": "dd", "x": 10, "y": True}, "y"),
    ("POST", "/api/markers", {"kind": "ee", "lat": "40.0805", "lon": -88.2188}, "lat"),
    ("POST", "/api/markers", {"kind": "ee", "x": 10, "y": 10, "weight": "3"}, "weight"),
    ("POST", "/api/obstacles", {"polygon": [["1", 1], [5, 1], [5, 5]]}, "polygon.0.0"),
    ("POST", "/api/obstacles", {"polygon": [[1, 1], [5, False], [5, 5]]}, "polygon.1.1"),
    ("POST", "/api/detections", {"tag_id": "7", "kind": "ied", "x": 10, "y": 10}, "tag_id"),
    ("POST", "/api/detections", {"tag_id": True, "kind": "ied", "x": 10, "y": 10}, "tag_id"),
    ("POST", "/api/detections", {"tag_id": 7, "kind": "ied", "x": 10, "y": "10"}, "y"),
]


def test_booleans_and_numeric_strings_are_not_numbers(victim: tuple[LiveDaemon, Any]) -> None:
    """Pydantic's lax mode would read ``true`` as 1 and ``"1"`` as 1: a grid of booleans would
    become the active target. Each is a 422 naming the field, and nothing changes."""
    d, _ = victim

    def world() -> tuple[Any, ...]:
        return (d.target_key(), d.http.get("/api/markers").json()["markers"],
                d.http.get("/api/obstacles").json(), d.http.get("/api/detections").json()["detections"])

    before = world()
    refused = 0
    for method, path, body, names in LAX_NUMBERS:
        r = d.http.request(method, path, json=body, headers=AUTH)
        assert r.status_code == 422, (method, path, body, r.text)
        detail = r.json()["detail"]
        assert detail.startswith(names) or f"; {names}" in detail or f"{names}:" in detail, (body, detail)
        assert "valid" in detail, detail
        refused += 1
    assert world() == before
    assert d.healthy(), d.daemon.tail()
    print_table("Lax numbers against a live daemon", {"requests refused with 422": refused})


# ----------------------------------------------------------------------------- OpenAPI


def test_schemathesis_against_the_live_daemon(victim: tuple[LiveDaemon, Any], soak: bool) -> None:
    """Every operation of the daemon's own ``/openapi.json``, generated requests without a
    token (no change may pass, so the target must stay) and then with it (no 5xx; a refused
    change leaves the target as it was)."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings

    d, _ = victim
    key0 = d.target_key()
    schema = schemathesis.openapi.from_url(f"{d.url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 15, "the OpenAPI document lists fewer operations than the API has"
    examples = 40 if soak else 10
    failures: list[str] = []
    calls: Counter[str] = Counter()
    changes = ("PUT", "POST", "DELETE")
    for with_token in (False, True):
        headers = AUTH if with_token else {}
        for op in operations:

            @given(case=op.as_strategy())
            @settings(max_examples=examples, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck),
                      database=None)
            def check(case: schemathesis.Case) -> None:
                before = d.target_key()
                response = case.call(headers=headers, timeout=30)
                calls[f"{'token' if with_token else 'no token'} {response.status_code // 100}xx"] += 1
                if response.status_code >= 500:
                    failures.append(f"{case.method} {case.formatted_path}: {response.status_code} "
                                    f"{response.text[:200]}")
                if case.method in changes and not with_token:
                    assert response.status_code == 401, (case.method, case.formatted_path, response.status_code)
                if case.method in changes and response.status_code >= 400:
                    assert d.target_key() == before, f"a refused {case.method} {case.formatted_path} changed the target"

            check()
        if not with_token:
            assert d.target_key() == key0, "a request without the token changed the target"
    assert not failures, "\n".join(failures[:10])
    status = d.status()
    assert d.healthy(), d.daemon.tail()
    assert status["loop"]["errors"] == 0 and not status["faults"], status
    print_table("Schemathesis over the live daemon's OpenAPI",
                {"operations": len(operations), **dict(sorted(calls.items()))})
