"""The Kubernetes swarm: manifests valid against the Kubernetes schemas, and their topology
run for real.

No cluster runs here. ``kubernetes-validate`` checks every document against the API's own
JSON schemas (shipped in the package, so offline), strictly (an unknown field fails). The
last test runs what the kubelet would: every pod's containers, with the command and
environment the manifests give them (``tests.deploy.pods``), as processes in a network
namespace of the pod's own, on one bridge that drops multicast (``tests.deploy.podnet``),
the headless Service's name resolving to the running pods' addresses through each host's
hosts file. Scaling is emulated as the cluster does it: a pod stopped and its address gone
from the name, or a new ordinal started and its address added.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rover_agent.config import RoverConfig
from rover_agent.control.basis import ROVER_K, modes_for_team
from tests.deploy.podnet import PodNetwork
from tests.deploy.pods import Container, load, of_kind, pod_processes, render
from tests.netns import netns_unavailable

REPO = Path(__file__).resolve().parents[2]
RENDERED = REPO / "deploy" / "kubernetes" / "swarm.yaml"
VERSIONS = ("1.30.0", "1.37.0")  # the oldest with native sidecars on by default that the schemas carry, and the newest
BIN = Path(sys.executable).parent  # where the package's console script `rover-agent` is


def test_rendered_file_is_the_generators_output() -> None:
    assert render("-n", "5") == RENDERED.read_text(), \
        "regenerate: python deploy/kubernetes/make_manifests.py -n 5 > deploy/kubernetes/swarm.yaml"


@pytest.mark.parametrize("vehicle", ["sidecar", "embedded"])
def test_manifests_validate_against_the_kubernetes_schemas(vehicle: str) -> None:
    kv = pytest.importorskip("kubernetes_validate")
    docs = load(render("-n", "200", "--vehicle", vehicle, "--secret", "--operator-service", "LoadBalancer"))
    assert {d["kind"] for d in docs.values()} == {"Secret", "ConfigMap", "Service", "StatefulSet"}
    for version in VERSIONS:
        for doc in docs.values():
            kv.validate(doc, version, strict=True)  # raises on the first violation, naming it
    # The check bites: an unknown field and a wrong type are refused.
    sts = copy.deepcopy(docs["StatefulSet/rover"])
    sts["spec"]["template"]["spec"]["containers"][0]["livenessProbes"] = {}
    with pytest.raises(kv.ValidationError):
        kv.validate(sts, VERSIONS[0], strict=True)
    sts = copy.deepcopy(docs["StatefulSet/rover"])
    sts["spec"]["replicas"] = "two hundred"
    with pytest.raises(kv.ValidationError):
        kv.validate(sts, VERSIONS[0], strict=True)


def test_the_pieces_fit_together() -> None:
    """Names that must agree across documents: what a typo would break only in a cluster."""
    docs = load(render("-n", "7", "--secret"))
    sts = docs["StatefulSet/rover"]
    spec = sts["spec"]["template"]["spec"]
    labels = sts["spec"]["template"]["metadata"]["labels"]
    assert sts["spec"]["replicas"] == 7 and sts["spec"]["selector"]["matchLabels"] == labels
    peers, operator = docs["Service/rover-peers"], docs["Service/rover-operator"]
    assert sts["spec"]["serviceName"] == "rover-peers"
    assert peers["spec"]["clusterIP"] == "None" and peers["spec"]["publishNotReadyAddresses"] is True
    for svc in (peers, operator):
        assert svc["spec"]["selector"].items() <= labels.items()
    rover = spec["containers"][0]
    ports = {p["name"]: p for p in rover["ports"]}
    assert peers["spec"]["ports"][0]["targetPort"] == "gossip" and ports["gossip"]["protocol"] == "UDP"
    assert operator["spec"]["ports"][0]["targetPort"] == "http"
    # The mission's gossip peers are the headless Service, on the port it publishes.
    cm = docs["ConfigMap/rover-swarm"]["data"]
    mission = tomllib.loads(cm["rover.toml"])
    assert mission["gossip_peers"] == f"rover-peers:{peers['spec']['ports'][0]['port']}"
    assert mission["gossip_port"] == ports["gossip"]["containerPort"]
    env = {e["name"]: e for e in rover["env"]}
    assert int(env["ROVER_AGENT_HTTP_PORT"]["value"]) == ports["http"]["containerPort"]
    assert {e["valueFrom"]["secretKeyRef"]["key"] for e in env.values() if "secretKeyRef" in e.get("valueFrom", {})} \
        <= set(docs["Secret/rover-swarm"]["stringData"])
    # Probes on the daemon's health routes; every pod has its own state volume.
    assert rover["livenessProbe"]["httpGet"]["path"] == "/healthz"
    assert rover["readinessProbe"]["httpGet"]["path"] == "/readyz"
    mounts = {m["name"]: m["mountPath"] for m in rover["volumeMounts"]}
    assert mounts["state"] == env["ROVER_AGENT_STATE_DIR"]["value"]
    assert [c["metadata"]["name"] for c in sts["spec"]["volumeClaimTemplates"]] == ["state"]
    # A rally point for every ordinal the swarm may scale to, each inside the field.
    homes = [line.split() for line in cm["homes"].splitlines()]
    assert [int(h[0]) for h in homes] == list(range(512))
    assert all(mission["sw_lat"] < float(h[1]) < mission["ne_lat"] and mission["sw_lon"] < float(h[2]) < mission["ne_lon"]
               for h in homes)
    assert len({(h[1], h[2]) for h in homes}) == 512
    # CPU requests grow with the swarm a rover must hear (and can be sized ahead of a scale-up).
    def cpu(*args: str) -> int:
        res = load(render(*args))["StatefulSet/rover"]["spec"]["template"]["spec"]["containers"][0]["resources"]
        assert res["requests"]["memory"] == "96Mi"
        return int(res["requests"]["cpu"].removesuffix("m"))

    assert cpu("-n", "5") < cpu("-n", "100") < cpu("-n", "5", "--size-for", "500") == cpu("-n", "500")
    # The heartbeat fan-out is off unless asked for; asked for, the mission is still a valid rover config.
    assert "gossip_fanout" not in mission
    fanned = tomllib.loads(load(render("-n", "7", "--gossip-fanout", "8"))["ConfigMap/rover-swarm"]["data"]["rover.toml"])
    assert fanned["gossip_fanout"] == 8 and fanned["gossip_peers"] == mission["gossip_peers"]
    assert RoverConfig(**fanned, swarm_key="ab" * 32).gossip_fanout == 8
    # Every rover shares the basis rovers use (16 modes, which no lattice of 63 of them hides from).
    assert "K" not in mission and RoverConfig(**mission, swarm_key="ab" * 32).K == ROVER_K >= modes_for_team(63)


def test_the_renderers_defaults_are_the_packages() -> None:
    """The renderers run without the package; the field they take from deploy/swarm_defaults.py
    must not drift from the package's."""
    spec = importlib.util.spec_from_file_location("swarm_defaults", REPO / "deploy" / "swarm_defaults.py")
    assert spec is not None and spec.loader is not None
    sd = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sd)
    default = RoverConfig(swarm_key="ab" * 32)
    assert (sd.SW, sd.NE) == ((default.sw_lat, default.sw_lon), (default.ne_lat, default.ne_lon))


