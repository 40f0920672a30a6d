"""The rig runtime on the simulated rig, checked from outside through the
trigger number every sim image carries (which the pairing never reads)."""

from __future__ import annotations

import bisect
import itertools
import random
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest
from rigsync.drivers.clock import Clock, SimClock
from rigsync.drivers.sim import SimCamera, SimConfig, SimTrigger, SimWorld, code
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigRuntime, RigState

from tests.recording import Recording
from tests.waiting import step_until, wait_until

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast


@dataclass
class SimRig:
    rt: RigRuntime
    left: Recording
    right: Recording
    pairs: list[StereoPair]
    clock: Clock
    t0: float = 0.0  # the clock at the start


@contextmanager
def sim_rig(
    cfg: SimConfig,
    channel: str,
    compute=lambda pair: pair,
    publish=None,
    size: tuple[int, int] = (752, 480),
    prepare: Callable[[SimRig], None] | None = None,
    clock: Clock | None = None,
    **kwargs,
) -> Iterator[SimRig]:
    """A running runtime on a fresh sim channel, on simulated time (``clock``,
    by default one that runs as fast as the work allows; real time for what
    is real-time by nature: a thread that does not end); stopped (and the
    channel removed) on leaving, whatever the test did. ``prepare(rig)`` is
    called before the runtime starts (what must be in place from the first frame)."""
    clock = clock if clock is not None else SimClock()
    world = SimWorld.create(channel, cfg, *size, clock=clock)
    for side in ("left", "right"):  # cast the static scene now: a slow first open would
        world.view(side)  # start the trigger (and scene time) before the cameras listen
    left = Recording(SimCamera(f"{channel}.left", channel=channel, side="left", auto_gain=True))
    right = Recording(SimCamera(f"{channel}.right", channel=channel, side="right"))
    pairs: list[StereoPair] = []
    lock = threading.Lock()

    def record(pair: StereoPair, result: object) -> None:
        if publish is not None:
            publish(pair, result)
        with lock:
            pairs.append(pair)

    rt = RigRuntime(
        channel,
        left,
        right,
        SimTrigger(channel, rate_hz=20.0),
        compute,
        record,
        nominal_latency_ms={"left": 20.2, "right": 20.2},
        clock=clock,
        **kwargs,
    )
    rig = SimRig(rt, left, right, pairs, clock)
    if prepare is not None:
        prepare(rig)
    rt.start()
    rig.t0 = clock.monotonic()
    try:
        yield rig
    finally:
        if isinstance(clock, SimClock):
            clock.resume()  # a test may have paused it to step; the threads end in time
        rt.stop()
        SimWorld.remove(channel)


def last_seq(pairs: list[StereoPair]) -> int:
    return pairs[-1].seq if pairs else -1


def assert_pairs_true(pairs: list[StereoPair]) -> None:
    for p in pairs:
        assert code.decode(p.left.image) == p.seq
        assert code.decode(p.right.image) == p.seq
    seqs = [p.seq for p in pairs]
    assert seqs == sorted(set(seqs)), "pairs out of order or repeated"


def test_clean_rig_pairs_every_trigger() -> None:
    with sim_rig(SimConfig(), "rt-clean") as rig:
        wait_until(lambda: rig.rt.state is RigState.RUNNING, 30, "the rig to run")
        wait_until(lambda: len(rig.pairs) >= 45, 60, "45 pairs")
    assert_pairs_true(rig.pairs)
    stats = rig.rt.pairer.stats
    assert stats.dropped_left == stats.dropped_right == stats.late == 0
    assert rig.rt.state is RigState.STOPPED
    assert rig.rt.errors.counts == {}


def test_drops_are_counted_and_never_mispaired() -> None:
    cfg = SimConfig(drop_left=0.2, drop_right=0.2, seed=11, skew_ms=3.0, skew_jitter_ms=1.0)
    with sim_rig(cfg, "rt-drops") as rig:
        wait_until(lambda: last_seq(rig.pairs) >= 80, 60, "pairs up to trigger 80")
    left, right, pairs = rig.left, rig.right, rig.pairs
    assert_pairs_true(pairs)
    both = set(left.seen) & set(right.seen)
    emitted = {p.seq for p in pairs}
    # every trigger both cameras delivered is paired, apart from those in flight at stop
    # and the frames spent locking onto each camera's clock at the start
    assert len(both - emitted) <= 5
    assert emitted <= both
    only_right = set(right.seen) - set(left.seen)
    only_left = set(left.seen) - set(right.seen)
    stats = rig.rt.pairer.stats
    assert stats.dropped_left >= len(only_right) - 3 and stats.dropped_left > 0
    assert stats.dropped_right >= len(only_left) - 3 and stats.dropped_right > 0
    assert stats.skew_max_ms > 2.0


