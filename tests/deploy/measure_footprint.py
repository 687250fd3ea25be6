"""What one full-stack rover costs, to size a pod: ``python -m tests.deploy.measure_footprint``.

    python -m tests.deploy.measure_footprint --rovers 30 --minutes 1.5 [--ws] [--driver mavsdk]
        [--env OPENBLAS_NUM_THREADS=1 ...] [--cgroups [--cold]] [--against TREE]

Starts N real ``rover-agent run`` daemons on this machine with ``rover-agent swarm``'s
command lines (10 Hz control, loopback multicast, every rover hearing every other), waits
until every rover lists every other, then for ``--minutes`` hands a new target to a random
rover every 30 s and prints one JSON object:

- ``cores``: CPU time of the daemons (and, with ``--driver mavsdk``, of their vehicle
  simulators) over wall time, so ``rovers_per_core`` is N over the daemons' cores;
- ``memory_mb``: per daemon at the end, median and max of RSS (every page it maps, shared
  libraries included: the figure a container's working set approaches), PSS (shared pages
  split among the processes sharing them) and USS (pages only it has);
- ``wakeups_per_s_median_over_rovers``: how often a daemon's event loop slept and was woken
  (its main thread's voluntary context switches), which among dozens of daemons a core costs
  more than the little work many wakeups do (``rover_agent.pulse``);
- ``ticks``: missed control ticks and the median over rovers of their tick p99;
- ``gossip``: per rover (median over rovers), bytes and datagrams received and sent per
  second over the measured time, from each rover's gossip counters (loopback multicast: a
  rover also hears its own datagrams, counted as received too);
- with ``--cgroups``, ``charged_mb``: each process in a memory cgroup of its own, as the kubelet
  puts each container in one, and per role (rover, vehicle) the median and max of what its
  cgroup is charged (``usage``: what a container's memory limit counts) and of the kubelet's
  working set (usage less inactive file pages). A library page is charged once, to the
  container that brought it in; ``--cold`` empties the page cache first, so the first rover
  started pays for the libraries as the first pod on a fresh node does (the max), and the
  median is what each further pod costs (``pod_memory``);
- ``machine``: the whole machine's CPU over the measured time, in percent of all its cores,
  from ``/proc/stat``: ``busy`` (every process's, these daemons' among them), ``idle`` and
  ``steal``, the time the hypervisor ran another guest while this one had work. A run whose
  steal is high measured a contended host: the same code then costs more CPU a daemon, since
  the guest shares caches and cores with its neighbours even when it runs;
- with ``--ws``, one operator websocket per rover reading every push, from one separate
  niced process (its CPU is not counted: an operator's client is another machine), and
  the pushes a client received per second.

How crowded the swarm is decides much of the CPU, since the local planner works only when
rovers are near each other. The rovers start in a row across the field a tenth of the way up
(``rover-agent swarm``'s homes, about 12 m apart for 16 rovers on the default 200 m x 120 m
field) and each target is one attract disc; ``--disc-cells MIN MAX`` sets its radius range in
cells of a 40 x 24 drawing (default 3 6, 15-30 m: the swarm gathers in a few percent of the
field, a rover within a few metres of others on most ticks; 10 12 spreads it over about a third).

``--against TREE`` measures a change: a second swarm alike (N more daemons, ports and a group
of their own, the same targets to the same rovers) runs at the same time from the source tree
TREE (a worktree of the commit before, say), and the output adds its figures under
``against`` and ``per_daemon_ratio_this_to_against``. Alternating runs of the two leaves the
comparison to a machine whose speed moves by tens of percent within minutes; two swarms side by
side share its every moment, so their ratio is what the change did. (Each swarm still hears only
its own N, while the machine carries 2N daemons.)

``--env K=V`` sets an environment variable for every daemon (to try a setting such as
``OPENBLAS_NUM_THREADS=1`` or ``MALLOC_ARENA_MAX=2`` before putting it in the manifests).
Not collected by pytest (no ``test_`` prefix): its numbers are for people, not assertions.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rover_agent.bench.swarm import cpu_s, machine_shares, machine_ticks, read_status, wait_formed
from rover_agent.control.basis import ROVER_K
from rover_agent.swarm import Child, plan_children, stop_children, swarm_args
from rover_agent.vocabulary import MAX_K
from tests.deploy.pod_memory import Charge, PodCgroups, drop_page_cache

TOKEN = "footprint-token-0123456789"
RATE_HZ = 10.0  # the daemons' control rate (the default)


def memory_kb(pid: int) -> dict[str, int]:
    """Rss, Pss and USS (private clean + dirty) from ``/proc/PID/smaps_rollup``."""
    vals: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        key, _, rest = line.partition(":")
        parts = rest.split()
        if parts and parts[-1] == "kB":
            vals[key] = int(parts[0])
    return {"rss": vals["Rss"], "pss": vals["Pss"], "uss": vals["Private_Clean"] + vals["Private_Dirty"]}


def wakeups(pid: int) -> int:
    """Times the process's main thread (its event loop) has slept and been woken so far: its
    voluntary context switches, each a wait in epoll that found nothing ready yet, or a wait
    for the interpreter's lock or for blocking I/O."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("voluntary_ctxt_switches:"):
            return int(line.split()[1])
    raise RuntimeError(f"no context switch count for process {pid}")


