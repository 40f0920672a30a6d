"""The HTTP API, one router per area: the service itself, the rigs, each
rig's newest results, its health, the Prometheus metrics, managing rigs,
recording them, and the streams (MJPEG, WebSocket, server-sent events)."""

from .data import router as data
from .health import router as health
from .manage import router as manage
from .metrics import router as metrics
from .recording import router as recording
from .rigs import router as rigs
from .service import router as service
from .streams import router as streams

__all__ = ["data", "health", "manage", "metrics", "recording", "rigs", "service", "streams"]
