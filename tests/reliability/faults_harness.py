"""A swarm of real ``rover-agent run`` daemons, one per network namespace, and the faults to
inflict on it: kill -9 and restart, partitions, packet loss and delay.

Every rover is its own host (``tests.netns.Hosts``): its own namespace, address, state dir and
log, its gossip crossing one bridge. Faults between rovers are applied where a real network
would fail, on the bridge: an nftables table of the bridge family in the bridge's namespace
drops frames between the two halves of a partition, or a random share of all of them. Delay
needs the kernel's netem qdisc, applied on each host's ``eth0`` where it exists
(``netem_unavailable`` says why not).

Times are read from the daemons' JSON logs (millisecond wall-clock stamps, one machine), from
their ``status.json`` (once a second) and from their mission logs (SQLite, read through WAL
while the rover runs), so a test can say when a fault began and when each rover noticed.
"""

from __future__ import annotations

import json
import os
import random
import re
import sqlite3
import statistics
import subprocess
import sys
import time
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rover_agent.config import RoverConfig
from rover_agent.swarm import rover_homes
from rover_agent.testing import drawing
from tests.comms.conftest import KEY_HEX, unique_group
from tests.netns import Hosts, run
from tests.swarm.conftest import ADOPTED, Daemon, wait_for

REPO = Path(__file__).resolve().parents[2]
DROPOUT_S = 3.0
CONTROL_HZ = 10.0
GOSSIP_PORT = 47474  # every rover is a host of its own: the product's default port is fine
HTTP_PORT = 8080
RESTORED = re.compile(r"^restored target (v\d+@\S+) ")
LOST = re.compile(r"^peer (\S+) lost ")
RUNNING = re.compile(r"^rover \S+ \(team .*\) running at ")
BACK = re.compile(r"^peer (\S+) \(team \S+\) (?:back|heard)$")

__all__ = [
    "CONTROL_HZ", "DROPOUT_S", "Figures", "NetSwarm", "Rover", "choose", "drawing", "field_lengths",
    "netem_unavailable", "pct", "version_key", "wait_for",
]


def field_lengths() -> tuple[float, float]:
    """The default field's size in metres (every rover of these tests runs on it)."""
    lengths = RoverConfig().field.lengths
    return float(lengths[0]), float(lengths[1])


