"""Wait on a condition with a deadline, never a fixed sleep.

A fixed sleep before an assert is either too short on a loaded machine (the
test fails for nothing) or longer than needed everywhere; polling the
condition until a generous deadline is neither.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    from rigsync.drivers.clock import SimClock

T = TypeVar("T")


def _poll(
    predicate: Callable[[], T], expired: Callable[[], bool], pause: Callable[[], None], failure: str
) -> T:
    """Look at ``predicate`` until it returns something truthy, and return that,
    with ``pause()`` between looks; fail with ``failure`` once ``expired()``."""
    while True:
        value = predicate()
        if value:
            return value
        if expired():
            raise AssertionError(failure)
        pause()


def _gaps(poll: float) -> Iterator[float]:
    """5 ms, growing by half each time up to ``poll``."""
    gap = min(0.005, poll)
    while True:
        yield gap
        gap = min(poll, gap * 1.5)


def wait_until(predicate: Callable[[], T], timeout: float, what: str, poll: float = 0.1) -> T:
    """Poll ``predicate`` until it returns something truthy, and return that;
    fail with ``what`` (what was awaited) after ``timeout`` seconds. The first
    looks come 5 ms apart and the gaps grow to ``poll``: a quick event is seen
    at once, and a long wait on an HTTP answer does not spend the CPU that
    parallel workers share asking for it a hundred times a second."""
    deadline = time.monotonic() + timeout
    gaps = _gaps(poll)
    return _poll(
        predicate,
        lambda: time.monotonic() >= deadline,
        lambda: time.sleep(next(gaps)),
        f"timed out after {timeout:g}s waiting for {what}",
    )


def step_until(
    clock: SimClock, predicate: Callable[[], T], within_s: float, what: str, step_s: float = 0.05
) -> T:
    """Pause ``clock`` and step it ``step_s`` at a time (each step returns with
    the simulation idle) until ``predicate`` holds; fail with ``what`` once
    ``within_s`` simulated seconds went by. What a state looks like between
    two steps is the same on an idle or a loaded machine."""
    clock.pause()
    deadline = clock.monotonic() + within_s
    return _poll(
        predicate,
        lambda: clock.monotonic() >= deadline,
        lambda: clock.advance(step_s),
        f"not within {within_s:g} simulated s: {what}",
    )
