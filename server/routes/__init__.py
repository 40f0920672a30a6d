"""The HTTP API, one router per area: the service itself, the rigs, each
rig's newest results, its health, and the Prometheus metrics."""

from .data import router as data
from .health import router as health
from .metrics import router as metrics
from .rigs import router as rigs
from .service import router as service

__all__ = ["data", "health", "metrics", "rigs", "service"]
