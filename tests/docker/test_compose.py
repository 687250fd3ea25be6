"""The compose swarm: a valid file, valid commands, and its topology run for real.

No Docker engine runs here, so the last test reads ``docker/compose.yml`` and starts each
service's command, with its environment, as a process in its own network namespace on one
bridge, service names resolving through the namespace's own hosts file: the command lines,
the MAVLink pairing and the multicast network are exercised as composed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from rover_agent.cli import build_parser
from rover_agent.control.basis import ROVER_K
from tests.netns import Hosts, netns_unavailable

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
STATE_IN_IMAGE = "/var/lib/rover-agent"


def compose_file() -> dict[str, Any]:
    return yaml.safe_load((DOCKER / "compose.yml").read_text())


def image_env() -> dict[str, str]:
    """The ENV lines of the Dockerfile."""
    text = (DOCKER / "Dockerfile").read_text().replace("\\\n", " ")
    env: dict[str, str] = {}
    for line in text.splitlines():
        if line.startswith("ENV "):
            env.update(dict(re.findall(r"(\w+)=(\S+)", line)))
    return env


def image_entrypoint() -> list[str]:
    line = next(ln for ln in (DOCKER / "Dockerfile").read_text().splitlines() if ln.startswith("ENTRYPOINT"))
    return json.loads(line.split(None, 1)[1])


def env_file() -> dict[str, str]:
    out = {}
    for line in (DOCKER / "swarm.env.example").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            k, v = line.split("=", 1)
            out[k] = v
    return out


def service_argv_env(name: str, svc: dict[str, Any]) -> tuple[list[str], dict[str, str]]:
    """The process a container of this service runs: argv after the program, and its env."""
    entry = svc.get("entrypoint", image_entrypoint())
    argv = [*entry, *svc.get("command", [])]
    assert argv[0] == "rover-agent", f"{name}: runs {argv[0]!r}, not rover-agent"
    env = {**image_env(), **env_file(), **{k: str(v) for k, v in (svc.get("environment") or {}).items()}}
    return argv[1:], env


def test_compose_file_is_the_generators_output() -> None:
    made = subprocess.run([sys.executable, str(DOCKER / "make_compose.py"), "-n", "5"], capture_output=True, text=True, check=True)
    assert made.stdout == (DOCKER / "compose.yml").read_text(), "regenerate: python docker/make_compose.py -n 5 > docker/compose.yml"


def test_docker_compose_config_validates(tmp_path: Path) -> None:
    if shutil.which("docker-compose") is None:
        pytest.skip("docker-compose (Debian package) is not installed")
    work = tmp_path / "docker"
    work.mkdir()
    shutil.copy(DOCKER / "compose.yml", work / "compose.yml")
    shutil.copy(DOCKER / "swarm.env.example", work / "swarm.env")
    proc = subprocess.run(["docker-compose", "-f", str(work / "compose.yml"), "config"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    cfg = yaml.safe_load(proc.stdout)
    assert {f"rover-{i}" for i in range(1, 6)} | {f"vehicle-{i}" for i in range(1, 6)} == set(cfg["services"])
    assert cfg["services"]["rover-1"]["ports"][0]["published"] == 8000


def test_every_service_command_is_a_valid_rover_agent_invocation(tmp_path: Path) -> None:
    services = compose_file()["services"]
    for name, svc in services.items():
        args, env = service_argv_env(name, svc)
        parsed = build_parser(args[0]).parse_args(args)
        assert parsed.command in ("run", "vehicle-sim"), name
        if parsed.command == "run":
            env[ "ROVER_AGENT_STATE_DIR"] = str(tmp_path / name)
            proc = subprocess.run([sys.executable, "-m", "rover_agent.cli", *args, "--print-config"],
                                  capture_output=True, text=True, env={**os.environ, **env}, timeout=60, cwd=REPO)
            assert proc.returncode == 0, f"{name}: {proc.stderr}"
            cfg = json.loads(proc.stdout)
            assert cfg["id"] == name and cfg["driver"] == "mavsdk" and cfg["K"] == ROVER_K  # the rovers' own
    # Every rover is paired with a vehicle that talks to it by name.
    for i in range(1, 6):
        cmd = services[f"vehicle-{i}"]["command"]
        assert cmd[cmd.index("--mavlink-url") + 1] == f"udpout://rover-{i}:14540"


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@pytest.fixture
def hosts_for_services() -> Iterator[tuple[Hosts, list[str]]]:
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    names = list(compose_file()["services"])
    hosts = Hosts(len(names))
    etc = [Path("/etc/netns") / ns for ns in hosts.names]
    try:
        table = "127.0.0.1 localhost\n" + "".join(f"{a} {n}\n" for a, n in zip(hosts.addrs, names))
        for i, d in enumerate(etc):
            d.mkdir(parents=True, exist_ok=True)
            (d / "hosts").write_text(table)
            subprocess.run(["ip", "-n", hosts.names[i], "route", "add", "224.0.0.0/4", "dev", "eth0"], check=True, capture_output=True)
        yield hosts, names
    finally:
        hosts.destroy()
        for d in etc:
            shutil.rmtree(d, ignore_errors=True)


def test_composed_topology_runs_in_network_namespaces(tmp_path: Path, hosts_for_services: tuple[Hosts, list[str]]) -> None:
    hosts, names = hosts_for_services
    services = compose_file()["services"]
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for i, name in enumerate(names):
            args, env = service_argv_env(name, services[name])
            if "ROVER_AGENT_STATE_DIR" in env:  # the service's volume
                env["ROVER_AGENT_STATE_DIR"] = str(tmp_path / name)
            log = open(tmp_path / f"{name}.log", "wb")
            procs.append(subprocess.Popen([*hosts.exec_prefix(i), sys.executable, "-m", "rover_agent.cli", *args],
                                          env={"PATH": os.environ["PATH"], "PYTHONUNBUFFERED": "1", **env},
                                          stdout=log, stderr=subprocess.STDOUT, cwd=REPO))
            log.close()
        rovers = [n for n in names if n.startswith("rover-")]

        def swarm_formed() -> bool:
            for r in rovers:
                st = read_json(tmp_path / r / "status.json")
                if st is None or st.get("link") != "up":
                    return False
                if {p["id"] for p in st.get("peers", []) if not p.get("lost")} != set(rovers) - {r}:
                    return False
            return True

        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not swarm_formed():
            for p, n in zip(procs, names):
                assert p.poll() is None, f"{n} exited: {(tmp_path / f'{n}.log').read_text()[-2000:]}"
            time.sleep(0.5)
        assert swarm_formed(), "composed swarm did not form: " + "; ".join(
            f"{r}: {read_json(tmp_path / r / 'status.json')}" for r in rovers[:2])
        # Each rover drives its own vehicle: its position is the vehicle's home, not another's.
        xs = sorted(round(read_json(tmp_path / r / "status.json")["position"]["x"]) for r in rovers)  # type: ignore[index]
        assert len(set(xs)) == len(rovers)
        # Rover 1's published port answers by name on the swarm network, asked from inside
        # the vehicle's namespace (the test hosts are reachable only from each other).
        probe = ("import sys, urllib.request; "
                 "sys.exit(urllib.request.urlopen('http://rover-1:8000/healthz', timeout=5).status != 200)")
        answered = subprocess.run([*hosts.exec_prefix(names.index("vehicle-1")), sys.executable, "-c", probe],
                                  capture_output=True, text=True, timeout=30)
        assert answered.returncode == 0, f"rover-1:8000/healthz did not answer: {answered.stderr[-500:]}"
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