def pct(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0..100) by nearest rank; NaN for no values."""
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100.0 * (len(s) - 1))))]


def version_key(v: str) -> tuple[int, str]:
    """The Lamport order of a logged version "v12@r3": counter first, origin breaking ties."""
    counter, _, origin = v[1:].partition("@")
    return int(counter), origin


def netem_unavailable() -> str | None:
    """None when ``tc qdisc ... netem`` works inside a namespace here, else why it does not."""
    probe = f"rvnetem{uuid.uuid4().hex[:6]}"
    made = run("ip", "netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"'ip netns add' failed: {made.stderr.strip()}"
    try:
        run("ip", "-n", probe, "link", "set", "lo", "up", check=False)
        r = run("ip", "netns", "exec", probe, "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms",
                check=False)
        if r.returncode != 0:
            return f"the kernel has no netem qdisc (sch_netem): {r.stderr.strip() or r.stdout.strip()}"
        return None
    finally:
        run("ip", "netns", "del", probe, check=False)


@dataclass
class Figures:
    """Measured figures of one test, printed as a table at its end (run pytest with -s)."""

    title: str
    rows: list[tuple[str, str]] = field(default_factory=list)

    def add(self, name: str, value: Any, unit: str = "") -> None:
        if isinstance(value, float):
            text = f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"
        else:
            text = str(value)
        self.rows.append((name, f"{text} {unit}".strip()))

    def spread(self, name: str, values: Sequence[float], unit: str = "s") -> None:
        """Median, p90 and max of a sample, as one row."""
        if not values:
            self.add(name, "none")
            return
        self.rows.append((name, f"median {statistics.median(values):.3f}, p90 {pct(values, 90):.3f}, "
                                f"max {max(values):.3f} {unit} (n={len(values)})"))

    def print(self) -> None:
        width = max((len(k) for k, _ in self.rows), default=10)
        print(f"\n--- {self.title} ---")
        for k, v in self.rows:
            print(f"{k:<{width}}  {v}")


class Rover(Daemon):
    """One rover's current daemon process (a restart makes a new one on the same state dir)."""

    host: int = 0
    incarnation: int = 0

    def mission(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        """Rows of a query on the rover's mission log, read-only and through WAL (it may be live)."""
        path = self.state_dir / "mission.sqlite"
        if not path.exists():
            return []
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
        try:
            return con.execute(sql, tuple(params)).fetchall()
        finally:
            con.close()

    def saved_target(self) -> str | None:
        """The target version in ``state.json``: what a restart must resume."""
        try:
            doc = json.loads((self.state_dir / "state.json").read_text())
        except (OSError, ValueError):
            return None
        t = doc.get("target")
        if not isinstance(t, dict):
            return None
        return f"v{t['version']}@{t['origin']}"

    def restored(self) -> str | None:
        """The target this incarnation logged restoring from its state dir at start."""
        for doc in self.log():
            m = RESTORED.match(doc["msg"])
            if m:
                return m.group(1)
        return None

    def inbox_adoptions(self) -> list[str]:
        """The versions this incarnation took from its inbox, in order."""
        return _inbox_adoptions(self)

    def log_time_of_restored(self) -> float:
        """Wall-clock time this incarnation logged restoring its saved target."""
        for doc in self.log():
            if RESTORED.match(doc["msg"]):
                return float(doc["t"])
        raise AssertionError(f"{self.id} logged no restored target")

    def first_status_time(self) -> float:
        """Wall-clock time this incarnation started running (its task group, which writes the
        first status.json at once): the end of its downtime."""
        docs = self.log()
        for doc in docs:
            if RUNNING.match(doc["msg"]):
                return float(doc["t"])
        raise AssertionError(f"{self.id} never logged running\n{self.tail()}")

    def lost_at(self, peer: str, since: float = 0.0) -> float | None:
        """Wall-clock time this rover logged ``peer`` lost (the first time after ``since``)."""
        for doc in self.log():
            m = LOST.match(doc["msg"])
            if m and m.group(1) == peer and doc["t"] >= since:
                return float(doc["t"])
        return None

    def back_at(self, peer: str, since: float = 0.0) -> float | None:
        for doc in self.log():
            m = BACK.match(doc["msg"])
            if m and m.group(1) == peer and doc["t"] >= since:
                return float(doc["t"])
        return None

    def lost_events(self, since: float) -> list[tuple[float, str]]:
        return [(float(d["t"]), m.group(1)) for d in self.log() if d["t"] >= since and (m := LOST.match(d["msg"]))]

    def active_target_at(self, when: float) -> str | None:
        """The newest target this incarnation had logged active at wall time ``when``."""
        best: str | None = None
        for doc in self.log():
            if doc["t"] > when:
                break
            m = ADOPTED.match(doc["msg"]) or RESTORED.match(doc["msg"])
            if m:
                best = m.group(1)
        return best

    def loop(self) -> dict[str, Any] | None:
        s = self.status()
        return s["loop"] if s else None


class NetSwarm:
    """N rovers, rover i alone in namespace i, all on one bridge; killed and cleaned up by
    ``close`` whatever happened.

    Each rover keeps its state dir across restarts; each incarnation logs to a file of its
    own (``r3.0.log``, ``r3.1.log``...), so what the previous one said is kept.
    """

    def __init__(self, root: Path, n: int, *, driver: str = "sim", extra: Sequence[str] = ()) -> None:
        self.root = root
        self.n = n
        self.ids = [f"r{i}" for i in range(n)]
        self.group = unique_group()
        self.driver = driver
        self.extra = tuple(extra)
        self.homes = rover_homes(RoverConfig(), n)
        self.hosts = Hosts(n)
        self.table = f"rvfault{self.hosts.tag}"
        self.rovers: list[Rover | None] = [None] * n
        self.vehicles: list[subprocess.Popen[bytes] | None] = [None] * n
        self._incarnations = [0] * n
        self._netem: set[int] = set()
        try:
            self._setup_faults()
        except BaseException:
            self.hosts.destroy()
            raise

    # ---------------------------------------------------------------- processes

    def argv(self, i: int) -> list[str]:
        state_dir = self.root / self.ids[i]
        lat, lon = self.homes[i]
        argv = [
            *self.hosts.exec_prefix(i), sys.executable, "-m", "rover_agent.cli", "run", "--id", self.ids[i],
            "--state-dir", str(state_dir), "--gossip-group", self.group, "--gossip-port", str(GOSSIP_PORT),
            "--gossip-interface", self.hosts.addrs[i], "--swarm-key", KEY_HEX, "--dropout-s", str(DROPOUT_S),
            "--control-rate-hz", f"{CONTROL_HZ:g}", "--log-format", "json", "--http-port", str(HTTP_PORT),
            "--home-lat", repr(lat), "--home-lon", repr(lon), "--driver", self.driver, *self.extra,
        ]
        if self.driver == "mavsdk":
            argv += ["--mavlink-url", "udpin://0.0.0.0:14540"]
        return argv

    def start(self, i: int) -> Rover:
        """Start rover i's daemon (again, after a kill: same state dir, a new log file)."""
        state_dir = self.root / self.ids[i]
        state_dir.mkdir(parents=True, exist_ok=True)
        inc = self._incarnations[i]
        self._incarnations[i] += 1
        log_path = self.root / f"{self.ids[i]}.{inc}.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}
        env["PYTHONUNBUFFERED"] = "1"
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(self.argv(i), stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env,
                                    start_new_session=True)
        r = Rover(self.ids[i], state_dir, log_path, proc)
        r.host, r.incarnation = i, inc
        self.rovers[i] = r
        return r

    def start_all(self, timeout: float = 120.0) -> None:
        for i in range(self.n):
            self.start(i)
        self.wait_up(range(self.n), timeout)

    def rover(self, i: int) -> Rover:
        r = self.rovers[i]
        assert r is not None, f"{self.ids[i]} was never started"
        return r

    def all(self) -> list[Rover]:
        return [self.rover(i) for i in range(self.n)]

    def wait_up(self, which: Iterable[int], timeout: float = 60.0) -> float:
        """Wait until each of ``which`` has written a status.json of its own incarnation; the
        wall time the last one did."""
        for i in which:
            r = self.rover(i)
            wait_for(lambda r=r: (r.status() is not None and r.log() and self._fresh_status(r)) or not r.alive(),
                     timeout, f"{r.id} up\n{r.tail()}")
            assert r.alive(), f"{r.id} exited:\n{r.tail()}"
        return time.time()

    @staticmethod
    def _fresh_status(r: Rover) -> bool:
        """status.json was written by this incarnation (a restart finds the old one there)."""
        try:
            return (r.state_dir / "status.json").stat().st_mtime >= r.log()[0]["t"] - 0.01
        except (OSError, IndexError):
            return False

    def kill(self, i: int) -> float:
        """kill -9 rover i's daemon (its whole process group); the wall time it was sent."""
        r = self.rover(i)
        t = time.time()
        r.kill()
        return t

    def start_vehicle(self, i: int) -> subprocess.Popen[bytes]:
        """Rover i's MAVLink vehicle simulator, in rover i's namespace, at rover i's home."""
        lat, lon = self.homes[i]
        log = open(self.root / f"vehicle-{self.ids[i]}.log", "ab")
        try:
            proc = subprocess.Popen(
                [*self.hosts.exec_prefix(i), sys.executable, "-m", "rover_agent.cli", "vehicle-sim",
                 "--mavlink-url", "udpout://127.0.0.1:14540", "--home-lat", repr(lat), "--home-lon", repr(lon),
                 "--status-hz", "0"],
                stdout=log, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        finally:
            log.close()
        self.vehicles[i] = proc
        return proc

    def kill_vehicle(self, i: int) -> float:
        proc = self.vehicles[i]
        t = time.time()
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.wait(timeout=10)
        return t

    # ---------------------------------------------------------------- network faults

    def _nft(self, script: str) -> None:
        done = subprocess.run(["ip", "netns", "exec", self.hosts.bridge_ns, "nft", "-f", "-"], input=script,
                              capture_output=True, text=True, timeout=20)
        if done.returncode != 0:
            raise RuntimeError(f"nft failed: {done.stderr.strip()}\n{script}")

    def _setup_faults(self) -> None:
        """An empty bridge-family table with a forward chain: the place every fault goes."""
        self._nft(f"table bridge {self.table} {{\n"
                  f"  chain faults {{ type filter hook forward priority 0; policy accept; }}\n}}\n")

    def _ports(self, hosts: Iterable[int]) -> str:
        return "{ " + ", ".join(f'"{self.hosts.ports[i]}"' for i in hosts) + " }"

    def partition(self, a: Sequence[int], b: Sequence[int]) -> float:
        """Cut every frame between hosts ``a`` and hosts ``b`` (both ways); the wall time."""
        pa, pb = self._ports(a), self._ports(b)
        self._nft(f"add rule bridge {self.table} faults iifname {pa} oifname {pb} drop\n"
                  f"add rule bridge {self.table} faults iifname {pb} oifname {pa} drop\n")
        return time.time()

    def loss(self, percent: int) -> float:
        """Drop ``percent`` % of the frames the bridge forwards, each copy of a multicast frame
        on its own (so each receiver loses its own random share)."""
        self._nft(f"add rule bridge {self.table} faults numgen random mod 100 < {int(percent)} drop\n")
        return time.time()

    def netem(self, *args: str) -> None:
        """``tc qdisc add dev eth0 root netem ARGS`` on every host (needs sch_netem)."""
        for i in range(self.n):
            self.hosts.host_exec(i, "tc", "qdisc", "add", "dev", "eth0", "root", "netem", *args)
            self._netem.add(i)

    def heal(self) -> float:
        """Remove every network fault (drop rules and netem); the wall time it was done."""
        self._nft(f"flush chain bridge {self.table} faults\n")
        for i in sorted(self._netem):
            self.hosts.host_exec(i, "tc", "qdisc", "del", "dev", "eth0", "root", check=False)
        self._netem.clear()
        return time.time()

    # ---------------------------------------------------------------- swarm-wide checks

    def lists_all(self, i: int, others: Iterable[int] | None = None) -> bool:
        """Rover i's status lists each of ``others`` (default: everyone else) as not lost."""
        peers = self.rover(i).peers()
        want = [self.ids[j] for j in (others if others is not None else range(self.n)) if j != i]
        return all(o in peers and not peers[o]["lost"] for o in want)

    def wait_formed(self, timeout: float = 60.0) -> None:
        for i in range(self.n):
            wait_for(lambda i=i: self.lists_all(i), timeout, f"{self.ids[i]} listing all its peers\n"
                     f"{self.rover(i).peers()}")

    def give_target(self, i: int, name: str, corner: str, timeout: float = 10.0) -> str:
        """Hand rover i a target through its inbox; the Lamport version it took it as."""
        r = self.rover(i)
        before = len(_inbox_adoptions(r))
        r.drop(name, drawing(corner))
        return str(wait_for(lambda: (t := _inbox_adoptions(r)[before:]) and t[0], timeout,
                            f"{r.id} taking the target {name}\n{r.tail()}"))

    def adoption_times(self, version: str, which: Iterable[int], since: float, timeout: float) -> dict[str, float]:
        """Seconds after wall time ``since`` at which each rover ran ``version`` (0 for a
        rover already running it at ``since``); AssertionError if one did not in ``timeout``."""
        out: dict[str, float] = {}
        for i in which:
            r = self.rover(i)
            if r.active_target_at(since) == version:
                out[r.id] = 0.0
                continue
            t = wait_for(lambda r=r: _adopted_after(r, version, since), since + timeout - time.time() + 0.5,
                         f"{r.id} running {version}\n{r.tail()}")
            out[r.id] = float(t) - since
        return out

    def geofence_violations(self, margin: float = 0.05) -> list[str]:
        """Every position a rover logged or reports outside the field (all incarnations:
        the mission log is one per state dir)."""
        L1, L2 = field_lengths()
        bad = []
        for r in self.all():
            rows = r.mission("SELECT t, x, y FROM trajectory WHERE x IS NOT NULL")
            for t, x, y in rows:
                if not (-margin <= x <= L1 + margin and -margin <= y <= L2 + margin):
                    bad.append(f"{r.id} at t={t:.1f}: ({x:.2f}, {y:.2f})")
            s = r.status()
            if s and s["position"]:
                x, y = s["position"]["x"], s["position"]["y"]
                if not (-margin <= x <= L1 + margin and -margin <= y <= L2 + margin):
                    bad.append(f"{r.id} status: ({x:.2f}, {y:.2f})")
        return bad

    def trajectory_gaps(self, i: int, since: float) -> list[tuple[float, float]]:
        """(start, length) of every gap between consecutive trajectory rows after ``since``."""
        ts = [t for (t,) in self.rover(i).mission("SELECT t FROM trajectory WHERE t >= ? ORDER BY t", (since,))]
        return [(a, b - a) for a, b in zip(ts, ts[1:])]

    def tick_p99s(self, i: int, start: float, end: float) -> list[float]:
        """The per-second tick-duration p99 (ms) rover i logged between two wall times."""
        rows = self.rover(i).mission("SELECT tick_p99_ms FROM metrics WHERE t BETWEEN ? AND ? AND tick_p99_ms "
                                     "IS NOT NULL", (start, end))
        return [float(v) for (v,) in rows]

    def close(self) -> None:
        for r in self.rovers:
            if r is not None:
                try:
                    r.kill()
                except (OSError, subprocess.TimeoutExpired):
                    pass
        for i in range(self.n):
            try:
                self.kill_vehicle(i)
            except (OSError, subprocess.TimeoutExpired):
                pass
        self.hosts.destroy()  # the namespaces take the nft table and qdiscs with them


def _inbox_adoptions(r: Rover) -> list[str]:
    return [m.group(1) for doc in r.log() if (m := ADOPTED.match(doc["msg"])) and " from inbox " in doc["msg"]]


def _adopted_after(r: Rover, version: str, since: float) -> float | None:
    for doc in r.log():
        if doc["t"] < since - 0.001:
            continue
        m = ADOPTED.match(doc["msg"]) or RESTORED.match(doc["msg"])
        if m and m.group(1) == version:
            return float(doc["t"])
    return None


def choose(rng: random.Random, population: Sequence[int], k: int) -> list[int]:
    """k distinct members of ``population``, sorted (a seeded, reproducible choice)."""
    return sorted(rng.sample(list(population), k))
