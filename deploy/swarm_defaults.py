"""What the swarm renderers (docker/make_compose.py, deploy/kubernetes/make_manifests.py) take
from the package without importing it, so they run where only Python is installed: the
default field of ``rover_agent.config`` (SW and NE corners, degrees), which a test holds to
the package's own.
"""

from __future__ import annotations

SW = (40.0800, -88.2200)
NE = (40.0810807, -88.2176551)
