"""``rover-agent bench``: one entry point for every bench, the JSON keys scripts rely on.

Benchmarks print figures; these tests check what a script reading them relies on (each key
there and a finite number, each bench reachable and listed in ``--help``, bad flags refused
with one line), never how fast anything is.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from rover_agent.bench import gossip

# The contract of ``rover-agent bench --json`` (the design notes): key -> sub-keys, or () for
# a number.
DESIGN_KEYS: dict[str, tuple[str, ...]] = {
    "controller_tick_us": ("median", "p95"),
    "phik_ms": ("450x225", "64x64"),
    "new_target_ms": (),
    "batched_step_ms_1000": (),
    "planner_tick_ms": ("median", "p95"),
}
BENCH_FLAGS = ("--skip-coverage", "--swarm", "--load", "--gossip", "--planner-tick", "--propagation", "--sim-speed")


def bench(*args: str, timeout: float = 300.0, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rover_agent.cli", "bench", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def test_micro_json_has_every_design_key_finite() -> None:
    done = bench("--json", "--skip-coverage")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1, f"--json printed {len(lines)} lines"
    out = json.loads(lines[0])
    for key, subkeys in DESIGN_KEYS.items():
        assert key in out, f"{key} missing from bench --json"
        if subkeys:
            assert isinstance(out[key], dict), f"{key} is {out[key]!r}"
            for sub in subkeys:
                assert finite(out[key].get(sub)) and out[key][sub] > 0, f"{key}.{sub} = {out[key].get(sub)!r}"
        else:
            assert finite(out[key]) and out[key] > 0, f"{key} = {out[key]!r}"
    assert "coverage" not in out  # --skip-coverage skips it


def test_help_lists_every_bench() -> None:
    done = bench("--help", timeout=60)
    assert done.returncode == 0, done.stderr
    for flag in BENCH_FLAGS:
        assert flag in done.stdout, f"{flag} not in bench --help"
    for module in ("micro", "swarm", "load", "gossip", "planner_tick", "propagation", "sim_speed"):
        assert f"rover_agent.bench.{module}" in done.stdout, f"rover_agent.bench.{module} not named in --help"


@pytest.mark.parametrize(("args", "says"), [
    (("--gossip", "--load"), "give at most one of --load, --gossip"),
    (("--propagation", "1"), "--propagation needs N >= 2"),
    (("--swarm", "0"), "--swarm needs N >= 1"),
    (("--planner-tick", "--planner-seconds", "-1"), "--planner-seconds must be positive"),
    (("--sim-speed", "--sim-seconds", "0"), "--sim-seconds must be positive"),
    (("--sim-speed", "--sim-runs", "0"), "--sim-agents and --sim-runs need at least 1"),
    (("--sim-speed", "--sim-scenario", "no-such-scenario"), "no scenario file 'no-such-scenario'"),
])
def test_bad_flags_one_line_and_nothing_run(args: tuple[str, ...], says: str) -> None:
    done = bench(*args, timeout=60)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"rover-agent bench: {says}"), done.stderr


def test_the_package_and_testing_modules_never_import_tests(tmp_path: Path) -> None:
    """Run from a directory where ``tests`` cannot be imported: every module must still load."""
    code = ("import importlib, sys\n"
            "for m in ('rover_agent.bench', 'rover_agent.bench.micro', 'rover_agent.bench.swarm',"
            " 'rover_agent.bench.load', 'rover_agent.bench.load_clients', 'rover_agent.bench.ticks',"
            " 'rover_agent.bench.gossip', 'rover_agent.bench.planner_tick',"
            " 'rover_agent.bench.propagation', 'rover_agent.bench.sim_speed', 'rover_agent.testing',"
            " 'rover_agent.comms.testing'):\n"
            "    importlib.import_module(m)\n"
            "assert not [m for m in sys.modules if m == 'tests' or m.startswith('tests.')]\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr


# ----------------------------------------------------------------------------- the benches, short


def test_gossip_bench_parts_measure_real_processes() -> None:
    prop = gossip.propagation(2, repeats=2)
    assert prop["rovers"] == 2 and prop["samples"] == 2
    assert finite(prop["median_ms"]) and finite(prop["max_ms"]) and prop["max_ms"] >= prop["median_ms"] >= 0
    sent = gossip.bytes_per_second(n=2, seconds=1.5)
    assert sent["rovers"] == 2 and sent["udp_payload_bytes_per_s"] > 0
    assert sent["with_ip_udp_headers"] > sent["udp_payload_bytes_per_s"]


def test_sim_speed_bench_reports_each_run_and_the_median() -> None:
    done = bench("--sim-speed", "--sim-agents", "12", "--sim-seconds", "1", "--sim-runs", "2", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert set(out) == {"scenario", "agents", "simulated_s", "dt", "runs", "wall_s", "real_time_factor",
                        "agent_steps_per_s", "load_average"}
    assert out["scenario"] == "emp" and out["agents"] == 12 and out["runs"] == 2
    assert out["simulated_s"] == pytest.approx(1.0) and len(out["wall_s"]) == 2
    rtf = out["real_time_factor"]
    assert all(finite(rtf[k]) and rtf[k] > 0 for k in ("median", "min", "max")) and rtf["min"] <= rtf["median"] <= rtf["max"]
    assert finite(out["agent_steps_per_s"]["median"]) and out["agent_steps_per_s"]["median"] > 0
    text = bench("--sim-speed", "--sim-agents", "12", "--sim-seconds", "1", "--sim-runs", "1")
    assert text.returncode == 0, text.stderr
    assert "real-time factor: median" in text.stdout and "agent-steps/s: median" in text.stdout


@pytest.mark.slow
def test_planner_tick_bench_reports_its_three_runs() -> None:
    done = bench("--planner-tick", "--planner-seconds", "1.5", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert set(out) == {"no_buildings", "six_buildings", "crowded"}
    for run in out.values():
        assert set(run) == {"tick_ms", "ticks", "planner_ms", "planner_ticks"}
        assert run["ticks"] > 0
        assert all(finite(v) for v in run["tick_ms"].values())
    assert out["no_buildings"]["planner_ticks"] == 0  # no building, nobody near: the planner is never called
    assert out["crowded"]["planner_ticks"] > 0  # teammates within reach: it is


@pytest.mark.slow
def test_propagation_bench_times_every_adoption() -> None:
    done = bench("--propagation", "2", "--rounds", "1", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["rovers"] == 2 and out["adoptions"] == 1
    assert all(finite(out[k]) and out[k] >= 0 for k in ("listing_each_other_s", "median_ms", "max_ms"))
    assert "daemons up and listing each other" in done.stderr  # the progress lines go to stderr with --json


def test_machine_shares_split_the_machines_cpu_time_into_busy_idle_and_steal() -> None:
    from rover_agent.bench.swarm import machine_shares, machine_ticks

    assert machine_shares({"busy": 0, "idle": 0, "steal": 0}, {"busy": 30, "idle": 60, "steal": 10}) == {
        "busy_pct": 30.0, "idle_pct": 60.0, "steal_pct": 10.0}
    start = machine_ticks()
    spin_until = time.process_time() + 0.3
    while time.process_time() < spin_until:
        pass  # 0.3 s of this process's own CPU, so the machine was busy for at least that
    shares = machine_shares(start, machine_ticks())
    assert shares["busy_pct"] > 0.0 and abs(sum(shares.values()) - 100.0) < 0.5, shares
