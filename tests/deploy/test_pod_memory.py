"""The pod memory figure the footprint measurement reports: what a container's cgroup is charged.

A child that touches 48 MiB of its own must be charged at least that, and less than its RSS:
the interpreter's pages it maps were brought in before it (by this test's own process), and
are not charged to it again (the reason the figure is not RSS). Skipped where no memory
cgroup can be made (no hierarchy, not root).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

from tests.deploy.pod_memory import CgroupUnavailable, PodCgroups

MIB = 2**20
HOLD = 48  # MiB a child allocates and touches
CHILD = f"""
import sys
block = bytearray({HOLD} * {MIB})
for i in range(0, len(block), 4096):
    block[i] = 1
print("ready", flush=True)
sys.stdin.read()
"""


@pytest.fixture
def pods() -> Iterator[PodCgroups]:
    try:
        cgroups = PodCgroups(f"rover-test-pods-{os.getpid()}")
    except CgroupUnavailable as exc:
        pytest.skip(str(exc))
    try:
        yield cgroups
    finally:
        cgroups.close()


def _start(pods: PodCgroups, name: str) -> subprocess.Popen[str]:
    path = pods.make(name)
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                             preexec_fn=PodCgroups.enter(path))
    assert child.stdout is not None and child.stdout.readline().strip() == "ready"
    return child


def _rss_bytes(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def test_a_container_is_charged_its_own_pages_and_not_those_already_in_memory(pods: PodCgroups) -> None:
    children: list[subprocess.Popen[str]] = []
    try:
        for name in ("first", "second"):
            children.append(_start(pods, name))
        charges = [pods.charge(pods.parent / name) for name in ("first", "second")]
        rss = [_rss_bytes(p.pid) for p in children]
        print("charged MiB", [round(c.usage / MIB, 1) for c in charges], "working set MiB",
              [round(c.working_set / MIB, 1) for c in charges], "RSS MiB", [round(r / MIB, 1) for r in rss])
        for charge, resident in zip(charges, rss):
            assert charge.usage >= HOLD * MIB
            assert HOLD * MIB <= charge.working_set <= charge.usage
            # The interpreter's pages, in memory before either child mapped them, are in each
            # child's RSS but charged to whoever brought them in.
            assert charge.usage < resident
    finally:
        for child in children:
            child.communicate("")