def test_stale_first_frame_is_refused() -> None:
    with sim_rig(SimConfig(stale_first_frame=True), "rt-stale") as rig:
        wait_until(lambda: len(rig.pairs) >= 25, 60, "25 pairs")
    assert rig.left.seen[0] == 2**32 - 1  # the camera did hand out a stale image first
    assert_pairs_true(rig.pairs)


class GainLog:
    """What the mirror did on a live rig, on the rig's clock, which the trigger
    stamps its pulses with (simulated time in these tests: the real monotonic
    clock would be a different time line, before or after every pulse
    depending on how long the machine has been up): each write to the right
    camera (when it was done, the value) and each update (when it began, the
    master gain, the right's gain after it, whether the rate limit held a write
    back). ``install`` is a
    ``prepare`` hook of :func:`sim_rig`."""

    def __init__(self) -> None:
        self.initial = 0.0
        self.writes: list[tuple[int, float]] = []
        self.updates: list[tuple[int, float, float, float | None, bool]] = []

    def install(self, rig: SimRig) -> None:
        cam, mirror, clock = rig.right._camera, rig.rt.mirror, rig.clock
        assert mirror is not None
        self.initial = cam.get_gain()
        set_gain, update = cam.set_gain, mirror.update

        def logged_set_gain(value: float) -> None:
            set_gain(value)
            self.writes.append((clock.monotonic_ns(), cam.get_gain()))

        def logged_update(master: float, slave: float | None = None, *args) -> bool:
            began, held = clock.monotonic_ns(), mirror.held_by_rate
            wrote = update(master, slave, *args)
            self.updates.append((began, master, cam.get_gain(), slave, mirror.held_by_rate > held))
            return wrote

        cam.set_gain = logged_set_gain
        mirror.update = logged_update


def assert_right_follows_left(rig: SimRig, log: GainLog, pairs: list[StereoPair]) -> None:
    """The mirror keeps the right camera within a step of the left's gain after
    every pair (unless the rate limit held the write back), and each right frame
    carries the gain in force when its trigger fired, or one written since.
    One pair behind where the host keeps up; however far a loaded host lets
    the pairing fall behind, never further than the mirror's own writes."""
    mirror = rig.rt.mirror
    assert mirror is not None
    step, interval_ns = mirror.settings.step, mirror.settings.min_interval_s * 1e9
    times = [t for t, _ in log.writes]
    for began, master, right, _, held in log.updates:
        if held:  # held back only within the interval after a write
            done = times[: bisect.bisect_right(times, began)]
            assert done and began - done[-1] < interval_ns, (master, right)
        else:
            assert abs(master - right) < step + 1e-9, (master, right)
    values = [log.initial] + [v for _, v in log.writes]
    constrained = 0
    for p in pairs:
        assert p.pulse is not None
        # writes done before the pulse; one at the pulse's very instant (simulated
        # time stands still while threads work) may or may not be in its exposure
        in_force = bisect.bisect_left(times, p.pulse.host_ts_ns)
        assert p.right.gain in values[in_force:], (p.seq, p.right.gain, values[in_force])
        constrained += in_force > 0
    # on one time line with the pulses, the writes do rule out earlier values
    assert log.writes and constrained > 0


def test_gain_is_mirrored_to_the_right_camera() -> None:
    cfg = SimConfig(gain_drift_per_s=10.0)
    log = GainLog()
    with sim_rig(cfg, "rt-gain", prepare=log.install) as rig:
        # 2 s of scene time: the left's auto gain has moved by about 20
        wait_until(lambda: len(rig.pairs) >= 10, 60, "10 pairs")
        wait_until(lambda: last_seq(rig.pairs) - rig.pairs[0].seq >= 40, 60, "2 s of pairs")
    rt, pairs = rig.rt, rig.pairs
    assert rt.counters.gain_updates > 10
    assert len(log.writes) == rt.counters.gain_updates
    assert_right_follows_left(rig, log, pairs)
    assert pairs[-1].left.gain > pairs[0].left.gain + 10
    assert max(v for _, v in log.writes) > pairs[0].left.gain + 10  # the right was moved along


