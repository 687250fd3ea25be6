"""What the kubelet would run for one pod of the rendered StatefulSet, as plain processes.

``pod_processes`` reads the manifests and gives each container of pod ``rover-<ordinal>``
as argv and environment: ``env`` values as written, ``fieldRef metadata.name`` as the pod's
name, ``secretKeyRef`` / ``configMapKeyRef`` from the Secret and ConfigMap documents. Volumes
become directories: a ConfigMap's keys are written as files, a claim template is an empty
directory kept across restarts of the same ordinal. A mount path in argv or environment is
replaced by its directory (these processes have no mount namespace of their own), which is
the only liberty taken. Native sidecars (init containers that restart) come first, as the
kubelet starts them first.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml


@dataclass
class Container:
    name: str
    argv: list[str]
    env: dict[str, str]


def load(text: str) -> dict[str, dict[str, Any]]:
    """The documents by ``Kind/name``."""
    return {f"{d['kind']}/{d['metadata']['name']}": d for d in yaml.safe_load_all(text) if d}


def of_kind(docs: dict[str, dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [d for d in docs.values() if d["kind"] == kind]


def _value(ref: dict[str, Any], pod: str, docs: dict[str, dict[str, Any]]) -> str:
    if "fieldRef" in ref:
        path = ref["fieldRef"]["fieldPath"]
        assert path == "metadata.name", f"fieldRef {path} not emulated"
        return pod
    if "secretKeyRef" in ref:
        r = ref["secretKeyRef"]
        secret = docs[f"Secret/{r['name']}"]
        return str(secret["stringData"][r["key"]])
    if "configMapKeyRef" in ref:
        r = ref["configMapKeyRef"]
        return str(docs[f"ConfigMap/{r['name']}"]["data"][r["key"]])
    raise AssertionError(f"valueFrom {ref} not emulated")


def pod_processes(docs: dict[str, dict[str, Any]], ordinal: int, root: Path) -> list[Container]:
    sts = of_kind(docs, "StatefulSet")[0]
    pod = f"{sts['metadata']['name']}-{ordinal}"
    spec = sts["spec"]["template"]["spec"]
    base = root / pod
    volumes: dict[str, Path] = {}
    for vol in spec.get("volumes", []):
        d = base / vol["name"]
        d.mkdir(parents=True, exist_ok=True)
        if "configMap" in vol:
            for key, text in docs[f"ConfigMap/{vol['configMap']['name']}"]["data"].items():
                (d / key).write_text(text)
        volumes[vol["name"]] = d
    for claim in sts["spec"].get("volumeClaimTemplates", []):
        d = base / claim["metadata"]["name"]
        d.mkdir(parents=True, exist_ok=True)
        volumes[claim["metadata"]["name"]] = d
    sidecars = [c for c in spec.get("initContainers", []) if c.get("restartPolicy") == "Always"]
    assert len(sidecars) == len(spec.get("initContainers", [])), "plain init containers are not emulated"
    out = []
    for c in [*sidecars, *spec["containers"]]:
        mounts = {m["mountPath"]: volumes[m["name"]] for m in c.get("volumeMounts", [])}

        def place(text: str, mounts: dict[str, Path] = mounts) -> str:
            for mount, d in mounts.items():
                text = text.replace(mount, str(d))
            return text

        env = {}
        for e in c.get("env", []):
            env[e["name"]] = place(str(e["value"])) if "value" in e else _value(e["valueFrom"], pod, docs)
        argv = [place(str(a)) for a in [*c.get("command", []), *c.get("args", [])]]
        out.append(Container(c["name"], argv, env))
    return out


def render(*args: str) -> str:
    """The generator's output for these arguments."""
    script = Path(__file__).resolve().parents[2] / "deploy" / "kubernetes" / "make_manifests.py"
    import sys

    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout
