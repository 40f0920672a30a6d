"""``kind: replay``: a recording (MCAP, as ``rigsync record`` and the ``mcap``
sink write it) played back as a live rig.

The recorded raw pairs are the frames; the recording's calibration (its
``calibration.yaml`` attachment) and its settings (the first message of
``/<rig>/rigsync/settings``: matcher, ROI, scan) are the rig's, unless the
config names its own. Each pair keeps its recorded trigger number (the MCAP
messages' sequence) and stamp, so what the replay serves lines up with what
was recorded; with the same settings its depth is the recorded depth.

``rate``: 1.0 plays the recorded timing, 2.0 twice as fast, 0 as fast as the
rig processes (a pair is handed over once the one before it is published,
so none is dropped for want of a worker). ``loop`` starts over at the end,
the numbers and stamps running on (offset by the recording's span, so they
keep rising); without it the replay ends and the rig goes degraded saying
so. ``start_s`` and ``end_s`` (seconds from the first pair) cut the
recording. ``file`` is one file, a list, or a glob of split files, played
in the order of their first stamps.
"""

from __future__ import annotations

import glob as globbing
import json
import os
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, ClassVar, Literal, NoReturn

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from .base import (
    CameraBase,
    CameraInfo,
    DeviceConfigError,
    DeviceDisconnected,
    DeviceTimeout,
    Frame,
)
from .config import RigFields, Views
from .families import CalibrationSource, RigParts

IMAGE_TOPICS = ("left/image_raw", "right/image_raw")
SETTINGS_TOPIC = "rigsync/settings"


class EndOfRecording(DeviceDisconnected):
    """A replay without ``loop`` has handed out its last pair."""


@dataclass(frozen=True)
class Recording:
    """What a replay needs to know of its files before it opens them."""

    files: tuple[Path, ...]
    rig: str  # the recorded rig's name: its topics are /<rig>/...
    image_size: tuple[int, int]
    settings: dict[str, Any] | None
    calibration_yaml: bytes | None


def expand(
    file: str | list[str], base: Path | None = None, confine_to: Path | None = None
) -> list[Path]:
    """The files ``file`` names (globs expanded, relative to ``base``); with
    ``confine_to``, each must lie inside that folder once resolved (a glob
    that matches a symlink leading out of it is refused)."""
    names = [file] if isinstance(file, str) else list(file)
    out: list[Path] = []
    for name in names:
        pattern = name if base is None or os.path.isabs(name) else str(base / name)
        if globbing.has_magic(pattern):
            found = sorted(Path(p) for p in globbing.glob(pattern))
            if not found:
                raise ValueError(f"file: no recording matches {name!r}")
            out += found
        else:
            out.append(Path(pattern))
    for path in out:
        if confine_to is not None and not path.resolve().is_relative_to(confine_to.resolve()):
            raise ValueError(
                f"file: {str(path)!r} leads out of the service's data folder (a symlink)"
            )
        if not path.is_file():
            raise ValueError(f"file: no recording at {str(path)!r}")
    return out


def inspect(files: list[Path]) -> Recording:
    """Read what the files say of themselves: the rig, the image size (the
    first left image), the first settings and the calibration attachment.
    Files are ordered by their first pair's stamp."""
    from mcap.reader import make_reader

    first: list[tuple[int, Path]] = []
    rig = settings = calibration = size = None
    for path in files:
        try:
            with path.open("rb") as f:
                reader = make_reader(f)
                start = None
                for _schema, channel, message in reader.iter_messages(log_time_order=False):
                    topic = channel.topic
                    if rig is None and topic.endswith("/left/image_raw"):
                        rig = topic.split("/")[1]
                    if rig is not None and topic == f"/{rig}/left/image_raw":
                        if start is None:
                            start = message.log_time
                        if size is None:
                            size = _image_size(message.data)
                    if settings is None and topic.endswith("/rigsync/settings"):
                        settings = _string(message.data)  # written before the first pair
                    if start is not None and size is not None and settings is not None:
                        break
                if calibration is None:
                    for attachment in reader.iter_attachments():
                        if attachment.name == "calibration.yaml":
                            calibration = bytes(attachment.data)
        except Exception:  # mcap raises its own kinds on a file that is not MCAP
            # (its message may quote the file's first bytes: not repeated here)
            raise ValueError(f"file: {path} is not a readable MCAP recording") from None
        if start is not None:
            first.append((start, path))
    if rig is None or size is None or not first:
        raise ValueError(
            f"file: no recorded pairs (*/left/image_raw) in {', '.join(map(str, files))}"
        )
    ordered = tuple(p for _, p in sorted(first))
    doc = json.loads(settings) if settings else None
    return Recording(ordered, rig, size, doc, calibration)


