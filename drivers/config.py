"""Device settings of a rig config: the ``cameras:`` block (one shape per rig
kind) and the ``trigger:`` block. Defaults are the source rigs' values."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

Gain = Annotated[float, Field(ge=0.0, le=100.0)]


@dataclass(frozen=True)
class Mirroring:
    """Gain mirroring of a pair: the left camera runs auto gain and the right
    one is written the left's gain when it moved ``step`` or more, at most
    once per ``min_interval_s`` (each write is a USB control transfer), and
    its exposure too with ``exposure``."""

    step: float = 0.5
    min_interval_s: float = 0.02
    exposure: bool = False


@dataclass(frozen=True)
class Views:
    """How a rig's views reach the pipeline: ``pair`` (two cameras, one view
    each), ``side_by_side`` (one frame holding both), or, for a panoramic
    pair, ``stacked`` or ``side_by_side`` equirectangular bands with
    ``vfov_deg`` of vertical field."""

    layout: Literal["pair", "side_by_side", "stacked"] = "pair"
    vfov_deg: float | None = None


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TriggerConfig(_Strict):
    """The pulse generator wired to both cameras' trigger inputs.

    ``port``: ``auto`` (find the trigger board by USB id), a serial device
    (``/dev/ttyACM0`` or ``serial:///dev/ttyACM0``, or the pty of the
    firmware running in simavr), both driven by the Arduino trigger driver
    (``drivers.arduino``), or ``sim://`` (the simulated trigger of a sim rig).
    The registry (``drivers.registry.open_trigger``) is where a port meets its
    driver. ``polarity`` and ``ready_timeout_s`` are the board's: which level
    is the pulse, and how long to wait for its READY banner after opening the
    port (an Uno resets on open; a board without auto-reset, or the
    simulation, sends none and is asked ``ID?`` after that wait).
    ``latency_floor_us`` is the smallest USB latency of the board's lines, when
    it has been measured (a scope on the pulse and the host's arrival stamps):
    the clock model can only find the fastest line, not the pulse, so it takes
    this off every pulse's host time (0: not known).
    """

    port: str = "auto"
    rate_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 20.0
    width_us: Annotated[float, Field(gt=0.0)] = 500.0
    polarity: Literal["high", "low"] = "high"
    ready_timeout_s: Annotated[float, Field(ge=0.0, le=30.0)] = 2.5
    latency_floor_us: Annotated[float, Field(ge=0.0, le=100_000.0)] = 0.0

    @field_validator("port")
    @classmethod
    def _port_shape(cls, v: str) -> str:
        if not v.strip() or v != v.strip():
            raise ValueError(f"must be auto, a serial device or a scheme://address, got {v!r}")
        scheme, sep, _ = v.partition("://")
        if sep and not re.fullmatch(r"[a-z][a-z0-9+.-]*", scheme):
            raise ValueError(f"must start with a URL scheme such as sim:// or serial://, got {v!r}")
        return v

    @field_validator("width_us")
    @classmethod
    def _width_fits(cls, v: float, info: ValidationInfo) -> float:
        rate = info.data.get("rate_hz")
        if rate is not None and v >= 1e6 / rate:
            period = f"{1e6 / rate:g} us at {rate:g} Hz"
            raise ValueError(f"must be shorter than the trigger period ({period}), got {v:g}")
        return v


class _StereoSettings(_Strict):
    """What both cameras of a pair share. ``auto_gain`` applies to the left
    camera; with ``gain_mirroring`` the right one is set to the left's gain."""

    width: Annotated[int, Field(ge=16, le=16384)] = 752
    height: Annotated[int, Field(ge=16, le=16384)] = 480
    fps: Annotated[float, Field(gt=0.0, le=1000.0)] = 20.0
    exposure_ms: Annotated[float, Field(gt=0.0)] = 0.2
    gain: Gain = 0.0
    auto_gain: bool = True
    gain_mirroring: bool = True
    # the mirror writes the right camera only when the left's gain moved this much,
    # at most once per interval (each write is a USB control transfer)
    mirror_gain_step: Annotated[float, Field(ge=0.0, le=100.0)] = 0.5
    mirror_interval_ms: Annotated[float, Field(ge=0.0, le=10_000.0)] = 20.0
    mirror_exposure: bool = False

    def mirroring(self) -> Mirroring | None:
        if not self.gain_mirroring:
            return None
        return Mirroring(self.mirror_gain_step, self.mirror_interval_ms / 1e3, self.mirror_exposure)

    @field_validator("exposure_ms")
    @classmethod
    def _exposure_fits(cls, v: float, info: ValidationInfo) -> float:
        fps = info.data.get("fps")
        if fps is not None and v >= 1000.0 / fps:
            raise ValueError(
                f"must be shorter than one frame ({1000.0 / fps:g} ms at {fps:g} fps), got {v:g}"
            )
        return v


class UEyeSide(_Strict):
    """One uEye camera, found by its camera id (set with IDS Camera Manager) or serial."""

    id: Annotated[int, Field(ge=1, le=254)] | None = None
    serial: str | None = None
    mirror_updown: bool = False
    mirror_leftright: bool = False

    @model_validator(mode="after")
    def _identified(self) -> Self:
        if self.id is None and self.serial is None:
            raise ValueError("needs an id or a serial")
        return self


class UEyePairCameras(_StereoSettings):
    """Two IDS uEye cameras (UAV rig: uEye ML mono, 752x480 at 20 fps)."""

    left: UEyeSide = Field(default_factory=lambda: UEyeSide(id=1))
    right: UEyeSide = Field(default_factory=lambda: UEyeSide(id=2))
    pixel_clock_mhz: Annotated[float, Field(gt=0.0, le=500.0)] = 20.0
    param_mode: Literal[0, 1, 2] = 0  # 0 = camera default, 1 = parameter file, 2 = EEPROM
    param_file: Path | None = Field(default=None, validate_default=True)
    # how the pair is synchronised:
    #   trigger  the trigger board pulses both cameras' trigger inputs (paired by its pulses)
    #   flash    the left camera free-runs and its flash output fires the right one's
    #            trigger input (paired by the cameras' frame numbers; no trigger board)
    sync: Literal["trigger", "flash"] = "trigger"
    trigger_edge: Literal["rising", "falling"] = "rising"  # which edge starts an exposure
    flash_delay_us: Annotated[int, Field(ge=0, le=1_000_000)] = 0
    flash_duration_us: Annotated[int, Field(gt=0, le=1_000_000)] = 1000
    buffers: Annotated[int, Field(ge=2, le=64)] = 4  # image queue depth per camera

    @field_validator("param_file")
    @classmethod
    def _param_file(cls, v: Path | None, info: ValidationInfo) -> Path | None:
        if info.data.get("param_mode") == 1 and v is None:
            raise ValueError("required with param_mode 1 (user parameter file)")
        return v


class SimCameras(_StereoSettings):
    """The two simulated cameras (uEye-like: gain 0..100). Each image carries
    its trigger number in its top-left corner, so it is at least as wide."""

    @field_validator("width")
    @classmethod
    def _holds_the_code(cls, v: int) -> int:
        from .sim.code import WIDTH

        if v < WIDTH:
            raise ValueError(
                f"must be at least {WIDTH} (the trigger number burnt into each sim image "
                f"is {WIDTH} pixels wide), got {v}"
            )
        return v


# -- what each family adds to a rig config -------------------------------------------
# A rig config is the server's common fields (name, calibration, matcher, scan, ...)
# plus the fields of its family's model below: its ``kind``, its ``cameras`` block
# and anything else the family needs. The server composes the two from the family
# registry (``RigFamily.config_models``), so a family from another package brings
# its own config. ``DEFAULT_ROI``: the UAV rigs process the middle half of the rows.


class RigFields(BaseModel):
    """Base of a family's rig-config fields: unknown keys are refused."""

    model_config = ConfigDict(extra="forbid")

    DEFAULT_ROI: ClassVar[bool] = False
    #: what a partial ``matcher:`` block is completed from: the name of one of
    #: the source rigs' presets (``uav``, ``zed``, ``panoramic``:
    #: ``rigsync.depth.params.PRESETS``), or a mapping of matcher values of the
    #: family's own; None: the matcher's own defaults
    MATCHER_PRESET: ClassVar[str | Mapping[str, Any] | None] = None

    #: the camera settings a stopped rig reports (``GET /rigs/{rig}/camera``)
    CAMERA_SETTINGS: ClassVar[tuple[str, ...]] = ("exposure_ms", "gain", "auto_gain", "fps")

    def mirroring(self) -> Mirroring | None:
        """The rig's gain mirroring, or None (the default: no mirroring)."""
        return None

    def views(self) -> Views:
        """How the rig's views reach the pipeline (default: two cameras)."""
        return Views()

    def configured_camera_settings(self) -> dict[str, Any]:
        """Exposure, gain, auto gain and frame rate as the ``cameras:`` block
        sets them (None where this kind's block has no such field)."""
        cams = getattr(self, "cameras", None)
        fields = type(cams).model_fields if isinstance(cams, BaseModel) else {}
        return {k: getattr(cams, k) if k in fields else None for k in self.CAMERA_SETTINGS}


class UEyePairFields(RigFields):
    """A uEye pair: on a trigger board (``trigger:``, found by USB id by
    default) or, with ``cameras.sync: flash``, on the left camera's flash
    output, where a trigger board would be a second, conflicting source."""

    kind: Literal["ueye_pair"]
    MATCHER_PRESET: ClassVar[str | Mapping[str, Any] | None] = "uav"
    cameras: UEyePairCameras = Field(default_factory=UEyePairCameras)
    trigger: TriggerConfig | None = Field(default_factory=TriggerConfig)
    DEFAULT_ROI: ClassVar[bool] = True

    def mirroring(self) -> Mirroring | None:
        return self.cameras.mirroring()

    @model_validator(mode="after")
    def _one_sync_source(self) -> Self:
        if self.cameras.sync == "flash":
            if "trigger" in self.model_fields_set and self.trigger is not None:
                raise ValueError(
                    "trigger: with cameras.sync flash the left camera triggers the right; "
                    f"a trigger board ({self.trigger.port}) would be a second source, remove it"
                )
            object.__setattr__(self, "trigger", None)
        elif self.trigger is None:
            raise ValueError(
                "trigger: a ueye_pair with cameras.sync trigger needs its trigger board "
                "(e.g. trigger: {port: auto}), got null"
            )
        return self
