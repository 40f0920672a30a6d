"""The service's rigs by name: added, removed, started and stopped together."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

from .config import ConfigFile, _RigBase
from .managed import ManagedRig

log = logging.getLogger(__name__)


def make_rig(config: _RigBase, wall_offset_ns: int) -> ManagedRig:
    """The rig of ``config``: run here, or by an agent elsewhere (``kind: remote``)."""
    if config.kind == "remote":
        from .remote import RemoteRig

        return RemoteRig(config, wall_offset_ns)
    return ManagedRig(config, wall_offset_ns)


class RigManager:
    """The service's rigs by name. Rigs may be added and removed while the
    service runs; :attr:`rigs` is replaced, never changed in place, so a
    reader iterating it (the metrics, a listing) never sees it change.
    ``config_path``: the file the rigs came from, where ``?persist=true``
    writes changes back (None: the built-in config, nothing to write)."""

    def __init__(self, config: ConfigFile, config_path: Path | str | None = None) -> None:
        self.config = config
        self.config_path = Path(config_path) if config_path is not None else None
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self.rigs: dict[str, ManagedRig] = {
            rig.name: make_rig(rig, self.wall_offset_ns) for rig in config.rigs
        }
        self.started_at = time.monotonic()
        self._started = False
        self._lock = threading.Lock()
        #: called with each rig added while the service runs (metrics hook it)
        self.on_added: list[Callable[[ManagedRig], None]] = []
        #: called with the name of each rig removed
        self.on_removed: list[Callable[[str], None]] = []

    def start(self) -> None:
        self._started = True
        for rig in self.rigs.values():
            rig.start()

    def stop(self) -> None:
        """Stop every rig; recordings under way end, their files closed whole."""
        self._started = False
        for rig in self.rigs.values():
            rig.stop()
            rig.end_recording()

    def get(self, name: str) -> ManagedRig | None:
        return self.rigs.get(name)

    def add(self, config: _RigBase, start: bool = True) -> ManagedRig:
        """Add a rig (started when the service runs and ``start``);
        ``KeyError`` when its name is taken."""
        with self._lock:
            if config.name in self.rigs:
                raise KeyError(config.name)
            rig = make_rig(config, self.wall_offset_ns)
            # the hooks before the rig is listed: a reader of rigs (the metrics'
            # sampler) finds what the hooks made for it (its histograms)
            for hook in self.on_added:
                hook(rig)
            self.rigs = {**self.rigs, config.name: rig}
        if start and self._started:
            rig.start()
        log.info("rig %s: added", config.name)
        return rig

    def remove(self, name: str) -> ManagedRig:
        """Stop a rig and forget it; ``KeyError`` when there is none."""
        with self._lock:
            rig = self.rigs[name]
            self.rigs = {k: v for k, v in self.rigs.items() if k != name}
        rig.close()
        for hook in self.on_removed:
            hook(name)
        log.info("rig %s: removed", name)
        return rig
