"""The driver registry: one front door by kind, and a clear error for a kind
nobody registered."""

from __future__ import annotations

import pytest
from rigsync.drivers import families as registry
from rigsync.drivers.base import DeviceError, DeviceNotFound, NoDriverError
from rigsync.drivers.sim import SimCamera, SimTrigger


def test_open_camera_builds_the_registered_driver_unopened() -> None:
    cam = registry.open_camera("sim", "reg.left", channel="reg", side="left", gain=7.0)
    assert isinstance(cam, SimCamera)
    assert (cam.name, cam.channel, cam.side, cam.get_gain()) == ("reg.left", "reg", "left", 7.0)
    assert not cam.is_open  # the registry builds; the runtime opens


def test_open_trigger_picks_the_driver_by_the_port_scheme() -> None:
    trig = registry.open_trigger("sim://reg", rate_hz=25.0, width_us=300.0)
    assert isinstance(trig, SimTrigger)
    assert (trig.name, trig.channel, trig.rate_hz, trig.width_us) == (
        "sim://reg",
        "reg",
        25.0,
        300.0,
    )


def test_a_registered_factory_gets_the_name_and_settings(monkeypatch) -> None:
    monkeypatch.setattr(registry._cameras, "registered", dict(registry._cameras.registered))
    made = []

    def factory(name: str, **settings):
        made.append((name, settings))
        return "camera"

    registry.register_camera("toy", factory)
    assert registry.open_camera("toy", "c1", fps=5.0) == "camera"
    assert made == [("c1", {"fps": 5.0})]
    assert registry.camera_drivers() == sorted(["gige", "sim", "toy", "ueye", "uvc", "zed"])


def test_unknown_camera_kind_is_no_driver_not_device_not_found() -> None:
    with pytest.raises(NoDriverError) as info:
        registry.open_camera("ueye9000", "rig.left")
    err = info.value
    assert isinstance(err, LookupError) and isinstance(err, DeviceError)
    assert not isinstance(err, DeviceNotFound)  # nothing was looked for
    drivers = ["gige", "sim", "ueye", "uvc", "zed"]
    assert (err.device, err.kind, err.available) == ("rig.left", "ueye9000", drivers)
    assert str(err) == (
        "rig.left: no camera driver 'ueye9000' (available: gige, sim, ueye, uvc, zed)"
    )


def test_an_unknown_trigger_scheme_is_no_driver() -> None:
    with pytest.raises(NoDriverError) as info:
        registry.open_trigger("tcp://h:1", rate_hz=20.0, width_us=500.0)
    err = info.value
    assert (err.device, err.kind, err.available) == ("tcp://h:1", "tcp", ["auto", "serial", "sim"])
    assert str(err) == (
        "tcp://h:1: no trigger driver for 'tcp' ports (available: auto, serial, sim)"
    )


@pytest.mark.parametrize("port", ["/dev/ttyACM0", "serial:///dev/ttyACM0", "auto"])
def test_serial_and_auto_ports_go_to_the_arduino_driver(port: str) -> None:
    """drivers/config.py documents ``auto`` and serial ports: the Arduino
    driver takes them (the object is built, nothing is opened yet)."""
    from rigsync.drivers.arduino import ArduinoTrigger

    trig = registry.open_trigger(port, rate_hz=20.0, width_us=500.0)
    assert isinstance(trig, ArduinoTrigger)
    assert (trig.name, trig.rate_hz, trig.width_us, trig.state) == (port, 20.0, 500.0, "closed")


def test_a_registered_serial_driver_takes_the_documented_ports(monkeypatch) -> None:
    monkeypatch.setattr(registry._triggers, "registered", dict(registry._triggers.registered))
    opened = []
    registry.register_trigger("serial", lambda port, **kw: opened.append((port, kw)) or "t")
    registry.register_trigger("auto", lambda port, **kw: opened.append((port, kw)) or "a")
    assert registry.open_trigger("/dev/ttyACM0", rate_hz=20.0, width_us=500.0) == "t"
    assert registry.open_trigger("auto", rate_hz=10.0, width_us=100.0) == "a"
    assert opened == [
        ("/dev/ttyACM0", {"rate_hz": 20.0, "width_us": 500.0}),
        ("auto", {"rate_hz": 10.0, "width_us": 100.0}),
    ]


@pytest.mark.parametrize(
    ("port", "match"),
    [
        ("", "must be auto, a serial device or a scheme://address, got ''"),
        (" /dev/ttyACM0", "must be auto, a serial device or a scheme://address"),
        ("SIM ://x", "must start with a URL scheme such as sim:// or serial://"),
    ],
)
def test_the_trigger_config_refuses_ports_of_no_shape(port: str, match: str) -> None:
    from pydantic import ValidationError
    from rigsync.drivers.config import TriggerConfig

    with pytest.raises(ValidationError, match=match):
        TriggerConfig(port=port)
    assert TriggerConfig(port="serial:///dev/ttyACM0").port == "serial:///dev/ttyACM0"


def test_with_nothing_registered_the_message_says_none(monkeypatch) -> None:
    monkeypatch.setattr(registry, "_cameras", registry.PluginTable("rigsync.none", {}))
    with pytest.raises(NoDriverError, match=r"no camera driver 'sim' \(available: none\)"):
        registry.open_camera("sim", "c")
