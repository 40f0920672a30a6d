"""Pairing by the cameras' own frame counters.

Two uEye cameras wired master/slave (the master's flash output triggers the
slave) expose together but report no trigger pulses: what ties two images
together is that each camera numbers its frames. The two counters differ by
a constant offset, which is unknown at start (the slave needs a few frames
to follow, anqixu/ueye_cam #66) and changes whenever a camera restarts (its
counter starts again) or the slave misses an edge (its counter falls behind).

So, as versavis does with its image and trigger numbers, the offset is
*locked* only after ``lock_pairs`` consecutive frames close in host time
agree on it; frames seen before that are counted as unassigned. Once locked,
a frame pairs with the other side's frame whose counter is its own plus the
offset (modulo the counter's wrap), and only if the two also arrived within
the host-time gate: a counter match the clock disagrees with means the
offset no longer holds, and is never emitted. The lock is given up, and
acquired again from scratch, when

* a counter jumps backwards or further than ``max_counter_gap`` (a restart),
* a counter match fails the host-time gate (the offset moved), or
* ``relock_after`` frames in a row are orphans (the offset moved while both
  cameras are still delivering, so nothing matches any more).

A frame that repeats its side's last counter is a duplicate.
"""

from __future__ import annotations

import logging

from rigsync.drivers.base import Frame

from .pairing import OTHER, SIDES, PairMatcher, StereoPair, tolerance_from

log = logging.getLogger(__name__)


