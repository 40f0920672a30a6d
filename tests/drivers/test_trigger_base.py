"""TriggerBase: the lifecycle every trigger inherits (the same as a camera's),
its state errors, rate checks and pulse counters; and SimTrigger on it."""

from __future__ import annotations

import pytest
from rigsync.drivers.base import (
    DeviceConfigError,
    DeviceDisconnected,
    DeviceError,
    DeviceStateError,
    DeviceTimeout,
    TriggerBase,
    TriggerPulse,
)
from rigsync.drivers.clock import SimClock
from rigsync.drivers.sim import SimConfig, SimTrigger, SimWorld

from tests.drivers.hooks import RecordedHooks


class FakeTrigger(RecordedHooks, TriggerBase):
    """Records the hooks it was called with; ``fail`` makes one hook raise."""

    driver = "fake"

    def __init__(self, name: str = "trig0", rate_hz: float = 20.0, width_us: float = 500.0):
        super().__init__(name, rate_hz=rate_hz, width_us=width_us)
        self._init_hooks()
        self.seq = 0

    def _read_pulse(self, timeout: float) -> TriggerPulse:
        if self.read_result is not None:
            raise self.read_result
        self.seq += 1
        return TriggerPulse(self.seq, 1000 * self.seq)


def test_lifecycle_moves_through_the_states_and_calls_each_hook_once() -> None:
    trig = FakeTrigger()
    assert trig.state == "closed"
    trig.open()
    trig.open()
    assert trig.state == "open" and trig.is_open
    trig.start()
    trig.start()
    assert trig.state == "started"
    assert trig.read_pulse(0.1).seq == 1
    trig.stop()
    trig.stop()
    assert trig.state == "open"
    trig.close()
    trig.close()
    assert trig.state == "closed"
    assert trig.calls == ["open", "start", "stop", "close"]


@pytest.mark.parametrize(
    ("setup", "call", "state", "needed"),
    [
        ([], "read_pulse", "closed", "started"),  # read before open
        (["open"], "read_pulse", "open", "started"),  # read before start
        (["open", "start", "stop"], "read_pulse", "open", "started"),  # after stop
        (["open", "start", "close"], "read_pulse", "closed", "started"),  # after close
        ([], "start", "closed", "open"),  # start before open
        (["open", "close"], "start", "closed", "open"),  # start after close
    ],
)
def test_calls_the_state_does_not_allow_raise_a_state_error(
    setup: list[str], call: str, state: str, needed: str
) -> None:
    trig = FakeTrigger()
    for step in setup:
        getattr(trig, step)()
    hooks_before = list(trig.calls)
    with pytest.raises(DeviceStateError) as info:
        trig.read_pulse(0.1) if call == "read_pulse" else trig.start()
    err = info.value
    assert (err.device, err.call, err.state, err.needed) == ("trig0", call, state, needed)
    assert str(err) == f"trig0: {call}() needs the device {needed}, but it is {state}"
    assert not isinstance(err, DeviceError)  # a usage error: the runtime must not retry it
    assert trig.calls == hooks_before
    assert trig.state == state
    assert trig.stats.pulses == 0


def test_a_failed_open_or_start_leaves_the_state_as_it_was() -> None:
    trig = FakeTrigger()
    trig.fail["open"] = DeviceError("trig0", "no board")
    with pytest.raises(DeviceError):
        trig.open()
    assert trig.state == "closed"
    del trig.fail["open"]
    trig.open()
    trig.fail["start"] = DeviceError("trig0", "no reply")
    with pytest.raises(DeviceError):
        trig.start()
    assert trig.state == "open"


def test_close_ends_closed_even_when_stopping_fails_and_reopens() -> None:
    trig = FakeTrigger()
    trig.open()
    trig.start()
    trig.fail["stop"] = DeviceDisconnected("trig0", "unplugged")
    with pytest.raises(DeviceDisconnected):
        trig.close()
    assert trig.calls[-2:] == ["stop", "close"]
    assert trig.state == "closed"
    del trig.fail["stop"]
    trig.open()
    assert trig.state == "open"


def test_context_manager_closes_on_an_exception() -> None:
    trig = FakeTrigger()
    with pytest.raises(ZeroDivisionError), trig as entered:
        assert entered is trig
        trig.start()
        _ = 1 / 0
    assert trig.state == "closed"
    assert trig.calls == ["open", "start", "stop", "close"]