@cache
def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _decode(cdr: bytes, msgtype: str) -> Any:
    return _store().deserialize_cdr(cdr, msgtype)


def _image_size(cdr: bytes) -> tuple[int, int]:
    msg = _decode(cdr, "sensor_msgs/msg/Image")
    return int(msg.width), int(msg.height)


def _string(cdr: bytes) -> str:
    return str(_decode(cdr, "std_msgs/msg/String").data)


def _image(cdr: bytes) -> np.ndarray:
    msg = _decode(cdr, "sensor_msgs/msg/Image")
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.encoding == "mono8":
        return data.reshape(msg.height, msg.width)
    if msg.encoding == "bgr8":
        return data.reshape(msg.height, msg.width, 3)
    raise DeviceConfigError(
        "replay", f"recorded image encoding {msg.encoding!r}: expected mono8 or bgr8"
    )


def side_by_side(left: bytes, right: bytes) -> np.ndarray:
    """Both recorded views of a pair (sensor_msgs/Image CDR) as one image."""
    return np.hstack([_image(left), _image(right)])


def recorded(
    recording: Recording, *, settings: bool = False
) -> Iterator[tuple[int, int, bytes, bytes] | dict[str, Any]]:
    """Every recorded pair, in the order of the files and their stamps, as
    (seq, stamp_ns, left CDR, right CDR): the two views of one stamp; with
    ``settings``, also each recorded settings document where it was logged."""
    from mcap.reader import make_reader

    images = [f"/{recording.rig}/{t}" for t in IMAGE_TOPICS]
    topics = [*images, f"/{recording.rig}/{SETTINGS_TOPIC}"] if settings else images
    for path in recording.files:
        with path.open("rb") as f:
            held: dict[int, dict[str, tuple[int, bytes]]] = {}  # stamp: the views come so far
            for _s, channel, message in make_reader(f).iter_messages(topics=topics):
                if channel.topic not in images:
                    yield json.loads(_string(message.data))
                    continue
                slot = held.setdefault(message.log_time, {})
                slot[channel.topic] = (message.sequence, bytes(message.data))
                if len(slot) < 2:
                    continue
                stamp = message.log_time
                (seq, left), (_, right) = slot[images[0]], slot[images[1]]
                held = {k: v for k, v in held.items() if k > stamp}  # a lone view before: lost
                yield seq, stamp, left, right


def _absolute(file: Any, base: Path) -> Any:
    def one(name: Any) -> Any:
        return name if not isinstance(name, str) or os.path.isabs(name) else str(base / name)

    return [one(n) for n in file] if isinstance(file, list) else one(file)


def _where(info: ValidationInfo) -> tuple[bool, Path | None, Path | None]:
    """Whether the validators may read the recording, relative to which
    folder, and inside which folder it must lie (the config loader's
    context; code that builds a model itself reads from the working folder)."""
    ctx = info.context
    if ctx is None:
        return True, None, None
    base = ctx.get("base_dir")
    return base is not None, base, ctx.get("confine_to")


class ReplayCameras(BaseModel):
    """The size of the recorded views (filled in from the file)."""

    model_config = ConfigDict(extra="forbid")

    width: int = Field(gt=0)
    height: int = Field(gt=0)

    @property
    def image_size(self) -> tuple[int, int]:
        return (self.width, self.height)


