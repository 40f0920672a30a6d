"""The trigger board's host driver through real pyserial on the Python fake's pty."""

from __future__ import annotations

import itertools
import os
import pty
import threading
import time
import tty

import numpy as np
import pytest
from rigsync.drivers import families as registry
from rigsync.drivers.arduino import (
    ArduinoTrigger,
    NotATrigger,
    TriggerCommandError,
    TriggerController,
    checksum,
    find_ports,
)
from rigsync.drivers.base import DeviceDisconnected, DeviceNotFound, TriggerPulse
from rigsync.drivers.sim.trigger_board import FakeTriggerBoard

from tests.waiting import wait_until


@pytest.fixture
def board():
    b = FakeTriggerBoard(banner=True).start()
    yield b
    b.stop()


@pytest.fixture
def quiet_board():
    """A board that sends no banner (the simulation, a board without DTR reset)."""
    b = FakeTriggerBoard(banner=False).start()
    yield b
    b.stop()


def controller(port: str, **kw) -> TriggerController:
    kw.setdefault("ready_timeout", 2.0)
    kw.setdefault("timeout", 10.0)  # a reply comes at once; a loaded machine may take a while
    kw.setdefault("backoff", (0.02, 0.2))
    return TriggerController(port, **kw)


def test_checksum_is_the_xor_of_the_body() -> None:
    # worked by hand: 'O' ^ 'K' = 0x4F ^ 0x4B = 0x04
    assert checksum("OK") == "04"
    assert checksum("") == "00"


def test_handshake_on_the_banner_does_not_wait_out_the_ready_timeout(board) -> None:
    t0 = time.monotonic()
    with controller(board.port, ready_timeout=60.0) as ctl:
        elapsed = time.monotonic() - t0
        assert ctl.identity.startswith("rigsync-trigger 1.0.0 proto=1")
    assert board.host_opens == 1 and board.boots >= 2  # the open reset the board
    assert elapsed < 30.0  # the banner (20 ms after the open) ended the wait, not the 60 s timeout


def test_handshake_without_a_banner_asks_id(quiet_board) -> None:
    with controller(quiet_board.port, ready_timeout=0.2) as ctl:
        assert ctl.identity.startswith("rigsync-trigger ")
    assert "ID?" in [line.split("*")[0] for line in quiet_board.lines_received]


@pytest.mark.slow
def test_a_device_that_is_not_a_rigsync_trigger_is_refused_saying_what_it_said() -> None:
    with FakeTriggerBoard(impostor="Grbl 1.1h ready") as other:
        # 3 s for the impostor's answer to ID? (it never gives a valid one: the wait is spent)
        ctl = controller(other.port, ready_timeout=0.2, timeout=3.0)
        with pytest.raises(NotATrigger) as info:
            ctl.open()
    msg = str(info.value)
    assert msg.startswith(f"{other.port} is not a rigsync trigger: it said ")
    assert "Grbl 1.1h ready" in msg
    assert not ctl.connected


def test_a_silent_pty_is_not_a_trigger_either() -> None:
    master, slave = pty.openpty()
    tty.setraw(slave)
    try:
        with pytest.raises(NotATrigger, match="it said nothing"):
            controller(os.ttyname(slave), ready_timeout=0.1, timeout=0.2).open()
    finally:
        os.close(slave)
        os.close(master)


def test_a_missing_port_names_the_path(tmp_path) -> None:
    missing = str(tmp_path / "ttyACM9")
    with pytest.raises(DeviceNotFound) as info:
        controller(missing).open()
    assert (
        str(info.value)
        == f"{missing}: no such serial port: nothing at {missing} (is it plugged in?)"
    )


def test_every_command_round_trips(quiet_board) -> None:
    with controller(quiet_board.port, ready_timeout=0.1) as ctl:
        assert ctl.identify().startswith("rigsync-trigger 1.0.0")
        assert ctl.set_rate(30) == pytest.approx(30.0012)  # 16 MHz / 64 / 8333
        assert ctl.set_width(700) == 700
        ctl.set_polarity("low")
        ctl.set_stamps(2)
        st = ctl.status()
        assert (st.running, st.rate_hz, st.width_us, st.polarity, st.stamps) == (
            False, pytest.approx(30.0012), 700, "LOW", 2,
        )  # fmt: skip
        ctl.set_stamps(1)
        ctl.start()
        assert ctl.status().running
        wait_until(lambda: ctl.status().count >= 3, 30.0, "three pulses")
        ctl.stop()
        assert not ctl.status().running
        ctl.reset_counter()
        assert ctl.status().count == 0
        ctl.burst(3)
        wait_until(lambda: not ctl.status().running, 30.0, "the burst to end")
        assert ctl.status().count == 3


