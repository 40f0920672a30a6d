"""The ``gige_pair`` rig family: two GigE Vision cameras through Aravis.

How the pair is triggered follows from the rig's ``trigger:`` block:

* a trigger board (``serial://...``, a device path or ``auto``) pulses both
  cameras' ``Line0`` inputs (the hardware trigger, as on the uEye pair);
* ``sim://`` (or any trigger that reports its pulses as they happen) has no
  cable to the cameras: each pulse becomes a TriggerSoftware command to
  both, so two cameras on a desk pair exactly as triggered cameras do;
* ``cameras.trigger`` overrides either (``Line0``, ``Line1``, ``Software``).

Frames are paired on the trigger's pulses (the trigger book), and the right
camera follows the left's auto gain with ``gain_mirroring``. The calibration
is the file the config names.
"""

from __future__ import annotations

import logging
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import Field, model_validator

from ..base import DeviceError, Trigger, TriggerPulse
from ..config import Mirroring, RigFields, TriggerConfig, _Strict
from ..discovery import DeviceEntry, Found, Lister
from ..families import CalibrationSource, RigParts, open_configured_trigger
from . import api as api_mod
from .camera import PIXEL_FORMATS, GigECamera, list_devices

log = logging.getLogger(__name__)

TRANSFER_MS = 12.0  # 512x512 Mono8 over loopback or gigabit, with Aravis's stream thread


class GigESide(_Strict):
    """One camera: its serial number, Aravis device id, or IP address."""

    serial: str | None = None
    device_id: str | None = None
    address: str | None = None

    @model_validator(mode="after")
    def _identified(self) -> Self:
        given = [k for k in ("serial", "device_id", "address") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"needs exactly one of serial, device_id, address, got {', '.join(given) or 'none'}"
            )
        return self

    def identity(self) -> dict[str, str]:
        return {k: v for k in ("serial", "device_id", "address") if (v := getattr(self, k))}


class GigEPairCameras(_Strict):
    """Both cameras and what they share. ``gain`` in the cameras' own units
    (GenICam Gain, dB on most); ``region`` [x, y, w, h] on the sensor (None:
    the camera's current one, which must be ``width`` x ``height``: the size
    the calibration is checked against, refused at open where a camera gives
    another); ``packet_size`` None: negotiated with the camera; ``fps`` the
    free-running rate (``trigger: none``) or the acquisition rate limit."""

    left: GigESide
    right: GigESide
    exposure_ms: Annotated[float, Field(gt=0.0)] | None = None
    gain: Annotated[float, Field(ge=0.0)] | None = None
    auto_gain: bool = True
    gain_mirroring: bool = True
    mirror_gain_step: Annotated[float, Field(ge=0.0)] = 0.5
    mirror_interval_ms: Annotated[float, Field(ge=0.0, le=10_000.0)] = 20.0
    pixel_format: Literal[PIXEL_FORMATS] = "Mono8"  # type: ignore[valid-type]
    region: (
        tuple[
            Annotated[int, Field(ge=0)],
            Annotated[int, Field(ge=0)],
            Annotated[int, Field(ge=16)],
            Annotated[int, Field(ge=16)],
        ]
        | None
    ) = None
    width: Annotated[int, Field(ge=16, le=16384)] = 512
    height: Annotated[int, Field(ge=16, le=16384)] = 512
    fps: Annotated[float, Field(gt=0.0, le=1000.0)] | None = None
    trigger: Literal["Line0", "Line1", "Line2", "Software", "none"] | None = None
    packet_size: Annotated[int, Field(ge=576, le=16384)] | None = None
    packet_delay_ns: Annotated[int, Field(ge=0, le=1_000_000_000)] = 0
    buffers: Annotated[int, Field(ge=2, le=64)] = 8

    @property
    def image_size(self) -> tuple[int, int]:
        """One view's (width, height): the region's where given."""
        if self.region is not None:
            return self.region[2], self.region[3]
        return self.width, self.height

    def mirroring(self) -> Mirroring | None:
        if not self.gain_mirroring:
            return None
        return Mirroring(self.mirror_gain_step, self.mirror_interval_ms / 1e3)