class ReplayFields(RigFields):
    """A ``kind: replay`` rig: a recording played back through the pipeline."""

    kind: Literal["replay"]
    file: str | list[str]
    rate: float = Field(default=1.0, ge=0.0, le=1000.0)
    loop: bool = False
    start_s: float = Field(default=0.0, ge=0.0)
    end_s: float | None = Field(default=None, gt=0.0)
    cameras: ReplayCameras | None = None  # from the recording
    # the blocks that follow the recording's changes: those the config leaves to it
    follow_recording: tuple[Literal["matcher", "roi", "scan"], ...] = ()

    CAMERA_SETTINGS: ClassVar[tuple[str, ...]] = ()

    @model_validator(mode="before")
    @classmethod
    def _from_the_recording(cls, data: Any, info: ValidationInfo) -> Any:
        """The views' size, and the recorded matcher, ROI and scan where the
        config gives none, from the file itself (relative to the config
        file's folder). A rig given over HTTP is not read until its file is
        known to lie in the data folder."""
        if not isinstance(data, Mapping) or "file" not in data:
            return data
        reads, base, confine = _where(info)
        if not reads:
            return data
        out = dict(data)
        if base is not None:  # relative to the config file's folder from here on
            out["file"] = _absolute(data["file"], base)
        try:
            recording = inspect(expand(out["file"], None, confine))
        except ValueError:
            return out  # the field check below names the problem
        w, h = recording.image_size
        out.setdefault("cameras", {"width": w, "height": h})
        recorded = recording.settings or {}
        follows = []
        for block in ("matcher", "scan"):
            if block not in out and isinstance(recorded.get(block), Mapping):
                out[block] = dict(recorded[block])
                follows.append(block)
        if "roi" not in out and recorded.get("roi") is not None:
            out["roi"] = tuple(recorded["roi"])  # strict validation takes a tuple as one
            follows.append("roi")
        out.setdefault("follow_recording", tuple(follows))
        return out

    @field_validator("file")
    @classmethod
    def _readable(cls, v: str | list[str], info: ValidationInfo) -> str | list[str]:
        reads, _, confine = _where(info)
        if reads:
            inspect(expand(v, None, confine))  # made absolute above
        return v

    @model_validator(mode="after")
    def _window(self) -> ReplayFields:
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s must be after start_s ({self.start_s:g}), got {self.end_s:g}")
        return self

    def views(self) -> Views:
        return Views("side_by_side")