@pytest.fixture
def echo_bin(tmp_path: Path) -> Path:
    """A ``rover-agent`` that prints its arguments: what start.sh hands the real one."""
    d = tmp_path / "bin"
    d.mkdir()
    (d / "rover-agent").write_text(f"#!{sys.executable}\nimport json, sys\nprint(json.dumps(sys.argv[1:]))\n")
    (d / "rover-agent").chmod(0o755)
    return d


def run_container(c: Container, path: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(c.argv, env={"PATH": f"{path}:/usr/bin:/bin", **c.env}, capture_output=True, text=True,
                          timeout=timeout, check=False, cwd=REPO)


def test_both_containers_of_a_pod_start_at_its_rally_point(tmp_path: Path, echo_bin: Path) -> None:
    docs = load(render("-n", "3", "--secret", "--max-rovers", "4"))
    homes = docs["ConfigMap/rover-swarm"]["data"]["homes"].splitlines()
    for ordinal in (0, 2, 5):
        vehicle, rover = pod_processes(docs, ordinal, tmp_path)
        got = [json.loads(run_container(c, echo_bin).stdout) for c in (vehicle, rover)]
        line = homes[ordinal % 4].split()
        for argv in got:
            assert argv[-4:] == ["--home-lat", line[1], "--home-lon", line[2]]
        assert got[0][0] == "vehicle-sim" and "udpout://127.0.0.1:14540" in got[0]
        assert got[1] == ["run", *got[1][1:]]
        if ordinal >= 4:  # scaled past the table: a line is reused, and said so
            assert "no home for ordinal 5" in run_container(rover, echo_bin).stderr
    broken = pod_processes(docs, 0, tmp_path)[1]
    broken.env["ROVER_AGENT_ID"] = "rover"
    done = run_container(broken, echo_bin)
    assert done.returncode == 64 and "does not end in an ordinal" in done.stderr


@pytest.mark.parametrize(("vehicle", "driver", "containers"), [("sidecar", "mavsdk", 2), ("embedded", "sim", 1)])
def test_the_pod_command_is_a_valid_rover_configuration(tmp_path: Path, vehicle: str, driver: str, containers: int) -> None:
    docs = load(render("-n", "3", "--secret", "--vehicle", vehicle))
    procs = pod_processes(docs, 1, tmp_path)
    assert [c.name for c in procs] == ["vehicle", "rover"][-containers:]
    rover = procs[-1]
    rover.argv.append("--print-config")
    done = run_container(rover, BIN)
    assert done.returncode == 0, done.stderr
    cfg = json.loads(done.stdout)
    assert cfg["id"] == "rover-1" and cfg["driver"] == driver and cfg["team"] == "alpha"
    assert cfg["gossip_peers"] == "rover-peers:47474" and cfg["http_port"] == 8000
    assert cfg["state_dir"] == str(tmp_path / "rover-1" / "state")


# ----------------------------------------------------------------------------- the topology, for real


def status(root: Path, pod: str) -> dict[str, Any] | None:
    try:
        return json.loads((root / pod / "state" / "status.json").read_text())
    except (OSError, ValueError):
        return None


def live_peers(st: dict[str, Any] | None) -> set[str]:
    return {p["id"] for p in (st or {}).get("peers", []) if not p.get("lost")}


class Cluster:
    """Pods of the rendered StatefulSet in the hosts of a ``PodNetwork``; the last host is
    the operator's machine (outside the swarm, inside the network)."""

    def __init__(self, net: PodNetwork, docs: dict[str, dict[str, Any]], root: Path) -> None:
        self.net, self.docs, self.root = net, docs, root
        self.procs: dict[int, list[subprocess.Popen[bytes]]] = {}
        self.running: list[int] = []
        self.operator = len(net.addrs) - 1

    def pod(self, ordinal: int) -> str:
        return f"rover-{ordinal}"

    def publish(self) -> None:
        """DNS as the cluster keeps it: the headless name gives every running pod."""
        names = {"rover-peers": [self.net.addrs[o] for o in self.running]}
        names.update({self.pod(o): [self.net.addrs[o]] for o in self.running})
        self.net.set_names(names)

    def start(self, ordinal: int) -> None:
        self.running.append(ordinal)
        self.publish()
        procs = []
        for c in pod_processes(self.docs, ordinal, self.root):
            env = {"PATH": f"{BIN}:/usr/bin:/bin", "HOME": str(self.root), "PYTHONUNBUFFERED": "1", **c.env}
            with open(self.root / f"{self.pod(ordinal)}-{c.name}.log", "ab") as log:
                procs.append(subprocess.Popen([*self.net.exec_prefix(ordinal), *c.argv], env=env, stdout=log,
                                              stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True))
        self.procs[ordinal] = procs

    def stop(self, ordinal: int) -> None:
        """As the kubelet deletes a pod: SIGTERM to the app, then its sidecar; the name drops it."""
        self.running.remove(ordinal)
        self.publish()
        for p in reversed(self.procs.pop(ordinal)):
            _terminate(p)

    def operator_run(self, code: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*self.net.exec_prefix(self.operator), sys.executable, "-c", code],
                              capture_output=True, text=True, timeout=timeout, check=False)

    def check_alive(self) -> None:
        for o, procs in self.procs.items():
            for p in procs:
                assert p.poll() is None, f"{self.pod(o)} exited: " + "".join(
                    f.read_text()[-1500:] for f in self.root.glob(f"{self.pod(o)}-*.log"))

    def wait(self, what: str, pred: Any, timeout: float) -> float:
        t0 = time.monotonic()
        while not pred():
            self.check_alive()
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"{what} within {timeout:.0f} s; " + "; ".join(
                    f"{self.pod(o)}: peers {sorted(live_peers(status(self.root, self.pod(o))))}" for o in self.running))
            time.sleep(0.2)
        return time.monotonic() - t0

    def close(self) -> None:
        for o in list(self.procs):
            for p in reversed(self.procs.pop(o)):
                _terminate(p)


