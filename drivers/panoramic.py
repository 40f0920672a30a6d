"""The ``panoramic_pair`` rig: two catadioptric cameras (VSN V.360) on HDMI->UVC
capture cards, giving equirectangular frames.

Why a camera of its own around the UVC capture: the capture card delivers the
whole HDMI frame (1920x1080 for the source rig), of which only a band of rows
holds the unwrapped panorama (the source's ``Rect(0, 380, 1920, 320)``); the
rest is the card's letterbox. :class:`BandCamera` cuts that band out of every
frame as a view (no copy), so everything downstream (pairing, the panoramic
pipeline, the served images) sees the panorama and nothing else.

Two ways to mount the cameras (``cameras.layout``):

* ``stacked`` (the source rig): one above the other, so the disparity is
  vertical. :mod:`rigsync.depth.panoramic` rotates both bands 90° for the
  matcher (the upper camera becomes the matcher's left view) and rotates the
  disparity back; the cameras are ``top`` and ``bottom``.
* ``side_by_side``: next to each other on a horizontal baseline, the cameras
  ``left`` and ``right`` (as seen facing the panorama's centre column). The
  disparity is horizontal, but only where the view is across the baseline:
  the front half of the panorama (the middle half of the columns) and the
  back half (the outer quarters, joined across the seam, which the
  equirectangular wrap makes continuous). Looking back, the cameras swap
  sides, so the back half is matched with the ``right`` camera as the left
  view. ``rigsync.depth.panoramic`` makes those cuts (``front_back_halves``,
  ``join_halves``, ``side_by_side_views``).

There are no intrinsics: depth comes from a disparity -> range curve
(``range_curve:`` of the rig config), so the parts are built with
``processing="panoramic"`` and no calibration. Pairing is by host arrival
time (the cameras free-run), tolerance half a frame period unless
``cameras.sync_tolerance_ms`` says otherwise; the pairer records each pair's
skew.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal, NamedTuple, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .base import (
    Camera,
    CameraBase,
    CameraInfo,
    DeviceConfigError,
    Frame,
)
from .config import RigFields, Views
from .discovery import UsbKnown
from .families import RigParts
from .uvc import Fourcc, UVCCamera, is_replay, probe_size

log = logging.getLogger(__name__)

#: the source rig's band: rows 380..700 of a 1080-high capture, across the width
SOURCE_BAND_Y, SOURCE_BAND_H, SOURCE_FRAME_H = 380, 320, 1080
#: the capture card's delivery after the frame (HDMI -> USB), per camera
CAPTURE_LATENCY_MS = 50.0


class Rect(NamedTuple):
    """A band of a frame: ``x, y`` of its top-left corner, ``w, h`` its size (px)."""

    x: int
    y: int
    w: int
    h: int

    def inside(self, width: int, height: int) -> bool:
        return (
            self.w > 0
            and self.h > 0
            and self.x >= 0
            and self.y >= 0
            and self.x + self.w <= width
            and self.y + self.h <= height
        )

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The band of ``image`` as a view (no copy)."""
        return image[self.y : self.y + self.h, self.x : self.x + self.w]


def default_band(width: int, height: int) -> Rect:
    """The source's band on a 1080-high capture (rows 380..700, full width);
    any other frame height is taken to be the panorama already (1920x320)."""
    if height == SOURCE_FRAME_H:
        return Rect(0, SOURCE_BAND_Y, width, SOURCE_BAND_H)
    return Rect(0, 0, width, height)


# -- the side-by-side layout's halves ---------------------------------------------------


# -- config ----------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PanoramicDevice(_Strict):
    """One capture card: a device index, /dev/videoN, a /dev/v4l/by-id path,
    or a video file (replay)."""

    device: str = Field(min_length=1)


LAYOUT_SIDES: dict[str, tuple[str, str]] = {
    "stacked": ("top", "bottom"),
    "side_by_side": ("left", "right"),
}