def smaps_by_mapping(pid: int, top: int = 12) -> list[tuple[str, float]]:
    """Resident MB of one process per mapped file (anonymous memory as ``[anon]``)."""
    out: dict[str, int] = {}
    name = "?"
    for line in Path(f"/proc/{pid}/smaps").read_text().splitlines():
        head = line.split()
        if not head:
            continue
        if "-" in head[0] and not head[0].endswith(":"):
            path = head[5] if len(head) > 5 else "[anon]"
            name = path if path.startswith("[") else _short(path)
        elif head[0] == "Rss:":
            out[name] = out.get(name, 0) + int(head[1])
    return [(k, round(v / 1024, 1)) for k, v in sorted(out.items(), key=lambda kv: -kv[1])[:top]]


def _short(path: str) -> str:
    """A library path by its package: .../site-packages/numpy.libs/libopenblas... -> numpy.libs/libopenblas..."""
    parts = Path(path).parts
    if "site-packages" in parts:
        return "/".join(parts[parts.index("site-packages") + 1:][:2])
    return Path(path).name


def drawing(rng: random.Random, width: int = 40, height: int = 24, radius: tuple[float, float] = (3.0, 6.0)) -> dict[str, Any]:
    """An attract disc of a random radius in ``radius`` cells (5 m each on the default field)."""
    cx, cy, r = rng.uniform(5, width - 5), rng.uniform(4, height - 4), rng.uniform(*radius)
    attract = [int((c - cx) ** 2 + (row - cy) ** 2 < r * r) for row in range(height) for c in range(width)]
    return {"drawing": {"width": width, "height": height, "attract": attract}}


async def ws_clients(urls: list[str]) -> None:
    """One websocket per URL reading every push until stdin closes; prints counts as JSON."""
    from websockets.asyncio.client import connect

    counts = [0] * len(urls)
    stop = asyncio.Event()

    async def one(i: int, url: str) -> None:
        while not stop.is_set():
            try:
                async with connect(url, open_timeout=30, max_size=None, ping_interval=None) as ws:
                    while not stop.is_set():
                        try:
                            await asyncio.wait_for(ws.recv(), 0.5)
                            counts[i] += 1
                        except TimeoutError:
                            continue
            except Exception:  # noqa: BLE001 - a daemon still starting: try again
                await asyncio.sleep(0.5)

    loop = asyncio.get_running_loop()
    tasks = [asyncio.ensure_future(one(i, u)) for i, u in enumerate(urls)]
    await loop.run_in_executor(None, sys.stdin.read)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    print(json.dumps(counts), flush=True)


