"""Wait-for-pair: a stereo pair is emitted only when both images come from the
same trigger pulse. Everything else is counted, never silently lost.

Frames arrive with the trigger sequence number the :class:`TriggerBook`
assigned them. A frame waits for its partner; once a later pair is complete,
any older half that is still waiting can no longer be paired (the other
camera missed that trigger) and is dropped and counted on the side that is
missing. A frame for a trigger older than the last emitted pair is late.
Pairs therefore come out in trigger order, each trigger at most once.

The rig runtime feeds a :class:`Pairer` from one thread, but its stats are
read from others (``GET /rigs/{rig}``): every update and :meth:`PairStats.as_dict`
hold the stats' lock, so a reader never sees a pair counted without its skew,
and a second feeding thread could not lose a count.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
from rigsync.drivers.base import Frame, TriggerPulse

SIDES = ("left", "right")
SKEW_BUCKETS_MS = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)


@dataclass(frozen=True, slots=True)
class StereoPair:
    """Two frames from one trigger pulse."""

    seq: int
    left: Frame
    right: Frame
    pulse: TriggerPulse | None

    @property
    def skew_ns(self) -> int:
        """Right minus left arrival time on the host clock."""
        return self.right.host_ts_ns - self.left.host_ts_ns

    @property
    def stamp_ns(self) -> int:
        """When the pair was exposed: the trigger pulse, else the left frame."""
        return self.pulse.host_ts_ns if self.pulse is not None else self.left.host_ts_ns


@dataclass
class PairStats:
    """What happened to every frame that reached the pairer."""

    pairs: int = 0
    dropped_left: int = 0  # triggers whose left image never came (the right one did)
    dropped_right: int = 0
    late: int = 0  # frames for a trigger already paired past
    duplicates: int = 0  # a second frame for one trigger on one side
    unassigned_left: int = 0  # frames no trigger pulse fits
    unassigned_right: int = 0
    skew_counts: list[int] = field(default_factory=lambda: [0] * (len(SKEW_BUCKETS_MS) + 1))
    skew_sum_ms: float = 0.0
    skew_max_ms: float = 0.0

    def __post_init__(self) -> None:
        self.lock = threading.Lock()  # held by every update and by as_dict

    def add_skew(self, skew_ms: float) -> None:
        a = abs(skew_ms)
        self.skew_counts[int(np.searchsorted(SKEW_BUCKETS_MS, a))] += 1
        self.skew_sum_ms += a
        self.skew_max_ms = max(self.skew_max_ms, a)

    def as_dict(self) -> dict[str, object]:
        with self.lock:
            return self._as_dict()

    def _as_dict(self) -> dict[str, object]:
        buckets = {
            f"le_{b:g}ms": n for b, n in zip(SKEW_BUCKETS_MS, self.skew_counts, strict=False)
        }
        buckets["gt_last"] = self.skew_counts[-1]
        return {
            "pairs": self.pairs,
            "dropped_left": self.dropped_left,
            "dropped_right": self.dropped_right,
            "late": self.late,
            "duplicates": self.duplicates,
            "unassigned_left": self.unassigned_left,
            "unassigned_right": self.unassigned_right,
            "skew_ms": {
                "mean": self.skew_sum_ms / self.pairs if self.pairs else None,
                "max": self.skew_max_ms if self.pairs else None,
                "histogram": buckets,
            },
        }


class Pairer:
    """Matches left and right frames by trigger sequence number."""

    def __init__(self, max_pending: int = 16) -> None:
        self.max_pending = max_pending
        self.stats = PairStats()
        self._pending: dict[str, dict[int, tuple[Frame, TriggerPulse | None, int]]] = {
            s: {} for s in SIDES
        }
        self._last_emitted: int | None = None

    def unassigned(self, side: str) -> None:
        with self.stats.lock:
            if side == "left":
                self.stats.unassigned_left += 1
            else:
                self.stats.unassigned_right += 1

    def add(
        self,
        side: str,
        frame: Frame,
        seq: int,
        pulse: TriggerPulse | None = None,
        residual_ns: int = 0,
    ) -> StereoPair | None:
        """Offer one frame; returns the pair it completes, if any."""
        with self.stats.lock:
            return self._add(side, frame, seq, pulse, residual_ns)

    def _add(
        self, side: str, frame: Frame, seq: int, pulse: TriggerPulse | None, residual_ns: int
    ) -> StereoPair | None:
        if self._last_emitted is not None and seq <= self._last_emitted:
            self.stats.late += 1
            return None
        mine = self._pending[side]
        other_side = "right" if side == "left" else "left"
        if seq in mine:
            # two frames claim one trigger: keep the one that fits its pulse better
            self.stats.duplicates += 1
            if abs(residual_ns) >= abs(mine[seq][2]):
                return None
        mine[seq] = (frame, pulse, residual_ns)
        theirs = self._pending[other_side]
        if seq not in theirs:
            self._trim(side)
            return None
        left = mine.pop(seq) if side == "left" else theirs.pop(seq)
        right = theirs.pop(seq) if side == "left" else mine.pop(seq)
        self._expire_before(seq)
        self._last_emitted = seq
        pair = StereoPair(seq, left[0], right[0], pulse or left[1] or right[1])
        self.stats.pairs += 1
        self.stats.add_skew(pair.skew_ns / 1e6)
        return pair

    def _expire_before(self, seq: int) -> None:
        for side in SIDES:
            pending = self._pending[side]
            for old in [s for s in pending if s < seq]:
                del pending[old]
                # this side's frame waited in vain: the *other* camera missed it
                if side == "left":
                    self.stats.dropped_right += 1
                else:
                    self.stats.dropped_left += 1

    def _trim(self, side: str) -> None:
        pending = self._pending[side]
        while len(pending) > self.max_pending:
            del pending[min(pending)]
            if side == "left":
                self.stats.dropped_right += 1
            else:
                self.stats.dropped_left += 1
