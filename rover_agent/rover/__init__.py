"""One rover: its state, its books, its control loop, its tasks (see ``rover.rover``).

``Rover`` puts the parts together; ``main`` is the ``rover-agent run`` process around it.
"""

from .main import make_driver
from .rover import ChangeResult, Rover
from .swarm_link import NO_FIX

__all__ = ["NO_FIX", "ChangeResult", "Rover", "make_driver"]
