"""Sim devices: their state errors, and a stop that names a thread which did
not end (and never lets it come back to life)."""

from __future__ import annotations

import logging
import threading

import pytest
from rigsync.drivers.base import DeviceStateError
from rigsync.drivers.sim import SimCamera, SimConfig, SimTrigger, SimWorld

from tests.waiting import wait_until


@pytest.fixture
def world():
    w = SimWorld.create("simdev", SimConfig(), 320, 240)
    yield w
    SimWorld.remove("simdev")


def test_trigger_state_errors(world) -> None:
    trig = SimTrigger("simdev", rate_hz=50.0)
    with pytest.raises(DeviceStateError, match=r"sim://simdev: start\(\) needs the device open"):
        trig.start()
    with pytest.raises(DeviceStateError, match=r"read_pulse\(\) needs the device started"):
        trig.read_pulse(5.0)  # at once, not after the timeout
    with trig:
        trig.start()
        assert trig.read_pulse(5.0).seq == 0
    with pytest.raises(DeviceStateError, match="but it is closed"):
        trig.read_pulse(5.0)


def test_camera_stop_names_a_sensor_thread_that_does_not_end(world, caplog) -> None:
    cam = SimCamera("simdev.left", channel="simdev", side="left", join_timeout_s=0.1)
    release, blocked = threading.Event(), threading.Event()

    def expose(world, job) -> None:
        blocked.set()
        release.wait(30)

    cam._expose = expose
    trig = SimTrigger("simdev", rate_hz=50.0)
    try:
        cam.open()
        cam.start()
        trig.open()
        trig.start()
        wait_until(blocked.is_set, 30, "the sensor thread to block")
        trig.stop()
        with caplog.at_level(logging.WARNING, logger="rigsync.drivers.base"):
            cam.stop()
        assert cam.stuck_threads == ["simdev.left-sensor"]
        assert any("simdev.left-sensor did not end" in r.getMessage() for r in caplog.records)
        cam.start()  # a new sensor thread; the old one must not come back to life
        release.set()
        wait_until(lambda: cam.stuck_threads == [], 30, "the old sensor thread to end")
        sensors = [t for t in threading.enumerate() if t.name == "simdev.left-sensor"]
        assert len(sensors) == 1
    finally:
        release.set()
        trig.close()
        cam.close()


def test_trigger_stop_names_a_timer_thread_that_does_not_end(world) -> None:
    trig = SimTrigger("simdev", rate_hz=50.0, join_timeout_s=0.1)
    release, blocked = threading.Event(), threading.Event()

    def fire(job) -> None:
        blocked.set()
        release.wait(30)

    world.fire = fire
    try:
        trig.open()
        trig.start()
        wait_until(blocked.is_set, 30, "the timer thread to block")
        trig.stop()
        assert trig.stuck_threads == ["sim://simdev-timer"]
        world.fire = lambda job: None
        trig.start()  # the old timer must stay stopped once it unblocks
        release.set()
        wait_until(lambda: trig.stuck_threads == [], 30, "the old timer thread to end")
        assert [t.name for t in threading.enumerate()].count("sim://simdev-timer") == 1
    finally:
        release.set()
        trig.close()