@pytest.mark.parametrize(
    ("call", "code"),
    [
        (lambda c: c.set_rate(500), 4),
        (lambda c: c.set_width(5), 4),
        (lambda c: c._command("FLY"), 1),
        (lambda c: c._command("RATE fast"), 3),
    ],
)
def test_refused_commands_raise_with_the_code_and_change_nothing(quiet_board, call, code) -> None:
    with controller(quiet_board.port, ready_timeout=0.1) as ctl:
        before = ctl.status()
        with pytest.raises(TriggerCommandError) as info:
            call(ctl)
        assert info.value.code == code
        after = ctl.status()
        assert (after.rate_hz, after.width_us, after.running) == (
            before.rate_hz, before.width_us, before.running,
        )  # fmt: skip
        assert ctl.stats.refused == 1


def test_burst_while_running_is_refused_as_not_possible(quiet_board) -> None:
    with controller(quiet_board.port, ready_timeout=0.1) as ctl:
        ctl.start()
        with pytest.raises(TriggerCommandError) as info:
            ctl.burst(2)
        assert info.value.code == 5
        ctl.stop()


def test_corrupted_lines_are_counted_and_never_acted_on() -> None:
    with (
        FakeTriggerBoard(banner=False, corrupt_every=3) as b,
        controller(b.port, ready_timeout=0.1) as ctl,
    ):
        ctl.start()
        stamps = [ctl.read_stamp(10.0) for _ in range(8)]
        wait_until(lambda: ctl.stats.bad_lines >= 3, 30.0, "corrupted lines")
        bad, gaps = ctl.stats.bad_lines, ctl.stats.stamp_gaps
        seqs = [s.seq for s in stamps]
        # every third line is corrupt: the stamps it carried are missing from the stream
        assert len(set(seqs)) == len(seqs) and seqs == sorted(seqs)
        assert seqs[-1] - seqs[0] + 1 > len(seqs)
        assert gaps >= 1 and bad >= 3


def test_stamps_stream_with_arrival_times_and_gaps_counted() -> None:
    with (
        FakeTriggerBoard(banner=False, uptime_us=2**33) as b,
        controller(b.port, ready_timeout=0.1) as ctl,
    ):  # past 32 bits
        ctl.set_rate(50)
        ctl.start()
        first = [ctl.read_stamp(10.0) for _ in range(5)]
        assert [s.seq for s in first] == list(range(5))
        assert all(s.device_us > 2**33 for s in first)
        spacing = {b2.device_us - a.device_us for a, b2 in itertools.pairwise(first)}
        assert spacing <= {20000, 19999, 20001}
        assert all(b2.host_ts_ns > a.host_ts_ns for a, b2 in itertools.pairwise(first))
        assert ctl.stats.stamp_gaps == 0
        # every 4th stamp is an expected gap of 4, not a loss
        ctl.set_stamps(4)
        wait_until(lambda: ctl.read_stamp(10.0).seq % 4 == 0, 30.0, "an every-4th stamp")
        more = [ctl.read_stamp(10.0) for _ in range(3)]
        assert [s.seq - more[0].seq for s in more] == [0, 4, 8]
        assert ctl.stats.stamp_gaps == 0
        # a lost stamp (stamps off for a while) is a gap
        ctl.set_stamps(1)
        ctl.read_stamp(10.0)
        ctl.set_stamps(0)
        time.sleep(0.1)  # stamps off across at least two pulses at 50 Hz
        ctl.set_stamps(1)
        ctl.read_stamp(10.0)
        assert ctl.stats.stamp_gaps >= 2


@pytest.mark.parametrize("baud", [9600, 115200])
@pytest.mark.slow
def test_the_lines_time_on_the_wire_is_no_latency(baud: int) -> None:
    """The board's UART sends a byte every ten bit times, so a ``P`` line reaches the
    host after its own length on the wire (at 9600 baud a 20-byte line takes 21 ms).
    That time is known; the clock model must not take it for latency and put every
    pulse that much late."""
    byte_ns = 10e9 / baud
    with (
        FakeTriggerBoard(banner=False, baudrate=baud, uptime_us=10**9) as b,
        controller(b.port, ready_timeout=0.1, baudrate=baud) as ctl,
    ):
        ctl.set_rate(10)
        ctl.start()
        stamps = [ctl.read_stamp(10.0) for _ in range(25)]
        ctl.stop()
        err = []
        for s in stamps:
            truth = b.host_ns_at(s.device_us)
            # the arrival comes after the whole line was sent: P, seq, t_us, checksum, LF
            on_wire = len(f"P {s.seq} {s.device_us}*HH\n") * byte_ns
            assert s.host_ts_ns - truth >= on_wire, (s, truth, on_wire)
            err.append(ctl.clock.to_host_ns(s.device_us) - truth)
    # the model, fed the time each line began to leave, is not: within 1 ms either way
    # (what is left is the pty's own delay and the thread wake-ups of the fake)
    assert abs(float(np.median(err))) < 1e6, err


