"""The HTTP API, one router per area: the service itself, the rigs, and each
rig's newest results."""

from .data import router as data
from .rigs import router as rigs
from .service import router as service

__all__ = ["data", "rigs", "service"]