def test_disconnect_degrades_and_recovers() -> None:
    cfg = SimConfig(disconnect_left_at_s=2.0, disconnect_for_s=1.0)
    clock = SimClock(paused=True)  # in steps: the window is as long on a loaded machine
    with sim_rig(cfg, "rt-disc", retry_s=0.2, clock=clock) as rig:
        rt = rig.rt
        reason = step_until(
            clock, lambda: rt.state is RigState.DEGRADED and rt.reason, 3.0, "the rig to degrade"
        )
        assert clock.monotonic() - rig.t0 >= 2.0  # not before the camera went
        assert "left" in reason and "disconnect" in reason
        # the side, then the device named once: "left rt-disc.left: camera not on the bus ..."
        assert reason.startswith(f"left {rt.cameras['left'].name}: camera"), reason
        assert reason.count(rt.cameras["left"].name) == 1, reason
        step_until(clock, lambda: rt.state is RigState.RUNNING, 2.0, "the rig to recover")
        assert clock.monotonic() - rig.t0 >= 3.0  # not before it was back
        assert rt.reason is None
        step_until(clock, lambda: last_seq(rig.pairs) > 80, 3.0, "pairs past trigger 80")
    h = rt.health["left"]
    assert h.reconnects >= 1 and "disconnect" in (h.last_error or "")
    assert_pairs_true(rig.pairs)
    assert rig.pairs[0].seq < 40, "no pairs before the disconnect: the test proves nothing"
    gap = [b.seq - a.seq for a, b in itertools.pairwise(rig.pairs)]
    assert max(gap) >= 15  # about a second of triggers without the left camera


def test_parallel_workers_publish_in_trigger_order() -> None:
    rng = random.Random(5)

    def slow(pair: StereoPair) -> StereoPair:
        time.sleep(rng.uniform(0.0, 0.08))  # later pairs often finish first
        return pair

    with sim_rig(SimConfig(), "rt-workers", compute=slow, workers=3) as rig:
        wait_until(lambda: len(rig.pairs) >= 40, 60, "40 pairs")
    assert_pairs_true(rig.pairs)  # includes: strictly increasing trigger numbers
    assert rig.rt.counters.processed == len(rig.pairs)


def test_processing_errors_are_counted_not_fatal() -> None:
    def flaky(pair: StereoPair) -> StereoPair:
        if pair.seq % 4 == 0:
            raise RuntimeError("boom")
        return pair

    with sim_rig(SimConfig(), "rt-flaky", compute=flaky, workers=2) as rig:
        rt = rig.rt
        wait_until(lambda: rt.counters.process_errors >= 5, 60, "5 failed pairs")
        wait_until(lambda: len(rig.pairs) >= 15, 60, "15 pairs")
        # one pair in four failing is not a failing rig
        assert rt.state is RigState.RUNNING, rt.reason
    assert all(p.seq % 4 for p in rig.pairs)
    assert_pairs_true(rig.pairs)
    assert rt.errors.counts["compute"] == rt.counters.process_errors
    assert rt.errors.last is not None and rt.errors.last.error == "boom"


def test_frames_dropped_from_a_full_queue_are_counted_on_their_side() -> None:
    """The pairing thread is held up (a gate on the pairer) while the cameras
    keep delivering into a queue of 4: the oldest frames fall off, and each is
    counted on the side it came from, so the books still balance per side."""
    clock = SimClock(paused=True)
    gate = clock.event()
    at_hold: list[int] = []  # frames read per side when the hold-up began

    def hold_up(rig: SimRig) -> None:
        push = rig.rt.pairer.push

        def held(side, frame):
            if not at_hold:
                at_hold.extend((len(rig.left.frames), len(rig.right.frames)))
            clock.wait(gate, 30)
            return push(side, frame)

        rig.rt.pairer.push = held  # type: ignore[method-assign]

    def read_since_hold(rig: SimRig) -> int:
        if not at_hold:
            return 0
        return min(len(rig.left.frames) - at_hold[0], len(rig.right.frames) - at_hold[1])

    with sim_rig(SimConfig(), "rt-qfull", queue_size=4, prepare=hold_up, clock=clock) as rig:
        # 20 frames a side (1 s at 20 Hz) read while held up
        step_until(clock, lambda: read_since_hold(rig) >= 20, 3.0, "20 frames a side held up")
        gate.set()
        step_until(clock, lambda: len(rig.pairs) >= 5, 3.0, "pairs after the hold-up")
    c = rig.rt.counters
    assert c.queue_drops_left >= 10 and c.queue_drops_right >= 10, c.as_dict()
    assert c.queue_drops == c.queue_drops_left + c.queue_drops_right
    queued = rig.rt.queued_frames()
    stats = rig.rt.pairer.stats
    for side, cam in (("left", rig.left), ("right", rig.right)):
        lost = getattr(c, f"queue_drops_{side}")
        assert len(cam.frames) == stats.frames_in[side] + lost + queued[side], side
    assert_pairs_true(rig.pairs)
