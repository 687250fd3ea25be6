"""The local-swarm benchmark behind ``rover-agent bench --swarm N [--minutes M]``.

Starts N real daemons with ``rover-agent swarm``'s command lines, waits until every rover
lists every other, then for the given time hands a new target to a random rover every
``period_s`` and measures, from each rover's status file:

- target propagation: the wall-clock time a rover adopted the target minus the time the
  first rover did (every daemon shares this machine's clock, so the difference is exact);
- missed control ticks and tick duration, as each daemon counts them;
- resident memory per daemon (``/proc/PID/status``) and CPU time of the whole swarm;
- the whole machine's CPU over the measured time (``machine``: busy, idle and steal, in
  percent of all its cores), since steal, the hypervisor running another guest, says a host
  was contended and the swarm's figures with it.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..swarm import plan_children, stop_children, swarm_args


def read_status(path: Path) -> dict[str, Any] | None:
    """A rover's ``status.json``, or None while it is missing or half written."""
    try:
        doc: dict[str, Any] = json.loads(path.read_text())
        return doc
    except (OSError, ValueError):
        return None


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_s(pid: int) -> float:
    """User plus system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def machine_ticks() -> dict[str, int]:
    """The machine's CPU time so far, all cores, in clock ticks: busy, idle, steal (``/proc/stat``)."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    user, nice, system, idle, iowait, irq, softirq, steal = (int(v) for v in fields[:8])
    return {"busy": user + nice + system + irq + softirq, "idle": idle + iowait, "steal": steal}


def machine_shares(start: dict[str, int], end: dict[str, int]) -> dict[str, float]:
    """Each part's percentage of the machine's CPU time between two ``machine_ticks``."""
    spent = {k: end[k] - start[k] for k in start}
    total = sum(spent.values())
    return {f"{k}_pct": round(100.0 * v / total, 1) if total else 0.0 for k, v in spent.items()}


def wait_formed(root: Path, ids: list[str], timeout_s: float) -> float:
    """Seconds until every rover of ``ids`` (state folders under ``root``) lists every other
    as a peer not lost; RuntimeError after ``timeout_s``."""
    t_start = time.monotonic()
    while True:
        st = [read_status(root / r / "status.json") for r in ids]
        if all(s and len([p for p in s.get("peers", []) if not p.get("lost")]) == len(ids) - 1 for s in st):
            return time.monotonic() - t_start
        if time.monotonic() - t_start > timeout_s:
            raise RuntimeError("the swarm did not form")
        time.sleep(1.0)


def _drawing(rng: random.Random, width: int = 40, height: int = 24) -> dict[str, Any]:
    """An attract blob somewhere random: a new target each time."""
    cx, cy, r = rng.uniform(5, width - 5), rng.uniform(4, height - 4), rng.uniform(3, 6)
    attract = [int((c - cx) ** 2 + (row - cy) ** 2 < r * r) for row in range(height) for c in range(width)]
    return {"drawing": {"width": width, "height": height, "attract": attract}}


def swarm_figures(n: int, minutes: float, period_s: float = 30.0, seed: int = 0) -> dict[str, Any]:
    rng = random.Random(seed)
    root = Path(tempfile.mkdtemp(prefix="rover-swarm-bench-"))
    args = swarm_args(
        n=n, base_port=rng.randint(20000, 30000), mavlink_base_port=rng.randint(50000, 55000), gcs_port=0,
        gossip_group=f"239.255.{rng.randint(1, 254)}.{rng.randint(1, 254)}", gossip_port=rng.randint(40000, 49000),
        state_root=root,
    )
    children = plan_children(args)
    ids = [c.name for c in children if c.name.startswith("rover-")]
    logs = []
    try:
        for c in children:
            log = open(root / f"{c.name}.log", "wb")
            c.proc = subprocess.Popen(c.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            logs.append(log)
        formed_s = wait_formed(root, ids, 60 + 3 * n)
        base = {r: (read_status(root / r / "status.json") or {}).get("loop", {}) for r in ids}
        cpu0 = sum(cpu_s(c.proc.pid) for c in children if c.proc)
        machine0 = machine_ticks()
        t0 = time.monotonic()
        propagation: list[float] = []
        while time.monotonic() - t0 < minutes * 60:
            origin = rng.choice(ids)
            body = _drawing(rng)
            inbox = root / origin / "inbox"
            tmp = inbox / ".next.json.tmp"
            tmp.write_text(json.dumps(body))
            tmp.rename(inbox / f"bench-{time.monotonic_ns()}.json")
            time.sleep(min(period_s, max(1.0, minutes * 60 - (time.monotonic() - t0))))
            st = {r: read_status(root / r / "status.json") for r in ids}
            times = [s["target"].get("adopted_at") for s in st.values() if s and s.get("target")]
            versions = {json.dumps(s["target"].get("version")) for s in st.values() if s}
            if len(versions) == 1 and all(isinstance(t, (int, float)) for t in times):
                first = min(times)
                propagation += [t - first for t in times if t != first]
        wall = time.monotonic() - t0
        machine = machine_shares(machine0, machine_ticks())
        cpu = sum(cpu_s(c.proc.pid) for c in children if c.proc) - cpu0
        rss = [_rss_mb(c.proc.pid) for c in children if c.proc and c.name.startswith("rover-")]
        end = {r: (read_status(root / r / "status.json") or {}).get("loop", {}) for r in ids}
        ticks = sum(end[r].get("ticks", 0) - base[r].get("ticks", 0) for r in ids)
        missed = sum(end[r].get("missed", 0) - base[r].get("missed", 0) for r in ids)
        p99 = [end[r].get("duration_ms", {}).get("p99") for r in ids]
        prop = np.array(propagation) * 1000.0
        return {
            "rovers": n,
            "minutes": round(wall / 60.0, 2),
            "formed_s": round(formed_s, 1),
            "ticks": int(ticks),
            "missed_ticks_pct": 100.0 * missed / ticks if ticks else None,
            "tick_duration_p99_ms_median_over_rovers": float(np.median([v for v in p99 if v is not None])) if any(p99) else None,
            "rss_mb_per_daemon": {"median": float(np.median(rss)), "max": float(np.max(rss))},
            "cpu_cores_used": cpu / wall,
            "machine": machine,
            "target_propagation_ms": (
                {"samples": int(prop.size), "median": float(np.median(prop)), "p95": float(np.percentile(prop, 95)),
                 "max": float(prop.max())}
                if prop.size else None
            ),
        }
    finally:
        stop_children(children)
        for log in logs:
            log.close()
