"""Sinks for the tests, written against the contract alone: they import
nothing of rigsync. The tests register them as built-in kinds."""

from __future__ import annotations

import threading
from typing import Any

#: every sink made, by its ``key`` option, for the test to look into
MADE: dict[str, Any] = {}


class Collect:
    """Keeps what it gets, in order: ("result", seq, stamp_ns), ("settings",
    dict), ("health", dict); and on which thread, and whether it was closed."""

    def __init__(self, rig: str, options: dict[str, Any]) -> None:
        self.rig = rig
        self.options = options
        self.events: list[tuple[Any, ...]] = []
        self.threads: set[str] = set()
        self.closed = threading.Event()
        self.lock = threading.Lock()
        self.every = int(options.get("fail_every", 0))
        self.gate = threading.Event()
        if not options.get("hold", False):
            self.gate.set()
        self.n = 0
        MADE[options["key"]] = self

    def write(self, result: Any) -> None:
        self.gate.wait()
        self.threads.add(threading.current_thread().name)
        self.n += 1
        with self.lock:
            self.events.append(("result", result.seq, result.stamp_ns, result.depth.shape))
        if self.every and self.n % self.every == 0:
            raise RuntimeError(f"result {self.n} refused")

    def write_settings(self, settings: dict[str, Any]) -> None:
        with self.lock:
            self.events.append(("settings", settings))

    def write_health(self, health: dict[str, Any]) -> None:
        with self.lock:
            self.events.append(("health", health))

    def close(self) -> None:
        self.threads.add(threading.current_thread().name)
        self.closed.set()

    def seqs(self) -> list[int]:
        with self.lock:
            return [e[1] for e in self.events if e[0] == "result"]

    def kinds(self) -> list[str]:
        with self.lock:
            return [e[0] for e in self.events]


def collect(rig: str, options: dict[str, Any]) -> Collect:
    return Collect(rig, options)


def broken(rig: str, options: dict[str, Any]) -> Any:
    raise OSError(f"cannot open {options.get('path')!r} for rig {rig}")
