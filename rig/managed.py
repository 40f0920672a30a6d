"""The running rigs of the service: built from config, started, watched, stopped.

Each rig is a :class:`sync.runtime.RigRuntime` whose processing step is the
depth pipeline; the manager keeps the newest result of each rig for any number
of readers (readers copy a reference, so a slow client never slows the rig).
A rig whose devices cannot be built is kept, ``failed``, with the reason:
the service never dies of a device.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from rigsync.calibration.autorect import RowAlignment, correct_rotation, row_alignment
from rigsync.calibration.geometry import check_geometry
from rigsync.calibration.io import load_source
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.range_curve import load_range_curve
from rigsync.depth.adaptive import AdaptiveRange
from rigsync.depth.cores import MACHINE
from rigsync.depth.obstacles import (
    Obstacle,
    ObstacleParams,
    ObstacleTracker,
    hint_for,
    obstacles_from_depth,
)
from rigsync.depth.panoramic import PanoramicPipeline
from rigsync.depth.pipeline import Pipeline, Result
from rigsync.drivers.base import (
    DeviceError,
    left_running,
    restore_priority,
)
from rigsync.drivers.clock import REAL, Clock
from rigsync.drivers.families import RigParts, build_rig
from rigsync.sync.errors import ThreadErrors
from rigsync.sync.gain import MirrorSettings
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigRuntime

from .config import _RigBase
from .held_trigger import HeldTrigger
from .idle import IDLE, Gone
from .odometry import OdometryWorker
from .outputs import LatestStore, UdpObstacleSink
from .result import RigResult
from .sinks import SinkRunner, entry_key, open_sinks

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ObstacleReport:
    seq: int
    stamp_ns: int
    obstacles: list[Obstacle]
    avoidance: dict[str, object]
    persisted: bool  # passed the persistence filter (the rig's obstacle thread)
    published: float  # monotonic time its pair was published

    def age_s(self) -> float:
        return time.monotonic() - self.published


def detect_in(
    latest: RigResult, pipeline: Pipeline, params: ObstacleParams, tracker: ObstacleTracker | None
) -> ObstacleReport:
    """Obstacles in a result's ROI depth, in the rectified left optical frame."""
    r = pipeline.rect
    x, y, _, _ = latest.result.roi
    found = obstacles_from_depth(latest.result.depth_roi, r.fx, r.fy, r.cx - x, r.cy - y, params)
    if tracker is not None:
        found = tracker.update(found)
    hint = hint_for(latest.result.horizontal, params, blind=latest.result.blind)
    return ObstacleReport(
        latest.seq, latest.stamp_ns, found, hint, tracker is not None, latest.published
    )


class SettingRefused(Exception):
    """A live setting the rig cannot take: ``field`` names it, ``status`` is
    the HTTP status it means (409: cannot change now, 422: out of range,
    503: the device failed)."""

    def __init__(self, field: str, message: str, status: int = 422) -> None:
        self.field = field
        self.message = message
        self.status = status
        super().__init__(f"{field}: {message}")


PROCESSING = ("matcher", "roi", "scan")  # the blocks a recording's settings carry to a replay


def processing_settings(cfg: _RigBase) -> dict[str, Any]:
    """The matcher, ROI and scan of ``cfg``, as the settings a recording keeps."""
    return {
        "matcher": cfg.matcher.model_dump(mode="json"),
        "roi": list(cfg.roi) if cfg.roi is not None else None,
        "scan": cfg.scan.model_dump(mode="json"),
    }


def processing_blocks(settings: dict[str, Any]) -> dict[str, Any]:
    """The matcher, ROI and scan of recorded settings."""
    return {block: settings.get(block) for block in PROCESSING}


def with_processing(cfg: _RigBase, blocks: dict[str, Any]) -> _RigBase:
    """``cfg`` with recorded matcher, ROI or scan blocks, each checked."""
    update: dict[str, Any] = {}
    for block in ("matcher", "scan"):
        if block in blocks:
            update[block] = type(getattr(cfg, block)).model_validate(blocks[block])
    if "roi" in blocks:
        update["roi"] = tuple(blocks["roi"]) if blocks["roi"] is not None else None
    return cfg.model_copy(update=update)