@dataclass
class Arm:
    """One swarm of a measurement; its daemons run from the source tree ``tree`` (None: this one)."""

    label: str
    tree: Path | None
    root: Path
    args: argparse.Namespace
    children: list[Child]

    @property
    def rovers(self) -> list[Child]:
        return [c for c in self.children if c.name.startswith("rover-")]

    @property
    def vehicles(self) -> list[Child]:
        return [c for c in self.children if c.name.startswith("vehicle-")]

    @property
    def ids(self) -> list[str]:
        return [c.name for c in self.rovers]

    def environment(self, env: dict[str, str]) -> dict[str, str]:
        tree = {} if self.tree is None else {"PYTHONPATH": str(self.tree)}
        return {**os.environ, **env, **tree}


def plan_arm(label: str, tree: Path | None, rng: random.Random, *, n: int, driver: str, K: int | None) -> Arm:
    """``rover-agent swarm``'s children for one swarm, on ports and a group of its own."""
    root = Path(tempfile.mkdtemp(prefix=f"rover-footprint-{label}-"))
    args = swarm_args(
        n=n, base_port=rng.randint(20000, 30000), driver=driver, mavlink_base_port=rng.randint(50000, 55000), gcs_port=0,
        gossip_group=f"239.255.{rng.randint(1, 254)}.{rng.randint(1, 254)}", gossip_port=rng.randint(40000, 49000),
        token=TOKEN, state_root=root, K=K,
    )
    return Arm(label, tree, root, args, plan_children(args))


@dataclass
class Start:
    """An arm's counters when the measured time began."""

    status: dict[str, dict[str, Any]]
    cpu: dict[str, float]
    woke: dict[str, int]


def begin(arm: Arm) -> Start:
    return Start({r: read_status(arm.root / r / "status.json") or {} for r in arm.ids},
                 {c.name: cpu_s(c.proc.pid) for c in arm.children if c.proc},
                 {c.name: wakeups(c.proc.pid) for c in arm.rovers if c.proc})


def summarise(arm: Arm, start: Start, wall: float, charges: dict[str, Charge]) -> dict[str, Any]:
    """One arm's figures over the ``wall`` seconds since ``start`` (the keys the module lists)."""
    n, ids, rovers, vehicles = len(arm.rovers), arm.ids, arm.rovers, arm.vehicles
    cpu = {c.name: cpu_s(c.proc.pid) - start.cpu[c.name] for c in arm.children if c.proc}
    woke = [(wakeups(c.proc.pid) - start.woke[c.name]) / wall for c in rovers if c.proc]
    mem = [memory_kb(c.proc.pid) for c in rovers if c.proc]
    last = {r: read_status(arm.root / r / "status.json") or {} for r in ids}
    base = {r: start.status[r].get("loop", {}) for r in ids}
    end = {r: last[r].get("loop", {}) for r in ids}
    gossip0 = {r: start.status[r].get("gossip") or {} for r in ids}
    gossip1 = {r: last[r].get("gossip") or {} for r in ids}
    ticks = sum(end[r].get("ticks", 0) - base[r].get("ticks", 0) for r in ids)
    missed = sum(end[r].get("missed", 0) - base[r].get("missed", 0) for r in ids)
    p99 = [v for v in (end[r].get("duration_ms", {}).get("p99") for r in ids) if v is not None]
    daemon_cores = sum(cpu[c.name] for c in rovers) / wall
    vehicle_cores = sum(cpu[c.name] for c in vehicles) / wall

    def mb(key: str) -> dict[str, float]:
        return _median_max([m[key] / 1024 for m in mem])

    def per_s(key: str) -> float | None:
        vs = [(gossip1[r].get(key, 0) - gossip0[r].get(key, 0)) / wall for r in ids if key in gossip1[r]]
        return round(statistics.median(vs), 1) if vs else None

    result: dict[str, Any] = {
        "cores": {"daemons": round(daemon_cores, 3), "vehicles": round(vehicle_cores, 3),
                  "per_daemon": round(daemon_cores / n, 4),
                  "per_vehicle": round(vehicle_cores / n, 4) if vehicles else None},
        "rovers_per_core": round(n / daemon_cores, 1) if daemon_cores else None,
        # A starved daemon skips ticks, and a skipped tick costs nothing: scaled to every
        # tick run (an upper bound, since gossip and API work do not scale with ticks).
        "cores_per_daemon_at_full_rate": round(daemon_cores / n * min(5.0, n * wall * RATE_HZ / ticks), 4)
        if ticks else None,
        "wakeups_per_s_median_over_rovers": round(statistics.median(woke), 1),
        "memory_mb": {"rss": mb("rss"), "pss": mb("pss"), "uss": mb("uss")},
        "ticks": {"count": int(ticks), "missed_pct": round(100.0 * missed / (ticks + missed), 2) if ticks + missed else None,
                  "p99_ms_median_over_rovers": round(statistics.median(p99), 1) if p99 else None},
        "gossip": {"bytes_in_per_s": per_s("bytes_in"), "bytes_out_per_s": per_s("bytes_out"),
                   "packets_in_per_s": per_s("packets_in"), "packets_out_per_s": per_s("packets_out")},
    }
    if charges:
        result["charged_mb"] = {
            role: {key: _median_max([getattr(charges[c.name], key) / 2**20 for c in group])
                   for key in ("usage", "working_set")}
            for role, group in (("rover", rovers), ("vehicle", vehicles)) if group}
    if rovers[0].proc is not None:
        result["rss_by_mapping_mb_rover_1"] = smaps_by_mapping(rovers[0].proc.pid)
    if vehicles and vehicles[0].proc is not None:
        result["memory_mb_vehicle_1"] = {k: round(v / 1024, 1) for k, v in memory_kb(vehicles[0].proc.pid).items()}
    return result


