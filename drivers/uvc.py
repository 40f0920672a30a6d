"""UVC cameras through cv2.VideoCapture, and the ``uvc_pair`` rig family.

One driver covers a live camera and its recording: a device index, a
``/dev/videoN`` node or a ``/dev/v4l/by-id/...`` link (V4L2), or a video file
or image-sequence pattern such as ``frames/%04d.png`` (a replay).

Why a capture thread: a V4L2 camera fills its driver buffers whether or not
anyone reads them, so a reader that falls behind gets a frame that is several
periods old (the stale-buffer problem every UVC pipeline meets). The thread
dequeues every frame as it arrives and keeps only the newest; :meth:`read`
hands that one out, and a frame replaced before anyone read it is counted as
dropped (:class:`CaptureStats`), never silently lost. The host timestamp is
taken right after ``grab()`` returns, the moment the frame left the driver.

Why pacing: a replay decodes far faster than the camera recorded, so frames
are handed out in real time (at the file's frame rate, or ``replay_fps``), so
that pairing, drop counts and latencies behave as they would live. A
non-looping replay ends with :class:`EndOfStream` (a
:class:`~.base.DeviceDisconnected` whose message says "end of file"); with
``loop`` it starts over, the device clock running on.

What was asked is not always what a camera gives: width, height, fps and
fourcc are set with ``cap.set`` and read back with ``cap.get``; both are kept
in ``info().extra`` (``requested``, ``actual``, ``mismatch``) and a difference
is logged as a warning. A rig whose calibration is for one size passes it as
``expect_size``: a camera that reads back another is refused at open, naming
both sizes, since none of its images could be rectified. A replay has the
size its file has, so the ``uvc_pair`` family checks the calibration against
that, and asks a replay only for what its config sets. Exposure and gain are
the V4L2 controls OpenCV maps (``CAP_PROP_EXPOSURE`` in V4L2's 100 us units,
``CAP_PROP_GAIN`` in the device's units, ``CAP_PROP_AUTO_EXPOSURE`` 1 =
manual, 3 = auto); a device or file without them says so. Images are mono
(the pipeline works on mono) unless ``color`` is asked for.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import cv2
from pydantic import BaseModel, ConfigDict, Field

from .base import (
    CameraBase,
    CameraInfo,
    CounterGroup,
    DeviceConfigError,
    DeviceDisconnected,
    DeviceError,
    DeviceNotFound,
    DeviceTimeout,
    Frame,
    now_ns,
)
from .config import Mirroring, RigFields
from .families import CalibrationSource, RigParts

log = logging.getLogger(__name__)

FOURCCS = ("MJPG", "YUYV", "GREY")
Fourcc = Literal["MJPG", "YUYV", "GREY"]
AUTO_EXPOSURE_MANUAL = 1.0  # V4L2_EXPOSURE_MANUAL
AUTO_EXPOSURE_AUTO = 3.0  # V4L2_EXPOSURE_APERTURE_PRIORITY, what UVC cameras call auto
EXPOSURE_UNIT_MS = 0.1  # V4L2 exposure_time_absolute counts 100 us
SYSFS_V4L = Path("/sys/class/video4linux")


class EndOfStream(DeviceDisconnected):
    """A non-looping replay has handed out its last frame ("end of file").

    A :class:`~.base.DeviceDisconnected`, so the rig runtime treats it as a
    device that went away (degraded, reopened later, which replays the file
    from its start); a caller that wants to stop at the end catches this."""


@dataclass
class CaptureStats(CounterGroup):
    """What the capture thread counts: frames dequeued, frames replaced by a
    newer one before anyone read them (``dropped``), replays started over
    (``loops``)."""

    captured: int = 0
    dropped: int = 0
    loops: int = 0


@dataclass(frozen=True)
class VideoSource:
    """Where a camera's frames come from: ``device`` (V4L2: an index or a
    node), ``file`` or ``sequence`` (an image-sequence pattern); ``target``
    is what cv2.VideoCapture is given, ``label`` the name errors use."""

    kind: Literal["device", "file", "sequence"]
    target: int | str
    label: str

    @property
    def replay(self) -> bool:
        return self.kind != "device"

    @classmethod
    def parse(cls, source: int | str | Path) -> VideoSource:
        """Classify ``source``; a device node or file that is not there is
        :class:`~.base.DeviceNotFound` naming it."""
        if isinstance(source, int) or (isinstance(source, str) and source.isdigit()):
            index = int(source)
            return cls("device", index, f"/dev/video{index}")
        text = str(source)
        if text.startswith("/dev/"):
            if not os.path.exists(text):
                raise DeviceNotFound(
                    text, "no such video device (not plugged in, or another /dev/video number?)"
                )
            return cls("device", os.path.realpath(text), text)
        if re.search(r"%0?\d*d", text):
            first = Path(text % 0)
            second = Path(text % 1)
            if not first.parent.is_dir() or not (first.is_file() or second.is_file()):
                raise DeviceNotFound(text, f"image sequence: no {first.name} or {second.name}")
            return cls("sequence", text, text)
        if not Path(text).is_file():
            raise DeviceNotFound(text, "video file not found")
        return cls("file", text, text)

    def open(self) -> cv2.VideoCapture:
        api = {"device": cv2.CAP_V4L2, "file": cv2.CAP_FFMPEG, "sequence": cv2.CAP_IMAGES}
        cap = cv2.VideoCapture(self.target, api[self.kind])
        if not cap.isOpened():
            cap.release()
            what = "the device" if self.kind == "device" else f"the {self.kind}"
            raise DeviceNotFound(self.label, f"cv2.VideoCapture cannot open {what}")
        return cap


def _next_tick(t_ns: int, period_ns: int) -> int:
    """The first multiple of ``period_ns`` on the monotonic clock after ``t_ns``.

    Replays are paced on this grid rather than from whenever their thread
    happened to start: two recordings replayed at one rate then hand out
    their frames in the same phase, as the cameras that recorded them did,
    however late a loaded machine starts the second thread. Paced from
    their own start times, two replays 10 ms apart would stay 10 ms apart
    for ever, and never pair within a 10 ms tolerance.
    """
    return (t_ns // period_ns + 1) * period_ns


def probe_size(source: int | str | Path) -> tuple[int, int]:
    """(width, height) of a video file's frames, read from its header."""
    w, h, _ = probe_format(source)
    return w, h