def test_read_pulse_counts_pulses_timeouts_and_errors() -> None:
    trig = FakeTrigger()
    trig.open()
    trig.start()
    trig.read_pulse(0.1)
    trig.read_pulse(0.1)
    trig.read_result = DeviceTimeout("trig0", "no pulse")
    with pytest.raises(DeviceTimeout):
        trig.read_pulse(0.1)
    trig.read_result = DeviceDisconnected("trig0", "gone")
    with pytest.raises(DeviceDisconnected):
        trig.read_pulse(0.1)
    assert trig.stats.as_dict() == {
        "pulses": 2,
        "timeouts": 1,
        "errors": 1,
        "last_host_ts_ns": 2000,
    }


@pytest.mark.parametrize(
    ("rate_hz", "width_us", "match"),
    [
        (0.0, 500.0, r"rate_hz must be in \(0, 1000\], got 0.0"),
        (1500.0, 100.0, r"rate_hz must be in \(0, 1000\], got 1500.0"),
        (20.0, 0.0, "width_us must be positive, got 0.0"),
        (20.0, 50_000.0, r"width_us 50000.0 does not fit a 20.0 Hz period \(50000 us\)"),
    ],
)
def test_rate_and_width_are_checked_once_for_every_driver(
    rate_hz: float, width_us: float, match: str
) -> None:
    with pytest.raises(DeviceConfigError, match=match) as info:
        FakeTrigger(rate_hz=rate_hz, width_us=width_us)
    assert info.value.device == "trig0"


def test_set_rate_on_a_stopped_trigger_but_not_a_running_one_without_the_hook() -> None:
    trig = FakeTrigger(width_us=2000.0)
    trig.open()
    trig.set_rate(50.0)
    assert trig.rate_hz == 50.0
    with pytest.raises(DeviceConfigError, match=r"rate_hz must be in \(0, 1000\], got 2500.0"):
        trig.set_rate(2500.0)
    with pytest.raises(DeviceConfigError, match=r"width_us 2000.0 does not fit a 600.0 Hz"):
        trig.set_rate(600.0)  # a 2 ms pulse needs a period over 2 ms
    assert trig.rate_hz == 50.0
    trig.start()
    with pytest.raises(DeviceConfigError, match="cannot change the rate while started"):
        trig.set_rate(10.0)  # the default hardware cannot: refused, not ignored
    assert trig.rate_hz == 50.0


@pytest.fixture
def world():
    w = SimWorld.create("trigbase", SimConfig(), 320, 240)
    yield w
    SimWorld.remove("trigbase")


def test_sim_trigger_is_a_trigger_base_and_counts_its_pulses() -> None:
    """On simulated time in steps: 100 Hz, the first pulse 5 ms after the start,
    so 34 ms give exactly pulses 0, 1 and 2 at 5, 15 and 25 ms, however loaded
    the machine (on real time, a late timer thread skips pulses)."""
    clock = SimClock(paused=True)
    SimWorld.create("trigbase-pulses", SimConfig(), 320, 240, clock=clock)
    trig = SimTrigger("trigbase-pulses", rate_hz=100.0)
    assert isinstance(trig, TriggerBase)
    try:
        with trig:
            trig.start()
            t0 = clock.monotonic_ns()
            clock.advance(0.034)
            pulses = [trig.read_pulse(0.0) for _ in range(3)]
            with pytest.raises(DeviceTimeout):
                trig.read_pulse(0.0)  # no fourth: it is due at 35 ms
            clock.resume()
    finally:
        SimWorld.remove("trigbase-pulses")
    assert [p.seq for p in pulses] == [0, 1, 2]
    assert [p.host_ts_ns - t0 for p in pulses] == [5_000_000, 15_000_000, 25_000_000]
    assert [p.device_ts_ns for p in pulses] == [0, 10_000_000, 20_000_000]
    assert trig.stats.pulses == 3 and trig.stats.timeouts == 1
    assert trig.state == "closed"


def test_sim_trigger_changes_its_rate_while_started(world) -> None:
    """The trigger's own clock shows the period: each pulse after the change
    is one new period after the one before (seq steps count skipped pulses,
    so a loaded machine cannot fail this)."""
    trig = SimTrigger("trigbase", rate_hz=50.0, width_us=100.0)
    with trig:
        trig.start()
        before = [trig.read_pulse(5.0) for _ in range(3)]
        trig.set_rate(200.0)
        after = [trig.read_pulse(5.0) for _ in range(12)]
    assert trig.rate_hz == 200.0
    steps = [
        ((b.device_ts_ns - a.device_ts_ns), b.seq - a.seq)
        for a, b in zip([*before, *after], [*before, *after][1:], strict=False)
    ]
    periods = {dt // dseq for dt, dseq in steps}
    assert periods <= {20_000_000, 5_000_000}
    assert steps[-1][0] // steps[-1][1] == 5_000_000  # the new period, in the end
    assert steps[0][0] // steps[0][1] == 20_000_000  # the old one before the change
