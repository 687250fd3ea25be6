"""Writes the Kubernetes manifests of a swarm of N rovers, each a full rover-agent daemon.

    python deploy/kubernetes/make_manifests.py -n 5 > deploy/kubernetes/swarm.yaml
    python deploy/kubernetes/make_manifests.py -n 200 --vehicle embedded --secret > my-swarm.yaml

One StatefulSet, ``rover``: pod ``rover-i`` runs ``rover-agent run`` with the id ``rover-i``
and, beside it, its own ``rover-agent vehicle-sim`` speaking MAVLink to it over the pod's
loopback (a native sidecar, so it starts before the rover and stops after it); with
``--vehicle embedded`` the daemon's in-process simulated rover instead, one process a pod.
Each pod keeps its state on a volume of its own, takes the swarm key and the operator token
from the Secret ``rover-swarm``, and the mission (team, field, gossip) from the ConfigMap
``rover-swarm``. The rovers find each other through the headless Service ``rover-peers``:
its name resolves to every pod's address, and gossip sends to all of them, re-resolving as
pods come and go (no multicast needed). ``rover-operator`` serves the operator app of any
rover. Scaling the StatefulSet is how rovers are added or removed.

Rally points: the ConfigMap's ``homes`` gives one per ordinal, on a grid over the field,
for up to ``--max-rovers``; edit it (or the field) for a real site.

Needs PyYAML (a dependency of the package), not the package itself.
"""

from __future__ import annotations

import argparse
import math
import secrets
import sys
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from swarm_defaults import NE, SW  # deploy/swarm_defaults.py, a plain file beside this folder

FIELD_M = (200.0, 120.0)  # its size east x north, metres

NAME = "rover"
PEERS = "rover-peers"
OPERATOR = "rover-operator"
SWARM = "rover-swarm"  # the ConfigMap and the Secret
GOSSIP_PORT = 47474
HTTP_PORT = 8000
MAVLINK_PORT = 14540
CONFIG_DIR = "/etc/rover-agent"
STATE_DIR = "/var/lib/rover-agent"
UID = 10001  # the image's user (docker/Dockerfile)
LABELS = {"app.kubernetes.io/name": "rover-agent", "app.kubernetes.io/component": "rover"}

# Sized from `python -m tests.deploy.measure_footprint` (docs/deployment.md). A daemon at
# 10 Hz with its neighbours close (the swarm gathered on a small drawing) used 0.034 of a
# core among 8 rovers and 0.036-0.037 among 16 (embedded vehicle): a base of about 31
# millicores plus 0.34 for each peer whose heartbeats it hears (2 a second), which is why
# the request is sized for the swarm. With the vehicle beside it over MAVLink the daemon used
# 0.034-0.035 among 10-15 (its telemetry written on MAVSDK's thread, one setpoint a tick; it
# was 0.044 before, 0.047-0.053 among 6 earlier still) and the vehicle simulator 0.010-0.012.
# The bases carry about a third of headroom: a starved rover misses control ticks. Memory is sized by what each container's
# memory cgroup is charged (`--cgroups --cold`), the figure a limit and the kubelet count: a
# rover 49 MB among 30 (55 MB among 30 with the MAVLink driver, MAVSDK's library in the
# process; 63 MB in the median of a 6-pod run), the vehicle simulator 20-23 MB; the first pod
# on a node also pays for the shared libraries it brings in (68-79 and 36-45 MB measured, a
# lower bound). A quieter hour measured the full stack among 30 at 0.021 a daemon and 0.004 a
# vehicle simulator; the requests keep the slower hours' figures. Requests cover the pods a node mostly runs with
# room to spare; limits leave room for the first pod, operators' connections and a burst of
# work. (Resident sets, 77-89 MB and 38 MB, count the shared libraries once per process.)
ROVER_BASE_MILLICORES = {"sidecar": 45.0, "embedded": 40.0}
ROVER_PER_PEER_MILLICORES = 0.35
ROVER_MEMORY = {"requests": "96Mi", "limits": "256Mi"}
VEHICLE = {"requests": {"cpu": "15m", "memory": "48Mi"}, "limits": {"cpu": "200m", "memory": "128Mi"}}


def rover_resources(vehicle: str, swarm_size: int) -> dict[str, Any]:
    """Requests for one rover in a swarm of ``swarm_size`` (CPU rounded up to 5 millicores)."""
    milli = ROVER_BASE_MILLICORES[vehicle] + ROVER_PER_PEER_MILLICORES * max(0, swarm_size - 1)
    request = 5 * math.ceil(milli / 5)
    return {"requests": {"cpu": f"{request}m", "memory": ROVER_MEMORY["requests"]},
            "limits": {"cpu": f"{max(500, 4 * request)}m", "memory": ROVER_MEMORY["limits"]}}


