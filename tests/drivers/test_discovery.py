"""Discovery without opening anything: a fake sysfs tree laid out as the kernel
lays it out (class/video4linux links into the USB device's interface), a stub
pyusb backend that pyusb's own ``find`` enumerates, and a stub port list.

The expected values come from the fake devices' own descriptions (their ids,
serials and speeds), never from a previous run of the code."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import usb.backend
import usb.core
from rigsync.drivers import discovery
from rigsync.drivers.discovery import discover

PCI = "devices/pci0000:00/0000:00:14.0"


class FakeSysfs:
    """A sysfs tree under tmp_path with USB devices and their video nodes."""

    def __init__(self, root: Path) -> None:
        self.root = root
        (root / "class" / "video4linux").mkdir(parents=True, exist_ok=True)
        (root / "bus" / "usb" / "devices").mkdir(parents=True, exist_ok=True)

    @staticmethod
    def _attrs(d: Path, **attrs: str) -> None:
        d.mkdir(parents=True, exist_ok=True)
        for k, v in attrs.items():
            (d / k).write_text(f"{v}\n")

    def usb_device(
        self,
        port: str,
        vid: int,
        pid: int,
        *,
        speed: str,
        version: str = " 2.00",
        serial: str | None = None,
        product: str | None = None,
        manufacturer: str | None = None,
    ) -> Path:
        bus = port.split("-")[0]
        d = self.root / PCI / f"usb{bus}" / port
        attrs = {
            "idVendor": f"{vid:04x}",
            "idProduct": f"{pid:04x}",
            "speed": speed,
            "version": version,
            "busnum": bus,
            "devnum": str(10 + len(list(self.root.glob(f"{PCI}/usb*/*-*")))),
        }
        if serial is not None:
            attrs["serial"] = serial
        if product is not None:
            attrs["product"] = product
        if manufacturer is not None:
            attrs["manufacturer"] = manufacturer
        self._attrs(d, **attrs)
        link = self.root / "bus" / "usb" / "devices" / port
        link.symlink_to(os.path.relpath(d, link.parent))
        return d

    def video_node(self, n: int, parent: Path, *, name: str, index: int = 0, modalias: str) -> None:
        """/dev/video<n> whose device is ``parent`` (a USB interface or a platform device)."""
        self._attrs(parent, modalias=modalias)
        node = parent / "video4linux" / f"video{n}"
        self._attrs(node, name=name, index=str(index), dev=f"81:{n}")
        (node / "device").symlink_to(os.path.relpath(parent, node))
        link = self.root / "class" / "video4linux" / f"video{n}"
        link.symlink_to(os.path.relpath(node, link.parent))

    def uvc(self, n: int, usb_dir: Path, vid: int, pid: int, name: str, index: int = 0) -> None:
        iface = usb_dir / f"{usb_dir.name}:1.0"
        alias = f"usb:v{vid:04X}p{pid:04X}d0100dcEFdsc02dp01ic0Eisc01ip00in00"
        self.video_node(n, iface, name=name, index=index, modalias=alias)


class StubBackend(usb.backend.IBackend):
    """A pyusb backend with fixed device descriptors; opening anything fails
    the test, because discovery must not open devices."""

    def __init__(self, devices: list[dict[str, Any]]) -> None:
        self.devices = devices

    def enumerate_devices(self):
        yield from range(len(self.devices))

    def get_device_descriptor(self, dev: int) -> SimpleNamespace:
        d = {
            "bLength": 18,
            "bDescriptorType": 1,
            "bcdUSB": 0x0200,
            "bDeviceClass": 0,
            "bDeviceSubClass": 0,
            "bDeviceProtocol": 0,
            "bMaxPacketSize0": 64,
            "bcdDevice": 0x0100,
            "iManufacturer": 1,
            "iProduct": 2,
            "iSerialNumber": 3,
            "bNumConfigurations": 1,
            "port_number": None,
            "port_numbers": None,
            "speed": 3,
            **self.devices[dev],
        }
        if d["port_numbers"] is not None:
            d["port_number"] = d["port_numbers"][-1]
        return SimpleNamespace(**d)

    def open_device(self, dev: int) -> None:
        raise AssertionError(f"discovery opened USB device {self.devices[dev]}")


def usbdev(vid: int, pid: int, bus: int, address: int, ports: tuple[int, ...], **kw: Any) -> dict:
    return {
        "idVendor": vid,
        "idProduct": pid,
        "bus": bus,
        "address": address,
        "port_numbers": ports,
        **kw,
    }


@pytest.fixture(autouse=True)
def no_ueye_sdk(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """No uEye SDK or Aravis unless a test installs one: their fakes are not under test here."""
    from rigsync.drivers.gige import api as aravis
    from rigsync.drivers.ueye import api

    monkeypatch.setenv("RIGSYNC_UEYE_LIB", str(tmp_path / "missing" / "libueye_api.so"))
    # nor Aravis: a fake GigE camera another test runs must not show up here
    monkeypatch.setenv("RIGSYNC_ARAVIS_LIB", str(tmp_path / "missing" / "libaravis-0.8.so.0"))
    api.reset_api()
    aravis.reset_api()
    yield
    api.reset_api()
    aravis.reset_api()


def no_ports() -> list:
    return []


def by_path(found) -> dict[str, Any]:
    return {d.path: d for d in found.devices}


def test_video_nodes_zed_on_usb2_capture_card_and_a_platform_node(tmp_path: Path) -> None:
    sysfs = FakeSysfs(tmp_path / "sys")
    zed = sysfs.usb_device("1-3", 0x2B03, 0xF780, speed="480", version=" 2.10", serial="27164421")
    sysfs.uvc(0, zed, 0x2B03, 0xF780, "ZED 2: ZED 2", index=0)
    sysfs.uvc(1, zed, 0x2B03, 0xF780, "ZED 2: ZED 2", index=1)  # the metadata node
    card = sysfs.usb_device(
        "2-1",
        0x2935,
        0x0008,
        speed="5000",
        version=" 3.00",
        serial="B208200526000",
        manufacturer="Magewell",
        product="USB Capture HDMI+",
    )
    sysfs.uvc(2, card, 0x2935, 0x0008, "USB Capture HDMI+: USB Capture")
    vivid = tmp_path / "sys" / "devices" / "platform" / "vivid.0"
    sysfs.video_node(3, vivid, name="vivid-000-vid-cap", modalias="platform:vivid")

    found = discover(sysfs=sysfs.root, usb_backend=StubBackend([]), comports=no_ports)

    assert sorted(by_path(found)) == ["/dev/video0", "/dev/video2", "/dev/video3"]
    z, c, v = (by_path(found)[p] for p in ("/dev/video0", "/dev/video2", "/dev/video3"))
    assert (z.kind, z.vendor, z.model, z.serial) == ("zed", "Stereolabs", "ZED 2", "27164421")
    assert z.address["usb_id"] == "2b03:f780" and z.address["usb_port"] == "1-3"
    assert z.address["video_nodes"] == ["/dev/video0", "/dev/video1"]
    assert z.address["speed_mbps"] == 480
    assert len(z.warnings) == 1 and "480 Mbit/s" in z.warnings[0] and "USB 3" in z.warnings[0]

    assert (c.kind, c.vendor, c.serial) == ("capture_card", "Magewell", "B208200526000")
    assert c.address["usb_id"] == "2935:0008" and c.warnings == []

    assert (v.kind, v.model, v.serial, v.address.get("bus")) == (
        "video",
        "vivid-000-vid-cap",
        None,
        "platform",
    )
    assert "usb_id" not in v.address and v.warnings == []
    assert found.unavailable.keys() == {"ueye", "gige"}  # only the SDKs are missing


def test_a_usb3_camera_on_a_usb3_link_and_a_usb2_camera_are_not_warned(tmp_path: Path) -> None:
    sysfs = FakeSysfs(tmp_path / "sys")
    zed = sysfs.usb_device("1-2", 0x2B03, 0xF582, speed="5000", version=" 3.00", serial="1234")
    sysfs.uvc(0, zed, 0x2B03, 0xF582, "ZED")
    web = sysfs.usb_device("1-4", 0x046D, 0x0825, speed="480", product="Webcam C270")
    sysfs.uvc(2, web, 0x046D, 0x0825, "UVC Camera (046d:0825)")
    # an unknown camera that says USB 3.2 in its descriptor, on a USB 2 port
    other = sysfs.usb_device("1-5", 0x1234, 0x5678, speed="480", version=" 3.20")
    # its metadata node (index 1) numbered before its capture node: the capture node is its path
    sysfs.uvc(4, other, 0x1234, 0x5678, "Some USB3 cam", index=1)
    sysfs.uvc(5, other, 0x1234, 0x5678, "Some USB3 cam", index=0)

    found = by_path(discover(sysfs=sysfs.root, usb_backend=StubBackend([]), comports=no_ports))

    assert found["/dev/video0"].kind == "zed" and found["/dev/video0"].warnings == []
    web_e = found["/dev/video2"]
    assert (web_e.kind, web_e.model, web_e.address["usb_id"]) == ("uvc", "Webcam C270", "046d:0825")
    assert web_e.warnings == []
    assert "/dev/video4" not in found
    assert found["/dev/video5"].kind == "uvc"
    assert found["/dev/video5"].address["video_nodes"] == ["/dev/video5", "/dev/video4"]
    assert [w for w in found["/dev/video5"].warnings if "480 Mbit/s" in w]


def test_pyusb_devices_by_id_merged_with_their_video_node_and_serial_port(tmp_path: Path) -> None:
    sysfs = FakeSysfs(tmp_path / "sys")
    zed = sysfs.usb_device("1-3", 0x2B03, 0xF880, speed="480", serial="30000123")
    sysfs.uvc(0, zed, 0x2B03, 0xF880, "ZED 2i")
    sysfs.usb_device("1-1.2", 0x2341, 0x0043, speed="12", serial="8573531303735151B0E1")
    sysfs.usb_device("1-1.3", 0x1A86, 0x7523, speed="12")
    sysfs.usb_device("1-1.4", 0x0403, 0x6001, speed="12", serial="A9GJ1CMD")
    sysfs.usb_device("2-2", 0x1409, 0x1000, speed="480")
    sysfs.usb_device("2-3", 0x2A03, 0x0043, speed="12", serial="NO-TTY-1")
    backend = StubBackend(
        [
            usbdev(0x2B03, 0xF880, 1, 5, (3,), speed=3, bcdUSB=0x0210),
            usbdev(0x2B03, 0xF881, 1, 6, (4,), speed=2),  # the ZED 2i's IMU
            usbdev(0x2341, 0x0043, 1, 7, (1, 2), speed=2),
            usbdev(0x1A86, 0x7523, 1, 8, (1, 3), speed=2),
            usbdev(0x0403, 0x6001, 1, 9, (1, 4), speed=2),
            usbdev(0x1409, 0x1000, 2, 3, (2,)),
            usbdev(0x2A03, 0x0043, 2, 4, (3,), speed=2),
            usbdev(0x046D, 0xC52B, 1, 2, (1, 1), speed=2),  # a mouse receiver: not ours
        ]
    )
    ports = [
        SimpleNamespace(
            device="/dev/ttyACM0",
            vid=0x2341,
            pid=0x0043,
            serial_number="8573531303735151B0E1",
            manufacturer="Arduino (www.arduino.cc)",
            product=None,
            location="1-1.2:1.0",
        ),
        SimpleNamespace(
            device="/dev/ttyUSB0",
            vid=0x1A86,
            pid=0x7523,
            serial_number=None,
            manufacturer=None,
            product="USB2.0-Serial",
            location="1-1.3:1.0",
        ),
        SimpleNamespace(
            device="/dev/ttyUSB1",
            vid=0x0403,
            pid=0x6001,
            serial_number="A9GJ1CMD",
            manufacturer="FTDI",
            product="FT232R USB UART",
            location="1-1.4:1.0",
        ),
        SimpleNamespace(device="/dev/ttyS0", vid=None, pid=None, location=None),
    ]

    found = discover(sysfs=sysfs.root, usb_backend=backend, comports=lambda: ports)
    got = by_path(found)

    assert sorted(got) == [
        "/dev/bus/usb/001/006",
        "/dev/bus/usb/002/003",
        "/dev/bus/usb/002/004",
        "/dev/ttyACM0",
        "/dev/ttyUSB0",
        "/dev/ttyUSB1",
        "/dev/video0",
    ], "one entry per device: pyusb's ZED and boards merged into their nodes"
    z = got["/dev/video0"]
    assert (z.kind, z.serial, z.address["usb_bus"], z.address["usb_address"]) == (
        "zed",
        "30000123",
        1,
        5,
    )
    assert len([w for w in z.warnings if "480 Mbit/s" in w]) == 1  # not once per source
    assert got["/dev/bus/usb/001/006"].kind == "zed_sensors"

    acm = got["/dev/ttyACM0"]
    assert (acm.kind, acm.serial, acm.address["port"], acm.address["usb_bus"]) == (
        "trigger_board",
        "8573531303735151B0E1",
        "/dev/ttyACM0",
        1,
    )
    assert got["/dev/ttyUSB0"].kind == "trigger_board" and got["/dev/ttyUSB0"].serial is None
    assert got["/dev/ttyUSB1"].address["usb_id"] == "0403:6001"
    assert all(not got[p].warnings for p in ("/dev/ttyACM0", "/dev/ttyUSB0", "/dev/ttyUSB1"))

    lone = got["/dev/bus/usb/002/004"]  # a board that has no tty: its driver is missing
    assert lone.kind == "trigger_board" and lone.serial == "NO-TTY-1"
    assert any("serial port" in w and "cdc_acm" in w for w in lone.warnings)

    ids = got["/dev/bus/usb/002/003"]
    assert ids.kind == "ueye" and ids.vendor.startswith("IDS")
    assert any("1000" in w and "firmware" in w for w in ids.warnings)
    assert found.unavailable.keys() == {"ueye", "gige"}


def test_usb3_on_usb2_from_pyusb_alone(tmp_path: Path) -> None:
    """A ZED that pyusb sees but that has no video node yet (uvcvideo not bound)."""
    sysfs = FakeSysfs(tmp_path / "sys")
    backend = StubBackend([usbdev(0x2B03, 0xF682, 3, 2, (1,), speed=3)])
    (z,) = discover(sysfs=sysfs.root, usb_backend=backend, comports=no_ports).devices
    assert (z.kind, z.model, z.path) == ("zed", "ZED Mini", "/dev/bus/usb/003/002")
    assert [w for w in z.warnings if "480 Mbit/s" in w]
    fast = StubBackend([usbdev(0x2B03, 0xF682, 3, 2, (1,), speed=4)])
    (z,) = discover(sysfs=sysfs.root, usb_backend=fast, comports=no_ports).devices
    assert z.warnings == []


def test_no_libusb_is_unavailable_with_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """pyusb's own backend search coming back empty, as on a host without libusb."""
    import usb.backend.libusb0
    import usb.backend.libusb1
    import usb.backend.openusb

    for mod in (usb.backend.libusb1, usb.backend.libusb0, usb.backend.openusb):
        monkeypatch.setattr(mod, "get_backend", lambda *a, **k: None)
    sysfs = FakeSysfs(tmp_path / "sys")
    card = sysfs.usb_device("1-1", 0x2935, 0x0001, speed="5000", version=" 3.00")
    sysfs.uvc(0, card, 0x2935, 0x0001, "USB Capture")

    found = discover(sysfs=sysfs.root, comports=no_ports)

    why = found.unavailable["usb"]
    assert "libusb" in why and "install" in why
    assert [d.path for d in found.devices] == ["/dev/video0"], "the other sources still answer"


