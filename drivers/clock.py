"""The time a rig runs on: real time in production, simulated time in tests.

Everything in the rig runtime and the simulated devices that waits or reads
the time does it through a :class:`Clock`: the sim trigger's period, a sim
camera's read-out, the pairer's waits, stall limits, reconnect backoff and
health windows. :data:`REAL` is monotonic and wall time and the blocking
calls of :mod:`threading` and :mod:`queue`.

:class:`SimClock` is simulated time as discrete-event simulators keep it:
work takes no simulated time, and time jumps to the next deadline once every
thread of the simulation waits on the clock. The threads of the simulation
are those started with :meth:`Clock.thread`; any other thread (a test's)
may wait on the clock too, but never holds it back. So a 20 Hz rig under a
simulated clock runs as fast as its threads can render, pair and process,
and gives the same pulses, pairs and drops on an idle or a loaded machine:
on a loaded one it only takes longer. :meth:`SimClock.pause` stops the
running and :meth:`SimClock.advance` moves time in explicit steps, each
returning once every thread of the simulation is idle again.

A thread of the simulation must block only through the clock (its
:meth:`~Clock.sleep`, :meth:`~Clock.wait`, :meth:`~Clock.get`) or briefly on
locks that no clock-waiting thread holds: a thread blocked elsewhere counts as
busy and holds time still. Queues and events that such threads wait on come
from :meth:`~Clock.queue` and :meth:`~Clock.event`, which wake the waiter
at once; a plain :class:`threading.Event` or :class:`queue.Queue` works too,
polled every :attr:`SimClock.poll_s` of simulated time.
"""

from __future__ import annotations

import heapq
import itertools
import queue
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

T = TypeVar("T")


class Clock:
    """Real time: :func:`time.monotonic_ns`, :func:`time.time_ns` and the
    blocking calls of :mod:`threading` and :mod:`queue`, unchanged."""

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def monotonic(self) -> float:
        return self.monotonic_ns() / 1e9

    def time_ns(self) -> int:
        """Wall time (UNIX ns), for stamps people read."""
        return time.time_ns()

    def time(self) -> float:
        return self.time_ns() / 1e9

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Sleep until :meth:`monotonic_ns` reads ``deadline_ns``."""
        self.sleep((deadline_ns - self.monotonic_ns()) / 1e9)

    def wait(self, event: threading.Event, timeout: float | None = None) -> bool:
        """``event.wait(timeout)``: True once set, False when the time ran out."""
        return event.wait(timeout)

    def get(self, q: queue.Queue[T], timeout: float | None = None) -> T:
        """``q.get(timeout=timeout)``: raises :class:`queue.Empty` on timeout."""
        return q.get(timeout=timeout)

    def queue(self, maxsize: int = 0) -> queue.Queue[Any]:
        """A queue that :meth:`get` waits on without polling."""
        return queue.Queue(maxsize=maxsize)

    def event(self) -> threading.Event:
        """An event that :meth:`wait` waits on without polling."""
        return threading.Event()

    def thread(
        self, target: Callable[..., object], *, name: str, args: tuple[Any, ...] = ()
    ) -> threading.Thread:
        """A daemon thread (not started) that belongs to this clock's world."""
        return threading.Thread(target=target, args=args, name=name, daemon=True)

    @contextmanager
    def held(self) -> Iterator[None]:
        """Time stands still inside (simulated time: while threads start)."""
        yield


#: The clock of production: real monotonic and wall time.
REAL = Clock()


class _Waiter:
    """One thread's wait on a :class:`SimClock`."""

    __slots__ = ("actor", "deadline_ns", "on", "woken")

    def __init__(self, deadline_ns: int | None, on: object | None, actor: bool) -> None:
        self.deadline_ns = deadline_ns
        self.on = on  # the queue or event whose change ends the wait
        self.woken = False
        self.actor = actor


