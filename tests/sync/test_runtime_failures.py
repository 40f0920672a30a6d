"""Every loop of the rig runtime, fed an exception it did not expect: the
thread carries on (or the rig degrades with the reason), the error is counted
per stage and kept with its time, and ``stop()`` names a thread that did not
end."""

from __future__ import annotations

import logging
import threading
from datetime import datetime

import pytest
from rigsync.drivers import base
from rigsync.drivers.base import Frame
from rigsync.drivers.clock import REAL, SimClock
from rigsync.drivers.sim import SimConfig, SimTrigger
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigState

from tests.sync.test_runtime import SimRig, assert_pairs_true, sim_rig
from tests.waiting import step_until, wait_until

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

SMALL = (320, 240)  # enough for the trigger code burnt into each image, quick to render


class Switch:
    """Fails while on; counts the calls it failed."""

    def __init__(self, on: bool = True) -> None:
        self.on = on
        self.failed = 0

    def __call__(self, message: str = "injected") -> None:
        if self.on:
            self.failed += 1
            raise RuntimeError(message)


def test_publish_errors_do_not_kill_the_worker() -> None:
    def publish(pair: StereoPair, result: object) -> None:
        if pair.seq % 3 == 0:
            raise ValueError(f"publish of {pair.seq} refused")

    with sim_rig(SimConfig(), "rf-publish", publish=publish, size=SMALL) as rig:
        rt = rig.rt
        wait_until(lambda: rt.counters.publish_errors >= 3, 60, "3 failed publishes")
        wait_until(lambda: rt.counters.processed >= 20, 60, "20 published pairs")
        assert f"{rt.name}-process-0" in rt.threads  # the only worker is still there
        assert rt.state is RigState.RUNNING, rt.reason
    # read once stopped: while running, a publish could fail between the snapshot and the
    # reads of rt.errors below, which would then be of a later error than the snapshot's
    snap = rt.snapshot()
    # the recording publish appends only after the injected one passed
    assert rig.pairs and all(p.seq % 3 for p in rig.pairs)
    assert_pairs_true(rig.pairs)
    errors = snap["errors"]
    assert errors["counts"]["publish"] >= 3
    assert rt.errors.counts["publish"] == rt.counters.publish_errors
    last = errors["last"]
    assert last["stage"] == "publish" and last["type"] == "ValueError"
    assert last["error"].startswith("publish of ") and last["error"].endswith(" refused")
    assert 0.0 <= last["age_s"] < 60.0
    assert abs(datetime.fromisoformat(last["at"]).timestamp() - rt.errors.last.at) < 0.01


def test_every_pair_failing_degrades_with_the_reason_and_recovers() -> None:
    switch = Switch()

    def compute(pair: StereoPair) -> StereoPair:
        switch("matcher exploded")
        return pair

    with sim_rig(SimConfig(), "rf-compute", compute=compute, size=SMALL) as rig:
        rt = rig.rt
        reason = wait_until(
            lambda: rt.state is RigState.DEGRADED and rt.reason, 60, "the rig to degrade"
        )
        assert "processing failed" in reason and "matcher exploded" in reason
        # the snapshot carries the reason (its count of pairs may have grown meanwhile)
        snapped = rt.snapshot()["reason"]
        assert snapped.startswith("processing failed for the last")
        assert "matcher exploded" in snapped
        assert not rig.pairs
        switch.on = False
        wait_until(lambda: rt.state is RigState.RUNNING, 60, "the rig to recover")
        assert rt.reason is None
        wait_until(lambda: rig.pairs, 60, "a published pair")
    assert rt.counters.process_errors == switch.failed >= rt.PROCESS_FAIL_PAIRS
    assert rt.errors.counts["compute"] == switch.failed


