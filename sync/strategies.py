"""Every way rigsync pairs frames, behind one contract (:class:`PairMatcher`).

A rig's cameras are synchronised in one of four ways, and each needs its own
evidence that two images belong together:

* ``trigger``: a trigger reports its pulses; frames are assigned to pulses by
  latency and device clock (:class:`TriggerBook`) and paired by pulse number
  (:class:`TriggerSequencePairer`).
* ``frame_counter``: cameras triggered together that number their frames but
  report no pulses (uEye flash-output master/slave): the counters' offset is
  locked, then trusted while the host clock agrees (:class:`FrameCounterPairer`).
* ``free_run``: two free-running cameras; only host arrival times say what
  belongs together (:class:`ApproximateTimePairer`, ROS ApproximateTime).
* ``side_by_side``: one device whose frame holds both views
  (:class:`SideBySideSplitter`): paired by construction.

All four count into the same :class:`PairStats`, so health and metrics read
one shape whatever the rig. :func:`make_pairer` builds one from a config's
kind and parameters.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any, Literal

from rigsync.drivers.base import Frame, TriggerPulse

from .approximate_time import ApproximateTimePairer
from .frame_counter import FrameCounterPairer
from .pairing import SIDES, Pairer, PairMatcher, PairStats, StereoPair
from .triggers import TriggerBook

__all__ = [
    "KINDS",
    "ApproximateTimePairer",
    "FrameCounterPairer",
    "PairMatcher",
    "PairStats",
    "SideBySideSplitter",
    "StereoPair",
    "TriggerSequencePairer",
    "make_pairer",
]

BOTH = "both"  # the side a side-by-side frame is pushed as


class TriggerSequencePairer(PairMatcher):
    """Today's trigger pairing behind the contract: a :class:`TriggerBook`
    assigns each frame to a reported pulse, a :class:`Pairer` pairs by pulse.

    ``book``: the trigger book the pulses go into (or ``rate_hz`` to make one);
    ``nominal_latency_ns``: pulse-to-host latency per side (one value for
    both, a mapping per side, or None to learn it). A frame whose driver
    already knows its pulse (``trigger_seq``) skips the assignment.
    ``stats`` is the pairer's own, so code that reads ``pairer.stats`` today
    reads the same counters.

    A frame whose pulse is not booked yet (:meth:`TriggerBook.awaits`) is
    held, in order with its side's later frames, until a later pulse is
    booked or ``hold_ns`` of stream time (the newest frame stamp, or the
    clock ``expire`` is given) has passed since it arrived (default: four
    periods, at least 250 ms); then it is judged as any frame.
    """

    kind = "trigger"

    def __init__(
        self,
        book: TriggerBook | None = None,
        *,
        rate_hz: float | None = None,
        nominal_latency_ns: int | Mapping[str, int | None] | None = None,
        max_pending: int = 16,
        hold_ns: int | None = None,
    ) -> None:
        if book is None:
            if rate_hz is None:
                raise ValueError("rate_hz: None, expected the trigger rate (or give a book)")
            book = TriggerBook(rate_hz)
        self.book = book
        if hold_ns is None:
            hold_ns = max(4 * book.period_ns, 250_000_000)
        elif not (isinstance(hold_ns, int) and hold_ns >= 0):
            raise ValueError(f"hold_ns: {hold_ns!r}, expected a non-negative integer")
        self.hold_ns = hold_ns
        self._held: dict[str, deque[Frame]] = {s: deque() for s in SIDES}
        self._stream_ns: int | None = None
        self.pairer = Pairer(max_pending)
        self.stats = self.pairer.stats
        if nominal_latency_ns is None or isinstance(nominal_latency_ns, int):
            latencies = dict.fromkeys(SIDES, nominal_latency_ns)
        else:
            latencies = {s: nominal_latency_ns.get(s) for s in SIDES}
        self.timing = {s: book.timing(latencies[s]) for s in SIDES}

    @property
    def pending(self) -> int:
        return self.pairer.pending + sum(len(h) for h in self._held.values())

    def add_pulse(self, pulse: TriggerPulse) -> None:
        self.book.add(pulse)

    def reopened(self, side: str) -> None:
        """A reopened camera restarts its clock; its latency is kept as the start."""
        old = self.timing[side].latency.latency_ns
        self.timing[side] = self.book.timing(None if old is None else int(old))

    def push(self, side: str, frame: Frame) -> list[StereoPair]:
        if side not in self.timing:
            raise ValueError(f"side {side!r}: expected one of {', '.join(SIDES)}")
        if self._stream_ns is None or frame.host_ts_ns > self._stream_ns:
            self._stream_ns = frame.host_ts_ns
        with self.stats.lock:  # in the books from here: held, then paired or dropped
            self.stats.frames_in[side] += 1
        self._held[side].append(frame)
        return self._release()

    def expire(self, now_ns: int) -> list[StereoPair]:
        if self._stream_ns is None or now_ns > self._stream_ns:
            self._stream_ns = now_ns
        return self._release()

    def _release(self, *, all_: bool = False) -> list[StereoPair]:
        """Judge the held frames, oldest first per side, up to the first that
        still awaits its pulse (all of them when ``all_``)."""
        pairs: list[StereoPair] = []
        now = self._stream_ns
        for side in SIDES:
            held = self._held[side]
            while held:
                frame = held[0]
                if (
                    not all_
                    and frame.trigger_seq is None
                    and now is not None
                    and now - frame.host_ts_ns < self.hold_ns
                    and self.book.awaits(frame, self.timing[side])
                ):
                    break
                held.popleft()
                pairs += self._judge(side, frame)
        return pairs

    def _judge(self, side: str, frame: Frame) -> list[StereoPair]:
        if frame.trigger_seq is not None:
            seq, pulse, residual = frame.trigger_seq, self.book.pulse(frame.trigger_seq), 0
        else:
            a = self.book.assign(frame, self.timing[side])
            if a is None:
                self.pairer.unassigned(side, counted=True)
                return []
            seq, pulse, residual = a.seq, a.pulse, a.residual_ns
        pair = self.pairer.add(side, frame, seq, pulse, residual, counted=True)
        return [pair] if pair is not None else []

    def flush(self) -> list[StereoPair]:
        pairs = self._release(all_=True)
        self.pairer.flush()
        return pairs

    def _push(self, side: str, frame: Frame) -> list[StereoPair]:  # pragma: no cover
        raise NotImplementedError("push is overridden")

    def _flush(self) -> list[StereoPair]:  # pragma: no cover
        raise NotImplementedError("flush is overridden")


class SideBySideSplitter(PairMatcher):
    """One device, two views: each frame is split into its left and right
    halves, as views of the same array (no copy), with the frame's stamps.

    Push frames as side ``"both"``. ``swap``: the right view comes first in
    the frame. A frame whose stamp does not follow the previous one is stale
    (counted on both sides, as both views are lost with it). ``seq`` of a
    pair is the frame's ``trigger_seq`` where the device knows it (a
    replay), else a running count.
    """

    kind = "side_by_side"

    def __init__(self, *, swap: bool = False) -> None:
        super().__init__()
        self.swap = swap
        self._last_ts: int | None = None

    @property
    def pending(self) -> int:
        return 0

    def push(self, side: str, frame: Frame) -> list[StereoPair]:
        if side != BOTH:
            raise ValueError(f"side {side!r}: a side-by-side frame is pushed as {BOTH!r}")
        image = frame.image
        width = image.shape[1] if image.ndim >= 2 else 0
        if width % 2 or width == 0:
            raise ValueError(
                f"camera {frame.camera}: frame width {width}, expected an even width "
                "(two views side by side)"
            )
        half = width // 2
        first, second = image[:, :half], image[:, half:]
        if self.swap:
            first, second = second, first
        stats = self.stats
        with stats.lock:
            stats.frames_in["left"] += 1
            stats.frames_in["right"] += 1
            if self._last_ts is not None and frame.host_ts_ns <= self._last_ts:
                stats.drop("left", "stale")
                stats.drop("right", "stale")
                return []
            self._last_ts = frame.host_ts_ns
            pair = StereoPair(
                stats.pairs if frame.trigger_seq is None else frame.trigger_seq,
                self._view(frame, first, "left"),
                self._view(frame, second, "right"),
                None,
            )
            stats.add_pair(pair)
        return [pair]

    @staticmethod
    def _view(frame: Frame, image: Any, side: str) -> Frame:
        return Frame(
            image,
            frame.host_ts_ns,
            f"{frame.camera}/{side}",
            frame.device_ts_ns,
            frame.frame_no,
            frame.trigger_seq,
            frame.gain,
            frame.exposure_ms,
        )

    def _push(self, side: str, frame: Frame) -> list[StereoPair]:  # pragma: no cover
        raise NotImplementedError("push is overridden")

    def _flush(self) -> list[StereoPair]:
        return []


Kind = Literal["trigger", "frame_counter", "free_run", "side_by_side"]
KINDS: dict[str, type[PairMatcher]] = {
    cls.kind: cls
    for cls in (
        TriggerSequencePairer,
        FrameCounterPairer,
        ApproximateTimePairer,
        SideBySideSplitter,
    )
}


def make_pairer(kind: Kind, **params: Any) -> PairMatcher:
    """The strategy for a config's ``sync`` kind, built with its parameters
    (each class's constructor documents them)."""
    try:
        cls = KINDS[kind]
    except KeyError:
        raise ValueError(f"sync kind {kind!r}: expected one of {', '.join(KINDS)}") from None
    try:
        return cls(**params)
    except TypeError as exc:
        raise ValueError(f"sync kind {kind!r}: bad parameters {sorted(params)}: {exc}") from exc
