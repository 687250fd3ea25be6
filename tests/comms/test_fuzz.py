"""Any bytes at all: one message or one counted rejection, and nothing changes on a rejection.

Random datagrams mostly die at the magic; the interesting ones are mutations of valid
packets, and "structure-aware" ones whose checksum or AEAD seal is made valid *after* the
body was mangled, so the body parser itself is attacked rather than the integrity check.
"""

from __future__ import annotations

import asyncio
import dataclasses
import random
import socket
import time
import zlib
from collections import Counter
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover_agent.comms import wire
from rover_agent.comms.fields import COEF_STEPS
from rover_agent.comms.gossip import Gossip, GossipConfig
from rover_agent.comms.testing import MemoryHost
from rover_agent.comms.wire import Codec, Rejected, StateMsg
from rover_agent.vocabulary import Version
from tests.conftest import until

from .conftest import KEY, Net
from .test_wire import samples

N_DATAGRAMS = 100_000
INTERESTING = (0, 1, 0x7F, 0x80, 0xFF, 0x40, 64, 65, 255, 16, 17)


def valid_packets(codec: Codec, rng: random.Random) -> list[bytes]:
    out = []
    for team in ("a", "b"):
        for j in range(4):
            for m in samples(sender=f"s{j}", team=team):
                out.append(codec.encode(dataclasses.replace(m, boot_id=rng.getrandbits(64), seq=rng.randint(1, 1000))))
    return out


def mutate(data: bytes, rng: random.Random, pool: list[bytes]) -> bytes:
    b = bytearray(data)
    op = rng.randrange(8)
    if op == 0 and b:
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == 1 and b:
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.choice(INTERESTING) if rng.random() < 0.5 else rng.randrange(256)
    elif op == 2:
        del b[rng.randrange(len(b) + 1):]
    elif op == 3:
        b += rng.randbytes(rng.randint(1, 64))
    elif op == 4:
        i = rng.randrange(len(b) + 1)
        b[i:i] = rng.randbytes(rng.randint(1, 16))
    elif op == 5:
        other = rng.choice(pool)
        b = b[: rng.randrange(len(b) + 1)] + bytearray(other[rng.randrange(len(other) + 1):])
    elif op == 6 and len(b) > 5:
        b[rng.choice((2, 3, 4))] = rng.randrange(256)  # version, flags, kind
    elif b:
        i = rng.randrange(len(b))
        b[i : i + 4] = rng.randbytes(4)
    return bytes(b)


def reseal_plain(data: bytes) -> bytes:
    """Give a mangled plain packet a correct CRC, so the parser must catch the damage."""
    if len(data) < 4:
        return data
    body = data[:-4]
    return body + zlib.crc32(body).to_bytes(4, "big")


def seal_body(codec: Codec, body: bytes, rng: random.Random) -> bytes:
    """A correctly sealed packet around an arbitrary body: what a key holder could send."""
    msg = StateMsg(sender=f"k{rng.randrange(50)}", team="a", boot_id=rng.getrandbits(64), seq=rng.randint(1, 10**6))
    head = bytearray(wire._header(msg, wire.FLAG_SEALED))
    head[4] = rng.choice((1, 2, 3, 4, 5))
    nonce = rng.randbytes(12)
    return bytes(head) + nonce + codec._cipher.encrypt(nonce, body, bytes(head))  # type: ignore[union-attr]


def datagrams(n: int, seed: int) -> Iterator[tuple[bytes, bool]]:
    """(datagram, sealed?) pairs: a mix of random, mutated and structure-aware inputs."""
    rng = random.Random(seed)
    sealed, plain = Codec(KEY), Codec(None)
    valid_s, valid_p = valid_packets(sealed, rng), valid_packets(plain, rng)
    bodies = [wire.encode_body(m) for m in samples()]
    for i in range(n):
        r = i % 10
        if r == 0:
            yield rng.randbytes(rng.randint(0, 1300)), rng.random() < 0.5
        elif r == 1:
            yield wire.MAGIC + bytes([1]) + rng.randbytes(rng.randint(0, 200)), rng.random() < 0.5
        elif r in (2, 3):
            yield mutate(rng.choice(valid_s), rng, valid_s), True
        elif r in (4, 5):
            yield mutate(rng.choice(valid_p), rng, valid_p), False
        elif r in (6, 7):
            yield reseal_plain(mutate(rng.choice(valid_p), rng, valid_p)), False
        elif r == 8:
            yield seal_body(sealed, mutate(rng.choice(bodies), rng, bodies), rng), True
        else:
            yield rng.choice(valid_s if i % 20 == 9 else valid_p), i % 20 == 9  # replays