class PanoramicPairCameras(_Strict):
    """Two catadioptric cameras on HDMI->UVC capture cards.

    ``width``/``height``/``fps``: what the cards are asked for (1920x1080 at
    30 for the source rig). ``band``: the panorama's ``[x, y, w, h]`` in that
    frame; by default the source's rows 380..700 on a 1080-high frame, the
    whole frame otherwise. ``layout``: ``stacked`` (``top`` above ``bottom``)
    or ``side_by_side`` (``left`` and ``right``). ``loop``: a replayed file
    starts again at its end. ``sync_tolerance_ms``: the widest host-time skew
    a pair may have (default half a frame period). ``vfov_deg``: the band's
    vertical field (for the scans' elevation). ``fourcc``, ``exposure_ms``,
    ``gain``, ``auto_gain``, ``replay_fps``: the UVC capture's
    (:class:`~.uvc.UVCCamera`). A replay whose size the config leaves out is
    taken at the files' size (the band defaults follow it).
    """

    layout: Literal["stacked", "side_by_side"] = "stacked"
    top: PanoramicDevice | None = None
    bottom: PanoramicDevice | None = None
    left: PanoramicDevice | None = None
    right: PanoramicDevice | None = None
    width: Annotated[int, Field(ge=1920, le=6480)] = 1920
    height: Annotated[int, Field(ge=320, le=1080)] = 1080
    fps: Annotated[float, Field(gt=0.0, le=120.0)] = 30.0
    band: tuple[int, int, int, int] | None = None
    loop: bool = False
    sync_tolerance_ms: Annotated[float, Field(gt=0.0, le=1000.0)] | None = None
    vfov_deg: Annotated[float, Field(gt=0.0, le=180.0)] = 60.0
    fourcc: Fourcc | None = None
    exposure_ms: Annotated[float, Field(gt=0.0)] | None = None
    gain: Annotated[float, Field(ge=0.0)] | None = None
    auto_gain: bool = True
    replay_fps: Annotated[float, Field(gt=0.0, le=1000.0)] | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        wanted, other = (
            (LAYOUT_SIDES["stacked"], LAYOUT_SIDES["side_by_side"])
            if self.layout == "stacked"
            else (LAYOUT_SIDES["side_by_side"], LAYOUT_SIDES["stacked"])
        )
        missing = [s for s in wanted if getattr(self, s) is None]
        if missing:
            raise ValueError(
                f"{' and '.join(missing)}: layout {self.layout} needs cameras "
                f"{wanted[0]} and {wanted[1]} ({{device: ...}}), got none for {', '.join(missing)}"
            )
        stray = [s for s in other if getattr(self, s) is not None]
        if stray:
            raise ValueError(
                f"{', '.join(stray)}: layout {self.layout} names its cameras "
                f"{wanted[0]} and {wanted[1]}, not {' and '.join(stray)}"
            )
        if self.band is not None and not Rect(*self.band).inside(self.width, self.height):
            raise ValueError(
                f"band: must lie inside the {self.width}x{self.height} frame as [x, y, w, h] "
                f"with w, h > 0, got {list(self.band)}"
            )
        if self.sync_tolerance_ms is not None and self.sync_tolerance_ms >= 1000.0 / self.fps:
            raise ValueError(
                f"sync_tolerance_ms: must be shorter than a frame period "
                f"({1000.0 / self.fps:g} ms at {self.fps:g} fps), got {self.sync_tolerance_ms:g}"
            )
        return self

    @property
    def band_rect(self) -> Rect:
        """The band every frame is cut to."""
        if self.band is None:
            return default_band(self.width, self.height)
        return Rect(*self.band)

    @property
    def image_size(self) -> tuple[int, int]:
        """What the pipeline sees of each camera: the band, (width, height)."""
        band = self.band_rect
        return band.w, band.h

    @property
    def devices(self) -> dict[str, PanoramicDevice]:
        """The two cameras by their layout's names, first the matcher's left view."""
        return {s: getattr(self, s) for s in LAYOUT_SIDES[self.layout]}


class PanoramicPairFields(RigFields):
    """A panoramic pair: no intrinsics, so its depth needs ``range_curve:``
    (a fitted disparity -> range curve) and takes no ``calibration:``."""

    kind: Literal["panoramic_pair"]
    MATCHER_PRESET: ClassVar[str | Mapping[str, Any] | None] = "panoramic"
    cameras: PanoramicPairCameras

    def views(self) -> Views:
        return Views(self.cameras.layout, self.cameras.vfov_deg)

    @model_validator(mode="after")
    def _range_not_intrinsics(self) -> Self:
        # the common fields are the server's; seen here once composed with them
        fields = type(self).model_fields
        calibration = getattr(self, "calibration", None) if "calibration" in fields else None
        if calibration is not None:
            raise ValueError(
                "calibration: a panoramic_pair rig has no intrinsics (its depth comes from "
                f"range_curve:), got {calibration}"
            )
        if "range_curve" in fields and getattr(self, "range_curve", None) is None:
            raise ValueError(
                "range_curve: a panoramic_pair rig needs its fitted disparity -> range curve "
                "file (rigsync fit-range), got none"
            )
        return self


# -- cameras ---------------------------------------------------------------------------


class BandCamera(CameraBase):
    """A capture whose frames are cut to the panorama's band (a view, no copy).

    Everything but the image is the inner camera's: its lifecycle, its host
    stamps, gain and exposure. A frame the band does not fit in is a device
    problem (the card gave another size than asked for) and is refused with
    both sizes named."""

    driver = "panoramic"

    def __init__(self, name: str, inner: Camera, band: Rect, *, position: str) -> None:
        super().__init__(name)
        self.inner = inner
        self.band = band
        self.position = position

    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        self.inner.close()

    def _start(self) -> None:
        self.inner.start()

    def _stop(self) -> None:
        self.inner.stop()

    def _read(self, timeout: float) -> Frame:
        frame = self.inner.read(timeout)
        h, w = frame.image.shape[:2]
        if not self.band.inside(w, h):
            raise DeviceConfigError(
                self.name,
                f"band {list(self.band)} does not fit the {w}x{h} frame the capture gave",
            )
        return dataclasses.replace(frame, image=self.band.crop(frame.image), camera=self.name)

    def get_gain(self) -> float:
        return self.inner.get_gain()

    def set_gain(self, value: float) -> None:
        self.inner.set_gain(value)

    def get_exposure_ms(self) -> float:
        return self.inner.get_exposure_ms()

    def set_exposure_ms(self, value: float) -> None:
        self.inner.set_exposure_ms(value)

    def get_auto_gain(self) -> bool:
        return self.inner.get_auto_gain()

    def set_auto_gain(self, on: bool) -> None:
        self.inner.set_auto_gain(on)

    def info(self) -> CameraInfo:
        inner = self.inner.info()
        extra = {
            **inner.extra,
            "band": list(self.band),
            "frame_size": [inner.width, inner.height],
            "position": self.position,
        }
        return dataclasses.replace(
            inner, name=self.name, width=self.band.w, height=self.band.h, extra=extra
        )


