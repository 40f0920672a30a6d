"""Fan-out of each rig's newest result to any number of streaming clients.

A rig publishes a pair on its own publishing thread, in trigger order. That
thread must never wait for a client: a WebSocket whose reader stopped reading,
or an MJPEG viewer on a slow link, would otherwise hold the rig up and, through
it, every other client. So the rig's publish callback does only this: it puts
a *reference* to the new result on each subscriber's small bounded queue
(dropping the oldest when the queue is full, and counting the drop for that
client and for the rig) and, at most once until the event loop has caught up,
asks the loop to wake the subscribers. Each client then consumes its own queue
in its own asyncio task, at its own pace.

Encoding (the JSON of a scan, the JPEG of an image) happens in the client's
task, through a small per-rig cache keyed by the pair, so the same result is
encoded once however many clients want it, and never in the rig's threads.
JPEG encoding runs in a worker thread (OpenCV releases the GIL), so it does
not stall the event loop that serves everyone else.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from rigsync.rig.managed import ManagedRig, RigResult
from rigsync.rig.manager import RigManager

from .shutdown import Shutdown

log = logging.getLogger(__name__)

QUEUE_SIZE = 4  # pairs a client may fall behind before it loses the oldest


@dataclass(eq=False)
class Subscriber:
    """One streaming client of one rig: its bounded queue of pending results
    and what it has lost. ``every`` keeps every n-th published pair (a client's
    decimation), so the queue holds only pairs the client wants and a drop is
    a wanted pair that was lost."""

    rig: str
    kind: str  # "ws" or "mjpeg": for the log and the client list
    size: int = QUEUE_SIZE
    every: int = 1
    id: int = 0
    offered: int = 0  # pairs published while subscribed
    queued: int = 0  # pairs put on the queue (after decimation)
    dropped: int = 0  # queued pairs lost because the client was behind
    delivered: int = 0  # taken off the queue by the client's task
    since: float = field(default_factory=time.time)  # wall clock of subscribing
    #: wants no pairs now (a WebSocket client of the health topic alone): nothing is
    #: queued for it, so nothing it never asked for counts as lost
    paused: bool = False
    _queue: deque[RigResult] = field(default_factory=deque)
    _ready: asyncio.Event = field(default_factory=asyncio.Event)
    #: the service is stopping: nothing more comes, :meth:`get` ends the stream
    ended: bool = False

    def pending(self) -> int:
        return len(self._queue)

    async def get(self, lock: threading.Lock) -> RigResult:
        """The oldest pending result, waiting for one; :class:`StreamEnded`
        once the service stops."""
        while True:
            with lock:
                if self.ended:
                    raise StreamEnded(self.rig)
                if self._queue:
                    return self._queue.popleft()
                self._ready.clear()
            await self._ready.wait()


class StreamEnded(LookupError):
    """The service is stopping: a streaming client's stream ends (as it does
    when its rig is removed)."""


class RigStream:
    """The subscribers of one rig, fed from the rig's publish callback."""

    def __init__(self, rig: ManagedRig) -> None:
        self.rig = rig
        self.name = rig.name
        self.ended = False  # the service is stopping (:meth:`end`)
        self._lock = threading.Lock()  # subscribers and their queues
        self._subs: list[Subscriber] = []
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake_pending = False
        self.dropped_total = 0  # over every client this rig ever had
        self.delivered_total = 0
        self._cache: OrderedDict[tuple[object, ...], asyncio.Future[Any]] = OrderedDict()
        rig.attach("websocket", self)

    # -- the rig's publishing thread (this hub is an inline sink of the rig) ----------
    def close(self) -> None:
        """The rig is gone: nothing more comes (clients end on their own)."""

    def end(self) -> None:
        """The service is stopping: every client's stream ends now (from any thread)."""
        with self._lock:
            self.ended = True
            for sub in self._subs:
                sub.ended = True
            loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop has closed already
                loop.call_soon_threadsafe(self._wake_all)

    def _wake_all(self) -> None:
        with self._lock:
            subs = list(self._subs)
        for sub in subs:
            sub._ready.set()

    def write(self, latest: RigResult) -> None:
        """Quick and non-blocking: references onto bounded queues, one wake-up."""
        with self._lock:
            if not self._subs:
                return
            for sub in self._subs:
                if sub.paused:
                    continue
                sub.offered += 1
                if sub.offered % sub.every:
                    continue
                if len(sub._queue) >= sub.size:
                    sub._queue.popleft()
                    sub.dropped += 1
                    self.dropped_total += 1
                sub._queue.append(latest)
                sub.queued += 1
            wake = not self._wake_pending and self._loop is not None
            self._wake_pending = self._wake_pending or wake
            loop = self._loop
        if wake and loop is not None:
            try:
                loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # the loop has closed: the service is stopping
                with self._lock:
                    self._wake_pending = False

    # -- the event loop -------------------------------------------------------------
    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
            subs = [s for s in self._subs if s._queue]
        for sub in subs:
            sub._ready.set()

    def pause(self, sub: Subscriber, paused: bool) -> None:
        """Stop (or start again) queueing pairs for ``sub``; what was queued goes."""
        if sub.paused == paused:
            return
        with self._lock:
            sub.paused = paused
            if paused:
                sub._queue.clear()

    def subscribe(self, kind: str, every: int = 1, size: int = QUEUE_SIZE) -> Subscriber:
        """A new client's queue (called on the event loop)."""
        if every < 1 or size < 1:
            raise ValueError(f"every and size must be at least 1, got {every} and {size}")
        sub = Subscriber(self.name, kind, size=size, every=every, id=next(self._ids))
        with self._lock:
            sub.ended = self.ended
            self._loop = asyncio.get_running_loop()
            self._subs.append(sub)
        log.debug("rig %s: %s client %d subscribed", self.name, kind, sub.id)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
        log.debug(
            "rig %s: %s client %d left (%d queued, %d dropped)",
            self.name,
            sub.kind,
            sub.id,
            sub.queued,
            sub.dropped,
        )

    def set_every(self, sub: Subscriber, every: int) -> None:
        with self._lock:
            sub.every = every
            sub.offered = 0

    async def get(self, sub: Subscriber) -> RigResult:
        latest = await sub.get(self._lock)
        sub.delivered += 1
        self.delivered_total += 1
        return latest

    def clients(self) -> list[dict[str, object]]:
        with self._lock:
            return [
                {
                    "id": s.id,
                    "kind": s.kind,
                    "every": s.every,
                    "queued": s.queued,
                    "dropped": s.dropped,
                    "delivered": s.delivered,
                    "pending": len(s._queue),
                    "since": s.since,
                }
                for s in self._subs
            ]

    # -- encoding, once per result --------------------------------------------------
    CACHE_SIZE = 32  # encodings kept: a few pairs' worth of every view and topic

    async def encoded(self, key: tuple[object, ...], make: Callable[[], Awaitable[Any]]) -> Any:
        """``make()``'s value for ``key`` (e.g. ("jpeg", seq, view, quality)),
        computed by the first client that asks and awaited by the others."""
        fut = self._cache.get(key)
        if fut is None:
            fut = asyncio.get_running_loop().create_future()
            self._cache[key] = fut
            while len(self._cache) > self.CACHE_SIZE:
                self._cache.popitem(last=False)
            try:
                fut.set_result(await make())
            except BaseException as exc:
                self._cache.pop(key, None)
                fut.set_exception(exc)
                fut.exception()  # retrieved: the caller gets it raised below
                raise
            return fut.result()
        self._cache.move_to_end(key)
        return await asyncio.shield(fut)