def test_a_source_that_raises_is_reported_not_raised(tmp_path: Path) -> None:
    def broken() -> list:
        raise OSError(5, "Input/output error")

    found = discover(
        sysfs=FakeSysfs(tmp_path / "s").root, usb_backend=StubBackend([]), comports=broken
    )
    assert "Input/output error" in found.unavailable["serial"]


def test_no_sysfs_says_so(tmp_path: Path) -> None:
    found = discover(sysfs=tmp_path / "nothing", usb_backend=StubBackend([]), comports=no_ports)
    assert str(tmp_path / "nothing") in found.unavailable["video4linux"]
    assert found.devices == []


def test_the_ueye_sdk_list_absorbs_the_usb_entry_of_the_same_camera(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cams = [
        SimpleNamespace(
            model="UI-1221LE-M", serial="4102701234", camera_id=1, device_id=1, in_use=False
        ),
        SimpleNamespace(
            model="UI-1221LE-M", serial="4102701235", camera_id=2, device_id=2, in_use=False
        ),
    ]

    def sdk(found) -> None:  # the SDK source, with a listed pair instead of a library
        for cam in cams:
            found.add(
                discovery.DeviceEntry(
                    "ueye",
                    discovery.vendor_names()[0x1409],
                    cam.model,
                    cam.serial,
                    {"camera_id": cam.camera_id},
                ),
                None,
            )

    monkeypatch.setitem(discovery.SOURCES, "ueye", sdk)
    sysfs = FakeSysfs(tmp_path / "sys")
    sysfs.usb_device("1-1", 0x1409, 0x1221, speed="480", serial="4102701234")
    sysfs.usb_device("1-2", 0x1409, 0x1221, speed="480", serial="4102709999")
    backend = StubBackend([usbdev(0x1409, 0x1221, 1, 4, (1,)), usbdev(0x1409, 0x1221, 1, 5, (2,))])

    found = discover(sysfs=sysfs.root, usb_backend=backend, comports=no_ports)

    by_serial = {d.serial: d for d in found.devices}
    assert sorted(by_serial) == ["4102701234", "4102701235", "4102709999"]
    first = by_serial["4102701234"]
    assert first.address["camera_id"] == 1 and first.path == "/dev/bus/usb/001/004"
    assert by_serial["4102701235"].path is None  # the SDK lists it, USB does not show it
    assert any("SDK does not list" in w for w in by_serial["4102709999"].warnings)


def test_table_has_fixed_columns_and_warnings_under_their_device(tmp_path: Path) -> None:
    sysfs = FakeSysfs(tmp_path / "sys")
    zed = sysfs.usb_device("1-3", 0x2B03, 0xF780, speed="480", serial="27164421")
    sysfs.uvc(0, zed, 0x2B03, 0xF780, "ZED 2")
    ports = [
        SimpleNamespace(
            device="/dev/ttyACM0",
            vid=0x2341,
            pid=0x0043,
            serial_number="85735",
            manufacturer="Arduino",
            product="Uno",
            location="1-1.2:1.0",
        )
    ]
    found = discover(sysfs=sysfs.root, usb_backend=StubBackend([]), comports=lambda: ports)
    lines = found.table()

    header = lines[0].split()
    assert header == ["KIND", "VENDOR", "MODEL", "SERIAL", "PATH", "USB"]
    rows = [ln for ln in lines[1:] if not ln.startswith(" ") and ": not searched:" not in ln]
    assert [r.split()[0] for r in rows] == ["trigger_board", "zed"]
    for col in ("SERIAL", "PATH"):  # every row's value starts under its heading
        at = lines[0].index(col)
        assert {r[at:].split()[0] for r in rows} == (
            {"85735", "27164421"} if col == "SERIAL" else {"/dev/ttyACM0", "/dev/video0"}
        )
    zed_row = lines.index(next(r for r in rows if r.startswith("zed")))
    assert lines[zed_row + 1].startswith("  warning: ") and "480 Mbit/s" in lines[zed_row + 1]
    assert {ln.split(":")[0] for ln in lines if ": not searched: " in ln} == {"ueye", "gige"}


def test_table_with_nothing_attached(tmp_path: Path) -> None:
    found = discover(
        sysfs=FakeSysfs(tmp_path / "s").root, usb_backend=StubBackend([]), comports=no_ports
    )
    assert found.table()[0] == "no devices found"


def test_a_sysfs_root_reached_through_a_link(tmp_path: Path) -> None:
    sysfs = FakeSysfs(tmp_path / "real")
    zed = sysfs.usb_device("1-3", 0x2B03, 0xF582, speed="5000", serial="77")
    sysfs.uvc(0, zed, 0x2B03, 0xF582, "ZED")
    (tmp_path / "link").symlink_to(tmp_path / "real")
    found = discover(sysfs=tmp_path / "link", usb_backend=StubBackend([]), comports=no_ports)
    (z,) = found.devices
    assert (z.kind, z.serial, z.address.get("usb_port")) == ("zed", "77", "1-3")
