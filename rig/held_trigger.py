"""A rig's trigger that a user may stop and start while the rig runs."""

from __future__ import annotations

import threading
from typing import Any

from rigsync.drivers.base import DeviceStateError, DeviceTimeout, Trigger


class HeldTrigger:
    """A rig's trigger that a user may stop and start again while the rig runs
    (``PATCH /rigs/{rig}/trigger {"running": false}``).

    The runtime's trigger thread reopens and restarts a trigger that stops
    on its own (a device that went away), so stopping the device itself would
    last one retry. This wrapper stops the device and, while held, answers
    the runtime's reads with a timeout and its restarts with nothing; every
    other attribute is the device's own."""

    def __init__(self, inner: Trigger) -> None:
        self._inner = inner
        self.name = inner.name
        self._released = threading.Event()
        self._released.set()

    @property
    def inner(self) -> Trigger:
        return self._inner

    @property
    def held(self) -> bool:
        return not self._released.is_set()

    @property
    def rate_hz(self) -> float:
        return self._inner.rate_hz

    def open(self) -> None:
        self._inner.open()

    def close(self) -> None:
        self._inner.close()

    def start(self) -> None:
        if not self.held:
            self._inner.start()

    def stop(self) -> None:
        self._inner.stop()

    def hold(self) -> None:
        """Stop pulsing until :meth:`release`."""
        self._released.clear()
        self._inner.stop()

    def release(self) -> None:
        """Pulse again (at once where the device is open; else when the
        runtime next opens it)."""
        self._released.set()
        if getattr(self._inner, "is_open", False):
            self._inner.start()

    def read_pulse(self, timeout: float) -> Any:
        if self.held:
            self._released.wait(timeout)
            raise DeviceTimeout(self.name, "stopped by request (PATCH trigger running: true)")
        try:
            return self._inner.read_pulse(timeout)
        except DeviceStateError:
            if self.held:  # held while this read waited
                raise DeviceTimeout(self.name, "stopped by request") from None
            raise

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._inner, attr)
