"""The ``ueye_pair`` rig family: two IDS uEye cameras and how they are synchronised.

``cameras.sync: trigger`` (the UAV rig): the trigger board pulses both
cameras' trigger inputs and reports each pulse, so frames are paired by
trigger sequence and checked by the cameras' own exposure clocks.
``cameras.sync: flash``: the left camera free-runs and its flash output
fires the right one's trigger input (the ueye_cam master/slave wiring); no
pulse reaches the host, so frames are paired by the cameras' frame numbers.
The calibration is the file the config names. On the fake SDK the cables
are simulated (:mod:`.wiring`).
"""

from __future__ import annotations

from typing import Any, ClassVar

from ..base import DeviceError, DeviceNotFound, Trigger
from ..config import UEyePairFields
from ..discovery import DeviceEntry, Found, Lister, UsbKnown
from ..families import CalibrationSource, RigParts, open_configured_trigger
from . import api as api_mod
from . import wiring
from .camera import UEyeCamera

READOUT_MS = 8.0  # 752x480 at the UAV rig's 20 MHz pixel clock, plus USB transfer


IDS = 0x1409


def list_ueye(found: Found) -> None:
    """The uEye SDK's camera list (``rigsync devices``), when its library is present."""
    from .camera import list_cameras

    try:
        api = api_mod.get_api()
        cameras = list_cameras(api)
    except DeviceError as exc:
        found.result.unavailable["ueye"] = str(exc)
        return
    for cam in cameras:
        found.add(
            DeviceEntry(
                kind="ueye",
                vendor=UEyeFamily.usb_vendors[IDS],
                model=cam.model,
                serial=cam.serial,
                address={
                    "camera_id": cam.camera_id,
                    "device_id": cam.device_id,
                    "in_use": cam.in_use,
                    "library": api.path,
                },
            ),
            None,
        )


class UEyeFamily:
    kinds = ("ueye_pair",)
    config_models: ClassVar = {"ueye_pair": UEyePairFields}
    # its devices, for rigsync devices
    usb_vendors: ClassVar = {IDS: "IDS Imaging Development Systems"}
    usb_devices: ClassVar = {
        (IDS, 0x1000): UsbKnown(
            "ueye",
            "uEye camera (starter firmware)",
            warning="uEye camera without its firmware (product 1000): the uEye SDK's USB daemon "
            "(ueyeusbd) loads it; is the daemon running?",
        ),
        (IDS, None): UsbKnown("ueye", "uEye camera"),
    }
    listers: ClassVar = (Lister("ueye", "ueye", list_ueye, sdk="uEye SDK"),)

    def build(self, config: Any) -> RigParts:
        name = config.name
        cams = config.cameras
        calibration = CalibrationSource.required_file(config, (cams.width, cams.height))
        flash = cams.sync == "flash"
        edge = cams.trigger_edge
        common: dict[str, Any] = dict(
            width=cams.width,
            height=cams.height,
            pixel_clock_mhz=cams.pixel_clock_mhz,
            fps=cams.fps,
            exposure_ms=cams.exposure_ms,
            gain=cams.gain,
            param_mode=cams.param_mode,
            param_file=cams.param_file,
            buffers=cams.buffers,
        )
        sides = {"left": cams.left, "right": cams.right}
        left = UEyeCamera(
            f"{name}.left",
            **_identity(cams.left),
            auto_gain=cams.auto_gain,
            mirror_updown=cams.left.mirror_updown,
            mirror_leftright=cams.left.mirror_leftright,
            trigger="freerun" if flash else edge,
            flash=("freerun_hi" if edge == "rising" else "freerun_lo") if flash else "off",
            flash_delay_us=cams.flash_delay_us,
            flash_duration_us=cams.flash_duration_us,
            **common,
        )
        right = UEyeCamera(
            f"{name}.right",
            **_identity(cams.right),
            auto_gain=False,  # the mirror sets it to the left's gain
            mirror_updown=cams.right.mirror_updown,
            mirror_leftright=cams.right.mirror_leftright,
            trigger=edge,
            **common,
        )
        trigger: Trigger | None = None
        if not flash:
            t = config.trigger
            trigger = open_configured_trigger(t)
        _wire_if_fake(trigger, sides)
        latency = cams.exposure_ms + READOUT_MS
        return RigParts(
            name=name,
            kind="ueye_pair",
            pairing="frame_counter" if flash else "trigger",
            calibration=calibration,
            nominal_latency_ms={"left": latency, "right": latency},
            left=left,
            right=right,
            trigger=trigger,
            pairing_params={"fps": cams.fps} if flash else {},
        )


def _identity(side: Any) -> dict[str, Any]:
    """How the config names one camera: its serial if given, else its camera id."""
    return {"serial": side.serial} if side.serial is not None else {"camera_id": side.id}


def _wire_if_fake(trigger: Trigger | None, sides: dict[str, Any]) -> None:
    """On the fake SDK, put in the cables a real rig has (nothing on a real SDK,
    and nothing when no SDK is installed: opening the cameras says so)."""
    try:
        api = api_mod.get_api()
    except api_mod.UEyeLibraryNotFound:
        return
    lib = wiring.fake_library(api)
    if lib is None:
        return
    try:
        ids = {k: wiring.camera_id(api, camera_id=s.id, serial=s.serial) for k, s in sides.items()}
    except LookupError as exc:
        raise DeviceNotFound("ueye", str(exc)) from None
    if trigger is not None:
        wiring.wire_trigger(trigger, lib, [ids["left"], ids["right"]])
    else:
        wiring.wire_flash(lib, ids["left"], ids["right"])


FAMILY = UEyeFamily()