def probe_format(source: int | str | Path) -> tuple[int, int, float]:
    """(width, height, fps) of a recording, from its header; fps 0.0 where
    it has none (an image sequence)."""
    src = VideoSource.parse(source)
    cap = src.open()
    try:
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    if w <= 0 or h <= 0:
        raise DeviceNotFound(src.label, f"no frame size in the header (got {w}x{h})")
    return w, h, fps if math.isfinite(fps) and fps > 0 else 0.0


def _file_stamp(source: str) -> tuple[int, int] | None:
    """(mtime, size) of a recording (an image sequence's first file), so a
    cached probe is redone when the file changes; None where there is none."""
    candidates = [source]
    if re.search(r"%0?\d*d", source):
        candidates = [source % 0, source % 1]
    for candidate in candidates:
        try:
            st = os.stat(candidate)
        except OSError:
            continue
        return st.st_mtime_ns, st.st_size
    return None


_probe_cache: dict[tuple[str, tuple[int, int]], tuple[int, int, float]] = {}
_probe_lock = threading.Lock()


def _probe_cached(source: str) -> tuple[int, int, float]:
    """:func:`probe_format`, remembered while the file is unchanged: a rig's
    config is asked its image size by every request that needs it."""
    stamp = _file_stamp(source)
    if stamp is None:
        return probe_format(source)
    key = (source, stamp)
    with _probe_lock:
        hit = _probe_cache.get(key)
    if hit is not None:
        return hit
    found = probe_format(source)
    with _probe_lock:
        if len(_probe_cache) >= 64:
            _probe_cache.clear()
        _probe_cache[key] = found
    return found


