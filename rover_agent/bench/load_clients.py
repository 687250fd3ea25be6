"""The load on a daemon's operator API: websockets reading every push, and ``GET /api/status``.

    python -m rover_agent.bench.load_clients --url URL [--rate 1000] [--clients 0] [--duration 10] [--token=T]

``drive`` connects ``ws_clients`` operator websockets, then sends ``rate`` GETs a second over
keep-alive connections, open loop (each request has a due time; latency is measured from it,
so a server that falls behind shows it instead of slowing the client), and reports what was
served. ``saturate`` is the closed loop: the most a second the daemon serves. ``LoadProcesses``
splits ``drive`` over separate client processes, each this module run again (``MODULE``) and
printing its report as one JSON line; ``merge`` makes their reports one.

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
import signal
import subprocess
import sys
import time
from collections import Counter
from typing import Any
from urllib.parse import urlsplit

# The client processes run this file again as the module it was started as.
MODULE = __spec__.name if __spec__ is not None else "rover_agent.bench.load_clients"


def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


async def _http_worker(host: str, port: int, path: str, due: list[float], counts: Counter[str],
                       latencies: list[float], end: float = float("inf")) -> None:
    """Send one GET per due time (monotonic), in order, on one keep-alive connection, and
    none after ``end``. (It stops by itself rather than by cancellation, which a stuck
    connection would otherwise have to wait out.)"""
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
                    async with asyncio.timeout(0.5):
                        await ws.recv()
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


# ----------------------------------------------------------------------------- the client processes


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
                argv = [sys.executable, "-m", MODULE, "--url", url, "--rate",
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


def main(argv: list[str] | None = None) -> int:
    """One client process: ``drive`` with the options given, its report printed as one JSON line."""
    d = argparse.ArgumentParser(prog=f"python -m {MODULE}", description=__doc__.splitlines()[0])
    d.add_argument("--url", required=True)
    d.add_argument("--token")
    d.add_argument("--rate", type=float, default=1000.0)
    d.add_argument("--clients", type=int, default=0)
    d.add_argument("--duration", type=float, default=10.0)
    d.add_argument("--connections", type=int, default=16)
    d.add_argument("--wait", action="store_true", help="say ready, start on a line on stdin, exit at its end")
    d.add_argument("--nice", type=int, default=0, help="add this to the process's niceness first")
    a = d.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
