"""Wait on a condition with a deadline, never a fixed sleep.

A fixed sleep before an assert is either too short on a loaded machine (the
test fails for nothing) or longer than needed everywhere; polling the
condition until a generous deadline is neither.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout: float, what: str, poll: float = 0.01) -> T:
    """Poll ``predicate`` until it returns something truthy, and return that;
    fail with ``what`` (what was awaited) after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g}s waiting for {what}")
        time.sleep(poll)
