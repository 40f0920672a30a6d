"""The rig layer: a rig assembled from its config, run, watched and fanned out
to its outputs (sinks). The HTTP service and every command reach devices
through this package alone."""

from rigsync.drivers.base import now_ns
from rigsync.drivers.version import version

__all__ = ["now_ns", "version"]
