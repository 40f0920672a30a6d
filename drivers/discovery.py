"""What is plugged in: the devices each family can find, for ``rigsync devices``.

Each family knows its own devices, as python-can's interfaces report their
own configurations: the USB ids it makes of (``usb_devices``, with
``usb_vendors``) and any listing of its own (``listers``: a uEye SDK's
camera list), attributes of the family object that this module collects
from the registry. What is common to every USB and UVC device (pyusb,
sysfs, pyserial's port list) is here.

Each source is asked on its own and reports what it found or why it could
not look (an SDK or libusb not installed is a line in the answer, not an
error), so one missing driver never hides the others' devices.

Nothing is opened. Opening a camera to ask its name would take it from a rig
that is running, and reading a USB string descriptor (serial number, product
name) through libusb opens the device and needs the access the udev rules
grant. So pyusb is asked only for what libusb caches without opening (ids,
bcdUSB, bus, address, port path, speed), and names and serial numbers come
from sysfs, which the kernel fills in for every user:

- ``usb``: pyusb, for the USB ids the families know and the trigger
  boards' ids (:data:`rigsync.drivers.arduino.USB_IDS`);
- ``serial``: pyserial's ``list_ports`` for the trigger boards' ports;
- ``video4linux``: ``/sys/class/video4linux`` for UVC nodes (ZED, capture
  cards, any UVC camera), with the USB ids from the interface's modalias and
  the link speed of the USB device: a USB 3 camera on a USB 2 link (480 Mbit/s)
  is found but warned about, because its modes will not fit;
- a family's own listers: the uEye SDK's camera list when its library is
  present (the ueye_pair family's ``ueye``).

The same device seen by several sources (a ZED by pyusb and as /dev/video0,
a board by pyusb and as /dev/ttyACM0) is one entry: sources are merged by the
USB port path (``1-3.2``), which pyusb, sysfs and pyserial all know, and
the devices a family's SDK lists by serial number.

Tests point :data:`SYSFS_ROOT`, :data:`USB_BACKEND` and :data:`COMPORTS` at a
fake sysfs tree, a stub pyusb backend and a stub port list (or pass them to
:func:`discover`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: where sysfs is mounted (a test's fake tree instead)
SYSFS_ROOT = Path("/sys")
#: a pyusb backend object; None lets pyusb pick libusb 1.0, OpenUSB or libusb 0.1
USB_BACKEND: Any = None
#: a ``list_ports.comports``-like callable; None: pyserial's own
COMPORTS: Callable[[], Iterable[Any]] | None = None

LIBUSB_HINT = (
    "install libusb 1.0 (Debian/Ubuntu: apt install libusb-1.0-0; Fedora: dnf install libusbx; "
    "macOS: brew install libusb)"
)


@dataclass
class DeviceEntry:
    kind: str  # ueye | zed | zed_sensors | capture_card | uvc | video | trigger_board
    vendor: str
    model: str
    serial: str | None
    address: dict[str, Any] = field(default_factory=dict)  # how a rig config names it
    path: str | None = None  # /dev/video0, /dev/ttyACM0, /dev/bus/usb/001/005
    warnings: list[str] = field(default_factory=list)


@dataclass
class Discovery:
    devices: list[DeviceEntry] = field(default_factory=list)
    unavailable: dict[str, str] = field(default_factory=dict)  # source -> why it was not asked

    def as_list(self) -> list[dict[str, Any]]:
        """``rigsync devices --json``: one object per device (kind, vendor, model,
        serial, path, warnings, and the address a rig config names it by, whose
        ``camera_id`` a uEye camera also carries at the top)."""
        out = []
        for d in self.devices:
            entry = asdict(d)
            if "camera_id" in d.address:
                entry["camera_id"] = d.address["camera_id"]
            out.append(entry)
        return out

    def not_searched(self) -> list[str]:
        """The sources that could not look, one line each, saying why."""
        return [f"{source}: not searched: {why}" for source, why in self.unavailable.items()]

    def table(self) -> list[str]:
        """``rigsync devices`` as plain lines: one row per device in columns as wide
        as their longest value (never the terminal's width, so scripts can cut them),
        each warning on its own line under its device, then the sources that could
        not look."""
        rows = [
            (d.kind, d.vendor, d.model, d.serial or "-", d.path or "-", _usb_column(d))
            for d in self.devices
        ]
        out: list[str] = []
        if rows:
            widths = [max(len(r[i]) for r in (TABLE_COLUMNS, *rows)) for i in range(len(rows[0]))]
            fmt = "  ".join(f"{{:<{w}}}" for w in widths)
            out.append(fmt.format(*TABLE_COLUMNS).rstrip())
            for d, row in zip(self.devices, rows, strict=True):
                out.append(fmt.format(*row).rstrip())
                out.extend(f"  warning: {w}" for w in d.warnings)
        else:
            out.append("no devices found")
        out.extend(self.not_searched())
        return out


TABLE_COLUMNS = ("KIND", "VENDOR", "MODEL", "SERIAL", "PATH", "USB")


def _usb_column(d: DeviceEntry) -> str:
    a = d.address
    parts = [
        a.get("usb_id"),
        f"port {a['usb_port']}" if a.get("usb_port") else None,
        f"{a['speed_mbps']:g} Mbit/s" if a.get("speed_mbps") else None,
    ]
    return " ".join(p for p in parts if p) or "-"


# -- the USB ids rigsync knows --------------------------------------------------------


@dataclass(frozen=True)
class UsbKnown:
    """What a USB id is to rigsync: the entry's kind and model, whether the
    device needs a USB 3 link for its video, a warning the id alone earns, and
    ``uvc``: its video node is listed as this kind (a ZED, a capture card)
    rather than as a plain ``uvc`` camera."""

    kind: str
    model: str
    usb3: bool = False
    warning: str | None = None
    uvc: bool = False


@dataclass(frozen=True)
class Lister:
    """A family's own listing of its devices: ``run(found)`` adds entries of
    ``kind`` (or says under ``found.result.unavailable[name]`` why it could
    not look). ``sdk``: the name of the library it asks; a device of ``kind``
    that libusb sees is then matched to its entry by serial number, and one
    the library does not list is warned about."""

    name: str
    kind: str
    run: Callable[[Found], None]
    sdk: str | None = None


#: the USB-serial chips of trigger boards (the boards' own ids are
#: rigsync.drivers.arduino's)
VENDORS = {
    0x2341: "Arduino",
    0x2A03: "Arduino",
    0x1A86: "QinHeng Electronics",
    0x0403: "FTDI",
}


def _families() -> list[Any]:
    from .families import registered_families

    return registered_families()


def usb_devices() -> dict[tuple[int, int | None], UsbKnown]:
    """(vendor, product) -> what it is, from every family; product None: any
    product of the vendor."""
    table: dict[tuple[int, int | None], UsbKnown] = {}
    for family in _families():
        table.update(getattr(family, "usb_devices", {}))
    return table


def vendor_names() -> dict[int, str]:
    names = dict(VENDORS)
    for family in _families():
        names.update(getattr(family, "usb_vendors", {}))
    return names


def listers() -> dict[str, Lister]:
    """Every family's own listers, by source name."""
    out: dict[str, Lister] = {}
    for family in _families():
        for lister in getattr(family, "listers", ()):
            out[lister.name] = lister
    return out


def known_usb(vid: int, pid: int) -> UsbKnown | None:
    """What rigsync makes of a USB id: a camera, a capture card, a trigger
    board (the ids :mod:`rigsync.drivers.arduino` accepts), or None."""
    from .arduino import USB_IDS, USB_VENDORS

    table = usb_devices()
    hit = table.get((vid, pid)) or table.get((vid, None))
    if hit is not None:
        return hit
    if (vid, pid) in USB_IDS:
        return UsbKnown("trigger_board", USB_IDS[(vid, pid)])
    if vid in USB_VENDORS:
        return UsbKnown("trigger_board", f"{USB_VENDORS[vid]} board")
    return None


def _vendor(vid: int) -> str:
    return vendor_names().get(vid, f"USB vendor {vid:04x}")


def usb3_on_usb2(model: str, speed_mbps: float | None) -> str | None:
    """The warning for a camera that needs USB 3 but linked at USB 2 speed."""
    if speed_mbps is None or speed_mbps > 480:
        return None
    return (
        f"{model} is a USB 3 device on a {speed_mbps:g} Mbit/s (USB 2) link: its video modes "
        "need USB 3 (5000 Mbit/s); plug it into a USB 3 port directly, not through a USB 2 "
        "hub or cable"
    )


# -- sysfs ----------------------------------------------------------------------------


def _read(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return None


def _hex(text: str | None) -> int | None:
    try:
        return int(text, 16) if text else None
    except ValueError:
        return None


def _float(text: str | None) -> float | None:
    try:
        return float(text) if text else None
    except ValueError:
        return None


_MODALIAS = re.compile(r"^usb:v([0-9A-Fa-f]{4})p([0-9A-Fa-f]{4})")


@dataclass
class _SysUsb:
    """A USB device's sysfs attributes (readable without opening it)."""

    port: str  # the device's sysfs name, its port path: 1-3.2
    vid: int | None
    pid: int | None
    serial: str | None
    manufacturer: str | None
    product: str | None
    speed_mbps: float | None
    usb_version: float | None  # bcdUSB as the kernel prints it: 2.10, 3.00
    bus: int | None
    address: int | None

    @classmethod
    def read(cls, d: Path) -> _SysUsb:
        busnum, devnum = _read(d / "busnum"), _read(d / "devnum")
        return cls(
            port=d.name,
            vid=_hex(_read(d / "idVendor")),
            pid=_hex(_read(d / "idProduct")),
            serial=_read(d / "serial") or None,
            manufacturer=_read(d / "manufacturer") or None,
            product=_read(d / "product") or None,
            speed_mbps=_float(_read(d / "speed")),
            usb_version=_float(_read(d / "version")),
            bus=int(busnum) if busnum and busnum.isdigit() else None,
            address=int(devnum) if devnum and devnum.isdigit() else None,
        )


def _sys_usb_device(sysfs: Path, port: str) -> _SysUsb | None:
    d = sysfs / "bus" / "usb" / "devices" / port
    return _SysUsb.read(d) if (d / "idVendor").exists() else None


def _usb_parent(start: Path, root: Path) -> Path | None:
    """The USB device directory above a sysfs node (the one with idVendor)."""
    for d in (start, *start.parents):
        if d == root or root not in d.parents:
            return None
        if (d / "idVendor").exists():
            return d
    return None


def _needs_usb3(info: UsbKnown | None, usb_version: float | None) -> bool:
    return (info is not None and info.usb3) or (usb_version is not None and usb_version >= 3.0)


# -- the merge of what several sources saw --------------------------------------------


class Found:
    """Entries so far, indexed by USB port path so a later source adds to an
    entry instead of repeating it."""

    def __init__(
        self,
        result: Discovery,
        sysfs: Path,
        usb_backend: Any,
        comports: Callable[[], Iterable[Any]] | None,
    ) -> None:
        self.result = result
        self.sysfs = sysfs
        self.usb_backend = usb_backend
        self.comports = comports
        self.by_port: dict[str, DeviceEntry] = {}
        self.listers: dict[str, Lister] = {}

    def add(self, entry: DeviceEntry, port: str | None) -> None:
        self.result.devices.append(entry)
        if port is not None:
            self.by_port[port] = entry

    def at(self, port: str | None) -> DeviceEntry | None:
        return self.by_port.get(port) if port is not None else None


def _fill(
    entry: DeviceEntry, serial: str | None, address: dict[str, Any], warnings: list[str]
) -> None:
    """Add what another source knows to an entry, keeping what it had."""
    if entry.serial is None and serial is not None:
        entry.serial = serial
    for key, value in address.items():
        if value is not None:
            entry.address.setdefault(key, value)
    for w in warnings:
        if w not in entry.warnings:
            entry.warnings.append(w)


# -- the sources ----------------------------------------------------------------------


def _serial_ports(found: Found) -> None:
    """Trigger boards by their serial ports (pyserial)."""
    comports = found.comports
    if comports is None:
        from serial.tools import list_ports

        comports = list_ports.comports
    for info in comports():
        vid, pid = getattr(info, "vid", None), getattr(info, "pid", None)
        if vid is None or pid is None:
            continue
        what = known_usb(vid, pid)
        if what is None or what.kind != "trigger_board":
            continue
        location = getattr(info, "location", None)  # 1-3.2:1.0 on Linux
        port = location.split(":")[0] if location else None
        found.add(
            DeviceEntry(
                kind="trigger_board",
                vendor=getattr(info, "manufacturer", None) or _vendor(vid),
                model=getattr(info, "product", None) or what.model,
                serial=getattr(info, "serial_number", None),
                address={"port": info.device, "usb_id": f"{vid:04x}:{pid:04x}", "usb_port": port},
                path=info.device,
            ),
            port,
        )


def _video4linux(found: Found) -> None:
    """UVC nodes from sysfs, one entry per USB device (a UVC camera has a
    capture node, index 0, and on newer kernels a metadata node beside it)."""
    root = found.sysfs.resolve()  # the nodes' links resolve to real paths: compare like with like
    if not (root / "class").is_dir():
        found.result.unavailable["video4linux"] = f"no sysfs at {found.sysfs} (not Linux?)"
        return
    classdir = root / "class" / "video4linux"
    if not classdir.is_dir():
        return  # no video device, or the videodev module is not loaded: nothing to list

    def number(p: Path) -> tuple[int, str]:
        digits = re.sub(r"\D", "", p.name)
        return (int(digits) if digits else 1 << 30, p.name)

    groups: dict[str, list[tuple[int, Path, Path | None]]] = {}
    for node in sorted(classdir.iterdir(), key=number):
        try:
            device = (node / "device").resolve(strict=True)
        except OSError:
            device = None
        usb_dir = _usb_parent(device, root) if device is not None else None
        key = f"usb:{usb_dir.name}" if usb_dir else f"dev:{device or node.name}"
        index = _read(node / "index")
        groups.setdefault(key, []).append(
            (int(index) if index and index.isdigit() else 0, node, usb_dir)
        )

    for nodes in groups.values():
        nodes.sort(key=lambda n: (n[0], number(n[1])))
        _index, main, usb_dir = nodes[0]
        dev = f"/dev/{main.name}"
        name = _read(main / "name") or main.name
        address: dict[str, Any] = {"device": dev}
        if len(nodes) > 1:
            address["video_nodes"] = [f"/dev/{n[1].name}" for n in nodes]
        modalias = _read(main / "device" / "modalias") or ""
        m = _MODALIAS.match(modalias)
        if usb_dir is None and m is None:
            bus = modalias.split(":", 1)[0] if ":" in modalias else None
            if bus:
                address["bus"] = bus
            found.add(DeviceEntry("video", "-", name, None, address, dev), None)
            continue
        usb = _SysUsb.read(usb_dir) if usb_dir is not None else None
        vid: int | None
        pid: int | None
        if m:
            vid, pid = int(m.group(1), 16), int(m.group(2), 16)
        else:
            assert usb is not None  # no modalias and no USB device: left out above
            vid, pid = usb.vid, usb.pid
        what = known_usb(vid, pid) if vid is not None and pid is not None else None
        kind = what.kind if what and what.uvc else "uvc"
        model = what.model if what and kind != "uvc" else ((usb and usb.product) or name)
        warnings = [what.warning] if what and what.warning else []
        speed = usb.speed_mbps if usb else None
        if _needs_usb3(what, usb.usb_version if usb else None):
            slow = usb3_on_usb2(model, speed)
            if slow:
                warnings.append(slow)
        if vid is not None and pid is not None:
            address["usb_id"] = f"{vid:04x}:{pid:04x}"
        if usb is not None:
            address["usb_port"] = usb.port
        address["speed_mbps"] = speed
        vendor = (
            _vendor(vid)
            if vid in vendor_names()
            else (usb and usb.manufacturer) or (_vendor(vid) if vid is not None else "-")
        )
        found.add(
            DeviceEntry(kind, vendor, model, usb.serial if usb else None, address, dev, warnings),
            usb.port if usb else None,
        )


#: libusb's speed codes -> Mbit/s
_LIBUSB_SPEED = {1: 1.5, 2: 12.0, 3: 480.0, 4: 5000.0, 5: 10000.0}


def _usb(found: Found) -> None:
    """The known USB ids through pyusb, enumerated from libusb's cache."""
    try:
        import usb.core
    except ImportError:
        found.result.unavailable["usb"] = "pyusb is not installed (pip install pyusb)"
        return
    try:
        devices = list(usb.core.find(find_all=True, backend=found.usb_backend))
    except usb.core.NoBackendError:
        found.result.unavailable["usb"] = f"pyusb found no libusb backend: {LIBUSB_HINT}"
        return
    except usb.core.USBError as exc:
        found.result.unavailable["usb"] = f"libusb could not list devices: {exc}"
        return

    # the kinds a family's SDK listed: libusb's devices of those kinds are
    # matched to its entries by serial, and one it does not list is warned about
    sdks = {
        lister.kind: _SdkBooks(lister, found)
        for lister in found.listers.values()
        if lister.sdk is not None
    }

    for dev in devices:
        vid, pid = int(dev.idVendor), int(dev.idProduct)
        what = known_usb(vid, pid)
        if what is None:
            continue
        ports = getattr(dev, "port_numbers", None)
        port = f"{dev.bus}-{'.'.join(map(str, ports))}" if ports else None
        sys = _sys_usb_device(found.sysfs, port) if port else None
        speed = _LIBUSB_SPEED.get(dev.speed) if dev.speed else None
        if speed is None and sys is not None:
            speed = sys.speed_mbps
        bcd = int(getattr(dev, "bcdUSB", 0) or 0)
        warnings = [what.warning] if what.warning else []
        if _needs_usb3(what, (bcd >> 8) + ((bcd >> 4) & 0xF) / 10 if bcd else None):
            slow = usb3_on_usb2(what.model, speed)
            if slow:
                warnings.append(slow)
        node = f"/dev/bus/usb/{dev.bus:03d}/{dev.address:03d}" if dev.bus and dev.address else None
        serial = sys.serial if sys else None
        address = {
            "usb_id": f"{vid:04x}:{pid:04x}",
            "usb_port": port,
            "usb_bus": dev.bus,
            "usb_address": dev.address,
            "speed_mbps": speed,
        }
        sdk = sdks.get(what.kind)
        same = found.at(port)
        if same is None and sdk is not None and serial in sdk.serials:
            same = sdk.serials[serial]
        if same is not None:
            _fill(same, serial, address, warnings)
            if same.path is None:
                same.path = node
            continue
        entry = DeviceEntry(
            what.kind, _vendor(vid), (sys and sys.product) or what.model, serial, address, node
        )
        entry.warnings = warnings
        if what.kind == "trigger_board":
            entry.warnings.append(
                "no serial port for this board: is its driver (cdc_acm, ch341, ftdi_sio) loaded?"
            )
        if sdk is not None and sdk.ok:
            if serial is None:
                sdk.unknown.append(entry)
                continue
            entry.warnings.append(sdk.not_listed)
        found.add(entry, port)

    # devices whose USB serial sysfs does not show: the SDK's list names them
    # already, so only the ones beyond its count are news
    for sdk in sdks.values():
        for entry in sdk.unknown[sdk.listed :]:
            entry.warnings.append(sdk.not_listed)
            found.add(entry, entry.address.get("usb_port"))


class _SdkBooks:
    """What a family's SDK listed of its kind, for libusb's devices to meet."""

    def __init__(self, lister: Lister, found: Found) -> None:
        mine = [e for e in found.result.devices if e.kind == lister.kind]
        self.ok = lister.name not in found.result.unavailable
        self.serials = {e.serial: e for e in mine if e.serial}
        self.listed = len(mine)
        self.unknown: list[DeviceEntry] = []
        self.not_listed = f"the {lister.sdk} does not list this camera"


#: the sources common to every family, asked after the families' own listers
#: (an entry here of a lister's name replaces it: a test's stub SDK)
SOURCES: dict[str, Callable[[Found], None]] = {
    "serial": _serial_ports,
    "video4linux": _video4linux,
    "usb": _usb,
}


def discover(
    *,
    sysfs: Path | None = None,
    usb_backend: Any = None,
    comports: Callable[[], Iterable[Any]] | None = None,
) -> Discovery:
    """Ask every source in turn (later ones add to what earlier ones found);
    a source that cannot look, or fails, says why under ``unavailable``.

    ``sysfs``, ``usb_backend`` and ``comports`` replace :data:`SYSFS_ROOT`,
    :data:`USB_BACKEND` and :data:`COMPORTS` for this call (read when it starts)."""
    result = Discovery()
    found = Found(
        result,
        SYSFS_ROOT if sysfs is None else sysfs,
        USB_BACKEND if usb_backend is None else usb_backend,
        COMPORTS if comports is None else comports,
    )
    found.listers = listers()
    sources = {**{name: lister.run for name, lister in found.listers.items()}, **SOURCES}
    for name, source in sources.items():
        try:
            source(found)
        except Exception as exc:  # one source's bug must not hide the others' devices
            log.warning("device discovery: %s failed", name, exc_info=True)
            result.unavailable.setdefault(name, f"{type(exc).__name__}: {exc}")
    result.devices.sort(key=lambda d: (d.kind, d.path or "", d.serial or ""))
    return result
