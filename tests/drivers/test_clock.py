"""The clock a rig runs on: simulated time that jumps from deadline to
deadline once every thread of the simulation waits, and explicit steps."""

from __future__ import annotations

import queue
import threading

import pytest
from rigsync.drivers.clock import REAL, SimClock


def test_real_time_is_the_monotonic_and_wall_clock() -> None:
    import time

    before = time.monotonic_ns()
    assert before <= REAL.monotonic_ns() <= time.monotonic_ns()
    assert abs(REAL.time() - time.time()) < 5.0
    q = REAL.queue()
    q.put(1)
    assert REAL.get(q, 0.0) == 1
    with pytest.raises(queue.Empty):
        REAL.get(q, 0.0)
    e = REAL.event()
    e.set()
    assert REAL.wait(e, 0.0)


def test_a_simulated_second_of_sleeping_takes_no_real_second() -> None:
    clock = SimClock(start_s=10.0)
    ticks: list[int] = []

    def tick() -> None:
        for _ in range(1000):
            clock.sleep(0.01)
            ticks.append(clock.monotonic_ns())

    t = clock.thread(tick, name="ticker")
    t.start()
    t.join(30)
    assert not t.is_alive()
    # each sleep ends exactly at its deadline: 10 s + k * 10 ms
    assert ticks == [10_000_000_000 + k * 10_000_000 for k in range(1, 1001)]
    assert clock.monotonic() == pytest.approx(20.0)


def test_time_waits_for_a_busy_thread_of_the_simulation() -> None:
    """Thread A sleeps 1 ms; B works (blocked on a plain lock) before it
    sleeps: time must not move past B's work, so A's wake-up comes after B's
    start and B sees no time pass while it is busy."""
    clock = SimClock(start_s=0.0)
    gate = threading.Event()
    seen: dict[str, int] = {}

    def sleeper() -> None:
        clock.sleep(0.001)
        seen["a"] = clock.monotonic_ns()

    def worker() -> None:
        seen["b0"] = clock.monotonic_ns()
        gate.wait(10)  # real work: not a clock wait
        seen["b1"] = clock.monotonic_ns()
        clock.sleep(0.005)

    a, b = clock.thread(sleeper, name="a"), clock.thread(worker, name="b")
    with clock.held():
        b.start()
        a.start()
    assert clock.monotonic_ns() == 0
    gate.set()
    a.join(10)
    b.join(10)
    assert seen == {"b0": 0, "b1": 0, "a": 1_000_000}
    assert clock.monotonic_ns() == 5_000_000


def test_a_put_wakes_a_getter_at_once_and_a_timeout_is_simulated() -> None:
    clock = SimClock(start_s=0.0)
    q = clock.queue()
    got: list[tuple[object, int]] = []

    def getter() -> None:
        for _ in range(2):
            try:
                got.append((clock.get(q, timeout=0.5), clock.monotonic_ns()))
            except queue.Empty:
                got.append(("empty", clock.monotonic_ns()))

    def putter() -> None:
        clock.sleep(0.2)
        q.put("x")

    g, p = clock.thread(getter, name="g"), clock.thread(putter, name="p")
    with clock.held():  # both start at 0 (alone, the getter would time out first)
        g.start()
        p.start()
    g.join(10)
    p.join(10)
    # the item arrives at 0.2 s; the next get times out 0.5 s later
    assert got == [("x", 200_000_000), ("empty", 700_000_000)]


def test_an_event_set_from_outside_ends_a_wait() -> None:
    clock = SimClock(start_s=0.0, paused=True)
    stop = clock.event()
    out: list[bool] = []
    t = clock.thread(lambda: out.append(clock.wait(stop, 100.0)), name="w")
    t.start()
    clock.idle()
    stop.set()
    t.join(10)
    assert out == [True] and clock.monotonic_ns() == 0  # paused: no time passed


def test_a_plain_event_is_polled_in_simulated_time() -> None:
    clock = SimClock(start_s=0.0)
    stop = threading.Event()
    out: list[bool] = []

    def waiter() -> None:
        out.append(clock.wait(stop, 0.05))

    t = clock.thread(waiter, name="w")
    t.start()
    t.join(10)
    assert out == [False] and clock.monotonic_ns() == 50_000_000


def test_explicit_steps_stop_at_each_deadline_and_return_idle() -> None:
    clock = SimClock(start_s=0.0, paused=True)
    stamps: list[int] = []
    stop = clock.event()

    def ticker() -> None:
        while not clock.wait(stop, 0.1):
            stamps.append(clock.monotonic_ns())

    t = clock.thread(ticker, name="ticker")
    t.start()
    clock.advance(0.35)
    assert stamps == [100_000_000, 200_000_000, 300_000_000]
    assert clock.monotonic_ns() == 350_000_000
    clock.advance(0.05)
    assert len(stamps) == 4  # 0.4 s: the fourth tick, and the thread idle again
    stop.set()
    t.join(10)
    assert not t.is_alive()


def test_an_outside_sleeper_does_not_hold_time_back() -> None:
    clock = SimClock(start_s=0.0)
    clock.sleep(2.5)  # the test's own thread: time jumps, there is nobody to wait for
    assert clock.monotonic() == pytest.approx(2.5)
    assert clock.time() == pytest.approx(1.8e9 + 2.5)
