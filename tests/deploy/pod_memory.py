"""What the kernel charges each container for memory, the figure Kubernetes sizes and limits by.

A process's resident set (RSS) counts every page it maps, the shared libraries included, so
thirty daemons' RSS counts the same library pages thirty times. The kubelet puts each
container in a memory cgroup of its own and goes by what that cgroup is charged: a page is
charged to the cgroup of the process that first brought it in, once, however many processes
map it afterwards. A container's memory limit (the OOM killer) counts ``usage``; the kubelet's
working set, the figure it reports and evicts by, is usage minus the inactive file pages.

``PodCgroups`` makes one memory cgroup per container under this process's own (cgroup v1's
memory hierarchy or, on the unified v2 one, under the nearest cgroup that hands the memory
controller on), moves a child process into it before it runs, and reads both figures (tried
on a v1 host; a v2 node accounts some kernel and socket memory differently).
``drop_page_cache`` empties the page cache first, so that the first containers started fault
the libraries in and are charged for them, as the first pod on a fresh node is. The measuring process keeps its own libraries mapped, so the pages it shares
with the rovers (the interpreter, numpy) stay charged to it: the first pod's figure is a lower
bound by those.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

CGROUP_ROOT = Path("/sys/fs/cgroup")


class CgroupUnavailable(RuntimeError):
    """No memory cgroup can be made here (no memory controller, or not allowed)."""


@dataclass(frozen=True)
class Charge:
    """One cgroup's memory in bytes: ``usage`` all charged pages, ``working_set`` the kubelet's."""

    usage: int
    working_set: int


def _own_memory_cgroup() -> tuple[Path, int]:
    """This process's memory cgroup directory and the hierarchy's version (1 or 2)."""
    lines = [line.split(":", 2) for line in Path("/proc/self/cgroup").read_text().splitlines()]
    for _, controllers, path in lines:
        if "memory" in controllers.split(",") and (CGROUP_ROOT / "memory" / "memory.usage_in_bytes").exists():
            return CGROUP_ROOT / "memory" / path.lstrip("/"), 1
    for hierarchy, _, path in lines:
        if hierarchy != "0":
            continue
        for mount in (CGROUP_ROOT, CGROUP_ROOT / "unified"):
            listing = mount / "cgroup.controllers"
            if listing.exists() and "memory" in listing.read_text().split():
                return mount / path.lstrip("/"), 2
    raise CgroupUnavailable("no memory cgroup hierarchy is mounted")


class PodCgroups:
    """Memory cgroups of the containers of one measurement, removed again by ``close``."""

    def __init__(self, prefix: str) -> None:
        own, self.version = _own_memory_cgroup()
        base = own if self.version == 1 else _v2_base(own)
        self.parent = base / prefix
        try:
            self.parent.mkdir(exist_ok=True)
            if self.version == 2:
                # Children get the memory controller only through their parent's subtree_control.
                (self.parent / "cgroup.subtree_control").write_text("+memory")
        except OSError as exc:
            with contextlib.suppress(OSError):
                self.parent.rmdir()
            raise CgroupUnavailable(f"cannot make a memory cgroup under {base}: {exc.strerror or exc}") from None
        self._made: list[Path] = []

    def make(self, name: str) -> Path:
        path = self.parent / name
        path.mkdir()
        self._made.append(path)
        return path

    @staticmethod
    def enter(path: Path) -> Callable[[], None]:
        """A ``preexec_fn`` that moves the child into ``path`` before it execs, so every page
        it ever touches is charged there."""
        procs = path / "cgroup.procs"

        def move() -> None:
            procs.write_text(str(os.getpid()))

        return move

    def charge(self, path: Path) -> Charge:
        stat = dict(line.split() for line in (path / "memory.stat").read_text().splitlines())
        if self.version == 1:
            usage = int((path / "memory.usage_in_bytes").read_text())
            inactive = int(stat.get("total_inactive_file", stat.get("inactive_file", "0")))
        else:
            usage = int((path / "memory.current").read_text())
            inactive = int(stat.get("inactive_file", "0"))
        return Charge(usage, max(0, usage - inactive))

    def close(self, wait_s: float = 2.0) -> None:
        """Remove the cgroups. A process still in one (a child's child that outlived it, such
        as an orphaned mavsdk_server) is killed first; a cgroup that cannot be removed within
        ``wait_s`` is reported, since nothing else would ever remove it."""
        deadline = time.monotonic() + wait_s
        for path in [*reversed(self._made), self.parent]:
            while True:
                try:
                    path.rmdir()
                    break
                except FileNotFoundError:
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        print(f"pod_memory: could not remove {path}", file=sys.stderr)
                        break
                    _kill_members(path)
                    time.sleep(0.05)
        self._made.clear()


def _v2_base(own: Path) -> Path:
    """Where a v2 measurement's cgroups can go: the nearest cgroup from ``own`` up whose
    children may have the memory controller. A cgroup with processes of its own (this one's)
    cannot hand controllers to children, so the pods are made beside it, further up."""
    for path in (own, *own.parents):
        control = path / "cgroup.subtree_control"
        if control.exists() and "memory" in control.read_text().split():
            return path
        if (path / "cgroup.controllers").exists() and not (path.parent / "cgroup.controllers").exists():
            return path  # the hierarchy's root
    raise CgroupUnavailable(f"no cgroup above {own} hands the memory controller on")


def _kill_members(path: Path) -> None:
    for pid in (path / "cgroup.procs").read_text().split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


def drop_page_cache() -> None:
    """Write back and drop the clean page cache (root only), so the next processes fault in the
    libraries again and their cgroups are charged for them."""
    os.sync()
    Path("/proc/sys/vm/drop_caches").write_text("1")
