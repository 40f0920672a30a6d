"""Sinks: every output of a rig's processed results goes through one interface.

A sink is any object with ``write(result)`` and ``close()``; it imports
nothing of rigsync (``docs/plugins.md`` is the contract). A rig's config
lists its sinks, ``sinks: [{kind: NAME, ...options}]``; ``kind`` names a
factory of entry-point group :data:`ENTRY_POINT_GROUP` (or a built-in one),
called as ``factory(rig_name, options)``.

Each sink runs behind a :class:`SinkRunner`: a thread of its own and a
bounded queue. The rig's publishing thread only puts a reference on the
queue, so a slow sink loses its oldest results (counted) and never slows
the rig or another sink, and a sink whose ``write`` raises is counted (shown
in ``GET /rigs/{rig}``) and keeps getting results. Results reach a sink in
trigger order. Beside results a sink may take, if it defines them:

- ``write_settings(settings: dict)``: the settings in force (cameras,
  trigger, matcher, ROI, scan, calibration), when the rig starts and after
  every change;
- ``write_health(health: dict)``: a health snapshot, once a second;
- ``write_obstacles(report)``: each obstacle report as clustering makes it;
- ``write_odometry(pose)``: each pose the rig's odometry tracks (with
  ``odometry.enabled``).

They are queued with the results, in the order they happened.

The service's own outputs (the newest-result store the HTTP routes read, the
WebSocket hub) are sinks too, run ``inline`` on the publishing thread: each
``write`` only swaps or queues a reference.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from rigsync.drivers.families import PluginTable

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "rigsync.sinks"

#: sinks that ship with rigsync, ``module:attribute`` of their factory
BUILTIN: dict[str, str] = {
    "udp": "rigsync.rig.outputs:udp_sink",
    "mcap": "rigsync.rig.recording:mcap_sink",
    "ros2": "rigsync.rig.ros2_sink:ros2_sink",
    "zenoh": "rigsync.rig.zenoh_sink:zenoh_sink",
}

#: keys of a ``sinks:`` entry that are rigsync's, not the sink's options
RESERVED = ("kind", "name", "queue_size")

DEFAULT_QUEUE = 64  # items a sink may fall behind before it loses the oldest result

#: what a runner hands its sink: the method's name and what its queue item holds
METHODS = ("write", "write_settings", "write_health", "write_obstacles", "write_odometry")


@runtime_checkable
class Sink(Protocol):
    """What a sink factory returns."""

    def write(self, result: Any) -> None: ...

    def close(self) -> None: ...


SinkFactory = Callable[[str, dict[str, Any]], Sink]


_table = PluginTable(ENTRY_POINT_GROUP, BUILTIN)


def sink_kinds() -> list[str]:
    """Every sink kind a config may name: the built-in ones and those of
    installed packages (their entry points, not yet loaded)."""
    return _table.names()


def sink_factory(kind: str) -> SinkFactory:
    """The factory of ``kind``; ``LookupError`` naming the kinds there are."""
    factory = _table.get(kind)
    if factory is None:
        raise LookupError(
            f"no sink kind {kind!r} (installed: {', '.join(sink_kinds()) or 'none'}; a sink "
            f"package registers one under entry-point group {ENTRY_POINT_GROUP!r})"
        )
    return factory


@dataclass
class _Item:
    method: str
    payload: Any


class SinkRunner:
    """One sink of one rig: its queue, its thread and its books.

    ``inline``: call the sink on the offering thread instead (the service's
    own sinks, whose ``write`` only swaps a reference). Counters:
    ``offered`` results, ``written`` (``write`` returned), ``dropped`` (lost
    from a full queue), ``errors`` (any method raised) and the last error."""

    JOIN_S = 5.0  # a stop waits this long for a sink to drain its queue and close

    def __init__(
        self,
        rig: str,
        name: str,
        kind: str,
        sink: Any,
        *,
        queue_size: int = DEFAULT_QUEUE,
        inline: bool = False,
    ) -> None:
        self.rig = rig
        self.name = name
        self.kind = kind
        self.sink = sink
        self.inline = inline
        self.queue_size = max(1, int(queue_size))
        self.offered = 0
        self.written = 0
        self.dropped = 0
        self.errors = 0
        self.last_error: str | None = None
        self.last_error_at: float | None = None  # wall-clock seconds
        self.closed = False
        self._takes = {m for m in METHODS if callable(getattr(sink, m, None))}
        if callable(getattr(sink, "attach_books", None)):
            sink.attach_books(self.books)  # a sink that reports its own drops (mcap)
        self._queue: deque[_Item] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._lock = threading.Lock()  # the counters, for an inline sink's offering threads
        self._thread: threading.Thread | None = None
        if not inline:
            self._thread = threading.Thread(
                target=self._run, name=f"{rig}-sink-{name}", daemon=True
            )
            self._thread.start()

    def books(self) -> dict[str, int]:
        """The counters: offered, written, dropped, errors."""
        with self._lock:
            return {
                "offered": self.offered,
                "written": self.written,
                "dropped": self.dropped,
                "errors": self.errors,
            }

    @classmethod
    def failed(cls, rig: str, name: str, kind: str, error: str) -> SinkRunner:
        """A sink whose factory failed: listed with its error, given nothing."""
        runner = cls(rig, name, kind, None, inline=True)
        runner.errors, runner.last_error, runner.last_error_at = 1, error, time.time()
        runner.closed = True
        return runner

    @property
    def spans_runs(self) -> bool:
        """Whether the sink lives over its rig's stops and starts (a ROS 2 node
        stays on the graph, to say the rig stopped and to take a start)."""
        return bool(getattr(self.sink, "spans_runs", False)) and not self.closed

    def takes(self, method: str) -> bool:
        """Whether the sink defines ``method`` (``write_settings``, ...)."""
        return method in self._takes and not self.closed

    # -- the offering side (the rig's threads) --------------------------------------
    def offer(self, method: str, payload: Any) -> None:
        """Hand ``payload`` to the sink's ``method``; never waits (inline
        sinks are called here and must be quick)."""
        if not self.takes(method):
            return
        if method == "write":
            with self._lock:
                self.offered += 1
        if self.inline:
            self._call(_Item(method, payload))
            return
        with self._cond:
            if self._closing:
                return
            if len(self._queue) >= self.queue_size:
                self._drop_oldest()
            self._queue.append(_Item(method, payload))
            self._cond.notify()

    def _drop_oldest(self) -> None:
        """Lose the oldest result (settings, health and obstacle reports are
        few and small; they go only when the queue holds nothing else)."""
        for i, item in enumerate(self._queue):
            if item.method == "write":
                del self._queue[i]
                with self._lock:
                    self.dropped += 1
                return
        self._queue.popleft()

    # -- the sink's side -----------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    break
                item = self._queue.popleft()
            self._call(item)
        self._close_sink()

    def _call(self, item: _Item) -> None:
        try:
            getattr(self.sink, item.method)(item.payload)
        except Exception as exc:
            self._record(item.method, exc)
        else:
            if item.method == "write":
                with self._lock:
                    self.written += 1

    def _record(self, method: str, exc: BaseException) -> None:
        with self._lock:
            self.errors += 1
            first = self.errors == 1
            self.last_error = f"{method}: {type(exc).__name__}: {exc}"
            self.last_error_at = time.time()
        if first:  # the first with its stack; the rest are counted
            log.error("rig %s: sink %s: %s", self.rig, self.name, self.last_error, exc_info=exc)
        else:
            log.debug("rig %s: sink %s: %s", self.rig, self.name, self.last_error)

    def _close_sink(self) -> None:
        try:
            self.sink.close()
        except Exception as exc:
            self._record("close", exc)
        self.closed = True

    def close(self, timeout: float | None = None) -> bool:
        """Let the sink write what is queued, then call its ``close()`` (on
        its own thread); True when it was closed within ``timeout``."""
        if self.closed:
            return True
        if self._thread is None:
            self._close_sink()
            return True
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(self.JOIN_S if timeout is None else timeout)
        if self._thread.is_alive():
            log.warning("rig %s: sink %s did not close within its time", self.rig, self.name)
            return False
        return True

    def status(self) -> dict[str, Any]:
        """The sink's books, as ``GET /rigs/{rig}`` shows them."""
        with self._lock:
            return {
                "name": self.name,
                "kind": self.kind,
                "offered": self.offered,
                "written": self.written,
                "dropped": self.dropped,
                "queued": len(self._queue),
                "errors": self.errors,
                "last_error": self.last_error,
                "last_error_at": self.last_error_at,
                "closed": self.closed,
            }


