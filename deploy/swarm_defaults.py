"""What the swarm renderers (docker/make_compose.py, deploy/kubernetes/make_manifests.py) take
from the package without importing it, so they run where only Python is installed.

A test holds each value to the package's own: the default field of ``rover_agent.config`` and
the basis rule ``rover_agent.control.basis.modes_for_team``.
"""

from __future__ import annotations

import math

# The default field (SW and NE corners, degrees).
SW = (40.0800, -88.2200)
NE = (40.0810807, -88.2176551)

# What one STATE message carries (rover_agent.vocabulary.MAX_K).
MOST_MODES = 16


def modes_for_team(swarm_size: int) -> int:
    """Basis modes per axis every rover of a swarm of ``swarm_size`` shares: K = 2 floor(sqrt N) + 2,
    clipped to 10..16, so that no lattice the team can form hides from the metric."""
    return min(max(2 * math.isqrt(max(1, swarm_size)) + 2, 10), MOST_MODES)