def test_a_pair_that_never_finishes_processing_degrades_and_recovers(monkeypatch) -> None:
    """Pairs keep coming but processing is stuck (a matcher that takes minutes on
    a huge disparity range): the rig says so instead of running with stale results."""
    clock = SimClock(paused=True)
    release = clock.event()

    def compute(pair: StereoPair) -> StereoPair:
        clock.wait(release, 60)  # stuck (in simulated time) until the test lets it go
        return pair

    with sim_rig(SimConfig(), "rf-stall", compute=compute, size=SMALL, clock=clock) as rig:
        rt = rig.rt
        monkeypatch.setattr(rt, "PROCESS_STALL_S", 1.5)
        reason = step_until(
            clock, lambda: rt.state is RigState.DEGRADED and rt.reason, 3.0, "the rig to degrade"
        )
        assert clock.monotonic() - rig.t0 >= 1.5  # not before the stall limit
        assert "processing stalled: no pair finished" in reason, reason
        assert rt.counters.pipeline_drops > 0  # the pairs it could not take were dropped
        release.set()
        step_until(clock, lambda: rt.state is RigState.RUNNING, 1.0, "the rig to recover")
        step_until(clock, lambda: rig.pairs, 1.0, "a published pair")


def test_every_publish_failing_degrades_too() -> None:
    def publish(pair: StereoPair, result: object) -> None:
        raise OSError("client gone")

    with sim_rig(SimConfig(), "rf-pubfail", publish=publish, size=SMALL) as rig:
        rt = rig.rt
        reason = wait_until(
            lambda: rt.state is RigState.DEGRADED and rt.reason, 60, "the rig to degrade"
        )
    assert "publish" in reason and "client gone" in reason
    assert rt.counters.processed == 0


def test_a_driver_bug_in_read_is_a_device_failure_with_the_reason() -> None:
    switch = Switch()
    with sim_rig(SimConfig(), "rf-read", size=SMALL, retry_s=0.05) as rig:
        rt = rig.rt
        wait_until(lambda: rt.state is RigState.RUNNING, 60, "the rig to run")
        real_read = rig.right._camera.read

        def read(timeout: float) -> Frame:
            switch("driver bug")
            return real_read(timeout)

        rig.right._camera.read = read
        reason = wait_until(
            lambda: rt.state is RigState.DEGRADED and rt.reason, 60, "the rig to degrade"
        )
        assert "right" in reason and "RuntimeError: driver bug" in reason
        switch.on = False
        wait_until(lambda: rt.state is RigState.RUNNING, 60, "the rig to recover")
        n = len(rig.pairs)
        wait_until(lambda: len(rig.pairs) > n + 5, 60, "pairs after the recovery")
    assert rt.errors.counts["capture-right"] == switch.failed > 0
    assert rt.health["right"].reconnects >= 1
    assert "driver bug" in (rt.health["right"].last_error or "")
    assert "capture-left" not in rt.errors.counts


def test_the_pairing_thread_survives_an_exception() -> None:
    switch = Switch()
    with sim_rig(SimConfig(), "rf-pair", size=SMALL) as rig:
        rt = rig.rt
        real_assign = rt.book.assign

        def assign(frame, timing):
            if switch.failed < 5:
                switch("bad frame")
            return real_assign(frame, timing)

        rt.book.assign = assign
        wait_until(lambda: len(rig.pairs) >= 10, 60, "10 pairs")
    assert rt.errors.counts["pair"] == 5
    assert_pairs_true(rig.pairs)


def test_gain_mirroring_errors_never_cost_a_pair() -> None:
    switch = Switch()

    def stuck_register(rig: SimRig) -> None:
        rig.right._camera.set_gain = lambda value: switch("gain register stuck")

    # installed before the rig starts: set after, a first pair could come before it and
    # be mirrored (a loaded machine is slow to get back to the test after start())
    cfg = SimConfig(gain_drift_per_s=20.0)
    with sim_rig(cfg, "rf-gain", size=SMALL, prepare=stuck_register) as rig:
        rt = rig.rt
        wait_until(lambda: switch.failed >= 2, 60, "2 failed gain updates")
        n = rt.pairer.stats.pairs
        wait_until(lambda: rt.pairer.stats.pairs >= n + 10, 60, "10 more pairs")
        wait_until(lambda: rt.counters.processed >= n + 5, 60, "those pairs published")
    assert rt.errors.counts["gain"] == switch.failed
    assert rt.errors.last_in("gain").error == "gain register stuck"
    assert rt.counters.gain_updates == 0


