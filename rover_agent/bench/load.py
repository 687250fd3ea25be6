"""Load benchmark of the operator API: does serving operators slow the control loop?

    rover-agent bench --load [--clients 200] [--rate 1000] [--load-seconds 60] [--json]
    python -m rover_agent.bench.load [same options, --duration for --load-seconds]

(The second form needs nothing else of this package but ``rover-agent run``, so the file can be
copied into an older tree to measure it the same way; it runs as whatever module it is.)

A real ``rover-agent run`` daemon (simulated driver, its own state directory, swarm key and
multicast group) is started; the load comes from ``--processes`` separate client processes:
``--clients`` operator websockets reading every push, and ``--rate`` ``GET /api/status`` a
second over keep-alive connections, open loop (each request has a due time; latency is
measured from it, so a server that falls behind shows it instead of slowing the client).

Idle and load blocks of ``--block`` seconds alternate until ``--duration`` seconds of load
have run; the control ticks of each block come from the daemon's own tick histogram
(``/metrics``), scraped at the block's edges. Alternating means other work on the machine
falls on both phases alike, so "tick p99 under load within 2x of idle" compares the load,
not the moment. ``--saturate S`` also measures, closed loop, how many ``/api/status`` a
second the daemon serves at most.

Why a hand-rolled HTTP/1.1 client: a general-purpose async client spends more CPU per
request than the server does, so on a 2-core machine it measures itself (one such process
reached about 300 requests a second). This one writes a fixed request and reads a
Content-Length body, a few microseconds of work per request.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

# The client processes run this file again as the module it was started as.
MODULE = __spec__.name if __spec__ is not None else "rover_agent.bench.load"
TOKEN = "loadbench-token-0123456789"
HALF_DRAWING: dict[str, Any] = {
    "drawing": {"width": 20, "height": 12, "attract": [1 if i % 20 < 10 else 0 for i in range(240)]}}


# ----------------------------------------------------------------------------- tick windows


@dataclass
class TickWindow:
    """Control ticks between two scrapes of ``/metrics``: histogram buckets (upper bound in
    seconds -> cumulative count), tick count, summed duration and missed ticks."""

    buckets: Counter[float] = field(default_factory=Counter)
    count: int = 0
    total_s: float = 0.0
    missed: int = 0

    def __add__(self, other: TickWindow) -> TickWindow:
        return TickWindow(self.buckets + other.buckets, self.count + other.count, self.total_s + other.total_s,
                          self.missed + other.missed)

    def __sub__(self, other: TickWindow) -> TickWindow:
        b = Counter({le: n - other.buckets.get(le, 0) for le, n in self.buckets.items()})
        return TickWindow(b, self.count - other.count, self.total_s - other.total_s, self.missed - other.missed)

    def quantile_ms(self, q: float) -> float:
        """The q-quantile in ms, interpolated inside its bucket as Prometheus'
        ``histogram_quantile`` does."""
        if self.count <= 0:
            raise ValueError("no ticks in this window")
        rank = q * self.count
        lower, below = 0.0, 0
        for le in sorted(self.buckets):
            n = self.buckets[le]
            if n >= rank:
                if le == float("inf"):
                    return lower * 1e3
                inside = n - below
                frac = (rank - below) / inside if inside > 0 else 1.0
                return (lower + (le - lower) * frac) * 1e3
            lower, below = le, n
        return lower * 1e3

    @property
    def mean_ms(self) -> float:
        return self.total_s / self.count * 1e3 if self.count else float("nan")

    def figures(self) -> dict[str, float]:
        return {"ticks": self.count, "p50_ms": round(self.quantile_ms(0.5), 3),
                "p99_ms": round(self.quantile_ms(0.99), 3), "mean_ms": round(self.mean_ms, 3), "missed": self.missed}


def parse_ticks(metrics_text: str) -> TickWindow:
    """The tick histogram and the missed-tick counter in a ``/metrics`` page."""
    from prometheus_client.parser import text_string_to_metric_families

    w = TickWindow()
    for fam in text_string_to_metric_families(metrics_text):
        for s in fam.samples:
            if s.name == "rover_control_tick_duration_seconds_bucket":
                w.buckets[float(s.labels["le"])] += int(s.value)
            elif s.name == "rover_control_tick_duration_seconds_count":
                w.count += int(s.value)
            elif s.name == "rover_control_tick_duration_seconds_sum":
                w.total_s += float(s.value)
            elif s.name in ("rover_control_missed_ticks", "rover_control_missed_ticks_total"):
                w.missed += int(s.value)
    return w


def scrape_ticks(url: str) -> TickWindow:
    import httpx

    r = httpx.get(url.rstrip("/") + "/metrics", timeout=10)
    r.raise_for_status()
    return parse_ticks(r.text)


class Phases:
    """Blocks of named phases on one daemon; each block's ticks are added to its phase, and,
    given ``cpu`` (the daemon's CPU seconds so far), the CPU it used."""

    def __init__(self, url: str, cpu: Callable[[], float] | None = None) -> None:
        self.url = url
        self.cpu = cpu
        self.windows: dict[str, TickWindow] = {}
        self.seconds: defaultdict[str, float] = defaultdict(float)
        self.cpu_s: defaultdict[str, float] = defaultdict(float)
        self.restart()

    def restart(self) -> None:
        """Start the next block now; what ran since the last mark belongs to no phase."""
        self._last = scrape_ticks(self.url)
        self._t = time.monotonic()
        self._cpu = self.cpu() if self.cpu else 0.0

    def mark(self, phase: str) -> TickWindow:
        now, t = scrape_ticks(self.url), time.monotonic()
        block = now - self._last
        self.windows[phase] = self.windows.get(phase, TickWindow()) + block
        self.seconds[phase] += t - self._t
        if self.cpu is not None:
            c = self.cpu()
            self.cpu_s[phase] += c - self._cpu
            self._cpu = c
        self._last, self._t = now, t
        return block

    def idle(self, seconds: float) -> None:
        time.sleep(seconds)
        self.mark("idle")

    def summary(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for p, w in self.windows.items():
            out[p] = {**w.figures(), "seconds": round(self.seconds[p], 1)}
            if self.cpu is not None and self.seconds[p] > 0:
                out[p]["cpu_cores"] = round(self.cpu_s[p] / self.seconds[p], 3)
        return out


# ----------------------------------------------------------------------------- the load


def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


async def _http_worker(host: str, port: int, path: str, due: list[float], counts: Counter[str],
                       latencies: list[float], end: float = float("inf")) -> None:
    """Send one GET per due time (monotonic), in order, on one keep-alive connection, and
    none after ``end``. (It stops by itself rather than by cancellation: before Python 3.12
    ``asyncio.wait_for`` can swallow a cancel that arrives as its inner call completes.)"""
    request = f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUser-Agent: loadbench\r\n\r\n".encode()
    reader: asyncio.StreamReader | None = None
    writer: asyncio.StreamWriter | None = None
    try:
        for t in due:
            if time.monotonic() >= end:
                break
            delay = t - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            try:
                if writer is None:
                    reader, writer = await asyncio.open_connection(host, port)
                    counts["connections"] += 1
                assert reader is not None
                writer.write(request)
                async with asyncio.timeout(10):
                    head = await reader.readuntil(b"\r\n\r\n")
                    length = 0
                    for line in head.split(b"\r\n")[1:]:
                        name, _, value = line.partition(b":")
                        if name.strip().lower() == b"content-length":
                            length = int(value)
                    await reader.readexactly(length)
                status = head[9:12]
                counts["ok" if status == b"200" else f"http_{status.decode(errors='replace')}"] += 1
                latencies.append(time.monotonic() - t)
                if b"connection: close" in head.lower():
                    writer.close()
                    writer = None
            except (TimeoutError, OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError):
                counts["errors"] += 1
                if writer is not None:
                    writer.close()
                writer = None
    finally:
        if writer is not None:
            writer.close()


async def _ws_client(url: str, stop: asyncio.Event, counts: Counter[str], per_client: list[int]) -> None:
    from websockets.asyncio.client import connect

    n = 0
    try:
        async with connect(url, open_timeout=30, max_size=None, ping_interval=None) as ws:
            counts["ws_connected"] += 1
            while not stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                    n += 1
                except TimeoutError:
                    continue
    except Exception:  # noqa: BLE001 - counted; the load goes on
        counts["ws_failures"] += 1
    finally:
        per_client.append(n)


async def drive(url: str, *, token: str | None, rate: float, ws_clients: int, duration: float,
                connections: int = 32, path: str = "/api/status") -> dict[str, Any]:
    """``ws_clients`` websockets reading every push and ``rate`` GETs of ``path`` a second,
    for ``duration`` seconds (the websockets connect first, then the clock starts)."""
    parts = urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    counts: Counter[str] = Counter()
    latencies: list[float] = []
    per_client: list[int] = []
    stop = asyncio.Event()
    ws_url = f"ws://{host}:{port}/ws" + (f"?token={token}" if token else "")
    ws_tasks = [asyncio.create_task(_ws_client(ws_url, stop, counts, per_client)) for _ in range(ws_clients)]
    t_connect = time.monotonic()
    while counts["ws_connected"] + counts["ws_failures"] < ws_clients and time.monotonic() - t_connect < 30:
        await asyncio.sleep(0.05)
    connect_s = time.monotonic() - t_connect
    n = int(rate * duration)
    t0 = time.monotonic() + 0.05
    due = [t0 + i / rate for i in range(n)] if rate > 0 else []
    k = max(1, min(connections, n or 1))
    workers = [asyncio.create_task(_http_worker(host, port, path, due[i::k], counts, latencies, t0 + duration + 10))
               for i in range(k)]
    await asyncio.sleep(max(0.0, t0 + duration - time.monotonic()))
    stop.set()
    await asyncio.gather(*workers, return_exceptions=True)
    elapsed = time.monotonic() - t0
    await asyncio.gather(*ws_tasks, return_exceptions=True)
    return {
        "requests": n, "ok": counts["ok"], "errors": n - counts["ok"], "elapsed_s": round(elapsed, 3),
        "connections": counts["connections"],
        "latency_ms": {"p50": _ms(_pct(latencies, 0.5)), "p99": _ms(_pct(latencies, 0.99)),
                       "max": _ms(max(latencies) if latencies else None)},
        "ws_clients": ws_clients, "ws_connected": counts["ws_connected"], "ws_failures": counts["ws_failures"],
        "ws_connect_s": round(connect_s, 3), "ws_messages": sum(per_client),
        "ws_min_per_client": min(per_client) if per_client else 0,
        "http_status": {k: v for k, v in counts.items() if k.startswith("http_")},
    }


def _ms(v: float | None) -> float | None:
    return None if v is None else round(v * 1e3, 2)


async def saturate(url: str, seconds: float, connections: int = 16, path: str = "/api/status") -> float:
    """Closed loop: ``connections`` clients each sending the next GET as soon as the last is
    answered; the requests a second the daemon served."""
    parts = urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    counts: Counter[str] = Counter()
    t0 = time.monotonic()
    end = t0 + seconds
    per = int(seconds * 20000)  # far more than can be served: each worker is never idle
    await asyncio.gather(*(_http_worker(host, port, path, [0.0] * per, counts, [], end) for _ in range(connections)))
    return counts["ok"] / (time.monotonic() - t0)


def merge(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One report from several client processes' (latency percentiles: the worst part's)."""
    out: dict[str, Any] = {"processes": len(parts)}
    for key in ("requests", "ok", "errors", "connections", "ws_clients", "ws_connected", "ws_failures", "ws_messages"):
        out[key] = sum(p[key] for p in parts)
    out["elapsed_s"] = max(p["elapsed_s"] for p in parts)
    out["ws_connect_s"] = max(p["ws_connect_s"] for p in parts)
    out["ws_min_per_client"] = min(p["ws_min_per_client"] for p in parts)
    out["latency_ms"] = {q: max((p["latency_ms"][q] for p in parts if p["latency_ms"][q] is not None), default=None)
                         for q in ("p50", "p99", "max")}
    status: Counter[str] = Counter()
    for p in parts:
        status.update(p["http_status"])
    out["http_status"] = dict(status)
    out["requests_per_s"] = round(out["ok"] / out["elapsed_s"], 1) if out["elapsed_s"] else 0.0
    return out


class LoadProcesses:
    """``drive`` split over ``processes`` client processes (each its share of the rate and of
    the websockets), so that no one Python process is the bottleneck.

    The children start, import and say ``ready``; only then does ``run`` let them go, and
    they exit only after ``close``. Interpreter start-up and teardown (a burst of CPU that
    would preempt the daemon on a 2-core machine) thus fall outside the measured block.

    ``nice`` lowers the clients' scheduling priority. Operators' tablets are other machines;
    on loopback the clients share the daemon's cores, and at a positive niceness they take
    what the daemon leaves instead of preempting its ticks, which is closer to the field.
    """

    def __init__(self, url: str, *, token: str | None, rate: float, ws_clients: int, duration: float,
                 processes: int = 1, connections: int = 32, nice: int = 0) -> None:
        self.duration = duration
        self.procs: list[subprocess.Popen[bytes]] = []
        try:
            for i in range(processes):
                share_ws = ws_clients // processes + (1 if i < ws_clients % processes else 0)
                argv = [sys.executable, "-m", MODULE, "drive", "--url", url, "--rate",
                        str(rate / processes), "--clients", str(share_ws), "--duration", str(duration),
                        "--connections", str(max(1, connections // processes)), "--wait", "--nice", str(nice)]
                if token:
                    argv.append(f"--token={token}")  # one word: a token may begin with "-"
                self.procs.append(subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                                   stderr=subprocess.PIPE, start_new_session=True))
            for p in self.procs:
                assert p.stdout is not None
                line = p.stdout.readline()
                if not line.startswith(b"ready"):
                    raise RuntimeError(f"load process did not start: {self._err(p)}")
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _err(p: subprocess.Popen[bytes]) -> str:
        with contextlib.suppress(Exception):
            p.kill()
            return (p.communicate(timeout=5)[1] or b"").decode(errors="replace")[-2000:]
        return ""

    def run(self) -> dict[str, Any]:
        """Let every child go; their merged report once all are done."""
        for p in self.procs:
            assert p.stdin is not None
            p.stdin.write(b"go\n")
            p.stdin.flush()
        parts = []
        for p in self.procs:
            assert p.stdout is not None
            line = p.stdout.readline()
            if not line.strip():
                raise RuntimeError(f"load process failed: {self._err(p)}")
            parts.append(json.loads(line))
        return merge(parts)

    def close(self) -> None:
        for p in self.procs:
            with contextlib.suppress(OSError):
                if p.stdin is not None:
                    p.stdin.close()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
            for f in (p.stdout, p.stderr):
                if f is not None:
                    f.close()


# ----------------------------------------------------------------------------- the daemon


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class BenchDaemon:
    """A real ``rover-agent run`` for the benchmark: sim driver, its own state directory,
    swarm key, token and multicast group; killed (with its process group) on close."""

    def __init__(self, state_dir: Path, control_rate_hz: float = 10.0) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        rng = random.Random()
        argv = [sys.executable, "-m", "rover_agent.cli", "run", "--id", "bench", "--team", "bench",
                "--state-dir", str(state_dir), "--http-port", str(self.port), "--token", TOKEN, "--driver", "sim",
                "--control-rate-hz", str(control_rate_hz), "--swarm-key", os.urandom(32).hex(),
                "--gossip-group", f"239.{rng.randint(100, 250)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}",
                "--gossip-port", str(rng.randint(20000, 60000)), "--gossip-interface", "127.0.0.1",
                "--log-format", "json"]
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}
        self.log = open(state_dir.parent / "bench-daemon.log", "wb")
        self.proc = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT, env=env, start_new_session=True)

    def wait_up(self, timeout: float = 60.0) -> None:
        import httpx

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the daemon exited with {self.proc.returncode}")
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(self.url + "/healthz", timeout=2).status_code == 200:
                    return
            time.sleep(0.1)
        raise RuntimeError("the daemon's API did not come up")

    def cpu_s(self) -> float:
        """CPU seconds (user + system, all threads) the daemon has used (Linux ``/proc``)."""
        with open(f"/proc/{self.proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.log.close()


def benchmark(*, clients: int = 200, rate: float = 1000.0, duration: float = 60.0, block: float = 10.0,
              processes: int = 1, saturate_s: float = 0.0) -> dict[str, Any]:
    """Idle and load blocks alternated on a fresh daemon until ``duration`` s of load ran."""
    import httpx

    with tempfile.TemporaryDirectory(prefix="rover-loadbench-") as tmp:
        state = Path(tmp) / "state"
        state.mkdir()
        daemon = BenchDaemon(state)
        try:
            daemon.wait_up()
            r = httpx.put(daemon.url + "/api/target", json=HALF_DRAWING,
                          headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
            r.raise_for_status()
            time.sleep(2.0)  # the first ticks of a target (imports, caches) belong to no phase
            phases = Phases(daemon.url, cpu=daemon.cpu_s if sys.platform.startswith("linux") else None)
            phases.idle(block)
            loads = []
            done = 0.0
            while done < duration - 1e-9:
                seconds = min(block, duration - done)
                loaders = LoadProcesses(daemon.url, token=TOKEN, rate=rate, ws_clients=clients, duration=seconds,
                                        processes=processes)
                try:
                    phases.restart()
                    loads.append(loaders.run())
                    phases.mark("load")
                finally:
                    loaders.close()
                phases.restart()
                phases.idle(seconds)
                done += seconds
            sustained = asyncio.run(saturate(daemon.url, saturate_s)) if saturate_s > 0 else None
            alive = daemon.proc.poll() is None
        finally:
            daemon.close()
    s = phases.summary()
    total = merge_blocks(loads)
    ratio = s["load"]["p99_ms"] / s["idle"]["p99_ms"] if s["idle"]["p99_ms"] else None
    per_request = None
    if "cpu_cores" in s["load"] and total["ok"]:
        per_request = round((s["load"]["cpu_cores"] - s["idle"]["cpu_cores"]) * s["load"]["seconds"] / total["ok"] * 1e6)
    return {
        "clients": clients, "status_rate_hz": rate, "load_s": duration, "block_s": block, "processes": processes,
        "idle": s["idle"], "loaded": s["load"], "tick_p99_ratio": None if ratio is None else round(ratio, 2),
        "load": total, "max_status_per_s": None if sustained is None else round(sustained, 1), "daemon_alive": alive,
        "daemon_cpu_us_per_load_request": per_request,
        "ok": bool(alive and ratio is not None and ratio <= 2.0 and total["errors"] == 0
                   and total["ws_connected"] == total["ws_clients"] and total["requests_per_s"] >= 0.95 * rate),
    }


def merge_blocks(loads: list[dict[str, Any]]) -> dict[str, Any]:
    """The load of all blocks together (rates over the summed load time)."""
    out = merge(loads)
    out["processes"] = loads[0]["processes"] if loads else 0
    out["blocks"] = len(loads)
    elapsed = sum(x["elapsed_s"] for x in loads)
    out["elapsed_s"] = round(elapsed, 3)
    out["requests_per_s"] = round(out["ok"] / elapsed, 1) if elapsed else 0.0
    out["ws_clients"] = max((x["ws_clients"] for x in loads), default=0)
    out["ws_connected"] = min((x["ws_connected"] for x in loads), default=0)
    out["ws_messages_per_s"] = round(out["ws_messages"] / elapsed, 1) if elapsed else 0.0
    return out


# ----------------------------------------------------------------------------- command line


def add_options(p: argparse.ArgumentParser | argparse._ArgumentGroup, duration_flag: str = "--duration") -> None:
    """The load's options, here and under ``rover-agent bench --load`` (where ``--duration``
    is spelled ``--load-seconds``)."""
    p.add_argument("--clients", type=int, default=200, help="operator websockets (default 200)")
    p.add_argument("--rate", type=float, default=1000.0, help="GET /api/status a second (default 1000)")
    p.add_argument(duration_flag, type=float, default=60.0, help="seconds of load in all (default 60)")
    p.add_argument("--block", type=float, default=10.0, help="seconds of each idle and load block (default 10)")
    p.add_argument("--processes", type=int, default=1, help="client processes sharing the load (default 1)")
    p.add_argument("--saturate", type=float, default=10.0, metavar="S",
                   help="then S seconds closed loop: the most /api/status a second served (0: skip)")


def report_text(report: dict[str, Any]) -> str:
    i, lo, ld = report["idle"], report["loaded"], report["load"]
    lines = [
        f"idle   tick p50 {i['p50_ms']:.3f} ms  p99 {i['p99_ms']:.3f} ms  missed {i['missed']}  ({i['ticks']} ticks)",
        f"loaded tick p50 {lo['p50_ms']:.3f} ms  p99 {lo['p99_ms']:.3f} ms  missed {lo['missed']}"
        f"  ({lo['ticks']} ticks)",
        f"load: {ld['requests_per_s']} status/s served of {report['status_rate_hz']:g} asked ({ld['errors']} errors, "
        f"latency p50 {ld['latency_ms']['p50']} ms p99 {ld['latency_ms']['p99']} ms), {ld['ws_connected']}/"
        f"{report['clients']} websockets, {ld['ws_messages_per_s']} pushes/s read",
    ]
    if "cpu_cores" in lo:
        lines.append(f"daemon CPU: {i['cpu_cores']} cores idle, {lo['cpu_cores']} under load "
                     f"({report['daemon_cpu_us_per_load_request']} us per request, websockets' share included)")
    if report.get("max_status_per_s") is not None:
        lines.append(f"most /api/status served a second (closed loop): {report['max_status_per_s']}")
    lines.append(f"tick p99 ratio {report['tick_p99_ratio']}: {'OK' if report['ok'] else 'NOT within target'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list[:1] == ["drive"]:
        d = argparse.ArgumentParser(prog=f"python -m {MODULE} drive")
        d.add_argument("--url", required=True)
        d.add_argument("--token")
        d.add_argument("--rate", type=float, default=1000.0)
        d.add_argument("--clients", type=int, default=0)
        d.add_argument("--duration", type=float, default=10.0)
        d.add_argument("--connections", type=int, default=16)
        d.add_argument("--wait", action="store_true", help="say ready, start on a line on stdin, exit at its end")
        d.add_argument("--nice", type=int, default=0, help="add this to the process's niceness first")
        a = d.parse_args(args_list[1:])
        if a.nice:
            os.nice(a.nice)
        import websockets.asyncio.client  # noqa: F401 - imported before "ready", not inside the block

        if a.wait:
            print("ready", flush=True)
            sys.stdin.readline()
        print(json.dumps(asyncio.run(drive(a.url, token=a.token, rate=a.rate, ws_clients=a.clients,
                                           duration=a.duration, connections=a.connections))), flush=True)
        if a.wait:
            sys.stdin.read()
        return 0
    p = argparse.ArgumentParser(prog=f"python -m {MODULE}", description=__doc__.splitlines()[0])
    add_options(p)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(args_list)
    report = benchmark(clients=args.clients, rate=args.rate, duration=args.duration, block=args.block,
                       processes=args.processes, saturate_s=args.saturate)
    print(json.dumps(report) if args.json else report_text(report))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