class StreamHub:
    """The :class:`RigStream` of every rig of a manager, made on first use
    (so rigs added while the service runs stream too)."""

    def __init__(self, manager: RigManager, shutdown: Shutdown | None = None) -> None:
        self.manager = manager
        self._streams: dict[str, RigStream] = {}
        self._lock = threading.Lock()
        self._gone: dict[str, tuple[int, int]] = {}  # drops of rigs replaced or removed
        #: the service's stopping: every stream ends when it begins
        self.shutdown = shutdown or Shutdown()
        self.shutdown.on_begin.append(self._end)

    def _end(self) -> None:
        with self._lock:
            streams = list(self._streams.values())
        for stream in streams:
            stream.end()

    def stream(self, rig: ManagedRig) -> RigStream:
        with self._lock:
            found = self._streams.get(rig.name)
            if found is None or found.rig is not rig:
                if found is not None:  # the rig was replaced under the same name
                    dropped, delivered = self._gone.get(rig.name, (0, 0))
                    self._gone[rig.name] = (
                        dropped + found.dropped_total,
                        delivered + found.delivered_total,
                    )
                found = self._streams[rig.name] = RigStream(rig)
                if self.shutdown.begun:
                    found.end()
            return found

    def dropped_total(self, rig: str) -> int:
        """Results lost by the rig's streaming clients because they were behind,
        since the service started (a Prometheus counter's value)."""
        with self._lock:
            found = self._streams.get(rig)
            gone = self._gone.get(rig, (0, 0))[0]
        return gone + (found.dropped_total if found is not None else 0)

    def delivered_total(self, rig: str) -> int:
        """Results handed to the rig's streaming clients since the service started."""
        with self._lock:
            found = self._streams.get(rig)
            gone = self._gone.get(rig, (0, 0))[1]
        return gone + (found.delivered_total if found is not None else 0)

    def clients(self, rig: str) -> list[dict[str, object]]:
        """The rig's streaming clients now, with what each has queued and lost."""
        with self._lock:
            found = self._streams.get(rig)
        return found.clients() if found is not None else []


def hub_of(app: Any) -> StreamHub:
    """The app's stream hub (``app.state.streams``), made on first use."""
    hub = getattr(app.state, "streams", None)
    if hub is None:
        hub = app.state.streams = StreamHub(app.state.manager)
    return hub


def _bounded_ws_protocol() -> type | None:
    """uvicorn's WebSocket protocol with small send buffers.

    The hub drops a slow client's oldest pairs only once its sends block; with
    the kernel's send buffer autotuned (up to ``tcp_wmem``'s 4 MB) a reader that
    stops reading would first be sent seconds of pairs that it then reads
    late. A 64 kB kernel buffer and a 32 kB transport buffer keep that backlog
    to a few messages, so such a client soon gets the newest pairs instead."""
    try:
        from uvicorn.protocols.websockets.websockets_sansio_impl import (
            WebSocketsSansIOProtocol,
        )
    except ImportError:  # no websockets library: uvicorn's own choice stands
        return None
    import socket

    class BoundedWebSocketProtocol(WebSocketsSansIOProtocol):
        SNDBUF = 64 * 1024
        WRITE_HIGH = 32 * 1024

        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            sock = transport.get_extra_info("socket")
            if sock is not None:
                try:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.SNDBUF)
                except OSError as exc:
                    log.debug("cannot bound a WebSocket's send buffer: %s", exc)
            if isinstance(transport, asyncio.WriteTransport):
                transport.set_write_buffer_limits(high=self.WRITE_HIGH)
            super().connection_made(transport)

    return BoundedWebSocketProtocol


# ``uvicorn.run(app, ws=WS_PROTOCOL)`` (None: leave uvicorn's default)
WS_PROTOCOL = _bounded_ws_protocol()