def fourcc_name(value: float) -> str:
    """The four characters of a fourcc as cv2 reports it (a float)."""
    code = int(value)
    chars = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
    return chars if chars.isprintable() else ""


def is_replay(device: int | str | Path) -> bool:
    """True if ``device`` names a file or image sequence rather than a camera
    (no check that it exists)."""
    text = str(device)
    return not (text.isdigit() or text.startswith("/dev/") or text == "auto")


class UVCCamera(CameraBase):
    """A UVC camera or a replay of one, over cv2.VideoCapture.

    ``source``: device index, ``/dev/videoN``, a ``/dev/v4l/by-id`` link, a
    video file or an image-sequence pattern. ``width``, ``height``, ``fps``,
    ``fourcc``: what to ask for (None: the source's own); the source's
    answer is recorded. ``exposure_ms`` (None: auto exposure when
    ``auto_gain``), ``gain`` (device units): applied at open where the
    device has the control. ``loop``: a replay starts over at its end;
    ``replay_fps``: the pace of a replay (None: the file's rate, else
    ``fps``). ``color``: BGR frames instead of mono. ``expect_size``:
    (width, height) the images must have (the size the rig's calibration was
    checked against), compared with what the source reads back at each open.
    """

    driver = "uvc"
    MODEL = "UVC camera"

    def __init__(
        self,
        name: str,
        source: int | str | Path,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        fourcc: Fourcc | None = None,
        exposure_ms: float | None = None,
        gain: float | None = None,
        auto_gain: bool = True,
        loop: bool = False,
        replay_fps: float | None = None,
        color: bool = False,
        serial: str | None = None,
        join_timeout_s: float = 2.0,
        expect_size: tuple[int, int] | None = None,
    ) -> None:
        super().__init__(name)
        if fourcc is not None and fourcc not in FOURCCS:
            raise DeviceConfigError(
                name, f"fourcc must be one of {', '.join(FOURCCS)}, got {fourcc!r}"
            )
        for key, value in (("fps", fps), ("replay_fps", replay_fps)):
            if value is not None and not value > 0:
                raise DeviceConfigError(name, f"{key} must be positive, got {value}")
        self.source = source
        self.requested: dict[str, Any] = {
            k: v
            for k, v in (("width", width), ("height", height), ("fps", fps), ("fourcc", fourcc))
            if v is not None
        }
        self.loop = loop
        self.replay_fps = replay_fps
        self.color = color
        self.serial = serial
        self.join_timeout_s = join_timeout_s
        self.expect_size = expect_size
        self._exposure_cfg = exposure_ms
        self._gain_cfg = gain
        self._auto_gain = auto_gain
        self._exposure_ms = math.nan if exposure_ms is None else float(exposure_ms)
        self._gain = math.nan if gain is None else float(gain)
        self.capture_stats = CaptureStats()
        self.actual: dict[str, Any] = {}
        self.mismatch: list[str] = []
        self.unsupported: list[str] = []
        self._src: VideoSource | None = None
        self._cap: cv2.VideoCapture | None = None
        self._cap_lock = threading.Lock()
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._ended: DeviceDisconnected | None = None
        self._thread: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self._pace_fps: float | None = None

    # -- opening ---------------------------------------------------------------------
    def _resolve_source(self) -> int | str | Path:
        """What to open now (a subclass may look the device up at each open)."""
        return self.source

    def _open(self) -> None:
        src = VideoSource.parse(self._resolve_source())
        cap = src.open()
        try:
            self._apply_format(cap, src)
            self._check_size(src)
            self._src, self._cap = src, cap
            self._apply_controls()
            self._pace_fps = self._pace(src)
        except BaseException:
            self._src, self._cap = None, None
            cap.release()
            raise

    def _apply_format(self, cap: cv2.VideoCapture, src: VideoSource) -> None:
        """Ask for the requested format (fourcc first: V4L2 picks the sizes
        and rates a format has), then read back what the source gives."""
        req = self.requested
        if "fourcc" in req:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*req["fourcc"]))
        for key, prop in (
            ("width", cv2.CAP_PROP_FRAME_WIDTH),
            ("height", cv2.CAP_PROP_FRAME_HEIGHT),
            ("fps", cv2.CAP_PROP_FPS),
        ):
            if key in req:
                cap.set(prop, float(req[key]))
        self.actual = {
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
            "fourcc": fourcc_name(cap.get(cv2.CAP_PROP_FOURCC)),
            "backend": cap.getBackendName(),
        }
        mismatch = []
        for key, want in req.items():
            got = self.actual[key]
            if key == "fps":
                differs = abs(got - want) > 0.01
            else:  # a file's codec tag may be lower case ("ffv1")
                differs = str(got).upper() != str(want).upper()
            if differs:
                mismatch.append(key)
        self.mismatch = mismatch
        if mismatch:
            log.warning(
                "%s: %s asked for %s, got %s",
                self.name,
                src.label,
                ", ".join(f"{k} {req[k]}" for k in mismatch),
                ", ".join(f"{k} {self.actual[k]}" for k in mismatch),
            )

    def _check_size(self, src: VideoSource) -> None:
        """Refuse a source whose frames are not the size the rig's calibration
        is for: each pair would fail to rectify; better one clear error at open."""
        if self.expect_size is None:
            return
        got = (self.actual["width"], self.actual["height"])
        if got != tuple(self.expect_size):
            w, h = self.expect_size
            asked = self.requested
            how = (
                f"asked for {asked['width']}x{asked['height']}, "
                if "width" in asked and "height" in asked
                else ""
            )
            raise DeviceConfigError(
                self.name,
                f"{src.label}: {how}gives {got[0]}x{got[1]} frames; expected {w}x{h} "
                "(the size the calibration is for)",
            )

    def _apply_controls(self) -> None:
        """Auto exposure, exposure and gain as configured, where the device
        has the control; one it lacks is logged and listed in ``unsupported``."""
        self.unsupported = []
        wants_auto = self._auto_gain and self._exposure_cfg is None
        mode = AUTO_EXPOSURE_AUTO if wants_auto else AUTO_EXPOSURE_MANUAL
        touches_mode = self._exposure_cfg is not None or self._auto_gain
        if touches_mode and not self._set_prop(cv2.CAP_PROP_AUTO_EXPOSURE, mode):
            self.unsupported.append("auto_exposure")
        if self._exposure_cfg is not None and not self._set_prop(
            cv2.CAP_PROP_EXPOSURE, self._exposure_cfg / EXPOSURE_UNIT_MS
        ):
            self.unsupported.append("exposure")
        if self._gain_cfg is not None and not self._set_prop(cv2.CAP_PROP_GAIN, self._gain_cfg):
            self.unsupported.append("gain")
        if self.unsupported and not (self._src is not None and self._src.replay):
            log.warning("%s: the device has no %s control", self.name, ", ".join(self.unsupported))
        exposure = self._get_prop(cv2.CAP_PROP_EXPOSURE)
        if exposure is not None:
            self._exposure_ms = exposure * EXPOSURE_UNIT_MS
        gain = self._get_prop(cv2.CAP_PROP_GAIN)
        if gain is not None:
            self._gain = gain

    def _pace(self, src: VideoSource) -> float | None:
        """The rate a replay hands frames out at (None for a live camera)."""
        if not src.replay:
            return None
        for rate in (self.replay_fps, self.actual.get("fps"), self.requested.get("fps")):
            if rate is not None and rate > 0:
                return float(rate)
        raise DeviceConfigError(
            self.name, f"{src.label}: the replay has no frame rate; set replay_fps (or fps)"
        )

    def _close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            with self._cap_lock:
                cap.release()

    # -- streaming -------------------------------------------------------------------
    def _start(self) -> None:
        assert self._cap is not None and self._src is not None
        with self._cond:
            self._latest = None
            self._ended = None
        self._stop_evt = threading.Event()  # this thread's own, as the sim cameras do
        self._thread = threading.Thread(
            target=self._run,
            args=(self._cap, self._src, self._stop_evt),
            name=f"{self.name}-capture",
            daemon=True,
        )
        self._thread.start()

    def _stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop_evt.set()
            if not self._join(thread, self.join_timeout_s):
                self._cap = None  # still inside grab(): never release it under the thread
        with self._cond:
            self._latest = None
            self._cond.notify_all()

    def _read(self, timeout: float) -> Frame:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None:
                if self._ended is not None:
                    raise self._ended
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeout(self.name, f"no frame within {timeout * 1000:.0f} ms")
                self._cond.wait(remaining)
            frame, self._latest = self._latest, None
            return frame

    def _run(self, cap: cv2.VideoCapture, src: VideoSource, stop: threading.Event) -> None:
        try:
            self._capture(cap, src, stop)
        except Exception as exc:  # a driver bug must end the stream loudly, not hang reads
            log.exception("%s: capture thread failed", self.name)
            self._end(DeviceDisconnected(self.name, f"capture failed: {type(exc).__name__}: {exc}"))

    def _capture(self, cap: cv2.VideoCapture, src: VideoSource, stop: threading.Event) -> None:
        period_ns = int(1e9 / self._pace_fps) if self._pace_fps else 0
        due: int | None = None  # when the next replay frame is due: frame 0 at the next tick
        frame_no = 0
        clock_offset_ns = 0  # a looping replay's device clock runs on across loops
        last_pos_ns = 0
        since_rewind = 0
        while not stop.is_set():
            with self._cap_lock:
                ok = cap.grab()
                host_ts = now_ns()
                image = cap.retrieve()[1] if ok else None
                pos_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
            if image is None:
                if not src.replay:
                    self._end(DeviceDisconnected(self.name, f"{src.label}: grab failed"))
                    return
                if not (self.loop and since_rewind > 0):
                    self._end(EndOfStream(self.name, f"{src.label}: end of file"))
                    return
                with self._cap_lock:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                clock_offset_ns = last_pos_ns + period_ns
                since_rewind = 0
                self.capture_stats.add("loops")
                continue
            since_rewind += 1
            device_ts = None  # V4L2: the buffer's kernel stamp; a file: the frame's time in it
            if src.replay or pos_ms > 0:
                last_pos_ns = clock_offset_ns + int(pos_ms * 1e6)
                device_ts = last_pos_ns
            if period_ns:
                due = _next_tick(now_ns(), period_ns) if due is None else due
                delay = (due - now_ns()) / 1e9
                if delay > 0 and stop.wait(delay):
                    return
                host_ts = now_ns()
                due += period_ns
                if host_ts - due > period_ns:  # fell far behind: carry on from now, no burst
                    due = _next_tick(host_ts, period_ns)
            if not self.color and image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            frame = Frame(
                image=image,
                host_ts_ns=host_ts,
                camera=self.name,
                device_ts_ns=device_ts,
                frame_no=frame_no,
                gain=None if math.isnan(self._gain) else self._gain,
                exposure_ms=None if math.isnan(self._exposure_ms) else self._exposure_ms,
            )
            frame_no += 1
            with self._cond:
                if stop.is_set():  # stopping: the frame is neither handed out nor counted
                    return
                self.capture_stats.add("captured")
                if self._latest is not None:
                    self.capture_stats.add("dropped")
                self._latest = frame
                self._cond.notify_all()

    def _end(self, error: DeviceDisconnected) -> None:
        with self._cond:
            self._ended = error
            self._cond.notify_all()

    # -- controls --------------------------------------------------------------------
    def _set_prop(self, prop: int, value: float) -> bool:
        cap = self._cap
        if cap is None:
            return False
        with self._cap_lock:
            return bool(cap.set(prop, float(value)))

    def _get_prop(self, prop: int) -> float | None:
        """A control's value, or None where the source has none (cv2 says -1)."""
        cap = self._cap
        if cap is None:
            return None
        with self._cap_lock:
            value = float(cap.get(prop))
        return None if value == -1.0 else value

    def _control(self, what: str, prop: int, value: float) -> None:
        if self._cap is None:
            raise DeviceConfigError(self.name, f"{what}: the camera is not open")
        if not self._set_prop(prop, value):
            label = self._src.label if self._src else self.source
            raise DeviceConfigError(self.name, f"{what}: {label} has no such control (V4L2)")

    def get_gain(self) -> float:
        value = self._get_prop(cv2.CAP_PROP_GAIN)
        if value is not None:
            self._gain = value
        return self._gain

    def set_gain(self, value: float) -> None:
        self._control("gain", cv2.CAP_PROP_GAIN, value)
        self._gain = float(value)

    def get_exposure_ms(self) -> float:
        value = self._get_prop(cv2.CAP_PROP_EXPOSURE)
        if value is not None:
            self._exposure_ms = value * EXPOSURE_UNIT_MS
        return self._exposure_ms

    def set_exposure_ms(self, value: float) -> None:
        if not value > 0:
            raise DeviceConfigError(self.name, f"exposure_ms must be positive, got {value}")
        self._control("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, AUTO_EXPOSURE_MANUAL)
        self._control("exposure_ms", cv2.CAP_PROP_EXPOSURE, value / EXPOSURE_UNIT_MS)
        self._exposure_ms = float(value)

    def get_auto_gain(self) -> bool:
        return self._auto_gain

    def set_auto_gain(self, on: bool) -> None:
        mode = AUTO_EXPOSURE_AUTO if on else AUTO_EXPOSURE_MANUAL
        self._control("auto_gain", cv2.CAP_PROP_AUTO_EXPOSURE, mode)
        self._auto_gain = bool(on)

    # -- what it says about itself -----------------------------------------------------
    @property
    def device_stats(self) -> dict[str, int]:
        """The capture thread's counters (frames captured, dropped before
        anyone read them, replay loops), which ``/rigs/{rig}/health`` lists
        among each device's counters."""
        return {k: v for k, v in self.capture_stats.as_dict().items() if isinstance(v, int)}

    def _model(self) -> str:
        src = self._src
        if src is None or src.replay:
            return f"{self.MODEL} (replay)" if src is not None else self.MODEL
        node = Path(str(src.target)).name if isinstance(src.target, str) else f"video{src.target}"
        try:
            return (SYSFS_V4L / node / "name").read_text().strip() or self.MODEL
        except OSError:
            return self.MODEL

    def info(self) -> CameraInfo:
        actual = self.actual
        return CameraInfo(
            name=self.name,
            driver=self.driver,
            model=self._model(),
            serial=self.serial,
            width=int(actual.get("width", 0)),
            height=int(actual.get("height", 0)),
            fps=float(self._pace_fps or actual.get("fps", 0.0)),
            extra={
                "source": self._src.label if self._src else str(self.source),
                "replay": bool(self._src and self._src.replay),
                "requested": dict(self.requested),
                "actual": dict(actual),
                "mismatch": list(self.mismatch),
                "unsupported": list(self.unsupported),
                **self.capture_stats.as_dict(),
            },
        )


# -- the uvc_pair rig family -----------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class UvcDevice(_Strict):
    """One UVC source: ``/dev/videoN``, an index, a ``/dev/v4l/by-id`` link,
    or a video file / image-sequence pattern to replay. ``loop``: this
    camera's own, over the shared ``cameras.loop`` (one recording may loop
    while the other ends)."""

    device: str
    loop: bool | None = Field(
        default=None,
        description="a replay starts over at its end; None: the shared cameras.loop",
    )


class UvcSettings(_Strict):
    """What the cameras of a UVC rig share. ``exposure_ms`` None: the
    camera's auto exposure (with ``auto_gain``); ``gain`` in the device's
    units; ``fourcc`` None: the device's default format. ``loop`` and
    ``replay_fps`` apply to replays only (``loop`` unless a camera sets its
    own)."""

    sync_tolerance_ms: Annotated[float, Field(gt=0.0, le=1000.0)] | None = Field(
        default=None,
        description="the widest host-time skew a pair may have, in ms; None: half a frame "
        "period (of cameras.fps, or for two replays of the pace they are handed out at: "
        "replay_fps, else the files' own rate)",
    )
    exposure_ms: Annotated[float, Field(gt=0.0)] | None = None
    gain: Annotated[float, Field(ge=0.0)] | None = None
    auto_gain: bool = True
    gain_mirroring: bool = False
    fourcc: Fourcc | None = None
    loop: bool = False
    replay_fps: Annotated[float, Field(gt=0.0, le=1000.0)] | None = None


class UvcPairCameras(UvcSettings):
    """Two free-running UVC cameras (or two recordings), paired on host time.

    ``width``/``height``/``fps``: what a device is asked for. A replay has
    the size its file has: the rig takes that (:attr:`image_size`), and a
    configured size that differs is a warning, not an error."""

    left: UvcDevice
    right: UvcDevice
    width: Annotated[int, Field(ge=16, le=16384)] = 640
    height: Annotated[int, Field(ge=16, le=16384)] = 480
    fps: Annotated[float, Field(gt=0.0, le=1000.0)] = 30.0

    @property
    def sides(self) -> dict[str, UvcDevice]:
        return {"left": self.left, "right": self.right}

    @property
    def image_size(self) -> tuple[int, int]:
        """One view as the pipeline gets it (what a calibration must be for):
        a replay's own size, read from its file's header; a device's
        configured size (the camera refuses another at open). Where a file
        cannot be read (yet), the configured size: starting the rig says why."""
        try:
            return source_format("cameras", self, probe=_probe_cached).size
        except DeviceError:
            return self.width, self.height


class UvcPairFields(RigFields):
    """A ``kind: uvc_pair`` rig: its cameras; the calibration file is required."""

    kind: Literal["uvc_pair"]
    MATCHER_PRESET: ClassVar[str | Mapping[str, Any] | None] = "uav"
    cameras: UvcPairCameras

    def mirroring(self) -> Mirroring | None:
        return Mirroring() if self.cameras.gain_mirroring else None


@dataclass(frozen=True)
class PairFormat:
    """What a UVC pair's two sources deliver: ``size`` (width, height) of each
    view, ``rate`` (the frame rate the pairing's default tolerance is half a
    period of) and, per side, a replay's own rate (0.0: its file has none, as
    an image sequence; None: a device)."""

    size: tuple[int, int]
    rate: float
    file_rates: dict[str, float | None]


def source_format(name: str, cams: UvcPairCameras, *, probe: Any = probe_format) -> PairFormat:
    """What the two sources will deliver (:class:`PairFormat`).

    A replay gives its file's size whatever was asked (files have the size
    they have), and is handed out at ``replay_fps``, else at its file's rate;
    a device gives what it is asked for (each camera checks its read-back at
    open). Two sources of different sizes cannot be one calibrated pair:
    :class:`~.base.DeviceConfigError` naming both."""
    asked = (cams.width, cams.height)
    formats: dict[str, tuple[int, int, float] | None] = {
        side: probe(dev.device) if is_replay(dev.device) else None
        for side, dev in cams.sides.items()
    }
    sizes = {side: asked if f is None else (f[0], f[1]) for side, f in formats.items()}
    if sizes["left"] != sizes["right"]:
        both = ", ".join(
            f"{side} {cams.sides[side].device} {'is' if formats[side] else 'asked for'} {w}x{h}"
            for side, (w, h) in sizes.items()
        )
        raise DeviceConfigError(name, f"cameras: the two views must have one size, got {both}")
    rate = cams.fps
    if all(f is not None for f in formats.values()):
        rates = {side: f[2] for side, f in formats.items() if f is not None and f[2] > 0}
        if cams.replay_fps is not None:
            rate = cams.replay_fps
        elif len(rates) == 2 and abs(rates["left"] - rates["right"]) <= 0.01:
            rate = rates["left"]
        elif rates:
            log.warning(
                "%s: the replays' rates differ (%s): pairing as at cameras.fps %g; set "
                "cameras.replay_fps to replay both at one pace",
                name,
                ", ".join(f"{s} {r:g} fps" for s, r in rates.items()),
                cams.fps,
            )
    file_rates = {side: None if f is None else f[2] for side, f in formats.items()}
    return PairFormat(sizes["left"], rate, file_rates)


class UvcPairFamily:
    """Builds ``kind: uvc_pair`` rigs: two :class:`UVCCamera`, paired by
    approximate host time (``free_run``) within ``sync_tolerance_ms`` (by
    default half a frame period)."""

    kinds = ("uvc_pair",)
    config_models: ClassVar = {"uvc_pair": UvcPairFields}

    def build(self, config: Any) -> RigParts:
        name = config.name
        cams: UvcPairCameras = config.cameras
        calibration = CalibrationSource.required_file(config, (cams.width, cams.height))
        found = source_format(name, cams)
        size, rate = found.size, found.rate
        asked = {k for k in ("width", "height") if k in cams.model_fields_set}
        if size != (cams.width, cams.height):
            calibration = dataclasses.replace(calibration, image_size=size)
            if asked:
                log.warning(
                    "%s: cameras.width/height ask for %dx%d, the replays are %dx%d (files "
                    "have the size they have): the calibration is checked against %dx%d",
                    name,
                    cams.width,
                    cams.height,
                    *size,
                    *size,
                )
        cameras = {}
        for side, dev in cams.sides.items():
            replay_fps = cams.replay_fps
            if found.file_rates[side] is None:
                request: dict[str, Any] = dict(width=cams.width, height=cams.height, fps=cams.fps)
            else:  # a replay is asked only what the config says, to record it
                wanted = {k: getattr(cams, k) for k in ("width", "height", "fps")}
                request = {k: v for k, v in wanted.items() if k in cams.model_fields_set}
                if replay_fps is None and not found.file_rates[side]:
                    replay_fps = cams.fps  # an image sequence has no rate of its own
            follows = side == "right" and cams.gain_mirroring
            cameras[side] = UVCCamera(
                f"{name}.{side}",
                dev.device,
                **request,
                fourcc=cams.fourcc,
                exposure_ms=cams.exposure_ms,
                gain=cams.gain,
                auto_gain=cams.auto_gain and not follows,
                loop=cams.loop if dev.loop is None else dev.loop,
                replay_fps=replay_fps,
                expect_size=size,
            )
        latency = (cams.exposure_ms or 0.0) + 1000.0 / rate
        params: dict[str, Any] = {"fps": rate}
        if cams.sync_tolerance_ms is not None:
            params["tolerance_ns"] = round(cams.sync_tolerance_ms * 1e6)
        return RigParts(
            name=name,
            kind="uvc_pair",
            pairing="free_run",
            calibration=calibration,
            nominal_latency_ms={"left": latency, "right": latency},
            left=cameras["left"],
            right=cameras["right"],
            pairing_params=params,
        )


FAMILY = UvcPairFamily()
