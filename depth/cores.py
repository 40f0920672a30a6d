"""The cores a process's matchers share, handed out per match.

Why. A rig processes pairs on two workers so that one pair's match overlaps
the next one's arrival; on two cores each worker used to match in one strip,
a fixed half of the machine. At the sim rig's 20 Hz a pair takes 26 ms in
two strips and 36 ms in one, so most pairs were matched alone, on one core,
with the other idle: trigger to scans p99 81 ms with two workers of one
strip against 58 ms with one worker of two (benchmarks/pipeline.py, rig
runs). With a share, a matcher whose strips are ``auto`` takes as many cores
as are free when it starts a match (at least one: a worker always has its
own) and gives them back when it ends. A pair matched alone gets every
core; two at once split them, as before.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator


class CoreShare:
    """``total`` cores, taken and given back by the matches running at once."""

    def __init__(self, total: int) -> None:
        if total < 1:
            raise ValueError(f"a core share needs at least 1 core, got {total}")
        self.total = total
        self._free = total
        self._lock = threading.Lock()

    @property
    def free(self) -> int:
        with self._lock:
            return max(0, self._free)

    def take(self, want: int) -> int:
        """Take up to ``want`` cores: as many as are free, and at least one
        (which may oversubscribe the machine while others hold every core)."""
        with self._lock:
            n = max(1, min(want, self._free))
            self._free -= n
            return n

    def give(self, n: int) -> None:
        with self._lock:
            self._free += n

    @contextlib.contextmanager
    def cores(self, want: int) -> Iterator[int]:
        """``take(want)`` for the ``with`` block, given back at its end."""
        n = self.take(want)
        try:
            yield n
        finally:
            self.give(n)


#: the share of every rig in this process: all of its matchers compete for one machine
MACHINE = CoreShare(os.cpu_count() or 1)
