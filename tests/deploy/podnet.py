"""A cluster's pod network without a cluster: hosts on one bridge, no multicast, names from DNS.

Each host is a network namespace (``tests.netns.Hosts``). The bridge drops every IPv4
multicast frame (an nftables rule in the bridge's namespace, as most Kubernetes networks
carry none) although every host has a multicast route, so anything that still relied on
multicast would fail here. Names resolve through each host's own hosts file, which
``ip netns exec`` binds over ``/etc/hosts`` for the processes it starts; ``set_names``
rewrites those files in place (the bind follows the file, not its name), so a name can gain
and lose addresses while the processes run, as a headless Service's name does when pods come
and go. Each host's ``resolv.conf`` points at a port nothing listens on, so a name missing
from the file fails at once and no lookup leaves the machine.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from tests.netns import Hosts, run

__all__ = ["PodNetwork"]

NETNS_ETC = Path("/etc/netns")


class PodNetwork:
    """``n`` hosts on a bridge without multicast; ``destroy()`` undoes everything."""

    def __init__(self, n: int) -> None:
        self.hosts = Hosts(n)
        self._etc = [NETNS_ETC / ns for ns in self.hosts.names]
        self.table = f"nomcast{self.hosts.tag}"
        try:
            for i, d in enumerate(self._etc):
                d.mkdir(parents=True, exist_ok=True)
                (d / "resolv.conf").write_text("nameserver 127.0.0.1\noptions timeout:1 attempts:1\n")
                (d / "hosts").write_text("127.0.0.1 localhost\n")
                run("ip", "-n", self.hosts.names[i], "route", "add", "224.0.0.0/4", "dev", "eth0")
            script = (f"table bridge {self.table} {{\n"
                      f"  chain forward {{ type filter hook forward priority 0; policy accept;\n"
                      f"    ip daddr 224.0.0.0/4 counter drop\n  }}\n}}\n")
            done = subprocess.run(
                ["ip", "netns", "exec", self.hosts.bridge_ns, "nft", "-f", "-"],
                input=script, capture_output=True, text=True, timeout=20, check=False)
            if done.returncode != 0:
                raise RuntimeError(f"nft failed: {done.stderr.strip()}")
        except BaseException:
            self.destroy()
            raise

    @property
    def addrs(self) -> list[str]:
        return self.hosts.addrs

    def exec_prefix(self, i: int) -> list[str]:
        return self.hosts.exec_prefix(i)

    def set_names(self, table: dict[str, list[str]]) -> None:
        """Make every host resolve each name to exactly these addresses (in place)."""
        text = "127.0.0.1 localhost\n" + "".join(f"{a} {name}\n" for name, addrs in table.items() for a in addrs)
        for d in self._etc:
            # Truncate and write the same inode (a rename would leave the bind on the old
            # file); a lookup in between finds the name missing, which the resolver rides out.
            (d / "hosts").write_text(text)

    def multicast_dropped(self) -> int:
        """Packets the bridge's no-multicast rule has dropped so far."""
        out = self.hosts.bridge_exec("nft", "-j", "list", "table", "bridge", self.table).stdout
        for item in json.loads(out).get("nftables", []):
            for expr in item.get("rule", {}).get("expr", []):
                if "counter" in expr:
                    return int(expr["counter"]["packets"])
        return 0

    def destroy(self) -> None:
        self.hosts.destroy()
        for d in self._etc:
            shutil.rmtree(d, ignore_errors=True)