class ReplayCamera(CameraBase):
    """Both recorded views of each pair as one side-by-side frame, with the
    recorded trigger number (``trigger_seq``, ``frame_no``) and stamp
    (``device_ts_ns``, wall-clock ns)."""

    driver = "replay"
    LAST_PAIRS_S = 30.0  # the longest the end waits for the last pairs to be published

    def __init__(self, name: str, recording: Recording, *, rate: float, loop: bool,
                 start_s: float, end_s: float | None) -> None:  # fmt: skip
        super().__init__(name)
        self.recording = recording
        self.rate = rate
        self.loop = loop
        self.start_ns = int(start_s * 1e9)
        self.end_ns = int(end_s * 1e9) if end_s is not None else None
        self._pairs: Iterator[tuple[int, int, np.ndarray, dict[str, Any] | None]] | None = None
        self._pending: tuple[int, int, np.ndarray, dict[str, Any] | None] | None = None  # not due
        self._rewind = threading.Event()
        self._pass: tuple[int, int, int, int, int] | None = None  # recorded first, last, count
        self._offsets = (0, 0)  # of the seq and stamp of the pass being played
        self._changes: deque[tuple[int, dict[str, Any]]] = deque()  # (from seq, settings)
        self._changes_lock = threading.Lock()
        self._ended = False
        self._t0: tuple[int, int] | None = None  # (first stamp played, monotonic then)
        self._ending_since: float | None = None
        self._published = threading.Condition()
        self._handed = 0
        self._done = 0
        self.loops = 0

    # -- lifecycle ---------------------------------------------------------------------
    def _open(self) -> None:
        if self._ended:
            raise EndOfRecording(self.name, "end of the recording (loop: false)")
        self._pairs = self._iterate()
        self._ending_since = None

    def _close(self) -> None:
        self._pairs = self._pending = None

    def _start(self) -> None:
        self._t0 = None

    def _stop(self) -> None:
        with self._published:
            self._published.notify_all()

    def on_published(self, _pair: Any = None) -> None:
        """The rig published a pair: at rate 0 the next one may go."""
        with self._published:
            self._done += 1
            self._published.notify_all()

    # -- pairs -------------------------------------------------------------------------
    def _iterate(self) -> Iterator[tuple[int, int, np.ndarray, dict[str, Any] | None]]:
        """(seq, stamp_ns, side-by-side image, the settings recorded since the
        pair before or None) of every recorded pair, in order; a pass after
        the first (a loop, a rewind, a reopen) has its numbers and stamps
        running on from the last pass's."""
        while True:
            self._next_pass()
            seq_offset, stamp_offset = self._offsets
            first = due = None
            rewound = False
            for item in recorded(self.recording, settings=True):
                if self._rewind.is_set():
                    rewound = True
                    break
                if isinstance(item, dict):
                    due = item  # the newest before a pair wins
                    continue
                seq, stamp, left, right = item
                if first is None:
                    first = stamp
                if stamp - first < self.start_ns:
                    continue
                if self.end_ns is not None and stamp - first > self.end_ns:
                    break
                self._played(seq, stamp)
                yield seq + seq_offset, stamp + stamp_offset, side_by_side(left, right), due
                due = None
            if rewound:
                continue
            if not self.loop or self._pass is None:
                return
            self.loops += 1

    def _played(self, seq: int, stamp: int) -> None:
        if self._pass is None:
            self._pass = (seq, stamp, seq, stamp, 1)
        else:
            first_seq, first_stamp, _, _, count = self._pass
            self._pass = (first_seq, first_stamp, seq, stamp, count + 1)

    def _next_pass(self) -> None:
        """Start a pass: the rewind asked for is done, and the numbers and
        stamps follow the pass before's (its last pair's, one mean pair period
        on)."""
        self._rewind.clear()
        if self._pass is None:
            return
        first_seq, first_stamp, last_seq, last_stamp, count = self._pass
        period = (last_stamp - first_stamp) // (count - 1) if count > 1 else 10**8
        seq_offset, stamp_offset = self._offsets
        self._offsets = (
            seq_offset + last_seq - first_seq + 1,
            stamp_offset + last_stamp - first_stamp + period,
        )
        self._pass = None

    def rewind(self) -> None:
        """Play the recording again from ``start_s`` (the numbers and stamps
        running on), also after it ended: new settings on the same pairs."""
        self._rewind.set()
        self._ended = False
        self._ending_since = None

    def settings_due(self, seq: int) -> dict[str, Any] | None:
        """The newest settings recorded before pair ``seq`` that are not yet
        taken (the rig applies them from that pair on), or None."""
        with self._changes_lock:
            due = None
            while self._changes and self._changes[0][0] <= seq:
                due = self._changes.popleft()[1]
            return due

    def _read(self, timeout: float) -> Frame:
        if self._pairs is None or self._ended:
            raise EndOfRecording(self.name, "end of the recording (loop: false)")
        if self._rewind.is_set():
            self._pending = None  # of the pass being left
        if self.rate == 0.0 and self._pending is None:
            self._wait_for_the_rig(timeout)
        if self._pending is None:
            try:
                self._pending = next(self._pairs)
            except StopIteration:
                if self._rewind.is_set():  # rewound as it ended: a new pass
                    self._pairs = self._iterate()
                    self._pending = next(self._pairs, None)
                if self._pending is None:
                    self._end(timeout)
        seq, stamp, image, settings = self._pending
        if self.rate > 0.0:
            now = time.monotonic_ns()
            if self._t0 is None:
                self._t0 = (stamp, now)
            due = self._t0[1] + int((stamp - self._t0[0]) / self.rate)
            if due - now > timeout * 1e9:  # a gap in the recording: the pair waits
                time.sleep(timeout)
                raise DeviceTimeout(
                    self.name, f"the next recorded pair is {(due - now) / 1e9:.1f} s away"
                )
            if due > now:
                time.sleep((due - now) / 1e9)
        self._pending = None
        if settings is not None:
            with self._changes_lock:
                self._changes.append((seq, settings))
        with self._published:
            self._handed += 1
        return Frame(image, time.monotonic_ns(), self.name, stamp, seq, seq)

    def _end(self, timeout: float) -> NoReturn:
        """The recording is over: said once the rig has published every pair
        handed out (the rig's state then means all of it is out), or once it
        has had :attr:`LAST_PAIRS_S` for them (a pair that failed never is)."""
        now = time.monotonic()
        if self._ending_since is None:
            self._ending_since = now
        with self._published:
            out = self._published.wait_for(lambda: self._done >= self._handed, timeout)
        if not out and now - self._ending_since < self.LAST_PAIRS_S:
            raise DeviceTimeout(self.name, "the last recorded pairs are still being processed")
        self._ended = True
        raise EndOfRecording(self.name, "end of the recording (loop: false)")

    def _wait_for_the_rig(self, timeout: float) -> None:
        """At most two pairs in flight: the rig's workers stay busy and none is
        dropped; a pair the rig never publishes (a failed one) holds it up for
        ``timeout`` at most."""
        with self._published:
            self._published.wait_for(
                lambda: self._handed - self._done < 2 or not self.streaming, timeout
            )
            if self._handed - self._done >= 2:
                self._done = self._handed - 1  # one was lost: go on

    # -- what a camera is asked ----------------------------------------------------------
    def get_gain(self) -> float:
        return 0.0

    def set_gain(self, value: float) -> None:
        raise DeviceConfigError(self.name, "a replay's gain is what was recorded")

    def get_exposure_ms(self) -> float:
        return 0.0

    def set_exposure_ms(self, value: float) -> None:
        raise DeviceConfigError(self.name, "a replay's exposure is what was recorded")

    def get_auto_gain(self) -> bool:
        return False

    def set_auto_gain(self, on: bool) -> None:
        raise DeviceConfigError(self.name, "a replay's gain is what was recorded")

    def info(self) -> CameraInfo:
        w, h = self.recording.image_size
        return CameraInfo(
            self.name,
            self.driver,
            "recording",
            None,
            2 * w,
            h,
            0.0,
            {"files": [str(p) for p in self.recording.files], "recorded_rig": self.recording.rig},
        )


