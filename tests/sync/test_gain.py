"""Gain mirroring: hysteresis, rate limit, exposure, the figures it reports,
and on the sim rig: mirrored within one pair, no write storm."""

from __future__ import annotations

import pytest
from rigsync.drivers.sim import SimConfig
from rigsync.sync.gain import GainMirror, MirrorSettings

from tests.sync.test_runtime import GainLog, assert_right_follows_left, last_seq, sim_rig
from tests.waiting import wait_until

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast


class FakeCamera:
    """Records every write, as a device would see them."""

    def __init__(self, gain: float = 0.0, exposure_ms: float = 0.2) -> None:
        self.gain, self.exposure_ms = gain, exposure_ms
        self.gain_writes: list[float] = []
        self.exposure_writes: list[float] = []

    def get_gain(self) -> float:
        return self.gain

    def set_gain(self, value: float) -> None:
        self.gain = value
        self.gain_writes.append(value)

    def set_exposure_ms(self, value: float) -> None:
        self.exposure_ms = value
        self.exposure_writes.append(value)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_moves_below_the_step_are_not_written() -> None:
    cam, clock = FakeCamera(gain=10.0), Clock()
    mirror = GainMirror(cam, MirrorSettings(step=0.5, min_interval_s=0.0), clock)
    for g in (10.2, 9.8, 10.4, 10.1):  # auto gain dithering around 10
        clock.t += 0.05
        assert mirror.update(g) is False
    assert cam.gain_writes == [] and mirror.held_by_step == 4
    clock.t += 0.05
    assert mirror.update(10.6) is True
    # measured from what was written (10.6), not from the last master value
    for g in (10.3, 10.9, 11.0):
        clock.t += 0.05
        mirror.update(g)
    assert cam.gain_writes == [10.6]
    clock.t += 0.05
    mirror.update(11.1)
    assert cam.gain_writes == [10.6, 11.1]


def test_the_rate_limit_holds_a_move_back_to_the_next_pair_after_it() -> None:
    cam, clock = FakeCamera(gain=0.0), Clock()
    mirror = GainMirror(cam, MirrorSettings(step=0.5, min_interval_s=0.1), clock)
    written_at = []
    for k in range(20):  # pairs every 30 ms, the gain ramping 1 per pair
        clock.t = 100.0 + 0.03 * k
        if mirror.update(float(k + 1)):
            written_at.append(round(clock.t - 100.0, 2))
    # never two writes within 0.1 s, and each held move is written once it may be
    assert written_at == [0.0, 0.12, 0.24, 0.36, 0.48]
    assert mirror.held_by_rate == 15 and mirror.writes == 5
    assert cam.gain_writes == [1.0, 5.0, 9.0, 13.0, 17.0]


def test_exposure_is_mirrored_on_request_only() -> None:
    cam, clock = FakeCamera(), Clock()
    plain = GainMirror(cam, MirrorSettings(step=0.5, min_interval_s=0.0), clock)
    plain.update(5.0, master_exposure_ms=1.5)
    assert cam.exposure_writes == [] and cam.gain_writes == [5.0]
    cam2 = FakeCamera()
    both = GainMirror(cam2, MirrorSettings(step=0.5, min_interval_s=0.0, exposure=True), clock)
    both.update(0.1, master_exposure_ms=1.5)  # gain within the step, exposure moved
    assert cam2.exposure_writes == [1.5] and cam2.gain_writes == []


def test_it_reports_master_slave_mismatch_and_writes_per_second() -> None:
    cam, clock = FakeCamera(gain=0.0), Clock()
    mirror = GainMirror(cam, MirrorSettings(step=0.5, min_interval_s=0.0), clock)
    for k in range(10):
        clock.t += 0.1
        mirror.update(float(k), slave_gain=float(k) - 1.0)
    doc = mirror.as_dict()
    assert (doc["master_gain"], doc["slave_gain"], doc["mismatch"]) == (9.0, 8.0, 1.0)
    assert doc["writes"] == 9  # 0.0 equals the slave's gain: nothing to write
    assert doc["writes_per_s"] == pytest.approx(9 / GainMirror.WINDOW_S)
    clock.t += 2 * GainMirror.WINDOW_S
    assert mirror.as_dict()["writes_per_s"] == 0.0


def test_the_sim_rig_mirrors_within_one_pair_without_a_write_storm() -> None:
    """Lighting that makes auto gain move 10 units a second: the right camera
    follows one pair behind (on a host that keeps up; on a loaded one, as far
    behind as the mirror's writes, never further), and is written no more
    often than the gain moves by a step (about 20 writes a second at 20
    pairs/s, never one per frame for a steady gain)."""
    log = GainLog()
    with sim_rig(SimConfig(gain_drift_per_s=10.0), "gain-drift", prepare=log.install) as rig:
        wait_until(lambda: len(rig.pairs) >= 10, 60, "10 pairs")
        wait_until(lambda: last_seq(rig.pairs) - rig.pairs[0].seq >= 60, 60, "3 s of pairs")
    mirror = rig.rt.mirror.as_dict()  # stopped: the last update is the last there was
    assert_right_follows_left(rig, log, rig.pairs)
    _, master, _, slave, _ = log.updates[-1]
    assert (mirror["master_gain"], mirror["slave_gain"]) == (master, slave)
    assert mirror["mismatch"] == pytest.approx(abs(master - slave))
    assert 0 < mirror["writes_per_s"] <= 20.0 + 1e-6


def test_a_steady_gain_is_written_once() -> None:
    with sim_rig(SimConfig(), "gain-steady") as rig:
        wait_until(lambda: len(rig.pairs) >= 40, 60, "40 pairs")
        writes = rig.rt.mirror.writes
    assert writes <= 1  # at most the first alignment
