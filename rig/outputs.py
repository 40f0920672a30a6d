"""The sinks that ship with rigsync: the newest-result store that the HTTP
routes read, and obstacle reports over UDP (``sinks: [{kind: udp, address:
"host:port"}]``, or a rig's ``obstacles.udp``)."""

from __future__ import annotations

import threading
from typing import Any

from rigsync.depth.obstacles import UdpNotifier

from .result import RigResult


class LatestStore:
    """The newest result of a rig, for any number of readers: a reference
    swapped on the publishing thread (run inline), read without a copy."""

    def __init__(self) -> None:
        self._latest: RigResult | None = None
        self._new = threading.Condition()

    @property
    def latest(self) -> RigResult | None:
        return self._latest

    def write(self, result: RigResult) -> None:
        with self._new:
            self._latest = result
            self._new.notify_all()

    def wait(self, after_seq: int | None, timeout: float) -> RigResult | None:
        """The newest result later than ``after_seq``, waiting up to ``timeout``."""
        with self._new:
            self._new.wait_for(
                lambda: (
                    self._latest is not None and (after_seq is None or self._latest.seq > after_seq)
                ),
                timeout=timeout,
            )
            return self._latest

    def close(self) -> None:
        """The newest result stays readable after the rig stops."""


class UdpObstacleSink:
    """Each obstacle report of a rig as one JSON datagram to ``address``
    (``host:port``), fire and forget (:class:`~rigsync.depth.obstacles.UdpNotifier`)."""

    def __init__(self, rig: str, address: str) -> None:
        host, sep, port = str(address).rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"address: must be host:port, got {address!r}")
        self.rig = rig
        self.notifier = UdpNotifier(host, int(port))

    def write(self, result: Any) -> None:
        """Results go out as obstacle reports alone."""

    def write_obstacles(self, report: Any) -> None:
        self.notifier.send(self.rig, report.stamp_ns, report.obstacles)

    def close(self) -> None:
        self.notifier.close()


def udp_sink(rig: str, options: dict[str, Any]) -> UdpObstacleSink:
    unknown = set(options) - {"address"}
    if unknown or "address" not in options:
        raise ValueError(
            f"a udp sink takes address: host:port, got {', '.join(sorted(options)) or 'nothing'}"
        )
    return UdpObstacleSink(rig, options["address"])
