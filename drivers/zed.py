"""The Stereolabs ZED over UVC, and the ``zed`` rig family.

A ZED is one UVC device whose every frame holds both views side by side
(left eye on the left), so a pair is synchronous by construction: the
``side_by_side`` strategy (``sync.strategies.SideBySideSplitter``) slices each
frame into its two halves as views of the one array, with the frame's one
timestamp, and nothing here copies them. :class:`ZedCamera` is a
:class:`~.uvc.UVCCamera` that asks for a ZED mode (per eye, from
:data:`~.zed_modes.ZED_MODES`; the frame is twice as wide, YUYV as
zed-open-capture sets it) and checks what it got.

A side-by-side video file replays a ZED: its per-eye size is half the file's
width, whatever it is, since a replay need not be a ZED mode.

Calibration: the file ``calibration:`` names, or else the ZED's factory file
``SN<serial>.conf`` found in ``cameras.factory_calibration_dir`` (by default
where zed-open-capture and the ZED SDK keep them). This module only says
where the file is; the calibration side reads it at the per-eye size.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationInfo, field_validator

from .base import CameraInfo, DeviceConfigError, DeviceNotFound
from .config import RigFields, Views
from .discovery import UsbKnown
from .families import CalibrationSource, RigParts
from .uvc import SYSFS_V4L, UVCCamera, is_replay, probe_size
from .zed_modes import ZED_MODES, ZedMode

log = logging.getLogger(__name__)

VENDOR = "2b03"
PRODUCTS = {"f582": "ZED", "f682": "ZED Mini", "f780": "ZED 2", "f880": "ZED 2i"}
#: where zed-open-capture (``~/zed/settings``) and the ZED SDK keep factory files
FACTORY_DIRS = (Path("~/zed/settings"), Path("/usr/local/zed/settings"))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ZedCameras(_Strict):
    """One ZED on USB 3.0, or a side-by-side recording of one.

    ``device``: ``auto`` (the first ZED among the V4L2 nodes), a
    ``/dev/videoN`` node or ``/dev/v4l/by-id`` link, or a side-by-side video
    file to replay (``loop``, ``replay_fps`` as for any UVC replay).
    ``resolution`` and ``fps``: the ZED mode (per eye). ``serial``: the
    camera's serial, for its factory calibration ``SN<serial>.conf`` in
    ``factory_calibration_dir`` (None: ``~/zed/settings``, then
    ``/usr/local/zed/settings``) when the rig names no ``calibration``.
    """

    device: str = "auto"
    serial: Annotated[str, Field(pattern=r"^[0-9]+$")] | None = None
    resolution: Literal["2k", "1080p", "720p", "vga"] = "720p"
    fps: int = Field(default=30, validate_default=True)
    factory_calibration_dir: Path | None = None
    loop: bool = False
    replay_fps: Annotated[float, Field(gt=0.0, le=1000.0)] | None = None
    _replay_size: tuple[int, int] | None = PrivateAttr(default=None)

    @field_validator("fps")
    @classmethod
    def _mode(cls, v: int, info: ValidationInfo) -> int:
        resolution = info.data.get("resolution")
        if resolution is not None and v not in ZED_MODES[resolution].fps:
            allowed = ", ".join(map(str, ZED_MODES[resolution].fps))
            raise ValueError(f"must be one of {allowed} at {resolution}, got {v}")
        return v

    @property
    def mode(self) -> ZedMode:
        return ZED_MODES[self.resolution]

    @property
    def replay(self) -> bool:
        return is_replay(self.device)

    def eye_size(self) -> tuple[int, int]:
        """(width, height) of one view: the mode's, or half a replay file's
        frame (read from the file once; :class:`~.base.DeviceNotFound` if it
        is not there, :class:`~.base.DeviceConfigError` for an odd width)."""
        if not self.replay:
            return self.mode.width, self.mode.height
        if self._replay_size is None:
            width, height = probe_size(self.device)
            if width % 2:
                raise DeviceConfigError(
                    self.device,
                    f"cameras.device: a side-by-side frame has an even width, got {width}",
                )
            self._replay_size = (width // 2, height)
        return self._replay_size

    @property
    def width(self) -> int:
        return self._size()[0]

    @property
    def height(self) -> int:
        return self._size()[1]

    def _size(self) -> tuple[int, int]:
        try:
            return self.eye_size()
        except (DeviceNotFound, DeviceConfigError):
            return self.mode.width, self.mode.height  # shown until the file is there

    def factory_dirs(self) -> list[Path]:
        dirs = (self.factory_calibration_dir,) if self.factory_calibration_dir else FACTORY_DIRS
        return [d.expanduser() for d in dirs]


class ZedFields(RigFields):
    """A ``kind: zed`` rig: one ZED (or a side-by-side replay), matched with
    the ZED study's StereoBM defaults."""

    kind: Literal["zed"]
    MATCHER_PRESET: ClassVar[str | Mapping[str, Any] | None] = "zed"
    cameras: ZedCameras = Field(default_factory=ZedCameras)

    def views(self) -> Views:
        return Views("side_by_side")