START_SH = """\
# Starts one container of a rover pod at its rally point: the `homes` line of this pod's
# ordinal (the number ending its name: rover-7 is 7). Both the rover (start.sh run) and its
# vehicle simulator (start.sh vehicle-sim ...) start through here, so the two agree.
set -eu
here=$(dirname "$0")
ordinal=${ROVER_AGENT_ID##*-}
case $ordinal in
  ''|*[!0-9]*) echo "start.sh: ROVER_AGENT_ID=$ROVER_AGENT_ID does not end in an ordinal" >&2; exit 64 ;;
esac
count=$(grep -c . "$here/homes")
want=$((ordinal % count))
[ "$want" = "$ordinal" ] || echo "start.sh: no home for ordinal $ordinal in homes ($count lines); using line $want" >&2
lat=; lon=
while read -r k a b; do
  if [ "$k" = "$want" ]; then lat=$a; lon=$b; break; fi
done < "$here/homes"
[ -n "$lat" ] || { echo "start.sh: homes has no line $want" >&2; exit 65; }
exec rover-agent "$@" --home-lat "$lat" --home-lon "$lon"
"""


def homes(max_rovers: int) -> str:
    """``ordinal lat lon`` lines: cell centres of a grid with square-ish cells over the field."""
    cols = max(1, math.ceil(math.sqrt(max_rovers * FIELD_M[0] / FIELD_M[1])))
    rows = math.ceil(max_rovers / cols)
    out = []
    for i in range(max_rovers):
        r, c = divmod(i, cols)
        fx, fy = (c + 0.5) / cols, (r + 0.5) / rows
        lat = SW[0] + fy * (NE[0] - SW[0])
        lon = SW[1] + fx * (NE[1] - SW[1])
        out.append(f"{i} {lat:.7f} {lon:.7f}\n")
    return "".join(out)


def _fanout_lines(fanout: int) -> str:
    if fanout:
        return f"""\
# Each heartbeat to the rovers near this one and {fanout} more in turn, not to every pod:
# every rover still hears every other at least every ceil(N / {fanout}) heartbeats.
gossip_fanout = {fanout}
"""
    return """\
# Every heartbeat goes to every pod (N - 1 datagrams a rover receives per heartbeat). For
# large swarms, gossip_fanout = F sends it to the rovers near this one and F more in turn
# (docs/deployment.md, "How the traffic grows with N"); measured on one host, not yet on a
# cluster network: render with --gossip-fanout F to try it.
"""


def mission(team: str, dropout_s: float, fanout: int = 0) -> str:
    return f"""\
# The mission every rover of this swarm shares (a rover-agent config file; see
# examples/rover.toml for every key). Per-pod settings come from the environment.
team = "{team}"
sw_lat = {SW[0]}
sw_lon = {SW[1]}
ne_lat = {NE[0]}
ne_lon = {NE[1]}
dropout_s = {dropout_s:g}
control_rate_hz = 10.0
# No multicast on a pod network: unicast to every address of the headless Service's name,
# looked up again every few seconds, so pods that come and go are followed.
gossip_peers = "{PEERS}:{GOSSIP_PORT}"
gossip_port = {GOSSIP_PORT}
gossip_rate_hz = 2.0
{_fanout_lines(fanout)}log_format = "json"
"""


def _env(name: str, value: str) -> dict[str, Any]:
    return {"name": name, "value": value}


def _secret_env(name: str, key: str) -> dict[str, Any]:
    return {"name": name, "valueFrom": {"secretKeyRef": {"name": SWARM, "key": key}}}


POD_NAME_ENV = {"name": "ROVER_AGENT_ID", "valueFrom": {"fieldRef": {"fieldPath": "metadata.name"}}}
HARDENED = {"allowPrivilegeEscalation": False, "capabilities": {"drop": ["ALL"]}}