def test_stop_reports_a_thread_that_does_not_end(caplog) -> None:
    release = threading.Event()
    blocked = threading.Event()

    def publish(pair: StereoPair, result: object) -> None:
        blocked.set()
        release.wait(30)

    try:
        # real time: what is proved is a real thread that does not end
        with sim_rig(SimConfig(), "rf-stuck", publish=publish, size=SMALL, clock=REAL) as rig:
            rt = rig.rt
            wait_until(blocked.is_set, 60, "publish to block")
            with caplog.at_level(logging.WARNING, logger="rigsync.sync.runtime"):
                # the blocked worker is joined first and takes the whole timeout: the
                # others must have ended by then, which a loaded machine may not do in 0.2 s
                stuck = rt.stop(join_timeout_s=5.0)
            assert stuck == [f"{rt.name}-process-0"]
            assert any(
                f"{rt.name}-process-0" in r.getMessage() and "did not end" in r.getMessage()
                for r in caplog.records
            )
            assert rt.state is RigState.STOPPED
            assert rt.snapshot()["threads"]["not_ended"] == stuck
            assert rt.snapshot()["threads"]["alive"] == [f"{rt.name}-process-0"]
            # and the interpreter's exit will wait for it (base.left_running)
            assert f"{rt.name}-process-0" in {t.name for t in base._left_running}
            # a new start must not be joined by the old worker once it unblocks
            rt.start()
            release.set()
            wait_until(lambda: rt.stuck_threads == [], 30, "the stuck worker to end")
            n = len(rig.pairs)
            wait_until(lambda: len(rig.pairs) > n + 3, 60, "pairs after the restart")
            assert rt.stop() == []
    finally:
        release.set()


def test_stop_reports_a_device_thread_that_does_not_end() -> None:
    release = threading.Event()
    with sim_rig(SimConfig(), "rf-devstuck", size=SMALL, clock=REAL) as rig:  # real threads
        rt = rig.rt
        trigger: SimTrigger = rt.trigger
        trigger.join_timeout_s = 0.1
        wait_until(lambda: rt.state is RigState.RUNNING, 60, "the rig to run")
        world = trigger._world
        real_fire = world.fire
        blocked = threading.Event()

        def fire(job) -> None:
            blocked.set()
            release.wait(30)

        world.fire = fire
        try:
            wait_until(blocked.is_set, 30, "the timer thread to block")
            # the capture and trigger threads end once their 1 s reads time out (no pulse
            # comes): time enough for that on a loaded machine, only the timer stays
            stuck = rt.stop(join_timeout_s=10.0)
            assert stuck == ["sim://rf-devstuck-timer"]
        finally:
            release.set()
            world.fire = real_fire
        wait_until(lambda: rt.stuck_threads == [], 30, "the timer thread to end")


def test_a_camera_that_never_opens_is_degraded_not_starting() -> None:
    cfg = SimConfig(disconnect_left_at_s=0.0, disconnect_for_s=1e6)
    with sim_rig(cfg, "rf-absent", size=SMALL, retry_s=0.05) as rig:
        rt = rig.rt
        reason = wait_until(lambda: rt.health["left"].errors >= 2 and rt.reason, 60, "retries")
        assert rt.state is RigState.DEGRADED
        assert reason.startswith("left rf-absent.left: ") and "not on the bus" in reason
        assert rt.last_pair_at is None
