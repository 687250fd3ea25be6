"""One rover: its state, its books, its control loop, its tasks (see ``rover.rover``).

``Rover`` puts the parts together; ``main`` is the ``rover-agent run`` process around it.
"""

from ..vocabulary import NO_FIX
from .main import make_driver
from .rover import ChangeResult, Rover

__all__ = ["NO_FIX", "ChangeResult", "Rover", "make_driver"]
