"""Target propagation across N local ``rover-agent run`` daemons, for the closing figures.

``python -m tests.swarm.measure_propagation -n 20 --rounds 3`` starts N daemons on loopback
multicast (sim driver, sealed gossip), gives a target to one of them through its inbox a few
times, and prints the median and max delay from its log line to every other daemon's.
Not a test: on a shared two-core machine the figure depends on what else runs.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from .conftest import Swarm, wait_for
from .test_swarm_daemons import give_target, lists_all, propagation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("-n", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--control-rate-hz", default="2")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        swarm = Swarm(Path(tmp))
        try:
            ids = [f"m{i}" for i in range(args.n)]
            rovers = [swarm.start(i, "--control-rate-hz", args.control_rate_hz, dropout_s=10.0) for i in ids]
            t0 = time.monotonic()
            swarm.wait_up(rovers, timeout=180.0)
            for d in rovers:
                wait_for(lambda d=d: lists_all(d, [i for i in ids if i != d.id]), 30.0, f"{d.id} listing all")
            print(f"{args.n} daemons up and listing each other after {time.monotonic() - t0:.1f} s")
            delays: list[float] = []
            for r in range(args.rounds):
                origin = rovers[(r * 7) % args.n]
                version = give_target(origin, f"m{r}", ("ne", "sw", "nw", "se")[r % 4])
                delays += propagation(version, origin, [d for d in rovers if d is not origin], 10.0)
                time.sleep(1.0)
            print(f"target propagation to {args.n} daemons over {len(delays)} adoptions: "
                  f"median {statistics.median(delays) * 1e3:.0f} ms, max {max(delays) * 1e3:.0f} ms")
        finally:
            swarm.close()


if __name__ == "__main__":
    main()