def _terminate(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
    try:
        p.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    # The manifests as rendered, but with a short dropout so a removal shows within the test.
    docs = load(render("-n", "3", "--secret", "--dropout-s", str(DROPOUT_S)))
    net = PodNetwork(5)  # 4 pod slots and the operator's host
    c = Cluster(net, docs, tmp_path)
    try:
        yield c
    finally:
        c.close()
        net.destroy()


DROPOUT_S = 5.0
PUT_TARGET = """
import json, sys, time, urllib.request
body = json.dumps({"drawing": {"width": 20, "height": 12, "attract": [int(i % 20 > 12) for i in range(240)]}}).encode()
req = urllib.request.Request("http://rover-0:8000/api/target", data=body, method="PUT",
                             headers={"Content-Type": "application/json", "Authorization": "Bearer TOKEN"})
t = time.time()
with urllib.request.urlopen(req, timeout=20) as r:
    print(json.dumps({"t": t, "status": r.status, "body": json.loads(r.read())}))
"""
PROBES = """
import json, urllib.request
out = {}
for host in HOSTS:
    for path in ("/healthz", "/readyz", "/"):
        try:
            with urllib.request.urlopen(f"http://{host}:8000{path}", timeout=10) as r:
                out[host + path] = [r.status, r.headers.get("content-type", "")]
        except Exception as exc:
            out[host + path] = [getattr(exc, "code", 0), str(exc)]
print(json.dumps(out))
"""


def test_the_deployment_topology_runs_without_multicast(cluster: Cluster) -> None:
    root = cluster.root
    replicas = of_kind(cluster.docs, "StatefulSet")[0]["spec"]["replicas"]
    token = cluster.docs["Secret/rover-swarm"]["stringData"]["token"]
    for o in range(replicas):
        cluster.start(o)
    pods = [cluster.pod(o) for o in range(replicas)]

    def formed(members: list[str]) -> bool:
        sts = {p: status(root, p) for p in members}
        return all(s is not None and s.get("link") == "up" and live_peers(s) == set(members) - {p} for p, s in sts.items())

    took = cluster.wait("the swarm did not form", lambda: formed(pods), 150)
    print(f"\nk8s topology: {replicas} pods formed a swarm {took:.1f} s after the last started")
    for p in pods:
        g = status(root, p)["gossip"]  # type: ignore[index]
        assert g["running"] and g["sealed"] and g["group"] is None
        assert g["discovery"]["unresolved"] == [] and g["discovery"]["names"][0]["name"] == "rover-peers:47474"

    # What the kubelet's probes and an operator's browser would see.
    probes = json.loads(cluster.operator_run(PROBES.replace("HOSTS", repr(pods))).stdout)
    for p in pods:
        assert probes[f"{p}/healthz"][0] == 200 and probes[f"{p}/readyz"][0] == 200, probes
        assert probes[f"{p}/"][0] == 200 and "text/html" in probes[f"{p}/"][1]

    # A target given to one rover is on all.
    done = cluster.operator_run(PUT_TARGET.replace("TOKEN", token))
    assert done.returncode == 0, done.stderr
    put = json.loads(done.stdout)
    version = put["body"]["version"]

    def adopted(p: str) -> float | None:
        st = status(root, p)
        t = (st or {}).get("target") or {}
        return t.get("adopted_at") if t.get("version") == version else None

    cluster.wait("the target did not reach every rover", lambda: all(adopted(p) for p in pods), 10)
    delays = {p: adopted(p) - put["t"] for p in pods}  # type: ignore[operator]
    spread = max(delays.values()) - delays["rover-0"]
    print("k8s topology: target adopted after PUT (ms): " + ", ".join(f"{p} {d * 1000:.0f}" for p, d in delays.items())
          + f"; rover-0 to the last {spread * 1000:.0f} ms")
    assert spread < 5.0  # generous: the figure printed above is the one to read (about 0.01-0.1 s)

    # A rover removed (scaled down): lost on the others after the dropout time.
    t_gone = time.monotonic()
    cluster.stop(replicas - 1)
    rest = pods[:-1]

    def lost() -> bool:
        return all(pods[-1] in {q["id"] for q in (status(root, p) or {}).get("peers", []) if q.get("lost")} for p in rest)

    took = cluster.wait(f"{pods[-1]} was not marked lost", lost, DROPOUT_S + 15)
    print(f"k8s topology: {pods[-1]} marked lost {time.monotonic() - t_gone:.1f} s after it was told to stop "
          f"(dropout {DROPOUT_S:g} s)")
    # Not before its silence could tell: its last heartbeat came at most one period (0.5 s,
    # jittered) before it was told to stop.
    assert time.monotonic() - t_gone >= DROPOUT_S - 1.0

    # A rover added (scaled up again, to a new ordinal): joins, and catches up on the target.
    cluster.start(replicas)
    new = cluster.pod(replicas)
    members = [*rest, new]
    took = cluster.wait(f"{new} did not join", lambda: all(new in live_peers(status(root, p)) for p in rest)
                        and live_peers(status(root, new)) >= set(rest), 150)
    cluster.wait(f"{new} did not catch up on the target", lambda: adopted(new) is not None, 15)
    print(f"k8s topology: {new} joined {took:.1f} s after it started")
    for p in members:
        names = status(root, p)["gossip"]["discovery"]["names"]  # type: ignore[index]
        cluster.wait(f"{p} did not follow the name", lambda p=p: sorted(
            status(root, p)["gossip"]["discovery"]["names"][0]["addresses"]) ==  # type: ignore[index]
            sorted(cluster.net.addrs[o] for o in cluster.running), 15)
        assert names[0]["ok"]
    assert cluster.net.multicast_dropped() == 0, "a rover sent multicast"