class ReplayFamily:
    """Builds ``kind: replay`` rigs: one :class:`ReplayCamera` as the stereo
    source (both views side by side), the recording's calibration unless the
    config names one."""

    kinds = ("replay",)
    config_models: ClassVar = {"replay": ReplayFields}

    def build(self, config: Any) -> RigParts:
        recording = inspect(expand(config.file))
        size = recording.image_size
        cleanup = None
        if config.calibration is not None:
            calibration = CalibrationSource.file(config.calibration, size)
        elif recording.calibration_yaml is not None:
            folder = tempfile.mkdtemp(prefix="rigsync-replay-")
            path = Path(folder) / "calibration.yaml"
            path.write_bytes(recording.calibration_yaml)
            calibration = CalibrationSource(
                "file", size, f"the recording's ({recording.files[0].name})", path=path
            )

            def cleanup() -> None:
                path.unlink(missing_ok=True)
                os.rmdir(folder)
        else:
            raise DeviceConfigError(
                config.name,
                "calibration: the recording has none attached (a panoramic rig's?), and the "
                "config names none",
            )
        camera = ReplayCamera(
            f"{config.name}.replay",
            recording,
            rate=config.rate,
            loop=config.loop,
            start_s=config.start_s,
            end_s=config.end_s,
        )
        return RigParts(
            name=config.name,
            kind="replay",
            pairing="side_by_side",
            calibration=calibration,
            nominal_latency_ms={"stereo": 0.0},
            stereo=camera,
            cleanup=cleanup,
            recorded_stamps=True,
        )


FAMILY = ReplayFamily()
