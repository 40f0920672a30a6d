"""The rig runtime on the simulated rig, checked from outside through the
trigger number every sim image carries (which the pairing never reads)."""

from __future__ import annotations

import itertools
import random
import threading
import time

import pytest
from rigsync.drivers.base import Camera, Frame
from rigsync.drivers.sim import SimCamera, SimConfig, SimTrigger, SimWorld, code
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigRuntime, RigState


class Recording:
    """A camera wrapper that notes the true trigger of every frame read."""

    def __init__(self, camera: Camera) -> None:
        self._camera = camera
        self.seen: list[int] = []

    def read(self, timeout: float) -> Frame:
        f = self._camera.read(timeout)
        self.seen.append(code.decode(f.image))
        return f

    def __getattr__(self, name: str):  # everything else goes to the camera
        return getattr(self._camera, name)


def run_rig(cfg: SimConfig, seconds: float, channel: str, compute=lambda pair: pair, **kwargs):
    SimWorld.create(channel, cfg, 752, 480)
    left = Recording(SimCamera(f"{channel}.left", channel=channel, side="left", auto_gain=True))
    right = Recording(SimCamera(f"{channel}.right", channel=channel, side="right"))
    pairs: list[StereoPair] = []
    lock = threading.Lock()

    def publish(pair: StereoPair, result: object) -> None:
        with lock:
            pairs.append(pair)

    rt = RigRuntime(
        channel,
        left,
        right,
        SimTrigger(channel, rate_hz=20.0),
        compute,
        publish,
        nominal_latency_ms={"left": 20.2, "right": 20.2},
        **kwargs,
    )
    rt.start()
    states = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        states.append(rt.state)
        time.sleep(0.05)
    rt.stop()
    SimWorld.remove(channel)
    return rt, left, right, pairs, states


def assert_pairs_true(pairs: list[StereoPair]) -> None:
    for p in pairs:
        assert code.decode(p.left.image) == p.seq
        assert code.decode(p.right.image) == p.seq
    seqs = [p.seq for p in pairs]
    assert seqs == sorted(set(seqs)), "pairs out of order or repeated"


def test_clean_rig_pairs_every_trigger() -> None:
    rt, _left, _right, pairs, states = run_rig(SimConfig(), 3.0, "rt-clean")
    assert len(pairs) >= 45
    assert_pairs_true(pairs)
    stats = rt.pairer.stats
    assert stats.dropped_left == stats.dropped_right == stats.late == 0
    assert RigState.RUNNING in states
    assert rt.state is RigState.STOPPED


def test_drops_are_counted_and_never_mispaired() -> None:
    cfg = SimConfig(drop_left=0.2, drop_right=0.2, seed=11, skew_ms=3.0, skew_jitter_ms=1.0)
    rt, left, right, pairs, _ = run_rig(cfg, 4.0, "rt-drops")
    assert_pairs_true(pairs)
    both = set(left.seen) & set(right.seen)
    emitted = {p.seq for p in pairs}
    # every trigger both cameras delivered is paired, apart from those in flight at stop
    # and the frames spent locking onto each camera's clock at the start
    assert len(both - emitted) <= 5
    assert emitted <= both
    only_right = set(right.seen) - set(left.seen)
    only_left = set(left.seen) - set(right.seen)
    stats = rt.pairer.stats
    assert stats.dropped_left >= len(only_right) - 3 and stats.dropped_left > 0
    assert stats.dropped_right >= len(only_left) - 3 and stats.dropped_right > 0
    assert stats.skew_max_ms > 2.0


def test_stale_first_frame_is_refused() -> None:
    _rt, left, _, pairs, _ = run_rig(SimConfig(stale_first_frame=True), 2.0, "rt-stale")
    assert left.seen[0] == 2**32 - 1  # the camera did hand out a stale image first
    assert len(pairs) >= 25
    assert_pairs_true(pairs)


def test_gain_is_mirrored_to_the_right_camera() -> None:
    cfg = SimConfig(gain_drift_per_s=10.0)
    rt, _, _right, pairs, _ = run_rig(cfg, 2.5, "rt-gain")
    assert rt.counters.gain_updates > 10
    late = pairs[-10:]
    for p in late:  # the right camera follows one pair behind the left's auto gain
        assert p.right.gain == pytest.approx(p.left.gain, abs=1.5)
    assert late[-1].left.gain > pairs[0].left.gain + 10


def test_disconnect_degrades_and_recovers() -> None:
    cfg = SimConfig(disconnect_left_at_s=1.0, disconnect_for_s=1.0)
    rt, _, _, pairs, states = run_rig(cfg, 4.5, "rt-disc", retry_s=0.2)
    assert RigState.DEGRADED in states
    i = states.index(RigState.DEGRADED)
    assert RigState.RUNNING in states[i:], "never recovered"
    h = rt.health["left"]
    assert h.reconnects >= 1 and "disconnect" in (h.last_error or "")
    assert_pairs_true(pairs)
    gap = [b.seq - a.seq for a, b in itertools.pairwise(pairs)]
    assert max(gap) >= 15  # about a second of triggers without the left camera
    assert pairs[-1].seq > 60


def test_parallel_workers_publish_in_trigger_order() -> None:
    rng = random.Random(5)

    def slow(pair: StereoPair) -> StereoPair:
        time.sleep(rng.uniform(0.0, 0.08))  # later pairs often finish first
        return pair

    rt, _, _, pairs, _ = run_rig(SimConfig(), 3.0, "rt-workers", compute=slow, workers=3)
    assert len(pairs) >= 40
    assert_pairs_true(pairs)  # includes: strictly increasing trigger numbers
    assert rt.counters.processed == len(pairs)


def test_processing_errors_are_counted_not_fatal() -> None:
    def flaky(pair: StereoPair) -> StereoPair:
        if pair.seq % 4 == 0:
            raise RuntimeError("boom")
        return pair

    rt, _, _, pairs, _ = run_rig(SimConfig(), 2.0, "rt-flaky", compute=flaky, workers=2)
    assert rt.counters.process_errors >= 5
    assert pairs and all(p.seq % 4 for p in pairs)
    assert_pairs_true(pairs)