class ManagedRig:
    LATENCY_WINDOW = 512
    RECTIFICATION_CHECK_S = 10.0
    OBSTACLE_DEMAND_S = 10.0  # on-request clustering runs this long after the last request
    OBSTACLE_ON_REQUEST_PAUSE = 1.0  # idle this many times a clustering's duration
    JOIN_S = 5.0
    MIN_INLIERS = 12  # feature matches a rectification figure needs

    def __init__(
        self,
        config: _RigBase,
        wall_offset_ns: int,
        workers: int = 2,
        clock: Clock | None = None,
    ) -> None:
        """``clock``: the time the rig runs on (its devices', given to the family);
        by default real time. A simulated clock runs a sim rig in tests."""
        self.config = config
        self.clock = clock if clock is not None else REAL
        if clock is not None:
            wall_offset_ns = clock.time_ns() - clock.monotonic_ns()
        self.workers = workers
        self._local = threading.local()
        self.name = config.name
        self.error: str | None = None
        self.runtime: RigRuntime[Result] | None = None
        self.pipeline: Pipeline | PanoramicPipeline | None = None
        self.calibration: StereoCalibration | None = None
        self._calibration_gen = 0  # of the matcher, ROI, scan and calibration in force
        self._published_gen = 0  # of the settings the sinks were last given
        self._gen_of: dict[int, int] = {}  # pair seq: the generation it was processed with
        self._wall_offset_ns = wall_offset_ns
        self._store = LatestStore()  # what the HTTP routes read
        #: the service's own sinks (attach()), kept over stops; the config's
        #: ``sinks:`` are opened at each start and closed at each stop
        self._attached: list[SinkRunner] = [
            SinkRunner(self.name, "latest", "latest", self._store, inline=True)
        ]
        self.sinks: list[SinkRunner] = []
        self._kept: dict[str, SinkRunner] = {}  # sinks that span runs, by their entry
        self._obstacle_sinks: list[SinkRunner] = []  # obstacles.udp, with the obstacle thread
        self._latency_ms: deque[float] = deque(maxlen=self.LATENCY_WINDOW)
        self._stage_ms: dict[str, deque[float]] = {}
        self._result_times: deque[float] = deque(maxlen=64)
        self.rectification: RowAlignment | None = None
        self.rectification_at: float | None = None
        self.autorect_applied = 0
        self.autorect_last: dict[str, object] | None = None
        self.autorect_at: float | None = None  # monotonic time of the last correction
        self._stop = threading.Event()
        self._threads: dict[str, threading.Thread] = {}
        self._threads_lock = threading.Lock()
        self.obstacles: ObstacleReport | None = None
        self._obstacles_new = threading.Condition()
        self._obstacles_asked = threading.Event()
        self._obstacles_asked_at = 0.0
        self.odometry: OdometryWorker | None = None  # with odometry.enabled, once started
        self.stuck_threads: list[str] = []
        self._closers: list[Callable[[], None]] = []
        self._next_check_s = 2.0
        self._parts: RigParts | None = None
        self._manage_lock = threading.RLock()  # start, stop and live settings, one at a time
        self._started = False
        self._panoramic = False
        self._curve: Any = None
        self._adaptive: tuple[Any, AdaptiveRange] | None = None
        self._uploaded: StereoCalibration | None = None  # set through the service
        self._thread_ends: dict[str, threading.Event] = {}
        self._make_pipeline: Callable[[], Pipeline | PanoramicPipeline] = self._new_pipeline
        # views kept for guided calibration (POST /rigs/{rig}/calibration/views)
        self.calibration_views: list[Any] = []
        self._recorded_stamps = False
        self._paced: list[Callable[[StereoPair], None]] = []
        # a replay's source (settings_due, rewind) and the settings last recorded
        self._replay: Any = None
        self._as_recorded: dict[str, Any] = {}
        #: the recording asked for over HTTP (an McapSink) and its runner, or None
        self.recording: Any = None
        self._recording_runner: SinkRunner | None = None
        # called with (rig, pair, result) on the publishing thread for every
        # published pair (the metrics' histograms); must be quick
        self.on_publish: list[Callable[[ManagedRig, StereoPair, Result], None]] = []

    # -- lifecycle ------------------------------------------------------------------
    @property
    def started(self) -> bool:
        """Whether the rig was started and not stopped since (it may still be
        ``degraded``); a rig that failed to start is not."""
        return self._started

    def start(self) -> None:
        """Build the rig's devices from :attr:`config` and run it; a rig that
        is already started is left as it is. A rig that cannot be built is
        ``failed`` with the reason, and may be started again."""
        with self._manage_lock:
            if self._started:
                return
            self.error = None
            try:
                self._start()
            except Exception as exc:  # a family's or driver's bug: this rig fails, not the service
                log.exception("rig %s: cannot start", self.name)
                runtime, self.runtime, self._started = self.runtime, None, False
                if runtime is not None:
                    with contextlib.suppress(Exception):
                        runtime.stop()
                if self._parts is not None:
                    with contextlib.suppress(Exception):
                        self._parts.release()
                    self._parts = None
                self._close_sinks()
                self.error = f"cannot start: {type(exc).__name__}: {exc}"

    def _start(self) -> None:
        try:
            # the rig kind's family: nothing opened yet
            parts = build_rig(self.config, self.clock)
        except (DeviceError, ValueError) as exc:
            self.error = str(exc)
            log.error("rig %s: cannot start: %s", self.name, exc)
            return
        panoramic = parts.processing == "panoramic"
        try:
            curve = None
            if self.config.range_curve is not None:
                curve = load_range_curve(self.config.range_curve)
            if panoramic and curve is None:
                raise ValueError(
                    f"range_curve: a {self.config.kind} rig has no intrinsics; its depth comes "
                    "from a fitted disparity -> range curve (rigsync fit-range), got none"
                )
            if self._uploaded is not None:
                self.calibration = self._uploaded  # PUT /rigs/{rig}/calibration outlives a stop
            elif parts.calibration is not None:
                self.calibration = load_source(parts.calibration)
        except ValueError as exc:
            parts.release()
            self.error = str(exc)
            log.error("rig %s: cannot start: %s", self.name, exc)
            return
        self._parts = parts
        self._recorded_stamps = parts.recorded_stamps
        # a source that paces itself by what the rig publishes (a replay at rate 0)
        self._paced = [
            hook
            for source in parts.sources.values()
            if callable(hook := getattr(source, "on_published", None))
        ]
        self._replay = next(
            (s for s in parts.sources.values() if callable(getattr(s, "settings_due", None))),
            None,
        )
        if self._replay is not None:
            self._as_recorded = processing_blocks(self._replay.recording.settings or {})
        self._panoramic = panoramic
        self._curve = curve
        self._adaptive = None
        mirroring = self.config.mirroring()  # the rig kind's: its family knows
        self._make_pipeline = self._new_pipeline
        self.pipeline = self._new_pipeline()
        if parts.trigger is not None:
            parts.trigger = HeldTrigger(parts.trigger)
        self.runtime = RigRuntime.from_parts(
            parts,
            self._compute,
            self._publish,
            name=self.name,
            workers=self.workers,
            gain_mirroring=mirroring is not None,
            mirror=(
                MirrorSettings(
                    step=mirroring.step,
                    min_interval_s=mirroring.min_interval_s,
                    exposure=mirroring.exposure,
                )
                if mirroring is not None
                else MirrorSettings()
            ),
        )
        self._stop.clear()
        # the sinks before the first pair: each gets every result, the settings first
        self._open_sinks()
        self._offer_settings()
        # the sinks get the settings again with the first pair: the cameras' own
        # values (the config's until they are open) and who the devices are
        self._published_gen = -1
        self.runtime.start()
        self._started = True
        if any(r.takes("write_health") for r in (*self._attached, *self.sinks)):
            self._spawn("sink-health", self._health_step, lambda: 1.0, lowest=False)
        if not panoramic:  # rectification and obstacles need the pair's intrinsics
            self._spawn("rectification", self._check_rectification, self._rectification_wait)
        if self.config.obstacles.enabled and not panoramic:
            self._start_obstacles(tracked=True)
        if self.config.odometry.enabled:
            self._start_odometry()

    def _new_pipeline(self) -> Pipeline | PanoramicPipeline:
        """A pipeline of the rig's current config (matcher, ROI, scan) and
        calibration: what every worker builds when the generation changes."""
        cfg = self.config
        if self._panoramic:
            assert self._curve is not None
            # a scan block of the config's own, else the full circle over the
            # cameras' vertical field (the common default is the UAV's 84 deg)
            given = "scan" in cfg.model_fields_set
            views = cfg.views()
            return PanoramicPipeline(
                self._curve,
                cfg.matcher,
                cfg.scan if given else None,
                vfov_deg=views.vfov_deg or 60.0,
                layout=views.layout,
                frame_prefix=self.name,
                share=MACHINE,  # strips auto: the cores free when a pair is matched
            )
        m = cfg.matcher
        with self._threads_lock:
            # one adaptive range for all workers, so they agree on what to search;
            # a new one only when the matcher's parameters change
            if m.adaptive and (self._adaptive is None or self._adaptive[0] != m):
                self._adaptive = (
                    m,
                    AdaptiveRange(m.min_disparity, m.adaptive_min, m.num_disparities),
                )
            adaptive = self._adaptive[1] if m.adaptive and self._adaptive is not None else None
        assert self.calibration is not None
        return Pipeline(
            self.calibration,
            m,
            cfg.roi,
            cfg.scan,
            frame_prefix=self.name,
            range_curve=self._curve,
            adaptive=adaptive,
            share=MACHINE,  # strips auto: the cores free when a pair is matched
        )

    def stop(self) -> list[str]:
        """Stop every thread of the rig; returns (and logs) the names of those
        that did not end in time, also kept in :attr:`stuck_threads`."""
        with self._manage_lock:
            self._started = False
            return self._stop_threads()

    def _stop_threads(self) -> list[str]:
        self._stop.set()
        self._obstacles_asked.set()  # wake an idle on-request clusterer
        with self._threads_lock:
            threads = list(self._threads.values())
            self._threads.clear()
            self._thread_ends.clear()
        deadline = time.monotonic() + self.JOIN_S
        for thread in threads:
            restore_priority(thread)  # a watcher of the lowest priority ends its step soon
        for thread in threads:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        stuck = []
        for thread in threads:
            if thread.is_alive():
                left_running(thread)
                stuck.append(thread.name)
        if self.runtime is not None:
            stuck += self.runtime.stop() or []
        stuck += self._close_sinks()
        for name in stuck:
            log.warning("rig %s: thread %s did not end when stopped", self.name, name)
        self.stuck_threads = stuck
        for close in self._closers:
            close()
        self._closers.clear()
        if self._parts is not None:
            self._parts.release()
            self._parts = None
        return stuck

    # -- live settings ------------------------------------------------------------------
    def set_processing(self, config: _RigBase) -> None:
        """Use ``config``'s matcher, ROI and scan parameters from the next
        pair on, as :meth:`set_calibration` does for maps: each worker builds
        a new pipeline before its next pair, the rig keeps running."""
        with self._manage_lock:
            self._use_processing(config)

    def _use_processing(self, config: _RigBase) -> None:
        self.config = config
        if self.runtime is None or not self._started:
            return
        with self._threads_lock:
            self._calibration_gen += 1
        old, self.pipeline = self.pipeline, self._new_pipeline()
        if old is not None:
            old.close()

    def _follow_the_recording(self, seq: int) -> None:
        """A replay's settings changed where the recording's did, before pair
        ``seq``: a block the config left to the recording follows, unless it
        was changed over HTTP since (then it stays as it is)."""
        doc = self._replay.settings_due(seq)
        if doc is None:
            return
        recorded, before = processing_blocks(doc), self._as_recorded
        self._as_recorded = recorded
        mine = processing_settings(self.config)
        follows = getattr(self.config, "follow_recording", PROCESSING)
        changed = {
            block: value
            for block, value in recorded.items()
            if block in follows and value != before.get(block) and mine[block] == before.get(block)
        }
        if not changed:
            return
        try:
            new = with_processing(self.config, changed)
        except ValueError as exc:
            log.warning("rig %s: recorded settings not applied: %s", self.name, exc)
            return
        log.info("rig %s: the recording's %s from pair %d on", self.name, sorted(changed), seq)
        self._use_processing(new)  # the sinks get them with this pair (_publish)

    def set_obstacles(self, config: _RigBase) -> None:
        """Use ``config``'s ``obstacles:`` block from the next pair on: the
        obstacle thread (tracked with ``enabled``, on request otherwise) is
        replaced by one with the new parameters."""
        with self._manage_lock:
            self.config = config
            if not self._started or self._panoramic:
                return
            with self._threads_lock:
                old = self._threads.pop("obstacles", None)
                ended = self._thread_ends.pop("obstacles", None)
            if ended is not None:
                ended.set()
            if old is not None:
                self._obstacles_asked.set()
                old.join(timeout=self.JOIN_S)
            with self._obstacles_new:
                self.obstacles = None  # a report of the old parameters is not the new one's
            if config.obstacles.enabled:
                self._start_obstacles(tracked=True)

    def set_odometry(self, config: _RigBase) -> None:
        """Use ``config``'s ``odometry:`` block from the next pair on: the
        odometry thread is replaced by one of the new parameters (the pose
        starts again at zero), or ended where the block says ``enabled: false``."""
        with self._manage_lock:
            self.config = config
            if not self._started:
                return
            self._end_thread("odometry")
            self.odometry = None
            if config.odometry.enabled:
                self._start_odometry()

    def set_block(self, block: str, config: _RigBase) -> None:
        """Use ``config``'s ``block`` (``matcher``, ``roi``, ``scan``,
        ``obstacles`` or ``odometry``) from the next pair on, whichever part of
        the rig uses it."""
        if block == "obstacles":
            self.set_obstacles(config)
        elif block == "odometry":
            self.set_odometry(config)
        elif block in ("matcher", "roi", "scan"):
            self.set_processing(config)
            if self._replay is not None:  # tuning offline: the same pairs, again
                self._replay.rewind()
            if self._started:
                return  # the sinks get them with the first pair processed with them
        else:
            raise ValueError(
                f"block: expected matcher, roi, scan, obstacles or odometry, got {block!r}"
            )
        self._offer_settings()

    @property
    def trigger(self) -> HeldTrigger | None:
        """The running rig's trigger, or None (no trigger, or not started)."""
        runtime = self.runtime
        trig = runtime.trigger if runtime is not None and self._started else None
        return trig if isinstance(trig, HeldTrigger) else None

    def cameras(self) -> dict[str, Any]:
        """The running rig's camera objects by side (``left``/``right``, or
        ``stereo`` for one device with both views); empty while stopped."""
        runtime = self.runtime
        if runtime is None or not self._started:
            return {}
        return dict(runtime.cameras)

    def devices(self) -> dict[str, dict[str, Any]]:
        """Each camera's identity as it reports it (driver, model, serial), and
        the trigger's name: what a recording keeps of which devices made it
        (empty while stopped)."""
        out: dict[str, dict[str, Any]] = {}
        for side, cam in self.cameras().items():
            info = cam.info()
            out[side] = {"name": info.name, "driver": info.driver, "model": info.model}
            out[side]["serial"] = info.serial
        trig = self.trigger
        if trig is not None:
            out["trigger"] = {"name": trig.inner.name, "driver": type(trig.inner).__name__}
        return out

    def camera_settings(self) -> dict[str, dict[str, Any]]:
        """Each camera's exposure, gain, auto gain and frame rate as the camera
        reports them (the config's while the rig is stopped)."""
        cams = self.cameras()
        if not cams:
            one = self.config.configured_camera_settings()
            right = {**one, "auto_gain": False} if self.config.mirroring() is not None else one
            return {"left": one, "right": right}
        out = {}
        for side, cam in cams.items():
            out[side] = {
                "exposure_ms": float(cam.get_exposure_ms()),
                "gain": float(cam.get_gain()),
                "auto_gain": bool(cam.get_auto_gain()),
                "fps": float(getattr(cam, "fps", None) or cam.info().fps),
            }
        return out

    def apply_camera(self, values: dict[str, Any], side: str, config: _RigBase) -> None:
        """Apply camera settings (``exposure_ms``, ``gain``, ``auto_gain``,
        ``fps``) live to one side or both, already checked against the config's
        models (``config`` is the rig's config with them merged in; it becomes
        the rig's config when both sides change). A camera that refuses a value
        undoes what was applied and raises :class:`SettingRefused`."""
        with self._manage_lock:
            cams = self.cameras()
            if not cams:
                if side != "both":
                    raise SettingRefused(
                        "side",
                        f"the rig is stopped; its config holds one setting for both cameras, "
                        f"so side {side!r} can be set only while it runs (POST /rigs/{self.name}"
                        f"/start), got {side!r}",
                    )
                self.config = config
                return
            if "stereo" in cams and side != "both":
                raise SettingRefused(
                    "side",
                    f"one device gives both views of rig {self.name!r}; "
                    f"expected both, got {side!r}",
                )
            mirroring = self.runtime is not None and self.runtime.mirror is not None
            keys = list(cams) if side == "both" else [side]
            if mirroring and "right" in keys and side == "right":
                for key in ("gain", "auto_gain"):
                    if key in values and (key == "gain" or values[key]):
                        raise SettingRefused(
                            key,
                            "the right camera's gain follows the left's (cameras.gain_mirroring);"
                            " set the left camera's, or both",
                        )
            ops: list[tuple[str, str, Any, Any]] = []  # (side, field, camera, value)
            for key in keys:
                cam = cams[key]
                follows = mirroring and key == "right"
                for name in ("auto_gain", "exposure_ms", "gain", "fps"):
                    if name not in values:
                        continue
                    value = values[name]
                    if name == "auto_gain" and follows:
                        value = False  # the mirror sets its gain
                    if name == "fps" and not callable(getattr(cam, "set_fps", None)):
                        raise SettingRefused(
                            "fps",
                            f"camera {cam.name} ({getattr(cam, 'driver', '?')} driver) cannot "
                            "change its frame rate while running; change cameras.fps with "
                            f"?persist=true and restart the rig (POST /rigs/{self.name}/stop, "
                            "then /start)",
                            409,
                        )
                    if name == "gain" and not follows:
                        auto = values.get("auto_gain", cam.get_auto_gain())
                        if auto:
                            raise SettingRefused(
                                "gain",
                                f"camera {cam.name} runs auto gain, which overrides a gain; send "
                                '"auto_gain": false with it',
                                409,
                            )
                    ops.append((key, name, cam, value))
            undo: list[tuple[Callable[[Any], None], Any]] = []
            for key, name, cam, value in ops:
                setter = getattr(cam, f"set_{name}")
                getter = getattr(cam, f"get_{name}", None)
                before = getter() if getter is not None else getattr(cam, name, None)
                try:
                    setter(value)
                except DeviceError as exc:
                    for restore, old in reversed(undo):
                        try:
                            restore(old)
                        except DeviceError as again:  # the camera may have gone: say so, go on
                            log.warning("rig %s: undoing a setting: %s", self.name, again)
                    config_error = type(exc).__name__ == "DeviceConfigError"
                    raise SettingRefused(
                        name, f"{key} camera: {exc}", 422 if config_error else 503
                    ) from None
                undo.append((setter, before))
            if side == "both":
                self.config = config
            log.info("rig %s: camera settings %s on %s", self.name, values, side)
            self._offer_settings()

    def trigger_settings(self) -> dict[str, Any]:
        """The trigger's rate, pulse width and whether it pulses (the config's
        while the rig is stopped); empty for a rig without a trigger."""
        trig = self.trigger
        if trig is not None:
            inner = trig.inner
            running = not trig.held and getattr(inner, "state", "") == getattr(
                inner, "RUNNING", "started"
            )
            return {
                "rate_hz": float(inner.rate_hz),
                "width_us": float(getattr(inner, "width_us", float("nan"))),
                "running": running,
            }
        given = self.config.trigger
        if given is None:
            return {}
        return {"rate_hz": given.rate_hz, "width_us": given.width_us, "running": False}

    def apply_trigger(self, values: dict[str, Any], config: _RigBase) -> None:
        """Apply ``rate_hz``, ``width_us`` and ``running`` to the running
        trigger (checked against the config's models already; ``config``, with
        them merged in, becomes the rig's). The rate is the device's own
        (``set_rate``); the width goes to the device where it takes one live
        (``set_width``, or a trigger board's controller) and is otherwise
        used from the device's next open."""
        with self._manage_lock:
            if self.config.trigger is None:
                raise SettingRefused(
                    "trigger", f"rig {self.name!r} has no trigger (its config says trigger: null)"
                )
            trig = self.trigger
            if trig is None:
                if "running" in values:
                    raise SettingRefused(
                        "running",
                        f"rig {self.name!r} is stopped; start it first (POST /rigs/{self.name}"
                        "/start)",
                        409,
                    )
                self.config = config
                return
            inner: Any = trig.inner
            rate, width = values.get("rate_hz"), values.get("width_us")
            try:
                # the pulse must fit the period at every step: shrink first, then grow
                if width is not None and (rate is None or width < inner.width_us):
                    self._set_width(inner, width)
                    width = None
                if rate is not None:
                    inner.set_rate(rate)
                if width is not None:
                    self._set_width(inner, width)
            except DeviceError as exc:
                name = "width_us" if "width" in str(exc) else "rate_hz"
                config_error = type(exc).__name__ == "DeviceConfigError"
                raise SettingRefused(name, str(exc), 422 if config_error else 503) from None
            if values.get("running") is False:
                trig.hold()
            elif values.get("running") is True:
                trig.release()
            self.config = config
            log.info("rig %s: trigger settings %s", self.name, values)
            self._offer_settings()

    @staticmethod
    def _set_width(trigger: Any, width_us: float) -> None:
        if width_us >= 1e6 / trigger.rate_hz:
            raise SettingRefused(
                "width_us",
                f"must be shorter than the trigger period ({1e6 / trigger.rate_hz:g} us at "
                f"{trigger.rate_hz:g} Hz), got {width_us:g}",
            )
        setter = getattr(trigger, "set_width", None)
        controller = getattr(trigger, "controller", None)
        if callable(setter):
            setter(width_us)
            return
        if controller is not None and callable(getattr(controller, "set_width", None)):
            trigger.achieved_width_us = controller.set_width(width_us)
        trigger.width_us = float(width_us)

    # -- the manager's own threads ----------------------------------------------------
    def _spawn(
        self,
        role: str,
        step: Callable[[], None],
        wait: Callable[[], float],
        lowest: bool = True,
        on_end: Callable[[], None] | None = None,
    ) -> None:
        """A thread (at the lowest priority unless ``lowest`` is false) that runs
        ``step`` until the rig stops, ``wait()`` seconds apart. An exception in
        ``step`` is logged with the rig and the thread, counted and shown in
        ``/rigs/{rig}``, and the thread carries on (backing off while the same
        error repeats): a watcher never dies of one bad pair. The thread also
        ends when its role's own event is set (a live settings change replacing
        it), and calls ``on_end`` as it ends."""
        name = f"{self.name}-{role}"
        errors = self._thread_errors()
        ended = threading.Event()

        def run() -> None:
            if lowest:
                lower_priority()
            try:
                while not self._stop.wait(wait()) and not ended.is_set():
                    try:
                        step()
                    except Exception as exc:  # logged, and counted beside the runtime's own
                        self._stop.wait(errors.record(role, exc))
                    else:
                        errors.ok(role)
            finally:
                if on_end is not None:
                    on_end()

        thread = threading.Thread(target=run, name=name, daemon=True)
        with self._threads_lock:
            self._threads[role] = thread
            self._thread_ends[role] = ended
        thread.start()

    def _thread_errors(self) -> ThreadErrors:
        """The rig's one error log, shown in ``/rigs/{rig}`` (the runtime's)."""
        assert self.runtime is not None
        return self.runtime.errors

    def _end_thread(self, role: str) -> None:
        """End the thread of ``role`` (a live settings change replacing it)."""
        with self._threads_lock:
            old = self._threads.pop(role, None)
            ended = self._thread_ends.pop(role, None)
        if ended is not None:
            ended.set()
        if old is not None:
            old.join(timeout=self.JOIN_S)

    def _ended_threads(self) -> list[str]:
        """Threads of the running rig that are no longer alive."""
        if self._stop.is_set():
            return []
        with self._threads_lock:
            return [t.name for t in self._threads.values() if not t.is_alive()]

    # -- obstacles ------------------------------------------------------------------
    def _start_obstacles(self, tracked: bool) -> None:
        """Cluster the newest result's cloud whenever the last clustering is
        done: the rate adapts to the machine and the pipeline never waits.
        ``tracked`` (``obstacles.enabled``): persistence filter, stable ids and
        UDP datagrams, always on; otherwise only while clients ask."""
        params = self.config.obstacles
        tracker = ObstacleTracker(params) if tracked else None
        udp = None
        if tracked and params.udp is not None:
            udp = SinkRunner(self.name, "udp", "udp", UdpObstacleSink(self.name, params.udp))
            self._obstacle_sinks = [udp]
        done: list[int | None] = [None]  # the seq last clustered
        pause = [0.0]

        def step() -> None:
            idle = time.monotonic() - self._obstacles_asked_at > self.OBSTACLE_DEMAND_S
            if not tracked and idle:
                self._obstacles_asked.clear()
                self._obstacles_asked.wait(1.0)
                return
            latest = self.wait_result(done[0], timeout=0.5)
            pipeline = self.pipeline
            if latest is None or latest.seq == done[0] or not isinstance(pipeline, Pipeline):
                return  # nothing new (a panoramic pipeline has no intrinsics: no obstacles)
            done[0] = latest.seq
            began = time.monotonic()
            report = detect_in(latest, pipeline, params, tracker)
            pause[0] = (time.monotonic() - began) * self.OBSTACLE_ON_REQUEST_PAUSE
            with self._obstacles_new:
                self.obstacles = report
                self._obstacles_new.notify_all()
            self._offer("write_obstacles", report)

        def close() -> None:
            if udp is not None:
                self._obstacle_sinks = [r for r in self._obstacle_sinks if r is not udp]
                udp.close()

        if tracked:
            self._spawn("obstacles", step, lambda: 0.0, on_end=close)
        else:
            # clients are waiting: normal priority (at the lowest it starves while
            # the workers keep the cores busy), but idle as long as it worked, so
            # it takes at most half a core from the rig (a grid clustering takes
            # 10-15 ms, so it keeps up with 20 pairs/s at a fifth of a core)
            self._spawn("obstacles", step, lambda: pause[0], lowest=False, on_end=close)

    def obstacle_report(self, timeout_s: float) -> ObstacleReport | None:
        """The newest obstacle report. Without the rig's obstacle thread
        (``obstacles.enabled: false``) a request starts on-request clustering
        of the newest pairs, off the request path and once per pair however
        many clients ask; a first request waits up to ``timeout_s`` for it."""
        if isinstance(self.pipeline, PanoramicPipeline):
            return None  # obstacles come from the point cloud, which needs intrinsics
        self._obstacles_asked_at = time.monotonic()
        self._obstacles_asked.set()
        if self.runtime is not None and self._started and not self._stop.is_set():
            with self._threads_lock:
                running = "obstacles" in self._threads
            if not running:
                self._start_obstacles(tracked=False)
        with self._obstacles_new:
            self._obstacles_new.wait_for(lambda: self.obstacles is not None, timeout=timeout_s)
            return self.obstacles

    # -- odometry -------------------------------------------------------------------
    def _start_odometry(self) -> None:
        """Track the newest published pair whenever the last one is done, in a
        thread of its own at the lowest priority: it takes only the time the rig
        leaves, and the pairs it has no time for are skipped and counted
        (:mod:`rigsync.rig.odometry`). A rig without intrinsics gets no
        thread, only the reason in its status."""
        worker = OdometryWorker(self.name, self.config.odometry)
        worker.on_pose.append(lambda pose: self._offer("write_odometry", pose))
        self.odometry = worker
        if self._panoramic:
            worker.unavailable = (
                f"a {self.config.kind} rig has no intrinsics (its depth comes from a fitted "
                "range curve); odometry needs a calibration"
            )
            return
        self._spawn("odometry", worker.step, lambda: 0.0)

    def odometry_status(self) -> dict[str, Any]:
        """The odometry's counters (pairs processed, skipped, resets, last ms
        per pair), or ``{"enabled": false}`` where the rig's config has it off."""
        worker = self.odometry
        if worker is None or not self.config.odometry.enabled:
            return {"enabled": False}
        return worker.status()

    # -- rectification ----------------------------------------------------------------
    def _rectification_wait(self) -> float:
        return self._next_check_s

    def _check_rectification(self) -> None:
        """How far apart the rows of the newest pair are (feature matches after
        rectification): the rig's ``rectification_error_px``, a rising figure
        means the mounts moved. With ``autorect`` a figure over its threshold
        swaps in a calibration whose right camera is turned back, between two
        pairs, without stopping the rig.

        A check costs 0.3-0.6 s of CPU (SIFT on both full views); even from a
        thread at the lowest priority it doubled the time of the pairs matched
        meanwhile, so it runs in the idle process (:mod:`rig.idle`)."""
        auto = self.config.autorect
        latest, pipeline = self.latest, self.pipeline
        if latest is None or pipeline is None:
            self._next_check_s = 1.0
            return
        self._next_check_s = auto.check_s if auto is not None else self.RECTIFICATION_CHECK_S
        if not isinstance(pipeline, Pipeline) or pipeline.rectifier is None:
            return
        calib = pipeline.rectifier.calibration
        try:
            found = IDLE.run(
                row_alignment, calib, latest.left_raw, latest.right_raw, stop=self._stop
            )
        except Gone:
            return
        if found.inliers < self.MIN_INLIERS:
            return
        self.rectification = found
        self.rectification_at = time.monotonic()
        if auto is None or not found.error_px > auto.apply_above_px:
            return
        try:
            corrected, before, after = IDLE.run(
                correct_rotation, calib, latest.left_raw, latest.right_raw, stop=self._stop
            )
        except Gone:
            return
        applied = after.error_px < before.error_px
        self.autorect_last = {
            "seq": latest.seq,
            "at": time.time(),
            "before": before.as_dict(),
            "after": after.as_dict(),
            "rotation_deg": corrected.meta.get("autorect_deg"),
            "applied": applied,
        }
        if applied:
            self.set_calibration(corrected)
            self.autorect_applied += 1
            self.autorect_at = time.monotonic()
            self._next_check_s = min(self._next_check_s, 2.0)  # measure the result soon
            log.info(
                "rig %s: re-rectified: row error %.3f -> %.3f px (right camera turned %s deg)",
                self.name,
                before.error_px,
                after.error_px,
                corrected.meta.get("autorect_deg"),
            )
        else:
            log.warning(
                "rig %s: re-rectification would not help (%.3f -> %.3f px); kept",
                self.name,
                before.error_px,
                after.error_px,
            )

    def autorect_status(self) -> dict[str, object] | None:
        auto = self.config.autorect
        if auto is None:
            return None
        return {
            "apply_above_px": auto.apply_above_px,
            "applied": self.autorect_applied,
            "last": self.autorect_last,
        }

    def set_calibration(self, calibration: StereoCalibration, uploaded: bool = False) -> None:
        """Use ``calibration`` from the next pair on: each worker swaps its
        pipeline (new rectification maps) before its next pair. ``uploaded``
        (a calibration given through the service) also outlives a stop and
        start of the rig, instead of the config's calibration source.  An
        impossible one (:func:`check_geometry`) raises ``ValueError`` and the rig
        keeps the calibration it has."""
        check_geometry(calibration)
        with self._manage_lock:
            if uploaded:
                self._uploaded = calibration
            with self._threads_lock:
                self.calibration = calibration
                self._calibration_gen += 1
            if self.runtime is None or not self._started:
                return  # the next start builds its pipelines with it
            # the sinks get the settings with the first pair rectified by it (_publish)
            old, self.pipeline = self.pipeline, self._make_pipeline()
            if old is not None:
                old.close()

    # -- processing (the runtime's worker threads) ---------------------------------------
    def _compute(self, pair: StereoPair) -> Result:
        """Runs on any worker: each worker thread has its own pipeline, since an
        OpenCV matcher keeps scratch buffers and must not be shared."""
        if self._replay is not None:
            self._follow_the_recording(pair.seq)
        local = self._local
        pipeline = getattr(local, "pipeline", None)
        if pipeline is None or local.gen != self._calibration_gen:
            if pipeline is not None:
                pipeline.close()
            local.gen = self._calibration_gen
            pipeline = local.pipeline = self._make_pipeline()
            self._closers.append(pipeline.close)
        self._gen_of[pair.seq] = local.gen
        stamp = pair.stamp_ns + self._wall_offset_ns
        if self._recorded_stamps and pair.left.device_ts_ns is not None:
            stamp = pair.left.device_ts_ns  # a replay: the stamp it was recorded with
        return pipeline.process(pair.left.image, pair.right.image, stamp)

    def _publish(self, pair: StereoPair, result: Result) -> None:
        """Runs in trigger order: the result goes to every sink (the newest-result
        store first, so a reader woken by another sink finds it there)."""
        latest = RigResult(
            int(pair.seq),
            int(result.stamp_ns),
            result,
            rig=self.name,
            calibration=None if self._panoramic else self.calibration,
            obstacle_report=self.obstacles,
            pair=pair,
        )
        self._count((self.clock.monotonic_ns() - pair.stamp_ns) / 1e6, result.timings_ms)
        self._settings_with(pair.seq, result.stamp_ns)
        for runner in (*self._attached, *self.sinks):
            runner.offer("write", latest)
        odometry = self.odometry
        if odometry is not None:
            odometry.offer(latest)  # a reference into a one-slot mailbox: never waits
        for observe in self.on_publish:
            observe(self, pair, result)
        for paced in self._paced:
            paced(pair)

    def _count(self, latency_ms: float, timings_ms: dict[str, float]) -> None:
        """A published result's latency, stage times and time, for the rig's figures."""
        self._latency_ms.append(latency_ms)
        for stage, ms in timings_ms.items():
            self._stage_ms.setdefault(stage, deque(maxlen=self.LATENCY_WINDOW)).append(ms)
        self._result_times.append(self.clock.monotonic())

    # -- sinks ------------------------------------------------------------------------
    def _open_sinks(self) -> None:
        """A runner for each of the config's ``sinks:`` (those that span runs kept)."""
        entries = [
            {**e.options(), "kind": e.kind, "name": e.name, "queue_size": e.queue_size}
            for e in self.config.sinks
        ]
        self.sinks = open_sinks(self.name, entries, self._kept)
        self._keep_sinks(entries)

    def attach(self, name: str, sink: Any, *, inline: bool = True) -> SinkRunner:
        """Give ``sink`` every result of this rig from now on, over stops and
        starts: on the publishing thread (``inline``) for the service's own
        sinks, whose ``write`` only swaps or queues a reference (the WebSocket
        hub); else behind a queue and a thread of its own, as the config's
        sinks are (a recorder), closed by the caller."""
        runner = SinkRunner(self.name, name, name, sink, inline=inline)
        self._attached = [*self._attached, runner]
        return runner

    def _offer(self, method: str, payload: Any) -> None:
        for runner in (*self._attached, *self.sinks, *self._obstacle_sinks):
            runner.offer(method, payload)

    def _offer_settings(self, at_ns: int | None = None) -> None:
        """The settings in force (since ``at_ns``, by default now), to the sinks
        that take them."""
        if not any(r.takes("write_settings") for r in (*self._attached, *self.sinks)):
            return
        try:
            settings = self.settings()
        except DeviceError as exc:  # a camera that went away: its settings come with the next
            log.warning("rig %s: settings not read for the sinks: %s", self.name, exc)
            return
        if at_ns is not None:
            settings["at_ns"] = at_ns
        self._offer("write_settings", settings)

    def _settings_with(self, seq: int, stamp_ns: int) -> None:
        """Pair ``seq`` is being published: if it is the first processed with
        new matcher, ROI, scan or calibration, the sinks get the new settings
        first, in force from just before its stamp (a recording's replay then
        applies them from the same pair)."""
        gen = self._gen_of.pop(seq, None)
        if len(self._gen_of) > 16:  # pairs that failed or were dropped after matching
            for old in [s for s in self._gen_of if s < seq]:
                self._gen_of.pop(old, None)
        if gen is not None and gen > self._published_gen:
            self._published_gen = gen
            self._offer_settings(at_ns=stamp_ns - 1)

    def settings(self) -> dict[str, Any]:
        """The settings in force: cameras, trigger, matcher, ROI, scan and the
        calibration's source, as a recording keeps them."""
        cfg = self.config
        return {
            "rig": self.name,
            "kind": cfg.kind,
            "at_ns": time.time_ns(),
            "cameras": self.camera_settings(),
            "devices": self.devices(),
            "trigger": self.trigger_settings(),
            **processing_settings(cfg),
            "calibration": self.calibration_source(),
        }

    def calibration_source(self) -> str | None:
        """Where the calibration in force came from: the config's file, else
        what the calibration says of itself (exact geometry, an upload, a
        factory file); None without one."""
        calib = self.calibration
        if calib is None:
            return None
        return str(self.config.calibration or calib.meta.get("source", ""))

    def health(self) -> dict[str, Any]:
        """A health snapshot: state, reason, rates, latency and the runtime's books."""
        runtime = self.runtime
        return {
            "rig": self.name,
            "at_ns": time.time_ns(),
            "state": self.state,
            "reason": self.reason,
            "fps": self.output_fps(),
            "latency_ms": self.latency_summary(),
            "runtime": runtime.snapshot() if runtime is not None else None,
        }

    def _health_step(self) -> None:
        self._offer("write_health", self.health())

    def sink_status(self) -> list[dict[str, Any]]:
        """Every sink's books (name, kind, written, dropped, errors, last error)."""
        return [r.status() for r in (*self._attached, *self.sinks, *self._obstacle_sinks)]

    def _keep_sinks(self, entries: list[dict[str, Any]]) -> None:
        """Keep the sinks that span runs (a ROS 2 node) for the next start, and
        close those kept from a run before whose entry the config has no more;
        each such sink may run the rig (``attach_control``)."""
        keys = {entry_key(e): r for e, r in zip(entries, self.sinks, strict=True)}
        for key, runner in list(self._kept.items()):
            if keys.get(key) is not runner:
                runner.close()
        self._kept = {k: r for k, r in keys.items() if r.spans_runs}
        for runner in self._kept.values():
            attach = getattr(runner.sink, "attach_control", None)
            if callable(attach):
                attach(self.control)

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """A change asked for outside HTTP (a ROS 2 ``/<ns>/set`` request),
        checked as ``PATCH`` checks it: see :mod:`rigsync.rig.control`."""
        from .control import apply_request

        return apply_request(self, request)

    def _close_sinks(self) -> list[str]:
        """Close the config's sinks once the runtime stopped publishing (all but
        those that span runs, which are told the rig stopped); the names of
        those that did not close in time. Their books stay listed until the
        next start opens new ones."""
        kept = set(map(id, self._kept.values()))
        sinks = [r for r in self.sinks if id(r) not in kept]
        for runner in self.sinks:
            if id(runner) in kept:
                runner.offer("write_health", self.health())
        deadline = time.monotonic() + self.JOIN_S
        return [
            f"sink-{r.name}"
            for r in sinks
            if not r.close(timeout=max(0.1, deadline - time.monotonic()))
        ]

    def close(self) -> None:
        """Stop the rig and close the service's sinks too: the rig is done."""
        self.stop()
        self.end_recording()
        for runner in (*self._attached, *self._kept.values()):
            runner.close()
        self._kept = {}

    # -- recording ----------------------------------------------------------------------
    def start_recording(self, sink: Any) -> None:
        """Give ``sink`` (a recorder) every result from now on, behind a queue
        of its own, with the settings in force first; it outlives stops and
        starts of the rig until :meth:`end_recording` (or its own length).
        ``RuntimeError`` while another recording is under way."""
        with self._manage_lock:
            if self.recording is not None and not self.recording.done.is_set():
                raise RuntimeError(f"rig {self.name!r} is recording to {self.recording.template}")
            old = self._detach_recording()
            if old is not None:
                old.close(self.RECORDING_DRAIN_S)  # finished already: closes at once
            runner = SinkRunner(self.name, "recording", "mcap", sink)
            self.recording, self._recording_runner = sink, runner
            self._attached = [*self._attached, runner]
            if self._started:
                try:
                    runner.offer("write_settings", self.settings())
                except DeviceError as exc:
                    log.warning("rig %s: settings not read for the recording: %s", self.name, exc)
                with self._threads_lock:
                    health = "sink-health" in self._threads
                if not health:
                    self._spawn("sink-health", self._health_step, lambda: 1.0, lowest=False)

    #: how long ending a recording waits for its queue to be written
    RECORDING_DRAIN_S = 120.0

    def end_recording(self) -> dict[str, Any] | None:
        """Stop the recording (what is queued is written, the file closed
        whole); its books, or None when there was none."""
        with self._manage_lock:
            sink = self.recording
            runner = self._detach_recording()
        if runner is not None:  # outside the lock: a full queue of pairs takes a while
            runner.close(self.RECORDING_DRAIN_S)
        return sink.books() if sink is not None else None

    def recording_status(self) -> dict[str, Any] | None:
        """The recording's books (its runner's drops among them), or None."""
        return self.recording.books() if self.recording is not None else None

    def _detach_recording(self) -> SinkRunner | None:
        """No more results to the recording; its runner, for the caller to close."""
        runner = self._recording_runner
        if runner is None:
            return None
        self._attached = [r for r in self._attached if r is not runner]
        self._recording_runner = None
        return runner

    # -- readers ------------------------------------------------------------------------
    @property
    def latest(self) -> RigResult | None:
        return self._store.latest

    def wait_result(self, after_seq: int | None, timeout: float) -> RigResult | None:
        """The newest result later than ``after_seq``, waiting up to ``timeout``."""
        return self._store.wait(after_seq, timeout)

    def stale_after_s(self) -> float:
        """A result older than this should have been replaced: the runtime's
        stall limit, after which the rig itself reads degraded."""
        return RigRuntime.STALL_S

    def is_stale(self, latest: RigResult) -> bool:
        return latest.age_s() > self.stale_after_s()

    @property
    def blind(self) -> str | None:
        """Why the newest pair carries no information (covered or blinded
        camera, uniform scene), or None."""
        latest = self.latest
        return latest.result.blind if latest is not None else None

    @property
    def reason(self) -> str | None:
        """Why the rig is not simply running, or None."""
        if self.error is not None:
            return self.error
        if self.runtime is None:
            return None
        reasons = []
        trigger = self.trigger
        if trigger is not None and trigger.held:
            reasons.append(
                f"trigger {trigger.name} stopped by request (PATCH /rigs/{self.name}/trigger "
                '{"running": true} starts it)'
            )
        runtime_reason = self.runtime.reason
        if runtime_reason:
            reasons.append(runtime_reason)
        if self.blind is not None:
            reasons.append(f"no information in the newest pair: {self.blind}")
        reasons += [f"thread {name} has ended" for name in self._ended_threads()]
        reasons += [f"sink {n}: {e}" for n, e in self._failed_sinks()]
        return "; ".join(reasons) or None

    def _failed_sinks(self) -> list[tuple[str, str]]:
        """The config's sinks that could not be built (name, why)."""
        return [(r.name, r.last_error or "") for r in self.sinks if r.sink is None]

    @property
    def state(self) -> str:
        if self.error is not None:
            return "failed"
        if self.runtime is None:
            return "stopped"
        state = self.runtime.state.value
        if state == "running" and (
            self.blind is not None or self._ended_threads() or self._failed_sinks()
        ):
            return "degraded"
        return state

    def output_fps(self) -> float | None:
        times = list(self._result_times)
        if len(times) < 2 or self.clock.monotonic() - times[-1] > 2.0:
            return None
        return (len(times) - 1) / (times[-1] - times[0])

    def latency_summary(self) -> dict[str, float | None]:
        values = np.array(self._latency_ms)
        if values.size == 0:
            return {"p50": None, "p99": None, "max": None}
        return {
            "p50": float(np.percentile(values, 50)),
            "p99": float(np.percentile(values, 99)),
            "max": float(values.max()),
        }

    def stage_summary(self) -> dict[str, float]:
        return {k: float(np.median(v)) for k, v in self._stage_ms.items() if v}


def lower_priority() -> None:
    """Give the calling thread the lowest scheduling priority (Linux schedules
    threads on their own, so this leaves the rest of the process alone)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    except (AttributeError, OSError) as exc:  # no per-thread priorities here
        log.debug("cannot lower the priority of %s: %s", threading.current_thread().name, exc)
