"""The service's stopping, as every open stream and long poll sees it.

uvicorn, told to stop, waits for open connections to finish before it runs the
app's shutdown, and an MJPEG stream, an event stream or a long poll does not
finish by itself: it waited out the graceful timeout and was then cancelled,
with tracebacks and a 500 for the long poll.  ``rigsync serve`` calls
:meth:`Shutdown.begin` from the signal handler instead, before uvicorn starts
waiting; every wait of a stream or long poll goes through :meth:`Shutdown.until`,
so each ends at once: a stream's body ends cleanly and a long poll answers 503.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Awaitable, Callable
from typing import TypeVar

T = TypeVar("T")

__all__ = ["ServiceStopping", "Shutdown"]


class ServiceStopping(Exception):
    """The service began to stop while a client waited."""


class Shutdown:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []
        self.begun = False
        #: called once by :meth:`begin` (the stream hub ends its clients' streams)
        self.on_begin: list[Callable[[], None]] = []

    def begin(self) -> None:
        """From any thread (a signal handler too): wakes every waiter, on its loop."""
        with self._lock:
            if self.begun:
                return
            self.begun = True
            waiters = list(self._waiters)
        for loop, event in waiters:
            with contextlib.suppress(RuntimeError):  # a loop already closed
                loop.call_soon_threadsafe(event.set)
        for call in self.on_begin:
            call()

    def _event(self) -> asyncio.Event:
        loop = asyncio.get_running_loop()
        with self._lock:
            for known, event in self._waiters:
                if known is loop:
                    return event
            event = asyncio.Event()
            if self.begun:
                event.set()
            self._waiters.append((loop, event))
            return event

    async def wait(self, timeout_s: float) -> bool:
        """Sleep ``timeout_s``, or less if the service begins to stop: True then."""
        if self.begun:
            return True
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._event().wait(), timeout_s)
        return self.begun

    async def until(self, awaitable: Awaitable[T], timeout_s: float | None = None) -> T:
        """``awaitable``'s result; :class:`ServiceStopping` as soon as the
        service begins to stop, ``TimeoutError`` after ``timeout_s``."""
        if self.begun:
            if asyncio.iscoroutine(awaitable):
                awaitable.close()
            raise ServiceStopping
        work = asyncio.ensure_future(awaitable)
        stop = asyncio.ensure_future(self._event().wait())
        try:
            done, _ = await asyncio.wait(
                {work, stop}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            for task in (work, stop):
                if not task.done():
                    task.cancel()
        if work in done:
            return work.result()
        if stop in done:
            raise ServiceStopping
        raise TimeoutError