class SimClock(Clock):
    """Simulated time that advances as fast as the work allows (see the module
    docstring); ``start_s`` is where the monotonic clock starts, ``wall_start_s``
    the UNIX time it stands for."""

    poll_s = 0.001  # how often a plain Event or Queue is looked at, in simulated time

    def __init__(
        self, start_s: float = 1000.0, wall_start_s: float = 1.8e9, *, paused: bool = False
    ) -> None:
        self._now_ns = int(start_s * 1e9)
        self._wall_offset_ns = int(wall_start_s * 1e9) - self._now_ns
        self._cond = threading.Condition(threading.Lock())
        self._busy = 0  # threads of the simulation not waiting on the clock
        self._actors: set[int] = set()  # their idents, once running
        self._waiters: dict[int, _Waiter] = {}  # by thread ident
        self._deadlines: list[tuple[int, int, int]] = []  # (deadline, order, ident) heap
        self._order = itertools.count()
        self._paused = paused

    # -- reading --------------------------------------------------------------
    def monotonic_ns(self) -> int:
        return self._now_ns

    def time_ns(self) -> int:
        return self._now_ns + self._wall_offset_ns

    # -- the simulation's threads -------------------------------------------------
    def thread(
        self, target: Callable[..., object], *, name: str, args: tuple[Any, ...] = ()
    ) -> threading.Thread:
        """A thread of the simulation: busy from now (time waits for it to
        start) until it waits on the clock, and again when woken."""

        def run() -> None:
            with self._cond:
                self._actors.add(threading.get_ident())
            try:
                target(*args)
            finally:
                with self._cond:
                    self._actors.discard(threading.get_ident())
                self._release()

        return _SimThread(self, run, name)

    def _hold(self) -> None:
        """One more busy thread: time waits for it."""
        with self._cond:
            self._busy += 1

    def _release(self) -> None:
        """One busy thread fewer: time may move on."""
        with self._cond:
            self._busy -= 1
            self._advance_if_idle()

    @contextmanager
    def held(self) -> Iterator[None]:
        self._hold()
        try:
            yield
        finally:
            self._release()

    # -- waiting --------------------------------------------------------------------
    def sleep(self, seconds: float) -> None:
        self.sleep_until_ns(self._now_ns + max(0, int(seconds * 1e9)))

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self._wait(deadline_ns, None, lambda: False)

    def wait(self, event: threading.Event, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else self._now_ns + max(0, int(timeout * 1e9))
        return self._wait(deadline, event, event.is_set)

    def get(self, q: queue.Queue[T], timeout: float | None = None) -> T:
        deadline = None if timeout is None else self._now_ns + max(0, int(timeout * 1e9))
        while True:
            try:
                return q.get_nowait()
            except queue.Empty:
                pass
            if not self._wait(deadline, q, lambda: not q.empty()):
                raise queue.Empty

    def queue(self, maxsize: int = 0) -> queue.Queue[Any]:
        return _SimQueue(self, maxsize)

    def event(self) -> threading.Event:
        return _SimEvent(self)

    def _wait(self, deadline_ns: int | None, on: object | None, ready: Callable[[], bool]) -> bool:
        """Block until ``ready()`` (True) or simulated ``deadline_ns`` (False)."""
        pokable = isinstance(on, (_SimQueue, _SimEvent))
        while True:
            with self._cond:
                if ready():
                    return True
                if deadline_ns is not None and self._now_ns >= deadline_ns:
                    return False
                step = deadline_ns
                if on is not None and not pokable:  # a plain event or queue: look again soon
                    poll = self._now_ns + int(self.poll_s * 1e9)
                    step = poll if step is None else min(step, poll)
                self._block(step, on if pokable else None)
            # woken by a poke or by a deadline: look again

    def _block(self, deadline_ns: int | None, on: object | None) -> None:
        """Wait (holding ``_cond``) until woken by time or a poke."""
        me = threading.get_ident()
        actor = me in self._actors
        w = _Waiter(deadline_ns, on, actor)
        self._waiters[me] = w
        if deadline_ns is not None:
            heapq.heappush(self._deadlines, (deadline_ns, next(self._order), me))
        if actor:
            self._busy -= 1
        self._advance_if_idle()
        try:
            while not w.woken:
                self._cond.wait()
        finally:
            if self._waiters.get(me) is w:
                del self._waiters[me]
            if actor and not w.woken:  # interrupted (KeyboardInterrupt): busy again
                self._busy += 1

    def _wake(self, w: _Waiter) -> None:
        if not w.woken:
            w.woken = True
            if w.actor:
                self._busy += 1  # busy from now, before the thread even runs

    def _poke(self, on: object) -> None:
        """A queue got an item or an event was set: wake who waits on it."""
        with self._cond:
            woke = False
            for w in self._waiters.values():
                if w.on is on and not w.woken:
                    self._wake(w)
                    woke = True
            if woke:
                self._cond.notify_all()

    def _advance_if_idle(self) -> None:
        """With every thread of the simulation waiting: time jumps to the
        next deadline and wakes who waits for it (holding ``_cond``). Paused,
        it only tells :meth:`advance` that the simulation is idle."""
        if self._busy > 0:
            return
        if self._paused or not self._step_to(None):
            self._cond.notify_all()

    def _step_to(self, limit_ns: int | None) -> bool:
        """Jump to the next live deadline (not past ``limit_ns``) and wake its
        waiters; False if there is none."""
        while self._deadlines:
            deadline, _, ident = self._deadlines[0]
            w = self._waiters.get(ident)
            if w is None or w.woken or w.deadline_ns != deadline:
                heapq.heappop(self._deadlines)  # stale: that wait ended otherwise
                continue
            if limit_ns is not None and deadline > limit_ns:
                return False
            self._now_ns = max(self._now_ns, deadline)
            while self._deadlines and self._deadlines[0][0] <= self._now_ns:
                _, _, ident = heapq.heappop(self._deadlines)
                w = self._waiters.get(ident)
                if w is not None and w.deadline_ns is not None and w.deadline_ns <= self._now_ns:
                    self._wake(w)
            self._cond.notify_all()
            return True
        return False

    # -- explicit steps ---------------------------------------------------------------
    def pause(self) -> None:
        """Stop time: it moves only by :meth:`advance` until :meth:`resume`."""
        with self._cond:
            self._paused = True

    def resume(self) -> None:
        with self._cond:
            self._paused = False
            self._advance_if_idle()

    def advance(self, seconds: float, timeout: float = 60.0) -> None:
        """Move time ``seconds`` on, deadline by deadline, each step taken once
        every thread of the simulation is idle; returns when they are idle
        at the new time. ``timeout`` (real seconds) bounds each idle wait."""
        target = self._now_ns + int(seconds * 1e9)
        with self._cond:
            while True:
                self._wait_idle(timeout)
                if not self._step_to(target):
                    break
            self._now_ns = max(self._now_ns, target)
            self._wait_idle(timeout)

    def _wait_idle(self, timeout: float) -> None:
        if not self._cond.wait_for(lambda: self._busy <= 0, timeout):
            raise TimeoutError(f"simulation threads still busy after {timeout:g} s")

    def idle(self, timeout: float = 60.0) -> None:
        """Wait (real time) until every thread of the simulation waits on the clock."""
        with self._cond:
            self._wait_idle(timeout)

    def __repr__(self) -> str:
        return f"SimClock(t={self._now_ns / 1e9:.6f}s, busy={self._busy})"


class _SimThread(threading.Thread):
    """A thread of a :class:`SimClock`'s simulation: counted busy from ``start()``."""

    def __init__(self, clock: SimClock, run: Callable[[], None], name: str) -> None:
        super().__init__(target=run, name=name, daemon=True)
        self._clock = clock

    def start(self) -> None:
        self._clock._hold()
        try:
            super().start()
        except BaseException:
            self._clock._release()
            raise


class _SimQueue(queue.Queue[Any]):
    """A queue whose puts wake a :class:`SimClock` waiter at once."""

    def __init__(self, clock: SimClock, maxsize: int) -> None:
        super().__init__(maxsize)
        self._clock = clock

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        super().put(item, block, timeout)
        self._clock._poke(self)


class _SimEvent(threading.Event):
    """An event whose ``set()`` wakes a :class:`SimClock` waiter at once."""

    def __init__(self, clock: SimClock) -> None:
        super().__init__()
        self._clock = clock

    def set(self) -> None:
        super().set()
        self._clock._poke(self)
