"""Network namespaces as hosts: n namespaces, each with ``eth0`` on one bridge.

Shared by the gossip, swarm, compose and reliability tests. The bridge lives in a namespace
of its own, so nothing here touches the real host's interfaces, and every name carries a
random tag so two runs at once never collide. Whoever makes a ``Hosts`` must ``destroy`` it
(the fixtures that use it do so in a finalizer, pass or fail).
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import uuid

__all__ = ["Hosts", "netns_unavailable", "run"]


def run(*cmd: str, check: bool = True, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    """Run a setup command (ip, tc, nft), output captured; CalledProcessError when ``check``."""
    return subprocess.run(list(cmd), capture_output=True, text=True, check=check, timeout=timeout)


def netns_unavailable() -> str | None:
    """None when network namespaces can be made here, else the reason they cannot."""
    if shutil.which("ip") is None:
        return "the 'ip' tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"rvprobe{uuid.uuid4().hex[:6]}"
    r = run("ip", "netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"'ip netns add' failed: {r.stderr.strip()}"
    run("ip", "netns", "del", probe, check=False)
    return None


class Hosts:
    """N namespaces ("hosts"), each with eth0 on one bridge living in a namespace of its own,
    so nothing touches the real host's interfaces.

    Host i is ``names[i]`` with address ``addrs[i]``; its cable ends in the bridge namespace
    as port ``ports[i]``, which is where faults between hosts (drop rules, partitions) go.
    """

    def __init__(self, n: int) -> None:
        tag = uuid.uuid4().hex[:5]
        self.tag = tag
        self.bridge_ns = f"rvbr{tag}"
        self.names = [f"rvh{i}{tag}" for i in range(n)]
        self.ports = [f"rv{tag}b{i}" for i in range(n)]
        self.subnet = f"10.{random.randint(64, 250)}.{random.randint(0, 255)}"
        self.addrs = [f"{self.subnet}.{i + 1}" for i in range(n)]
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.destroy()
            raise

    def _build(self) -> None:
        run("ip", "netns", "add", self.bridge_ns)
        self._made.append(self.bridge_ns)
        b = ("ip", "-n", self.bridge_ns)
        run(*b, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        run(*b, "link", "set", "br0", "up")
        for i, ns in enumerate(self.names):
            run("ip", "netns", "add", ns)
            self._made.append(ns)
            host_end, br_end = f"rv{self.tag}h{i}", self.ports[i]
            run("ip", "link", "add", host_end, "type", "veth", "peer", "name", br_end)
            run("ip", "link", "set", host_end, "netns", ns)
            run("ip", "link", "set", br_end, "netns", self.bridge_ns)
            run(*b, "link", "set", br_end, "master", "br0")
            run(*b, "link", "set", br_end, "up")
            h = ("ip", "-n", ns)
            run(*h, "link", "set", host_end, "name", "eth0")
            run(*h, "addr", "add", f"{self.addrs[i]}/24", "dev", "eth0")
            run(*h, "link", "set", "eth0", "up")
            run(*h, "link", "set", "lo", "up")

    def exec_prefix(self, i: int) -> list[str]:
        return ["ip", "netns", "exec", self.names[i]]

    def bridge_exec(self, *cmd: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        """Run a command inside the bridge's namespace (where every host's port is)."""
        return run("ip", "netns", "exec", self.bridge_ns, *cmd, check=check)

    def host_exec(self, i: int, *cmd: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        """Run a command inside host i's namespace."""
        return run(*self.exec_prefix(i), *cmd, check=check)

    def link(self, i: int, up: bool) -> None:
        run("ip", "-n", self.names[i], "link", "set", "eth0", "up" if up else "down")

    def destroy(self) -> None:
        for ns in reversed(self._made):
            run("ip", "netns", "del", ns, check=False)
        self._made.clear()