def find_zed(sysfs: Path = SYSFS_V4L) -> str:
    """The ``/dev/videoN`` of the first ZED among the V4L2 nodes, by the USB
    ids in each node's modalias (its capture node, index 0), as
    zed-open-capture finds it; :class:`~.base.DeviceNotFound` if none."""
    found = []
    nodes = sorted(
        (p for p in sysfs.glob("video*") if p.name[5:].isdigit()), key=lambda p: int(p.name[5:])
    )
    for node in nodes:
        try:
            alias = (node / "device" / "modalias").read_text().strip().lower()
            index = (node / "index").read_text().strip() if (node / "index").exists() else "0"
        except OSError:
            continue
        if not alias.startswith(f"usb:v{VENDOR}p") or index != "0":
            continue
        product = alias[len(f"usb:v{VENDOR}p") :][:4]
        if product in PRODUCTS:
            found.append((node.name, PRODUCTS[product]))
    if not found:
        ids = ", ".join(f"{VENDOR}:{p}" for p in PRODUCTS)
        raise DeviceNotFound("zed", f"no ZED ({ids}) among the video nodes in {sysfs}")
    if len(found) > 1:
        log.warning(
            "several ZEDs (%s); using /dev/%s: name cameras.device to choose",
            ", ".join(n for n, _ in found),
            found[0][0],
        )
    return f"/dev/{found[0][0]}"


def factory_calibration(serial: str, dirs: list[Path]) -> Path:
    """The factory file ``SN<serial>.conf`` in the first of ``dirs`` that has it."""
    for d in dirs:
        path = d / f"SN{serial}.conf"
        if path.is_file():
            return path
    where = ", ".join(str(d) for d in dirs)
    raise DeviceConfigError(
        f"zed SN{serial}",
        f"calibration: none given and no factory file SN{serial}.conf in {where} "
        f"(download it from Stereolabs for serial {serial}, or set "
        "cameras.factory_calibration_dir or calibration)",
    )