def open_capture(name: str, cams: PanoramicPairCameras, device: str) -> Camera:
    """The UVC capture behind one panoramic camera (not opened): mono frames
    of the requested size and rate, a replay paced and looping as asked."""
    return UVCCamera(
        name,
        device,
        width=cams.width,
        height=cams.height,
        fps=cams.fps,
        fourcc=cams.fourcc,
        exposure_ms=cams.exposure_ms,
        gain=cams.gain,
        auto_gain=cams.auto_gain,
        loop=cams.loop,
        replay_fps=cams.replay_fps,
    )


def frame_size(name: str, cams: PanoramicPairCameras) -> tuple[int, int]:
    """The frames' (width, height): the configured size, except for replays
    whose size the config leaves out, where it is the files' own (they must
    agree: one band is cut from both)."""
    devices = [d.device for d in cams.devices.values()]
    if "width" in cams.model_fields_set or "height" in cams.model_fields_set:
        return cams.width, cams.height
    if not all(is_replay(d) for d in devices):
        return cams.width, cams.height
    sizes = {d: probe_size(d) for d in devices}
    if len(set(sizes.values())) > 1:
        both = ", ".join(f"{d} is {w}x{h}" for d, (w, h) in sizes.items())
        raise DeviceConfigError(name, f"cameras: the two replays differ in size ({both})")
    return next(iter(sizes.values()))


#: the layouts the service's panoramic pipeline (rigsync.depth.panoramic) matches
PIPELINE_LAYOUTS: tuple[str, ...] = ("stacked", "side_by_side")


# -- the family --------------------------------------------------------------------------


def pairing_params(cams: PanoramicPairCameras) -> dict[str, Any]:
    """The approximate-time pairer's parameters: the rate, and the tolerance
    when one is configured (otherwise the pairer's half a frame period)."""
    params: dict[str, Any] = {"fps": cams.fps}
    if cams.sync_tolerance_ms is not None:
        params["tolerance_ns"] = round(cams.sync_tolerance_ms * 1e6)
    return params


MAGEWELL = 0x2935


class PanoramicFamily:
    """Builds ``kind: panoramic_pair`` rigs: two band-cropped captures, the
    first of the layout (``top``/``left``) as the pair's left view, paired on
    host time, processed by the panoramic pipeline (no calibration)."""

    kinds = ("panoramic_pair",)
    config_models: ClassVar = {"panoramic_pair": PanoramicPairFields}
    # its devices, for rigsync devices: the HDMI -> UVC capture cards the cameras
    # come through (their video nodes are listed as capture cards)
    usb_vendors: ClassVar = {MAGEWELL: "Magewell"}
    usb_devices: ClassVar = {
        (MAGEWELL, None): UsbKnown("capture_card", "USB Capture", usb3=True, uvc=True)
    }

    def build(self, config: Any) -> RigParts:
        name = config.name
        cams: PanoramicPairCameras = config.cameras
        if cams.layout not in PIPELINE_LAYOUTS:
            # matching a side-by-side pair rotated would give depth from the wrong axis
            raise DeviceConfigError(
                name,
                f"cameras.layout: the panoramic pipeline matches "
                f"{', '.join(PIPELINE_LAYOUTS)} pairs only in this build, got {cams.layout}",
            )
        width, height = frame_size(name, cams)
        band = cams.band_rect if cams.band is not None else default_band(width, height)
        if not band.inside(width, height):
            raise DeviceConfigError(
                name,
                f"cameras.band: {list(band)} does not fit the {width}x{height} frames",
            )
        if (width, height) != (cams.width, cams.height):
            cams = cams.model_copy(update={"width": width, "height": height})
        sources = []
        for position, dev in cams.devices.items():
            inner = open_capture(f"{name}.{position}", cams, dev.device)
            sources.append(BandCamera(f"{name}.{position}", inner, band, position=position))
        left, right = sources
        latency = 1000.0 / cams.fps + CAPTURE_LATENCY_MS
        return RigParts(
            name=name,
            kind="panoramic_pair",
            pairing="free_run",
            calibration=None,
            processing="panoramic",
            left=left,
            right=right,
            nominal_latency_ms={"left": latency, "right": latency},
            pairing_params=pairing_params(cams),
        )

    def __repr__(self) -> str:
        return "PanoramicFamily()"


FAMILY = PanoramicFamily()