def rover_container(image: str, vehicle: str, swarm_size: int) -> dict[str, Any]:
    env = [
        POD_NAME_ENV,
        _env("ROVER_AGENT_CONFIG", f"{CONFIG_DIR}/rover.toml"),
        _env("ROVER_AGENT_STATE_DIR", STATE_DIR),
        _env("ROVER_AGENT_HTTP_HOST", "0.0.0.0"),
        _env("ROVER_AGENT_HTTP_PORT", str(HTTP_PORT)),
        _secret_env("ROVER_AGENT_SWARM_KEY", "swarm-key"),
        _secret_env("ROVER_AGENT_TOKEN", "token"),
    ]
    if vehicle == "sidecar":
        # MAVLink stays on the pod's loopback: the vehicle is this pod's, nobody else's.
        env += [_env("ROVER_AGENT_DRIVER", "mavsdk"), _env("ROVER_AGENT_MAVLINK_URL", f"udpin://127.0.0.1:{MAVLINK_PORT}")]
    else:
        env += [_env("ROVER_AGENT_DRIVER", "sim")]
    probe = {"httpGet": {"path": "/healthz", "port": "http"}, "timeoutSeconds": 3}
    return {
        "name": "rover",
        "image": image,
        "imagePullPolicy": "IfNotPresent",
        "command": ["sh", f"{CONFIG_DIR}/start.sh", "run"],
        "env": env,
        "ports": [
            {"name": "http", "containerPort": HTTP_PORT, "protocol": "TCP"},
            {"name": "gossip", "containerPort": GOSSIP_PORT, "protocol": "UDP"},
        ],
        # Imports and the first plan take a few seconds on a busy node; then liveness is the
        # event loop answering, readiness the vehicle link up and the control loop ticking.
        "startupProbe": {**probe, "periodSeconds": 2, "failureThreshold": 60},
        "livenessProbe": {**probe, "periodSeconds": 10, "failureThreshold": 3},
        "readinessProbe": {"httpGet": {"path": "/readyz", "port": "http"}, "timeoutSeconds": 3,
                           "periodSeconds": 5, "failureThreshold": 2},
        "resources": rover_resources(vehicle, swarm_size),
        "securityContext": HARDENED,
        "volumeMounts": [
            {"name": "config", "mountPath": CONFIG_DIR, "readOnly": True},
            {"name": "state", "mountPath": STATE_DIR},
        ],
    }


def vehicle_container(image: str) -> dict[str, Any]:
    return {
        "name": "vehicle",
        "image": image,
        "imagePullPolicy": "IfNotPresent",
        "restartPolicy": "Always",  # a native sidecar: up before the rover, down after it
        "command": ["sh", f"{CONFIG_DIR}/start.sh", "vehicle-sim", "--mavlink-url", f"udpout://127.0.0.1:{MAVLINK_PORT}"],
        "env": [POD_NAME_ENV],
        "resources": VEHICLE,
        "securityContext": HARDENED,
        "volumeMounts": [{"name": "config", "mountPath": CONFIG_DIR, "readOnly": True}],
    }


def manifests(n: int, *, vehicle: str = "sidecar", image: str = "rover-agent:latest", team: str = "alpha",
              dropout_s: float = 60.0, max_rovers: int = 512, operator_type: str = "ClusterIP",
              state_size: str = "1Gi", secret: tuple[str, str] | None = None,
              swarm_size: int | None = None, fanout: int = 0) -> list[dict[str, Any]]:
    """The documents, in the order ``kubectl apply -f`` should create them; CPU requests are
    sized for ``swarm_size`` rovers (default ``n``)."""
    docs: list[dict[str, Any]] = []

    def meta(name: str) -> dict[str, Any]:
        return {"name": name, "labels": dict(LABELS)}

    if secret is not None:
        docs.append({"apiVersion": "v1", "kind": "Secret", "metadata": meta(SWARM), "type": "Opaque",
                     "stringData": {"swarm-key": secret[0], "token": secret[1]}})
    docs.append({"apiVersion": "v1", "kind": "ConfigMap", "metadata": meta(SWARM),
                 "data": {"rover.toml": mission(team, dropout_s, fanout), "homes": homes(max_rovers),
                          "start.sh": START_SH}})
    docs.append({"apiVersion": "v1", "kind": "Service", "metadata": meta(PEERS), "spec": {
        # Headless: the name resolves to every pod, ready or not. A rover whose vehicle link is
        # down is not ready, yet it still gossips and relays targets: its teammates must keep it.
        "clusterIP": "None", "publishNotReadyAddresses": True, "selector": dict(LABELS),
        "ports": [{"name": "gossip", "port": GOSSIP_PORT, "targetPort": "gossip", "protocol": "UDP"}],
    }})
    docs.append({"apiVersion": "v1", "kind": "Service", "metadata": meta(OPERATOR), "spec": {
        # Any rover serves the whole team's view; ClientIP affinity keeps one operator's
        # requests and websocket on one rover.
        "type": operator_type, "selector": dict(LABELS), "sessionAffinity": "ClientIP",
        "ports": [{"name": "http", "port": 80, "targetPort": "http", "protocol": "TCP"}],
    }})
    pod_spec: dict[str, Any] = {
        "terminationGracePeriodSeconds": 20,
        "securityContext": {"runAsNonRoot": True, "runAsUser": UID, "runAsGroup": UID, "fsGroup": UID,
                            "seccompProfile": {"type": "RuntimeDefault"}},
        "containers": [rover_container(image, vehicle, swarm_size or n)],
        "volumes": [{"name": "config", "configMap": {"name": SWARM, "defaultMode": 0o444}}],
    }
    if vehicle == "sidecar":
        pod_spec["initContainers"] = [vehicle_container(image)]
    docs.append({"apiVersion": "apps/v1", "kind": "StatefulSet", "metadata": meta(NAME), "spec": {
        "serviceName": PEERS,
        "replicas": n,
        "podManagementPolicy": "Parallel",  # hundreds of rovers start at once, not one by one
        "selector": {"matchLabels": dict(LABELS)},
        "persistentVolumeClaimRetentionPolicy": {"whenScaled": "Retain", "whenDeleted": "Retain"},
        "template": {"metadata": {"labels": dict(LABELS)}, "spec": pod_spec},
        "volumeClaimTemplates": [{
            "metadata": {"name": "state", "labels": dict(LABELS)},
            "spec": {"accessModes": ["ReadWriteOnce"], "resources": {"requests": {"storage": state_size}}},
        }],
    }})
    return docs


