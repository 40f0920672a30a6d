"""Approximate-time pairing of two free-running cameras on host stamps.

Two UVC or panoramic cameras share no trigger and no counter: the only thing
that says two images belong together is that they reached the host at nearly
the same time. ROS message_filters' ApproximateTime policy pairs such streams
by choosing, among the candidate sets, the one with the smallest spread, and
by publishing a set only once later messages prove that no better set can
still form. For two streams that rule is short:

* Let ``a`` be the earliest waiting frame and ``b`` the other side's first
  waiting frame (so ``a <= b``). Every later frame of ``b``'s side is later
  still, so ``b`` is the best partner ``a`` can ever have.
* If ``b - a`` exceeds the tolerance, ``a`` can never pair: it is dropped.
* ``b`` might prefer ``a``'s successor ``a'``. Once ``a'`` has arrived the
  question is settled: if ``|a' - b| < b - a``, ``a`` is dropped (``b`` goes to
  a better set); otherwise ``(a, b)`` is emitted. Until ``a'`` arrives the pair
  waits (at most about one frame period), unless the caller's clock shows
  that any ``a'`` still to come is too late to be better (:meth:`expire`).

Each frame is used at most once and pairs come out in stamp order. The
default tolerance is half a frame period: a frame whose true partner is
further than that is nearer to a neighbour's partner, so it is dropped as an
orphan rather than risk a pair from two different exposures.
"""

from __future__ import annotations

from collections import deque

from rigsync.drivers.base import Frame

from .pairing import OTHER, PairMatcher, StereoPair, tolerance_from


class ApproximateTimePairer(PairMatcher):
    """Pairs frames of two free-running cameras by host arrival time.

    ``fps``: the nominal frame rate, for the default tolerance (half a
    period); ``tolerance_ns``: the widest spread a pair may have, instead.
    ``max_pending``: frames one side may hold while the other is silent; the
    oldest beyond that is an orphan. ``min_interval_ns``: the least time
    between two host stamps of one camera, if the caller can promise one
    (ApproximateTime's inter-message lower bound): a pair is then emitted as
    soon as the earlier side's next frame could not come near enough to
    change it, instead of waiting for that frame (about a frame period).
    Leave it None where USB bursts can bunch host stamps. ``host_offset_ns``:
    how much later a right frame reaches the host than a left one exposed
    with it, where the two cameras' delivery latencies differ; stamps are
    compared around it (the recorded skew stays the raw difference). ``seq``
    of a pair is a running count.
    """

    kind = "free_run"

    def __init__(
        self,
        fps: float | None = None,
        *,
        tolerance_ns: int | None = None,
        max_pending: int = 16,
        min_interval_ns: int | None = None,
        host_offset_ns: int = 0,
    ) -> None:
        super().__init__()
        self.tolerance_ns = tolerance_from(fps, tolerance_ns, "tolerance_ns", 0.5)
        if max_pending < 2:
            raise ValueError(f"max_pending: {max_pending}, expected at least 2")
        self.max_pending = max_pending
        if min_interval_ns is not None and not (
            isinstance(min_interval_ns, int) and min_interval_ns > 0
        ):
            raise ValueError(f"min_interval_ns: {min_interval_ns!r}, expected a positive integer")
        self.min_interval_ns = min_interval_ns
        if not isinstance(host_offset_ns, int):
            raise ValueError(f"host_offset_ns: {host_offset_ns!r}, expected an integer")
        self.host_offset_ns = host_offset_ns
        self._shift = {"left": 0, "right": host_offset_ns}  # to the left's delivery time
        self._queues: dict[str, deque[Frame]] = {"left": deque(), "right": deque()}
        self._last_ts: dict[str, int | None] = {"left": None, "right": None}

    @property
    def pending(self) -> int:
        return len(self._queues["left"]) + len(self._queues["right"])

    def _push(self, side: str, frame: Frame) -> list[StereoPair]:
        t = frame.host_ts_ns
        last = self._last_ts[side]
        if last is not None and t <= last:
            self.stats.drop(side, "stale")
            return []
        self._last_ts[side] = t
        q = self._queues[side]
        q.append(frame)
        if len(q) > self.max_pending:
            q.popleft()
            self.stats.drop(side, "orphan")
        return self._match(None, False)

    def _expire(self, now_ns: int) -> list[StereoPair]:
        out = self._match(now_ns, False)
        for side, q in self._queues.items():
            # alone on its side: a partner would be stamped at now_ns or later
            soonest = now_ns - self._shift[OTHER[side]] + self._shift[side]
            while (
                q
                and not self._queues[OTHER[side]]
                and soonest - q[0].host_ts_ns > self.tolerance_ns
            ):
                q.popleft()
                self.stats.drop(side, "orphan")
        return out

    def _flush(self) -> list[StereoPair]:
        out = self._match(None, True)
        for side, q in self._queues.items():
            self.stats.drop(side, "orphan", len(q))
            q.clear()
        return out

    def _match(self, horizon_ns: int | None, final: bool) -> list[StereoPair]:
        """Emit every pair the waiting frames settle (see the module docstring)."""
        out: list[StereoPair] = []
        left, right = self._queues["left"], self._queues["right"]
        tol = self.tolerance_ns
        stats = self.stats
        bound = self.min_interval_ns
        off = self.host_offset_ns  # right stamps are compared on the left's delivery time
        while left and right:
            tl, tr = left[0].host_ts_ns, right[0].host_ts_ns - off
            if tl <= tr:
                a, a_side, a_off, gap, tb = left, "left", 0, tr - tl, tr
            else:
                a, a_side, a_off, gap, tb = right, "right", off, tl - tr, tl
            if gap > tol:
                a.popleft()
                stats.drop(a_side, "orphan")
                continue
            if len(a) > 1:
                if abs(a[1].host_ts_ns - a_off - tb) < gap:  # b fits a's successor better
                    a.popleft()
                    stats.drop(a_side, "orphan")
                    continue
            elif not final:
                # the earliest a's successor can be stamped
                soonest = None if horizon_ns is None else horizon_ns - a_off
                after = a[0].host_ts_ns - a_off + bound if bound is not None else None
                if after is not None and (soonest is None or after > soonest):
                    soonest = after
                if soonest is None or soonest - tb < gap:
                    break  # a's successor may still fit b better: wait for it
            pair = StereoPair(stats.pairs, left.popleft(), right.popleft(), None)
            stats.add_pair(pair)
            out.append(pair)
        return out
