"""What went wrong in a rig's threads: counted per stage, the last one kept.

Every loop of the rig runtime (capture per side, trigger, pairing, gain
mirroring, compute, publish) catches what it did not expect, hands it to
:meth:`ThreadErrors.record` and carries on. A thread that died of one bad
pair or one bad callback used to stop the rig silently; a thread that
carries on but fails the same way forever would spin the CPU and fill the
log, so an error that repeats in one stage makes that stage back off
(doubling up to :attr:`ThreadErrors.MAX_BACKOFF_S`) and is logged again only
at the 2nd, 4th, 8th, ... repeat. ``GET /rigs/{rig}`` shows the counts and
the last error with its time and age.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime

from rigsync.drivers.clock import REAL, Clock

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ThreadError:
    """One unexpected exception in one stage of a rig."""

    stage: str
    error: str  # str(exception)
    type: str  # the exception's class name
    at: float  # wall time, time.time()
    at_monotonic: float  # time.monotonic(), for its age

    def as_dict(self, now_monotonic: float | None = None) -> dict[str, object]:
        now = time.monotonic() if now_monotonic is None else now_monotonic
        return {
            "stage": self.stage,
            "error": self.error,
            "type": self.type,
            "at": datetime.fromtimestamp(self.at, UTC).isoformat(timespec="milliseconds"),
            "age_s": round(now - self.at_monotonic, 3),
        }


class ThreadErrors:
    """Per-stage error counts and the last error of one rig's threads.

    Thread-safe: every thread of the rig records here.
    """

    FIRST_BACKOFF_S = 0.01
    MAX_BACKOFF_S = 1.0

    def __init__(self, rig: str, clock: Clock = REAL) -> None:
        self.rig = rig
        self.clock = clock
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._last: ThreadError | None = None
        self._last_by_stage: dict[str, ThreadError] = {}
        self._repeats: dict[str, int] = {}  # the same error in a row, per stage

    def record(self, stage: str, exc: BaseException) -> float:
        """Log and count ``exc`` (call from an ``except`` block); returns how
        long the calling loop should wait before its next try: 0 for a new
        error, growing while the same error repeats."""
        c = self.clock
        err = ThreadError(stage, str(exc), type(exc).__name__, c.time(), c.monotonic())
        with self._lock:
            self._counts[stage] = self._counts.get(stage, 0) + 1
            previous = self._last_by_stage.get(stage)
            same = (
                previous is not None
                and previous.type == err.type
                and previous.error == err.error
                and self._repeats.get(stage, 0) > 0
            )
            repeats = self._repeats[stage] = self._repeats.get(stage, 0) + 1 if same else 1
            self._last = err
            self._last_by_stage[stage] = err
        if repeats == 1:
            log.exception("rig %s: %s failed", self.rig, stage)
        elif repeats & (repeats - 1) == 0:  # 2, 4, 8, ...: the log stays readable
            log.error(
                "rig %s: %s failed again (%d times in a row): %s: %s",
                self.rig,
                stage,
                repeats,
                err.type,
                err.error,
            )
        if repeats == 1:
            return 0.0
        return min(self.FIRST_BACKOFF_S * 2 ** (repeats - 2), self.MAX_BACKOFF_S)

    def ok(self, stage: str) -> None:
        """The stage succeeded: a later error is new, not a repeat."""
        if self._repeats.get(stage):  # racy read is fine: only this stage's thread writes it
            with self._lock:
                self._repeats[stage] = 0

    @property
    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    @property
    def last(self) -> ThreadError | None:
        return self._last

    def last_in(self, stage: str) -> ThreadError | None:
        with self._lock:
            return self._last_by_stage.get(stage)

    def repeats(self, stage: str) -> int:
        """How many times in a row ``stage`` has just failed the same way."""
        with self._lock:
            return self._repeats.get(stage, 0)

    def as_dict(self) -> dict[str, object]:
        with self._lock:
            counts, last = dict(self._counts), self._last
        return {
            "counts": counts,
            "total": sum(counts.values()),
            "last": last.as_dict(self.clock.monotonic()) if last is not None else None,
        }