class _Dumper(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True  # every document reads on its own, no &anchors


def _str(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_Dumper.add_representer(str, _str)


def render(docs: list[dict[str, Any]], header: str) -> str:
    body = yaml.dump_all(docs, Dumper=_Dumper, sort_keys=False, explicit_start=True, width=120)
    return header + body


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=5, help="number of rovers (replicas; default 5)")
    parser.add_argument("--vehicle", choices=("sidecar", "embedded"), default="sidecar",
                        help="sidecar: a vehicle-sim container per pod over MAVLink; embedded: the in-process sim")
    parser.add_argument("--image", default="rover-agent:latest", help="the image built from docker/Dockerfile")
    parser.add_argument("--team", default="alpha")
    parser.add_argument("--dropout-s", type=float, default=60.0, help="a rover silent this long is lost (default 60)")
    parser.add_argument("--max-rovers", type=int, default=512, help="rally points to lay out (default 512)")
    parser.add_argument("--operator-service", choices=("ClusterIP", "NodePort", "LoadBalancer"), default="ClusterIP")
    parser.add_argument("--size-for", type=int, metavar="N",
                        help="size CPU requests for a swarm of N (default -n): each rover's cost grows with the peers it hears")
    parser.add_argument("--gossip-fanout", type=int, default=0, metavar="F",
                        help="send each heartbeat to the near rovers and F more in turn, not to every pod (default 0: all)")
    parser.add_argument("--state-size", default="1Gi", help="each rover's state volume (default 1Gi)")
    parser.add_argument("--secret", action="store_true",
                        help="also write the Secret with a fresh swarm key and token (keep that file out of git)")
    args = parser.parse_args()
    if not 1 <= args.n <= args.max_rovers:
        parser.error(f"-n must be within 1..{args.max_rovers} (--max-rovers)")
    if args.size_for is not None and not 1 <= args.size_for <= 10000:
        parser.error("--size-for must be within 1..10000")
    if not 0 < args.dropout_s:
        parser.error("--dropout-s must be positive")
    if args.gossip_fanout < 0:
        parser.error("--gossip-fanout must be 0 (every pod) or positive")
    secret = (secrets.token_hex(32), secrets.token_urlsafe(24)) if args.secret else None
    docs = manifests(args.n, vehicle=args.vehicle, image=args.image, team=args.team, dropout_s=args.dropout_s,
                     max_rovers=args.max_rovers, operator_type=args.operator_service, state_size=args.state_size,
                     secret=secret, swarm_size=args.size_for, fanout=args.gossip_fanout)
    header = (f"# A swarm of {args.n} rovers ({args.vehicle} vehicles). Generated by deploy/kubernetes/make_manifests.py:\n"
              f"#   python deploy/kubernetes/make_manifests.py -n {args.n}"
              + (f" --vehicle {args.vehicle}" if args.vehicle != "sidecar" else "")
              + (f" --gossip-fanout {args.gossip_fanout}" if args.gossip_fanout else "") + "\n"
              "# Needs the Secret rover-swarm (swarm-key: 64 hex digits, token: 16+ characters), e.g.\n"
              "#   kubectl create secret generic rover-swarm --from-literal=swarm-key=$(openssl rand -hex 32) \\\n"
              "#       --from-literal=token=$(openssl rand -hex 24)\n"
              "# then: kubectl apply -f THIS_FILE; scale: kubectl scale statefulset/rover --replicas=N\n")
    if secret is not None:
        header += "# THIS FILE HOLDS THE SWARM'S SECRET KEY AND TOKEN: keep it out of version control.\n"
    sys.stdout.write(render(docs, header))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