class GigEPairFields(RigFields):
    """A GigE Vision pair on a trigger (``trigger:``, required: the pair is
    paired on its pulses)."""

    kind: Literal["gige_pair"]
    MATCHER_PRESET: ClassVar[Any] = None
    cameras: GigEPairCameras
    trigger: TriggerConfig = Field(default_factory=lambda: TriggerConfig(port="sim://"))

    @property
    def image_size(self) -> tuple[int, int]:
        return self.cameras.image_size

    def mirroring(self) -> Mirroring | None:
        return self.cameras.mirroring()


def list_gige(found: Found) -> None:
    """Aravis's camera list (``rigsync devices``), when its library is present."""
    try:
        api = api_mod.get_api()
        devices = list_devices(api)
    except (api_mod.AravisLibraryNotFound, api_mod.AravisError) as exc:
        found.result.unavailable["gige"] = str(exc)
        return
    for d in devices:
        found.add(
            DeviceEntry(
                kind="gige",
                vendor=d.vendor or "unknown",
                model=d.model or "GigE Vision camera",
                serial=d.serial,
                address={
                    "address": d.address,
                    "device_id": d.device_id,
                    "physical_id": d.physical_id,
                    "protocol": d.protocol,
                    "library": api.path,
                },
            ),
            None,
        )


def software_trigger(trigger: Trigger, cameras: list[GigECamera]) -> None:
    """Each pulse ``trigger`` reports fires both cameras' TriggerSoftware."""
    add_listener = getattr(trigger, "add_listener", None)
    if add_listener is None:
        raise DeviceError(
            trigger.name,
            "reports no pulses as they happen, so it cannot fire the cameras' software "
            "trigger; wire it to their Line0 inputs (cameras.trigger: Line0)",
        )

    def on_pulse(_pulse: TriggerPulse) -> None:
        for cam in cameras:
            cam.fire()  # a camera that is away misses the pulse, as on a cable

    add_listener(on_pulse)


class GigEFamily:
    kinds = ("gige_pair",)
    config_models: ClassVar = {"gige_pair": GigEPairFields}
    listers: ClassVar = (Lister("gige", "gige", list_gige, sdk="Aravis"),)

    def build(self, config: Any) -> RigParts:
        name = config.name
        cams = config.cameras
        calibration = CalibrationSource.required_file(config, cams.image_size)
        t = config.trigger
        hardware = not t.port.startswith("sim://")
        source = cams.trigger or ("Line0" if hardware else "Software")
        source = None if source == "none" else source
        trigger = open_configured_trigger(t)
        common: dict[str, Any] = dict(
            exposure_ms=cams.exposure_ms,
            pixel_format=cams.pixel_format,
            region=cams.region,
            fps=cams.fps,
            trigger=source,
            packet_size=cams.packet_size,
            packet_delay_ns=cams.packet_delay_ns,
            buffers=cams.buffers,
            size=cams.image_size,
        )
        left = GigECamera(
            f"{name}.left",
            **cams.left.identity(),
            gain=cams.gain,
            auto_gain=cams.auto_gain,
            **common,
        )
        right = GigECamera(
            f"{name}.right",
            **cams.right.identity(),
            gain=cams.gain,
            auto_gain=False if cams.gain_mirroring else cams.auto_gain,  # the mirror sets it
            **common,
        )
        if source == "Software":
            software_trigger(trigger, [left, right])
        latency = (cams.exposure_ms or 0.0) + TRANSFER_MS
        return RigParts(
            name=name,
            kind="gige_pair",
            pairing="trigger",
            calibration=calibration,
            nominal_latency_ms={"left": latency, "right": latency},
            left=left,
            right=right,
            trigger=trigger,
        )


FAMILY = GigEFamily()