def measure(n: int, minutes: float, *, ws: bool, driver: str, env: dict[str, str], seed: int = 0,
            disc: tuple[float, float] = (3.0, 6.0), K: int | None = None, cgroups: bool = False,
            cold: bool = False, against: Path | None = None) -> dict[str, Any]:
    rng = random.Random(seed)
    arms = [plan_arm("this", None, rng, n=n, driver=driver, K=K)]
    if against is not None:
        arms.append(plan_arm("against", against.resolve(), rng, n=n, driver=driver, K=K))
    client: subprocess.Popen[str] | None = None
    pods = PodCgroups(f"rover-footprint-{os.getpid()}") if cgroups else None
    pod_of: list[dict[str, Path]] = [{} for _ in arms]
    try:
        if cold:
            drop_page_cache()
        # The arms' children started in turn, one of each, so neither swarm has the machine first.
        for i in range(max(len(a.children) for a in arms)):
            for k, arm in enumerate(arms):
                if i >= len(arm.children):
                    continue
                c = arm.children[i]
                enter = None
                if pods is not None:
                    pod_of[k][c.name] = pods.make(f"{arm.label}-{c.name}")
                    enter = PodCgroups.enter(pod_of[k][c.name])
                with open(arm.root / f"{c.name}.log", "wb") as log:
                    # ``python -m`` puts its working directory first on the path: an arm's own tree.
                    c.proc = subprocess.Popen(c.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                              env=arm.environment(env), preexec_fn=enter, cwd=arm.tree)
        formed_s = max(wait_formed(arm.root, arm.ids, 90 + 4 * n * len(arms)) for arm in arms)
        if ws:
            urls = [f"ws://127.0.0.1:{arm.args.base_port + i}/ws?token={TOKEN}" for arm in arms for i in range(n)]
            client = subprocess.Popen(["nice", "-n", "10", sys.executable, "-m", "tests.deploy.measure_footprint",
                                       "--ws-clients", *urls], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            time.sleep(5.0)  # connected and past the first full snapshots
        starts = [begin(arm) for arm in arms]
        machine0 = machine_ticks()
        t0 = time.monotonic()
        while time.monotonic() - t0 < minutes * 60:
            doc = json.dumps(drawing(rng, radius=disc))
            pick = rng.randrange(n)
            for arm in arms:  # the same target to the same rover of each swarm
                inbox = arm.root / arm.ids[pick] / "inbox"
                tmp = inbox / ".next.json.tmp"
                tmp.write_text(doc)
                tmp.rename(inbox / f"bench-{time.monotonic_ns()}.json")
            time.sleep(min(30.0, max(1.0, minutes * 60 - (time.monotonic() - t0))))
        wall = time.monotonic() - t0
        machine = machine_shares(machine0, machine_ticks())
        charges = [{name: pods.charge(path) for name, path in of.items()} if pods is not None else {} for of in pod_of]
        summaries = [summarise(arm, start, wall, ch) for arm, start, ch in zip(arms, starts, charges)]
        pushes = None
        if client is not None:
            out, _ = client.communicate("", timeout=60)
            counts = json.loads(out.strip().splitlines()[-1])
            pushes = {"per_client_per_s": round(statistics.median(counts) / (wall + 5.0), 2), "clients": len(counts),
                      "connected": sum(1 for c in counts if c)}
            client = None
        result: dict[str, Any] = {
            "rovers": n, "K": int(arms[0].args.K or env.get("ROVER_AGENT_K", ROVER_K)), "driver": driver,
            "ws_client_per_rover": ws, "env": env, "disc_cells": list(disc), "minutes": round(wall / 60, 2),
            "formed_s": round(formed_s, 1), **summaries[0], "websocket_pushes": pushes,
            "load_average_1m": round(os.getloadavg()[0], 2), "machine": machine,
        }
        if "charged_mb" in result:
            result["charged_mb"]["cold_page_cache"] = cold
        if against is not None:
            other = summaries[1]
            result["against"] = {"tree": str(arms[1].tree), **other}
            mine, theirs = summaries[0]["cores"]["per_daemon"], other["cores"]["per_daemon"]
            result["per_daemon_ratio_this_to_against"] = round(mine / theirs, 3) if theirs else None
        return result
    finally:
        if client is not None:
            client.kill()
        for arm in arms:
            stop_children(arm.children)
        if pods is not None:
            pods.close()


def _median_max(values: list[float]) -> dict[str, float]:
    return {"median": round(statistics.median(values), 1), "max": round(max(values), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--rovers", type=int, default=10)
    ap.add_argument("--minutes", type=float, default=1.5)
    ap.add_argument("--ws", action="store_true", help="one operator websocket per rover")
    ap.add_argument("--driver", choices=("sim", "mavsdk"), default="sim")
    ap.add_argument("--env", action="append", default=[], metavar="K=V")
    ap.add_argument("--disc-cells", type=float, nargs=2, default=(3.0, 6.0), metavar=("MIN", "MAX"),
                    help="radius range of the target discs, in cells of a 40 x 24 drawing (default 3 6: 15-30 m "
                         "on the default 200 m x 120 m field, a crowded swarm; 10 12 spreads it over a third of the field)")
    ap.add_argument("--K", type=int, default=None, choices=range(2, MAX_K + 1), metavar="K", help="basis modes per axis of every rover (default: the rovers' own, 16)")
    ap.add_argument("--cgroups", action="store_true", help="each process in a memory cgroup of its own (as a "
                    "container is): report what each is charged (root, with a memory cgroup hierarchy)")
    ap.add_argument("--cold", action="store_true", help="with --cgroups: empty the page cache first, so the first "
                    "rover pays for the libraries as the first pod on a fresh node does")
    ap.add_argument("--against", type=Path, metavar="TREE", help="run a second swarm alike at the same time, its "
                    "daemons from the source tree TREE (e.g. a worktree of an earlier commit), and report its figures "
                    "and the ratio of the two: both share the machine's every moment, so the ratio is what changed")
    ap.add_argument("--ws-clients", nargs="+", metavar="URL", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.ws_clients:
        asyncio.run(ws_clients(args.ws_clients))
        return
    if args.cold and not args.cgroups:
        ap.error("--cold goes with --cgroups (it empties the page cache for the charge it measures)")
    env = dict(kv.split("=", 1) for kv in args.env)
    print(json.dumps(measure(args.rovers, args.minutes, ws=args.ws, driver=args.driver, env=env,
                             disc=(args.disc_cells[0], args.disc_cells[1]), K=args.K, cgroups=args.cgroups,
                             cold=args.cold, against=args.against)))


if __name__ == "__main__":
    main()