class ZedCamera(UVCCamera):
    """A ZED (or a side-by-side replay) as one ``stereo`` source: each frame
    is both views side by side, mono unless ``color``."""

    driver = "zed"
    MODEL = "Stereolabs ZED"

    def __init__(
        self,
        name: str,
        source: int | str | Path,
        *,
        mode: ZedMode | None = None,
        fps: int | None = None,
        **settings: Any,
    ) -> None:
        self.mode = mode
        if mode is not None:
            fps = fps if fps is not None else mode.fps[-1]
            if fps not in mode.fps:
                allowed = ", ".join(map(str, mode.fps))
                raise DeviceConfigError(
                    name, f"fps must be one of {allowed} at {mode.name}, got {fps}"
                )
            settings.update(width=2 * mode.width, height=mode.height, fourcc="YUYV")
        super().__init__(name, source, fps=fps, **settings)

    def _resolve_source(self) -> int | str | Path:
        return find_zed() if self.source == "auto" else self.source

    def _open(self) -> None:
        super()._open()
        width = self.actual.get("width", 0)
        if width % 2 or width == 0:
            label = self._src.label if self._src else self.source
            self._close()  # the open failed: the base leaves the camera closed
            raise DeviceConfigError(
                self.name, f"{label}: frame width {width}, expected an even width (two views)"
            )

    def info(self) -> CameraInfo:
        base = super().info()
        base.extra["eye_size"] = [base.width // 2, base.height]
        base.extra["mode"] = self.mode.name if self.mode is not None else None
        return base


STEREOLABS = 0x2B03
_OLD_FIRMWARE = (
    "old ZED firmware (product {pid:04x}): zed-open-capture and rigsync refuse it; "
    "update it with ZED Explorer"
)


class ZedFamily:
    """Builds ``kind: zed`` rigs: one :class:`ZedCamera` as the ``stereo``
    source, paired by construction (``side_by_side``)."""

    kinds = ("zed",)
    config_models: ClassVar = {"zed": ZedFields}
    # its devices, for rigsync devices: a ZED is a UVC device (its video node is
    # listed as a zed), its IMU a second USB device
    usb_vendors: ClassVar = {STEREOLABS: "Stereolabs"}
    usb_devices: ClassVar = {
        (STEREOLABS, 0xF582): UsbKnown("zed", "ZED", usb3=True, uvc=True),
        (STEREOLABS, 0xF682): UsbKnown("zed", "ZED Mini", usb3=True, uvc=True),
        (STEREOLABS, 0xF780): UsbKnown("zed", "ZED 2", usb3=True, uvc=True),
        (STEREOLABS, 0xF880): UsbKnown("zed", "ZED 2i", usb3=True, uvc=True),
        (STEREOLABS, 0xF580): UsbKnown(
            "zed", "ZED", usb3=True, warning=_OLD_FIRMWARE.format(pid=0xF580), uvc=True
        ),
        (STEREOLABS, 0xF680): UsbKnown(
            "zed", "ZED Mini", usb3=True, warning=_OLD_FIRMWARE.format(pid=0xF680), uvc=True
        ),
        (STEREOLABS, 0xF681): UsbKnown("zed_sensors", "ZED Mini sensors (IMU)"),
        (STEREOLABS, 0xF781): UsbKnown("zed_sensors", "ZED 2 sensors (IMU)"),
        (STEREOLABS, 0xF881): UsbKnown("zed_sensors", "ZED 2i sensors (IMU)"),
    }

    def build(self, config: Any) -> RigParts:
        name = config.name
        cams: ZedCameras = config.cameras
        replay = cams.replay
        eye = cams.eye_size()
        if config.calibration is not None:
            calibration = CalibrationSource.file(config.calibration, eye)
        elif cams.serial is not None:
            path = factory_calibration(cams.serial, cams.factory_dirs())
            calibration = CalibrationSource.factory(eye, serial=cams.serial, path=path)
        else:
            raise DeviceConfigError(
                name,
                "calibration: a zed rig needs a calibration file, or cameras.serial to find "
                f"its factory file SN<serial>.conf (in {', '.join(map(str, cams.factory_dirs()))})"
                ", got neither",
            )
        device = cams.device  # "auto" is looked for at each open, so a late plug-in works
        settings: dict[str, Any] = dict(
            loop=cams.loop, replay_fps=cams.replay_fps, serial=cams.serial
        )
        if replay:
            camera = ZedCamera(f"{name}.stereo", device, **settings)
            latency = 0.0
        else:
            camera = ZedCamera(f"{name}.stereo", device, mode=cams.mode, fps=cams.fps, **settings)
            latency = 1000.0 / cams.fps  # read-out and USB transfer: about one frame
        return RigParts(
            name=name,
            kind="zed",
            pairing="side_by_side",
            calibration=calibration,
            nominal_latency_ms={"stereo": latency},
            stereo=camera,
        )


FAMILY = ZedFamily()
