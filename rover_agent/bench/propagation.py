"""Target propagation across N local ``rover-agent run`` daemons, for the closing figures.

``rover-agent bench --propagation 20 --rounds 3`` starts N daemons on loopback
multicast (sim driver, sealed gossip), gives a target to one of them through its inbox a few
times, and prints the median and max delay from its log line to every other daemon's.
Not a test: on a shared two-core machine the figure depends on what else runs.
"""

from __future__ import annotations

import functools
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..testing import Swarm, give_target, lists_all, propagation, wait_for


def figures(n: int = 20, rounds: int = 3, control_rate_hz: float = 2.0,
            say: Callable[[str], None] = print) -> dict[str, Any]:
    """The figures, each also told to ``say`` as a line as soon as it is known."""
    with tempfile.TemporaryDirectory() as tmp:
        swarm = Swarm(Path(tmp))
        try:
            ids = [f"m{i}" for i in range(n)]
            rovers = [swarm.start(i, "--control-rate-hz", f"{control_rate_hz:g}", dropout_s=10.0) for i in ids]
            t0 = time.monotonic()
            swarm.wait_up(rovers, timeout=180.0)
            for d in rovers:
                wait_for(functools.partial(lists_all, d, [i for i in ids if i != d.id]), 30.0, f"{d.id} listing all")
            up_s = time.monotonic() - t0
            say(f"{n} daemons up and listing each other after {up_s:.1f} s")
            delays: list[float] = []
            for r in range(rounds):
                origin = rovers[(r * 7) % n]
                version = give_target(origin, f"m{r}", ("ne", "sw", "nw", "se")[r % 4])
                delays += propagation(version, origin, [d for d in rovers if d is not origin], 10.0)
                time.sleep(1.0)
            say(f"target propagation to {n} daemons over {len(delays)} adoptions: "
                f"median {statistics.median(delays) * 1e3:.0f} ms, max {max(delays) * 1e3:.0f} ms")
        finally:
            swarm.close()
    return {"rovers": n, "listing_each_other_s": round(up_s, 1), "adoptions": len(delays),
            "median_ms": round(statistics.median(delays) * 1e3, 1), "max_ms": round(max(delays) * 1e3, 1)}
