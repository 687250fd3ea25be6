"""Unicast gossip with and without a STATE fan-out, side by side: ``python -m tests.deploy.measure_fanout``.

    python -m tests.deploy.measure_fanout --rovers 24 --minutes 1.25 --fanout 0 4 0 4

For each value of ``--fanout`` in the order given (repeat and interleave them: the machine's
load drifts), starts N real ``rover-agent run`` daemons as ``rover-agent swarm`` does, but
gossiping unicast: rover i binds 127.0.0.(10 + i) on one port, as a pod would, and every rover
lists all N addresses in ``--gossip-peers`` (itself included, as a headless Service's name
gives it). Once every rover lists every other, for ``--minutes`` it hands a new target (an
attract disc, ``--disc-cells`` as in ``measure_footprint``: how crowded the swarm runs decides
how many rovers are near each other) to a random rover every ``--target-every`` seconds and
prints one JSON object per run:

- ``gossip``: per rover (median over rovers), datagrams and bytes received and sent per second,
  from each rover's gossip counters, and the fan-out it reports (``gossip.fanout``);
- ``cores``: the daemons' CPU time over wall time, in all and per daemon, and per daemon
  scaled to every control tick (a starved daemon skips ticks, as in ``measure_footprint``);
- ``target_reach_s``: per target, the seconds from its adoption on the rover it was given to
  until the last rover adopted it (the ``adopted_at`` each rover's status gives);
- ``fused_ck``: how far each rover's fused team c_k is from the true team mean. The script
  captures every gossip datagram on the loopback interface (a packet socket: root only),
  opens it with the swarm key, and keeps, per rover, the last c_k it sent and, per pair,
  the last c_k one received from the other. Once a second, for each rover, its fused c_k is
  rebuilt as the daemon builds it (its own and the c_k of every teammate it heard within the
  dropout time that steers by the same target, averaged) and compared to the mean of every
  rover's latest c_k: ``rel`` is sqrt(sum_k Lambda_k (fused - true)^2 / sum_k Lambda_k (true -
  phi_k)^2), the error of the fused statistics against the ergodic metric's own distance, so
  0.1 means the fused view misjudges the remaining work by about a tenth. Samples while the
  rovers do not all steer by one target (just after a new one) are left out; those of a
  target's first ``SETTLE_S`` seconds (every c_k restarted with it and moves fast) are
  reported apart (``settling``) from the rest (``steady``).
- ``load_average_1m`` at the end.

Not collected by pytest (no ``test_`` prefix): its numbers are for people, not assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import secrets
import socket
import statistics
import struct
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from rover_agent.bench.swarm import cpu_s, read_status, wait_formed
from rover_agent.comms.wire import Codec, StateMsg, TargetMsg
from rover_agent.config import RoverConfig
from rover_agent.control import Basis
from rover_agent.swarm import Child, plan_children, stop_children, swarm_args
from tests.deploy.measure_footprint import drawing

TOKEN = "fanout-token-0123456789"
ETH_P_ALL = 0x0003
SETTLE_S = 10.0  # a target's first seconds, while every c_k restarts and moves fast, are reported apart


def ip_of(i: int) -> str:
    return f"127.0.0.{10 + i}"


class Sniffer:
    """Every gossip datagram on ``lo`` to ``port``, opened once per distinct datagram."""

    def __init__(self, port: int, key: bytes, names: dict[str, str]) -> None:
        self.port, self.codec, self.names = port, Codec(key), names  # names: ip -> rover id
        self.sent: dict[str, tuple[float, Any, np.ndarray]] = {}  # rover -> (t, target version, ck)
        self.got: dict[str, dict[str, tuple[float, Any, np.ndarray]]] = {}  # receiver -> sender -> same
        self.targets: dict[Any, np.ndarray] = {}  # version -> phi_k
        self.first_seen: dict[Any, float] = {}  # target version -> when a STATE first carried it
        self.lock = threading.Lock()
        self._cache: dict[bytes, Any] = {}
        self._stop = threading.Event()
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(ETH_P_ALL))
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.3)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _open(self, payload: bytes) -> Any:
        msg = self._cache.get(payload)
        if msg is None:
            if len(self._cache) > 20000:
                self._cache.clear()
            try:
                msg = self.codec.decode(payload)
            except Exception:  # noqa: BLE001 - not ours, or damaged: skip
                msg = False
            self._cache[payload] = msg
        return msg

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            if addr[2] == socket.PACKET_OUTGOING or len(data) < 42 or data[12:14] != b"\x08\x00" or data[23] != 17:
                continue
            ihl = (data[14] & 0x0F) * 4
            dport = struct.unpack_from("!H", data, 14 + ihl + 2)[0]
            if dport != self.port:
                continue
            dst = socket.inet_ntoa(data[30:34])
            msg = self._open(data[14 + ihl + 8:])
            now = time.monotonic()
            with self.lock:
                if isinstance(msg, StateMsg) and msg.ck:
                    rec = (now, msg.target_version, np.asarray(msg.ck, dtype=np.float64))
                    self.sent[msg.sender] = rec
                    self.first_seen.setdefault(msg.target_version, now)
                    receiver = self.names.get(dst)
                    if receiver is not None:
                        self.got.setdefault(receiver, {})[msg.sender] = rec
                elif isinstance(msg, TargetMsg) and msg.phik:
                    self.targets[msg.version] = np.asarray(msg.phik, dtype=np.float64)

    def fused_errors(self, lam: np.ndarray, dropout_s: float) -> tuple[float, list[float]]:
        """The seconds since the target in force first showed, and for each rover ``rel`` of
        its fused c_k now (see the module's docstring); no rovers while they do not all
        steer by one target yet."""
        now = time.monotonic()
        with self.lock:
            sent = dict(self.sent)
            got = {r: dict(g) for r, g in self.got.items()}
            targets = dict(self.targets)
        versions = {rec[1] for rec in sent.values()}
        if len(sent) < len(self.names) or len(versions) != 1:
            return 0.0, []
        (tv,) = versions
        phik = targets.get(tv)
        if phik is None:
            return 0.0, []
        true = np.mean([rec[2] for rec in sent.values()], axis=0)
        scale = float(np.sum(lam * (true - phik) ** 2))
        out = []
        for rover, own in sent.items():
            cks = [own[2]] + [rec[2] for s, rec in got.get(rover, {}).items()
                              if s != rover and rec[1] == tv and now - rec[0] <= dropout_s]
            fused = np.mean(cks, axis=0)
            out.append(float(np.sqrt(np.sum(lam * (fused - true) ** 2) / scale)) if scale > 0 else 0.0)
        return now - self.first_seen.get(tv, now), out

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.sock.close()


def unicast_argv(argv: list[str], i: int, port: int, peers: str, fanout: int) -> list[str]:
    """``rover-agent swarm``'s command line for rover i, moved from multicast to unicast."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in ("--gossip-group", "--gossip-port", "--gossip-interface"):
            skip = True
            continue
        out.append(a)
    return [*out, "--gossip-interface", ip_of(i), "--gossip-port", str(port), "--gossip-peers", peers,
            "--gossip-fanout", str(fanout)]


def measure(n: int, minutes: float, fanout: int, *, seed: int, target_every_s: float,
            disc: tuple[float, float] = (3.0, 6.0)) -> dict[str, Any]:
    rng = random.Random(seed)
    root = Path(tempfile.mkdtemp(prefix="rover-fanout-"))
    key = secrets.token_hex(32)
    port = rng.randint(40000, 49000)
    args = swarm_args(n=n, base_port=rng.randint(20000, 30000), gossip_group="239.255.1.1", gossip_port=port,
                      swarm_key=key, token=TOKEN, state_root=root)
    rovers: list[Child] = plan_children(args)
    ids = [c.name for c in rovers]
    peers = ",".join(f"{ip_of(i)}:{port}" for i in range(n))
    for i, c in enumerate(rovers):
        c.argv = unicast_argv(c.argv, i, port, peers, fanout)
    cfg = RoverConfig()
    lam = Basis(cfg.field.lengths, cfg.K).lam.ravel()
    sniffer = Sniffer(port, bytes.fromhex(key), {ip_of(i): ids[i] for i in range(n)})
    try:
        for c in rovers:
            with open(root / f"{c.name}.log", "wb") as log:
                c.proc = subprocess.Popen(c.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        formed_s = wait_formed(root, ids, 90 + 4 * n)
        first = {r: read_status(root / r / "status.json") or {} for r in ids}
        gossip0 = {r: first[r].get("gossip") or {} for r in ids}
        loop0 = {r: first[r].get("loop") or {} for r in ids}
        cpu0 = {c.name: cpu_s(c.proc.pid) for c in rovers if c.proc}
        t0 = time.monotonic()
        reach: list[float] = []
        unreached = 0
        errors: dict[str, list[float]] = {"settling": [], "steady": []}
        next_target = t0
        pending: tuple[str, dict[str, Any]] | None = None  # origin, its target doc before
        while time.monotonic() - t0 < minutes * 60:
            now = time.monotonic()
            if now >= next_target and pending is None:
                origin = rng.choice(ids)
                before = (read_status(root / origin / "status.json") or {}).get("target", {})
                inbox = root / origin / "inbox"
                tmp = inbox / ".next.json.tmp"
                tmp.write_text(json.dumps(drawing(rng, radius=disc)))
                tmp.rename(inbox / f"bench-{time.monotonic_ns()}.json")
                pending, next_target = (origin, before), now + target_every_s
            if pending is not None:
                origin, before = pending
                st = {r: read_status(root / r / "status.json") or {} for r in ids}
                mine = st[origin].get("target", {})
                if (mine.get("version"), mine.get("origin")) != (before.get("version"), before.get("origin")):
                    same = [s.get("target", {}) for s in st.values()]
                    if all((t.get("version"), t.get("origin")) == (mine["version"], mine["origin"]) for t in same):
                        reach.append(max(t["adopted_at"] for t in same) - mine["adopted_at"])
                        pending = None
                    elif now > next_target:
                        unreached += 1
                        pending = None
            since, rel = sniffer.fused_errors(lam, cfg.dropout_s)
            errors["steady" if since >= SETTLE_S else "settling"].extend(rel)
            time.sleep(1.0)
        wall = time.monotonic() - t0
        cpu = {c.name: cpu_s(c.proc.pid) - cpu0[c.name] for c in rovers if c.proc}
        last = {r: read_status(root / r / "status.json") or {} for r in ids}
        gossip1 = {r: last[r].get("gossip") or {} for r in ids}
        loop1 = {r: last[r].get("loop") or {} for r in ids}
        ticks = sum(loop1[r].get("ticks", 0) - loop0[r].get("ticks", 0) for r in ids)
        missed = sum(loop1[r].get("missed", 0) - loop0[r].get("missed", 0) for r in ids)

        def per_s(key: str) -> float:
            return round(statistics.median((gossip1[r].get(key, 0) - gossip0[r].get(key, 0)) / wall for r in ids), 1)

        cores = sum(cpu.values()) / wall
        fan = [gossip1[r].get("fanout") or {} for r in ids]

        def spread(vs: list[float]) -> dict[str, Any]:
            vs = sorted(vs)
            if not vs:
                return {"samples": 0}
            return {"samples": len(vs), "rel_median": round(vs[len(vs) // 2], 4),
                    "rel_p95": round(vs[int(0.95 * (len(vs) - 1))], 4), "rel_max": round(vs[-1], 4)}

        return {
            "rovers": n, "fanout": fanout, "disc_cells": list(disc), "minutes": round(wall / 60, 2), "formed_s": round(formed_s, 1),
            "gossip": {"packets_in_per_s": per_s("packets_in"), "bytes_in_per_s": per_s("bytes_in"),
                       "packets_out_per_s": per_s("packets_out"), "bytes_out_per_s": per_s("bytes_out"),
                       "rotation_periods": sorted({f.get("rotation_periods") for f in fan if f}),
                       "rotation_s": sorted({f.get("rotation_s") for f in fan if f}),
                       "near_median": statistics.median(f.get("near", 0) for f in fan) if any(fan) else None,
                       "lost_peers_seen": sum(1 for s in last.values() for p in s.get("peers", []) if p.get("lost"))},
            # A starved daemon skips ticks, and a skipped tick costs nothing: also scaled to every
            # tick run, as measure_footprint does (an upper bound).
            "cores": {"daemons": round(cores, 3), "per_daemon": round(cores / n, 4),
                      "per_daemon_at_full_rate": round(cores / n * min(5.0, n * wall * cfg.control_rate_hz / ticks), 4)
                      if ticks else None,
                      "ticks_missed_pct": round(100.0 * missed / (ticks + missed), 1) if ticks + missed else None},
            "target_reach_s": {"n": len(reach), "unreached": unreached,
                               "median": round(statistics.median(reach), 3) if reach else None,
                               "max": round(max(reach), 3) if reach else None},
            "fused_ck": {"steady": spread(errors["steady"]), "settling": spread(errors["settling"])},
            "load_average_1m": round(os.getloadavg()[0], 2),
        }
    finally:
        sniffer.close()
        stop_children(rovers)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--rovers", type=int, default=24)
    ap.add_argument("--minutes", type=float, default=1.25)
    ap.add_argument("--fanout", type=int, nargs="+", default=[0, 4], help="one run per value, in this order")
    ap.add_argument("--target-every", type=float, default=20.0, help="seconds between new targets")
    ap.add_argument("--disc-cells", type=float, nargs=2, default=(3.0, 6.0), metavar=("MIN", "MAX"),
                    help="radius range of the target discs in cells of a 40 x 24 drawing, as measure_footprint's "
                         "(default 3 6: a crowded swarm, most rovers near each other; 10 12 spreads it out)")
    args = ap.parse_args()
    disc = (args.disc_cells[0], args.disc_cells[1])
    for k, f in enumerate(args.fanout):
        print(json.dumps(measure(args.rovers, args.minutes, f, seed=k, target_every_s=args.target_every, disc=disc)),
              flush=True)


if __name__ == "__main__":
    main()