class FrameCounterPairer(PairMatcher):
    """Pairs frames by ``Frame.frame_no`` once the counters' offset is locked.

    ``fps`` gives the default host-time gate (half a frame period), or pass
    ``gate_ns``. ``host_offset_ns``: how much later a right frame reaches the
    host than its left partner, where the two cameras' delivery latencies
    differ (the gate is applied around it). ``modulus``: where the counters wrap (2**16, 2**32...).
    ``lock_pairs``: consistent observations needed to lock the offset.
    ``max_counter_gap``: the largest forward step of one side's counter still
    taken as lost frames rather than a restart. ``relock_after``: orphans in
    a row that give the lock up. ``max_pending``: frames one side may hold.
    ``offset`` (right minus left, modulo ``modulus``) is None while unlocked;
    ``locks`` and ``losses`` count acquisitions and lost locks.
    """

    kind = "frame_counter"

    def __init__(
        self,
        fps: float | None = None,
        *,
        gate_ns: int | None = None,
        host_offset_ns: int = 0,
        modulus: int = 2**32,
        lock_pairs: int = 4,
        max_counter_gap: int = 1000,
        relock_after: int = 4,
        max_pending: int = 16,
    ) -> None:
        super().__init__()
        self.gate_ns = tolerance_from(fps, gate_ns, "gate_ns", 0.5)
        if not isinstance(host_offset_ns, int):
            raise ValueError(f"host_offset_ns: {host_offset_ns!r}, expected an integer")
        self.host_offset_ns = host_offset_ns
        self._shift = {"left": 0, "right": host_offset_ns}  # to the left's delivery time
        for name, value, low in (
            ("modulus", modulus, 2),
            ("lock_pairs", lock_pairs, 1),
            ("max_counter_gap", max_counter_gap, 1),
            ("relock_after", relock_after, 1),
            ("max_pending", max_pending, 1),
        ):
            if not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: {value!r}, expected an integer >= {low}")
        if max_counter_gap >= modulus // 2:
            raise ValueError(
                f"max_counter_gap: {max_counter_gap}, expected less than half the modulus "
                f"({modulus // 2}) so a wrap and a restart can be told apart"
            )
        self.modulus = modulus
        self.lock_pairs = lock_pairs
        self.max_counter_gap = max_counter_gap
        self.relock_after = relock_after
        self.max_pending = max_pending
        self.offset: int | None = None
        self.locks = 0
        self.losses = 0
        self._streak_offset: int | None = None
        self._streak = 0
        self._orphans_in_row = 0
        self._last_no: dict[str, int | None] = {"left": None, "right": None}
        # key -> frame, in arrival order; the key is the counter in the left's numbering
        self._pending: dict[str, dict[int, Frame]] = {"left": {}, "right": {}}
        self._warned_no_counter = False

    @property
    def pending(self) -> int:
        return len(self._pending["left"]) + len(self._pending["right"])

    def _push(self, side: str, frame: Frame) -> list[StereoPair]:
        no = frame.frame_no
        stats = self.stats
        if no is None:
            if not self._warned_no_counter:
                self._warned_no_counter = True
                log.warning("camera %s: frame without frame_no; counted unassigned", frame.camera)
            stats.drop(side, "unassigned")
            return []
        no %= self.modulus
        last = self._last_no[side]
        if last is not None:
            step = (no - last) % self.modulus
            if step == 0:
                stats.drop(side, "duplicate")
                return []
            if step > self.max_counter_gap:
                self._lose(f"{side} counter jumped from {last} to {no}")
        self._last_no[side] = no
        if self.offset is None:
            self._acquire(side, frame, no)
            return []
        return self._locked(side, frame, no)

    # -- unlocked: watch pairs close in host time until their offset repeats ---------
    def _acquire(self, side: str, frame: Frame, no: int) -> None:
        t = frame.host_ts_ns - self._shift[side]
        so = self._shift[OTHER[side]]
        gate = self.gate_ns
        theirs = self._pending[OTHER[side]]
        stats = self.stats
        for key in [k for k, f in theirs.items() if f.host_ts_ns - so < t - gate]:
            del theirs[key]  # no later frame of this side can come near it
            stats.drop(OTHER[side], "unassigned")
        partner, nearest = None, gate + 1
        for key, f in theirs.items():  # the nearest within the gate
            d = abs(f.host_ts_ns - so - t)
            if d < nearest:
                partner, nearest = key, d
        if partner is None:
            mine = self._pending[side]
            mine[no] = frame
            if len(mine) > self.max_pending:
                del mine[next(iter(mine))]
                stats.drop(side, "unassigned")
            return
        del theirs[partner]
        stats.drop("left", "unassigned")
        stats.drop("right", "unassigned")
        left_no, right_no = (no, partner) if side == "left" else (partner, no)
        offset = (right_no - left_no) % self.modulus
        if offset == self._streak_offset:
            self._streak += 1
        else:
            self._streak_offset, self._streak = offset, 1
        if self._streak >= self.lock_pairs:
            self._drop_pending("unassigned")
            self.offset = offset
            self.locks += 1
            self._orphans_in_row = 0
            log.info("frame counters locked: right = left + %d (mod %d)", offset, self.modulus)

    # -- locked: the counter says who the partner is, the clock must agree ---------
    def _locked(self, side: str, frame: Frame, no: int) -> list[StereoPair]:
        assert self.offset is not None
        m = self.modulus
        key = no if side == "left" else (no - self.offset) % m
        other = OTHER[side]
        theirs = self._pending[other]
        stats = self.stats
        partner = theirs.pop(key, None)
        t = frame.host_ts_ns - self._shift[side]
        so = self._shift[other]
        if partner is not None:
            apart = abs(partner.host_ts_ns - so - t)
            if apart > self.gate_ns:
                stats.drop(other, "unassigned")
                stats.drop(side, "unassigned")
                self._lose(f"counters match ({key}) but host stamps are {apart} ns apart")
                return []
            # everything older than the pair on either side waited in vain
            # (the pair itself shows the lock holds: these do not count towards losing it)
            mine = self._pending[side]
            if mine:
                stats.drop(side, "orphan", len(mine))
                mine.clear()
            half = m // 2
            older = [k for k in theirs if 0 < (key - k) % m < half]
            for k in older:
                del theirs[k]
            if older:
                stats.drop(other, "orphan", len(older))
            left, right = (frame, partner) if side == "left" else (partner, frame)
            pair = StereoPair(stats.pairs, left, right, None)
            stats.add_pair(pair)
            self._orphans_in_row = 0
            return [pair]
        stale = [k for k, f in theirs.items() if f.host_ts_ns - so < t - self.gate_ns]
        for k in stale:
            del theirs[k]
        if stale:
            self._orphans(other, len(stale))
        if self.offset is None:
            self._acquire(side, frame, no)
            return []
        mine = self._pending[side]
        if len(mine) >= self.max_pending:
            del mine[next(iter(mine))]
            self._orphans(side, 1)
            if self.offset is None:
                self._acquire(side, frame, no)
                return []
        mine[key] = frame
        return []

    def _expire(self, now_ns: int) -> list[StereoPair]:
        """Frames whose partner, stamped at ``now_ns`` or later, would be out of the gate."""
        for side in SIDES:
            pending = self._pending[side]
            # the partner's delivery time, on this side's clock, is at least this
            soonest = now_ns - self._shift[OTHER[side]] + self._shift[side]
            old = [k for k, f in pending.items() if soonest - f.host_ts_ns > self.gate_ns]
            for k in old:
                del pending[k]
            if old and self.offset is None:
                self.stats.drop(side, "unassigned", len(old))
            elif old:
                self._orphans(side, len(old))
        return []

    def _reopened(self, side: str) -> None:
        # its counter may start anywhere, even a small step ahead: do not trust it
        self._lose(f"{side} camera reopened")
        self._last_no[side] = None

    def _orphans(self, side: str, n: int) -> None:
        self.stats.drop(side, "orphan", n)
        self._orphans_in_row += n
        if self._orphans_in_row >= self.relock_after:
            self._lose(f"{self._orphans_in_row} frames in a row without a partner")

    def _lose(self, reason: str) -> None:
        """Give the lock (or the lock being built) up; what waits is unassigned."""
        if self.offset is not None:
            self.losses += 1
            log.info("frame counter lock lost: %s", reason)
        self.offset = None
        self._streak_offset, self._streak = None, 0
        self._orphans_in_row = 0
        self._drop_pending("unassigned")

    def _drop_pending(self, cause: str) -> None:
        for s in SIDES:
            self.stats.drop(s, cause, len(self._pending[s]))
            self._pending[s].clear()

    def _flush(self) -> list[StereoPair]:
        cause = "orphan" if self.offset is not None else "unassigned"
        self._drop_pending(cause)
        return []
