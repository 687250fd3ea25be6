"""Load benchmark of the operator API: does serving operators slow the control loop?

    rover-agent bench --load [--clients 200] [--rate 1000] [--load-seconds 60] [--json]
    python -m rover_agent.bench.load [same options, --duration for --load-seconds]

(The second form needs nothing else of this package but its neighbours ``ticks`` and
``load_clients``, and of the product only ``rover-agent run``, so the three files can be
copied side by side into an older tree to measure it the same way; the load runs its client
processes as whatever module ``load_clients`` is.)

A real ``rover-agent run`` daemon (simulated driver, its own state directory, swarm key and
multicast group) is started; the load comes from ``--processes`` separate client processes
(``load_clients``): ``--clients`` operator websockets reading every push, and ``--rate``
``GET /api/status`` a second over keep-alive connections, open loop (each request has a due
time; latency is measured from it, so a server that falls behind shows it instead of slowing
the client).

Idle and load blocks of ``--block`` seconds alternate until ``--duration`` seconds of load
have run; the control ticks of each block come from the daemon's own tick histogram
(``/metrics``, read by ``ticks``), scraped at the block's edges. Alternating means other work
on the machine falls on both phases alike, so "tick p99 under load within 2x of idle"
compares the load, not the moment. ``--saturate S`` also measures, closed loop, how many
``/api/status`` a second the daemon serves at most.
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
from pathlib import Path
from typing import Any

from .load_clients import LoadProcesses, merge, saturate
from .ticks import Phases

TOKEN = "loadbench-token-0123456789"
HALF_DRAWING: dict[str, Any] = {
    "drawing": {"width": 20, "height": 12, "attract": [1 if i % 20 < 10 else 0 for i in range(240)]}}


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
    module = __spec__.name if __spec__ is not None else "rover_agent.bench.load"
    p = argparse.ArgumentParser(prog=f"python -m {module}", description=__doc__.splitlines()[0])
    add_options(p)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    report = benchmark(clients=args.clients, rate=args.rate, duration=args.duration, block=args.block,
                       processes=args.processes, saturate_s=args.saturate)
    print(json.dumps(report) if args.json else report_text(report))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