def test_reconnect_restores_rate_width_polarity_stamps_and_running(board) -> None:
    with controller(board.port, ready_timeout=1.0) as ctl:
        ctl.set_rate(40)
        ctl.set_width(900)
        ctl.set_polarity("low")
        ctl.start()
        ctl.read_stamp(10.0)
        board.disconnect()
        wait_until(lambda: not ctl.connected, 30.0, "the outage to be seen")
        t0 = time.monotonic()
        with pytest.raises(DeviceDisconnected, match="went away"):
            ctl.status()
        assert time.monotonic() - t0 < 5.0  # fails fast, does not wait for the 10 s timeout
        board.reconnect()  # a freshly booted board: defaults until the host restores
        wait_until(lambda: ctl.connected, 60.0, "the reconnect")
        st = ctl.status()
        assert (st.rate_hz, st.width_us, st.polarity, st.running) == (40.0, 900, "LOW", True)
        assert ctl.stats.reconnects == 1
        s = ctl.read_stamp(10.0)
        assert s.seq < 10  # the rebooted board's counter, not the old one
        assert ctl.clock.resets >= 1


def test_find_ports_takes_the_usb_ids_of_trigger_boards() -> None:
    class Info:
        def __init__(self, device, vid, pid):
            self.device, self.vid, self.pid = device, vid, pid

    ports = [
        Info("/dev/ttyACM0", 0x2341, 0x0043),
        Info("/dev/ttyUSB0", 0x1A86, 0x7523),
        Info("/dev/ttyUSB1", 0x10C4, 0xEA60),  # a CP2102: not a trigger board
        Info("/dev/ttyS0", None, None),
    ]
    assert find_ports(lambda: ports) == ["/dev/ttyACM0", "/dev/ttyUSB0"]


def test_auto_with_no_board_names_the_ids_looked_for() -> None:
    with pytest.raises(DeviceNotFound) as info:
        TriggerController("auto", comports=list).open()
    msg = str(info.value)
    assert msg.startswith("auto: no trigger board found")
    assert "2341:0043" in msg and "1a86:7523" in msg and "0403:6001" in msg


@pytest.mark.slow
def test_auto_picks_the_rigsync_trigger_among_several(quiet_board) -> None:
    class Info:
        def __init__(self, device):
            self.device, self.vid, self.pid = device, 0x1A86, 0x7523

    with FakeTriggerBoard(impostor="hello") as other:
        ctl = TriggerController(
            "auto",
            ready_timeout=0.1,
            timeout=5.0,  # the impostor's probe waits it out; the board's answers at once
            comports=lambda: [Info(other.port), Info(quiet_board.port)],
        )
        with ctl:
            assert ctl.port == quiet_board.port


def test_arduino_trigger_through_the_registry(quiet_board) -> None:
    trig = registry.open_trigger(quiet_board.port, rate_hz=20, width_us=500)
    assert isinstance(trig, ArduinoTrigger) and trig.driver == "arduino"
    trig._controller_args["ready_timeout"] = 0.1
    seen: list[TriggerPulse] = []
    done = threading.Event()
    trig.add_listener(lambda p: (seen.append(p), len(seen) >= 3 and done.set()))
    with trig:
        trig.start()
        pulses = [trig.read_pulse(10.0) for _ in range(4)]
        assert done.wait(10.0)
        trig.stop()
        st = trig.controller.status()
    assert [p.seq for p in pulses] == [0, 1, 2, 3]
    assert (st.rate_hz, st.width_us, st.running) == (20.0, 500, False)
    assert [p.seq for p in seen[:3]] == [0, 1, 2]
    for p in pulses:
        # device time in ns from the board's us; host time is when the board's clock read it
        assert p.device_ts_ns % 1000 == 0
        truth = quiet_board.host_ns_at(p.device_ts_ns // 1000)
        assert -1_000_000 < p.host_ts_ns - truth < 50_000_000
    gaps = [b.device_ts_ns - a.device_ts_ns for a, b in itertools.pairwise(pulses)]
    assert all(abs(g - 50_000_000) <= 1000 for g in gaps)
    assert trig.stats.pulses == 4
    assert trig.clock.samples >= 4


def test_a_measured_latency_floor_reaches_the_clock_model() -> None:
    trig = registry.open_trigger("/dev/ttyACM9", rate_hz=20, width_us=500, latency_floor_us=250.5)
    assert isinstance(trig, ArduinoTrigger)
    assert trig.clock.min_latency_ns == 250_500  # taken off every pulse's host time
    assert registry.open_trigger("/dev/ttyACM9", rate_hz=20, width_us=500).clock.min_latency_ns == 0


def test_serial_url_ports_reach_the_same_driver(quiet_board) -> None:
    trig = registry.open_trigger(f"serial://{quiet_board.port}", rate_hz=10, width_us=200)
    trig._controller_args["ready_timeout"] = 0.1
    with trig:
        assert trig.controller.port == quiet_board.port
        assert trig.achieved_rate_hz == 10.0
