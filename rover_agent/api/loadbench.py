"""Load benchmark of the operator API: does serving operators slow the control loop?

    python -m rover_agent.api.loadbench [--clients 100] [--rate 500] [--duration 60] [--json]

A rover with the simulated driver and its API run in a child process; this process is the
load: ``--clients`` websocket clients reading every push, and ``--rate`` ``GET /api/status``
requests a second. The control loop's tick duration p99, wake-up lateness p99 and missed
ticks are read from the rover's status once idle and once under load (each over its own
``--duration`` seconds), so the report answers the issue's question directly: under load,
is the tick p99 within 2x of idle, with no missed ticks?
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _rover_process(port: int, state_dir: str, rate_hz: float, ready: Any) -> None:
    from ..config import RoverConfig
    from ..daemon import Rover, make_driver
    from . import create_app, serve

    config = RoverConfig(id="bench", state_dir=Path(state_dir), control_rate_hz=rate_hz, http_port=port)
    rover = Rover(config, make_driver(config), Path(state_dir))
    app = create_app(rover)
    rover.add_task("api", lambda: serve(app, "127.0.0.1", port))
    ready.set()
    asyncio.run(rover.run())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _loop_window(client: Any, seconds: float) -> dict[str, Any]:
    """Tick statistics over the next ``seconds`` (from the rover's sliding window)."""
    before = (await client.get("/api/status")).json()["loop"]
    await asyncio.sleep(seconds)
    after = (await client.get("/api/status")).json()["loop"]
    return {
        "ticks": after["ticks"] - before["ticks"],
        "missed": after["missed"] - before["missed"],
        "tick_p99_ms": after["duration_ms"]["p99"],
        "late_p99_ms": after["jitter_ms"]["p99"],
    }


async def _ws_client(url: str, stop: asyncio.Event, counts: dict[str, int]) -> None:
    from websockets.asyncio.client import connect

    try:
        async with connect(url, open_timeout=10) as ws:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 1.0)
                    counts["ws_messages"] += 1
                except asyncio.TimeoutError:
                    continue
    except Exception:  # noqa: BLE001 - counted, the benchmark goes on
        counts["ws_failures"] += 1


async def _status_load(client: Any, rate: float, stop: asyncio.Event, counts: dict[str, int]) -> None:
    period = 1.0 / rate
    next_t = time.monotonic()
    pending: set[asyncio.Task[Any]] = set()

    async def one() -> None:
        try:
            r = await client.get("/api/status")
            counts["requests" if r.status_code == 200 else "request_errors"] += 1
        except Exception:  # noqa: BLE001
            counts["request_errors"] += 1

    while not stop.is_set():
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        if len(pending) < 200:  # never more than 200 in flight: load, not a flood
            t = asyncio.create_task(one())
            pending.add(t)
            t.add_done_callback(pending.discard)
    await asyncio.gather(*pending, return_exceptions=True)


async def _bench(port: int, clients: int, rate: float, duration: float) -> dict[str, Any]:
    import httpx

    base = f"http://127.0.0.1:{port}"
    limits = httpx.Limits(max_connections=200, max_keepalive_connections=200)
    async with httpx.AsyncClient(base_url=base, timeout=10, limits=limits) as client:
        for _ in range(200):
            try:
                if (await client.get("/healthz")).status_code == 200:
                    break
            except httpx.TransportError:
                await asyncio.sleep(0.05)
        body = {"drawing": {"width": 20, "height": 12, "attract": [1 if i % 20 < 10 else 0 for i in range(240)]}}
        await client.put("/api/target", json=body)
        await asyncio.sleep(1.0)
        idle = await _loop_window(client, duration)
        stop = asyncio.Event()
        counts = {"ws_messages": 0, "ws_failures": 0, "requests": 0, "request_errors": 0}
        tasks = [asyncio.create_task(_ws_client(f"ws://127.0.0.1:{port}/ws", stop, counts)) for _ in range(clients)]
        tasks.append(asyncio.create_task(_status_load(client, rate, stop, counts)))
        await asyncio.sleep(1.0)  # let the clients connect before measuring
        loaded = await _loop_window(client, duration)
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    ratio = (loaded["tick_p99_ms"] / idle["tick_p99_ms"]) if idle["tick_p99_ms"] else None
    return {
        "clients": clients, "status_rate_hz": rate, "duration_s": duration, "idle": idle, "loaded": loaded,
        "load": {**counts, "requests_per_s": round(counts["requests"] / (duration + 1.0), 1)},
        "tick_p99_ratio": ratio,
        "ok": ratio is not None and ratio <= 2.0 and loaded["missed"] == 0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rover_agent.api.loadbench", description=__doc__.splitlines()[0])
    p.add_argument("--clients", type=int, default=100)
    p.add_argument("--rate", type=float, default=500.0, help="GET /api/status per second")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of each phase (idle, loaded)")
    p.add_argument("--control-rate", type=float, default=10.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    port = _free_port()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    with tempfile.TemporaryDirectory() as state_dir:
        proc = ctx.Process(target=_rover_process, args=(port, state_dir, args.control_rate, ready), daemon=True)
        proc.start()
        try:
            ready.wait(30)
            report = asyncio.run(_bench(port, args.clients, args.rate, args.duration))
        finally:
            proc.terminate()
            proc.join(5)
    if args.json:
        print(json.dumps(report))
    else:
        i, lo = report["idle"], report["loaded"]
        print(f"idle   tick p99 {i['tick_p99_ms']:.2f} ms  late p99 {i['late_p99_ms']:.2f} ms  missed {i['missed']}")
        print(f"loaded tick p99 {lo['tick_p99_ms']:.2f} ms  late p99 {lo['late_p99_ms']:.2f} ms  missed {lo['missed']}"
              f"  ({report['load']['requests_per_s']} status/s, {args.clients} websocket clients,"
              f" {report['load']['ws_messages']} pushes read)")
        print(f"p99 ratio {report['tick_p99_ratio']:.2f}: {'OK' if report['ok'] else 'NOT within target'}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