def test_decoder_only_ever_returns_a_message_or_rejects() -> None:
    codecs = {True: Codec(KEY), False: Codec(None)}
    reasons: Counter[str] = Counter()
    accepted = 0
    t0 = time.monotonic()
    for data, is_sealed in datagrams(N_DATAGRAMS, seed=1):
        try:
            msg = codecs[is_sealed].decode(data)
        except Rejected as rej:
            reasons[rej.reason.value] += 1
        else:
            assert isinstance(msg, wire.Message)
            accepted += 1
    assert sum(reasons.values()) + accepted == N_DATAGRAMS
    for expected in ("bad_magic", "truncated", "auth_failed", "bad_field", "bad_checksum", "bad_kind", "bad_version",
                     "trailing_bytes", "oversize"):
        assert reasons[expected] > 0, (expected, reasons)
    assert time.monotonic() - t0 < 40


@pytest.mark.asyncio
async def test_live_endpoint_counts_every_rejection_and_state_never_changes_from_one(net: Net) -> None:
    endpoints = {}
    for is_sealed in (True, False):
        host = MemoryHost("fz", "a")
        cfg = GossipConfig(id="fz", team="a", key=KEY if is_sealed else None, group=net.group, port=net.port,
                           interface="127.0.0.1", state_rate_hz=2.0)
        endpoints[is_sealed] = (await net.start(cfg, host), host)

    def peer_view(g: Gossip) -> tuple[object, ...]:
        return tuple((p.id, p.state, p.arrived, p.lost) for p in g.peers)

    handled = Counter[bool]()
    for data, is_sealed in datagrams(N_DATAGRAMS, seed=2):
        g, host = endpoints[is_sealed]
        before = (host.snapshot(), peer_view(g), dict(host.peer_states))
        rejected = sum(g.stats.rejected.values())
        g.handle_datagram(data, ("127.0.0.1", 9))
        handled[is_sealed] += 1
        if sum(g.stats.rejected.values()) > rejected:
            assert (host.snapshot(), peer_view(g), dict(host.peer_states)) == before
    for is_sealed, (g, _) in endpoints.items():
        st_ = g.stats
        assert st_.packets_in >= handled[is_sealed]
        assert st_.host_errors == 0 and st_.rejected["internal"] == 0, st_.snapshot()
        assert st_.rejected["replay"] > 0
    # And through the socket itself, paced garbage and replays: the loop keeps going. (UDP
    # may drop some when a loaded machine starves the loop; that is not the point here.)
    g, host = endpoints[True]
    n0 = g.stats.packets_in
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    sent = 0
    for data, _ in datagrams(3000, seed=3):
        if data:
            tx.sendto(data, (net.group, net.port))
            sent += 1
        if sent % 50 == 0:
            await asyncio.sleep(0.01)
    tx.close()
    deadline = time.monotonic() + 5
    while g.stats.packets_in - n0 < sent * 0.95 and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    assert g.stats.packets_in - n0 >= sent * 0.5
    assert g.stats.rejected["internal"] == 0 and g.stats.host_errors == 0
    # Still a working rover: a real peer is heard and believed.
    await net.start(GossipConfig(id="friend", team="a", key=KEY, group=net.group, port=net.port,
                                 interface="127.0.0.1", state_rate_hz=10.0), MemoryHost("friend", "a"))
    await until(lambda: "friend" in g.peers, 3.0, "the real peer heard")


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=1300), st.booleans())
def test_hypothesis_any_bytes(data: bytes, sealed: bool) -> None:
    try:
        Codec(KEY if sealed else None).decode(data)
    except Rejected:
        pass


names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9._-]{0,20}", fullmatch=True)
f32 = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32)


@settings(max_examples=200, deadline=None)
@given(sender=names, team=names, role=names.filter(lambda s: len(s) <= 16), x=f32, y=f32,
       lat=st.floats(-90, 90), lon=st.floats(-180, 180), battery=st.floats(-1, 1, width=32),
       k=st.integers(0, 16), counter=st.integers(0, 2**64 - 1), origin=names, seq=st.integers(0, 2**64 - 1),
       coefficient=st.floats(-3e5, 3e5, allow_nan=False))  # times at most 3: within the decoder's 1e6
def test_hypothesis_state_round_trip(sender: str, team: str, role: str, x: float, y: float, lat: float, lon: float,
                                     battery: float, k: int, counter: int, origin: str, seq: int, coefficient: float) -> None:
    """Every field comes back exactly but the coefficients, which come back within half a
    16-bit step of the largest of them (below float32's range, as 0), and encode again to the
    same bytes."""
    ck = tuple(coefficient * (i % 7 - 3) / (1 + i) for i in range(k * k))
    msg = StateMsg(sender=sender, team=team, role=role, x=x, y=y, lat=lat, lon=lon, battery=battery, seq=seq,
                   target_version=Version(counter, origin), K=k, ck=ck)
    half_step = 0.5 * max(map(abs, ck), default=0.0) / COEF_STEPS
    for key in (KEY, None):
        back = Codec(key).decode(Codec(key).encode(msg))
        assert dataclasses.replace(back, ck=msg.ck) == msg
        assert all(abs(a - b) <= half_step * (1 + 1e-6) + 1e-37 for a, b in zip(back.ck, ck, strict=True))
    assert Codec(None).encode(back) == Codec(None).encode(msg)
