"""Wait-for-pair and trigger assignment on hand-made frames."""

from __future__ import annotations

import numpy as np
from rigsync.drivers.base import Frame, TriggerPulse
from rigsync.sync.pairing import Pairer
from rigsync.sync.triggers import TriggerBook

MS = 1_000_000
IMG = np.zeros((2, 2), np.uint8)


def frame(t_ms: float, *, device_ms: float | None = None, camera: str = "c") -> Frame:
    dev = None if device_ms is None else int(device_ms * MS)
    return Frame(IMG, int(t_ms * MS), camera, device_ts_ns=dev)


def test_pairs_only_same_trigger_and_counts_the_rest() -> None:
    p = Pairer()
    f = frame(0)
    assert p.add("left", f, 1) is None
    assert p.add("right", f, 2) is None  # right of 2 waits; left of 1 still waits
    assert p.add("left", f, 3) is None
    pair = p.add("right", f, 3)
    assert pair is not None and pair.seq == 3
    # left 1 (right missed trigger 1) and right 2 (left missed trigger 2) can never pair
    assert (p.stats.dropped_right, p.stats.dropped_left) == (1, 1)
    assert p.add("left", f, 2) is None  # older than the last pair: late
    assert p.stats.late == 1
    assert p.stats.pairs == 1


def test_duplicate_keeps_the_better_fit() -> None:
    p = Pairer()
    stale, real = frame(1, camera="stale"), frame(2, camera="real")
    p.add("left", stale, 5, residual_ns=9 * MS)
    p.add("left", real, 5, residual_ns=1 * MS)
    pair = p.add("right", frame(3), 5)
    assert pair is not None and pair.left.camera == "real"
    assert p.stats.duplicates == 1


def test_pending_is_bounded() -> None:
    p = Pairer(max_pending=4)
    for seq in range(10):
        p.add("left", frame(seq), seq)
    assert p.stats.dropped_right == 6
    assert p.add("right", frame(9), 9) is not None


def test_skew_histogram() -> None:
    p = Pairer()
    p.add("left", frame(10.0), 1)
    p.add("right", frame(10.3), 1)
    p.add("left", frame(20.0), 2)
    p.add("right", frame(23.0), 2)
    d = p.stats.as_dict()["skew_ms"]
    assert d["histogram"]["le_0.5ms"] == 1 and d["histogram"]["le_5ms"] == 1
    assert abs(d["max"] - 3.0) < 1e-6


def book_with_pulses(n: int, period_ms: float = 50.0) -> TriggerBook:
    book = TriggerBook(1000.0 / period_ms)
    for seq in range(n):
        book.add(TriggerPulse(seq, int(seq * period_ms * MS)))
    return book


def test_assignment_by_latency() -> None:
    book = book_with_pulses(10)
    timing = book.timing(20 * MS)
    got = [book.assign(frame(s * 50 + 20 + j), timing) for s, j in ((3, 1.0), (4, -2.0), (5, 0.5))]
    assert [a.seq if a else None for a in got] == [3, 4, 5]
    assert book.assign(frame(6 * 50 + 20 + 25), timing) is None  # between pulses: refused


def test_latency_is_learnt_without_a_nominal_value() -> None:
    book = book_with_pulses(20)
    timing = book.timing(None)
    results = [book.assign(frame(s * 50 + 33), timing) for s in range(10)]
    assert results[:5] == [None] * 5  # learning
    assert [a.seq for a in results[5:] if a] == [5, 6, 7, 8, 9]
    assert abs(timing.latency.latency_ns - 33 * MS) < 1 * MS


def test_device_clock_refuses_a_stale_frame_and_locks_on_agreement() -> None:
    book = book_with_pulses(10)
    timing = book.timing(20 * MS)
    offset = 777.0  # camera clock = pulse time + offset (ms)
    stale = frame(0 * 50 + 12, device_ms=-3_600_000)  # arrives near pulse 0, exposed long ago
    assert book.assign(stale, timing) is None
    seqs = [book.assign(frame(s * 50 + 20, device_ms=s * 50 + offset), timing) for s in range(6)]
    # locking needs three agreeing frames after the stale one
    assert [a.seq if a else None for a in seqs] == [None, None, 2, 3, 4, 5]
    shifted = frame(7 * 50 + 20, device_ms=6 * 50 + offset)  # device says: pulse 6's image
    assert book.assign(shifted, timing) is None
    assert timing.clock.rejected == 1


def test_books_balance_per_side() -> None:
    """Every frame offered is paired, dropped with a cause, or still pending."""
    p = Pairer(max_pending=2)
    f = frame(0)
    p.add("left", f, 1)
    p.add("left", f, 1, residual_ns=5)  # duplicate, kept out
    p.add("right", f, 2)
    p.unassigned("right")
    p.add("left", f, 3)
    p.add("right", f, 3)  # pairs 3: left 1 and right 2 are orphans
    p.add("left", f, 2)  # late
    p.add("right", f, 4)
    assert p.pending == 1
    p.flush()
    assert p.stats.frames_in == {"left": 4, "right": 4}
    assert p.stats.dropped["left"] == {
        "orphan": 1,
        "late": 1,
        "duplicate": 1,
        "stale": 0,
        "unassigned": 0,
    }
    assert p.stats.dropped["right"] == {
        "orphan": 2,
        "late": 0,
        "duplicate": 0,
        "stale": 0,
        "unassigned": 1,
    }
    for side in ("left", "right"):
        assert p.stats.balance(side) == 0