def entry_key(entry: Mapping[str, Any]) -> str:
    """One ``sinks:`` entry as a key: the same entry, the same key."""
    return json.dumps(entry, sort_keys=True, default=str)


def open_sinks(
    rig: str, entries: Sequence[Mapping[str, Any]], kept: Mapping[str, SinkRunner] | None = None
) -> list[SinkRunner]:
    """A runner for each ``sinks:`` entry of rig ``rig``; ``kept``: runners of
    sinks that span the rig's runs (``spans_runs``, a ROS 2 node), by
    :func:`entry_key`, taken again for the same entry instead of a new one.
    A sink that cannot be built is listed, failed, with the reason; the
    others run."""
    runners = []
    taken: dict[str, int] = {}
    for entry in entries:
        kind = str(entry["kind"])
        base = str(entry.get("name") or kind)
        taken[base] = taken.get(base, 0) + 1
        name = base if taken[base] == 1 else f"{base}-{taken[base]}"
        again = (kept or {}).get(entry_key(entry))
        if again is not None and not again.closed:
            runners.append(again)
            continue
        options = {k: v for k, v in entry.items() if k not in RESERVED}
        try:
            sink = sink_factory(kind)(rig, options)
            for method in ("write", "close"):
                if not callable(getattr(sink, method, None)):
                    raise TypeError(
                        f"the {kind!r} factory returned {sink!r}, which has no {method}()"
                    )
        except Exception as exc:
            log.error(
                "rig %s: sink %s (%s) cannot start: %s: %s",
                rig,
                name,
                kind,
                type(exc).__name__,
                exc,
            )
            runners.append(
                SinkRunner.failed(rig, name, kind, f"cannot start: {type(exc).__name__}: {exc}")
            )
            continue
        queue = int(entry.get("queue_size") or DEFAULT_QUEUE)
        runners.append(SinkRunner(rig, name, kind, sink, queue_size=queue))
    return runners
