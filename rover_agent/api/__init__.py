"""The operator API: REST, the operator websocket, Prometheus metrics, the static web UI.

``create_app(rover, token=...)`` builds the FastAPI app around one rover;
``serve(app, host, port)`` runs it as one task of the daemon's event loop;
``attach(rover)`` does both from the rover's config.
"""

from ..config_types import parse_detection_rules as parse_rules
from .app import create_app
from .server import attach, serve
from .settings import ApiSettings, check_bind

__all__ = ["ApiSettings", "attach", "check_bind", "create_app", "parse_rules", "serve"]
