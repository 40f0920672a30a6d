"""The running rigs of the service: built from config, started, watched, stopped.

Each rig is a :class:`sync.runtime.RigRuntime` whose processing step is the
depth pipeline; the manager keeps the newest result of each rig for any number
of readers (readers copy a reference, so a slow client never slows the rig).
A rig whose devices cannot be built is kept, ``failed``, with the reason:
the service never dies of a device.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from rigsync.calibration.autorect import RowAlignment, row_alignment
from rigsync.calibration.io import load_any
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.range_curve import load_range_curve
from rigsync.depth.adaptive import AdaptiveRange
from rigsync.depth.obstacles import (
    Obstacle,
    ObstacleParams,
    ObstacleTracker,
    UdpNotifier,
    hint_for,
    obstacles_from_depth,
)
from rigsync.depth.pipeline import Pipeline, Result
from rigsync.drivers.base import Camera, DeviceError, Trigger, now_ns
from rigsync.drivers.registry import open_camera, open_trigger
from rigsync.drivers.sim import SimCamera, SimWorld
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigRuntime

from .config import ConfigFile, SimRig, _RigBase

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Latest:
    """The newest processed pair of a rig."""

    seq: int
    stamp_ns: int  # wall clock (UNIX epoch) of the trigger pulse
    result: Result

    @property
    def left_raw(self) -> np.ndarray:
        assert self.result.raw is not None
        return self.result.raw[0]

    @property
    def right_raw(self) -> np.ndarray:
        assert self.result.raw is not None
        return self.result.raw[1]


@dataclass
class Devices:
    left: Camera
    right: Camera
    trigger: Trigger
    calibration: StereoCalibration
    nominal_latency_ms: dict[str, float]


def build_devices(rig: _RigBase) -> Devices:
    """Camera, trigger and calibration objects for a rig config (not yet opened)."""
    if isinstance(rig, SimRig):
        cams = rig.cameras
        world = SimWorld.create(rig.name, rig.sim, cams.width, cams.height)
        common = dict(channel=rig.name, fps=cams.fps, exposure_ms=cams.exposure_ms, gain=cams.gain)
        left = open_camera(
            "sim", f"{rig.name}.left", side="left", auto_gain=cams.auto_gain, **common
        )
        right = open_camera("sim", f"{rig.name}.right", side="right", auto_gain=False, **common)
        assert rig.trigger is not None
        trigger = open_trigger(
            f"sim://{rig.name}", rate_hz=rig.trigger.rate_hz, width_us=rig.trigger.width_us
        )
        if rig.calibration is not None:
            calibration = load_any(rig.calibration, image_size=(cams.width, cams.height))
        else:
            calibration = StereoCalibration.of_geometry(
                world.geometry, source="exact (simulated rig)"
            )
        latency = cams.exposure_ms + SimCamera.READOUT_MS + SimCamera.TRANSFER_MS
        return Devices(left, right, trigger, calibration, {"left": latency, "right": latency})
    raise DeviceError(
        rig.name, f"rig kind {rig.kind!r}: its drivers are not part of this build yet"
    )


@dataclass(frozen=True)
class ObstacleReport:
    seq: int
    stamp_ns: int
    obstacles: list[Obstacle]
    avoidance: dict[str, object]
    persisted: bool  # passed the persistence filter (the rig's obstacle thread)


def detect_in(
    latest: Latest, pipeline: Pipeline, params: ObstacleParams, tracker: ObstacleTracker | None
) -> ObstacleReport:
    """Obstacles in a result's ROI depth, in the rectified left optical frame."""
    r = pipeline.rect
    x, y, _, _ = latest.result.roi
    found = obstacles_from_depth(latest.result.depth_roi, r.fx, r.fy, r.cx - x, r.cy - y, params)
    if tracker is not None:
        found = tracker.update(found)
    hint = hint_for(latest.result.horizontal, params)
    return ObstacleReport(latest.seq, latest.stamp_ns, found, hint, tracker is not None)


class ManagedRig:
    LATENCY_WINDOW = 512

    def __init__(self, config: _RigBase, wall_offset_ns: int, workers: int = 2) -> None:
        self.config = config
        self.workers = workers
        self._local = threading.local()
        self.name = config.name
        self.error: str | None = None
        self.runtime: RigRuntime[Result] | None = None
        self.pipeline: Pipeline | None = None
        self._wall_offset_ns = wall_offset_ns
        self._latest: Latest | None = None
        self._latest_lock = threading.Lock()
        self._new_result = threading.Condition(self._latest_lock)
        self._latency_ms: deque[float] = deque(maxlen=self.LATENCY_WINDOW)
        self._stage_ms: dict[str, deque[float]] = {}
        self._result_times: deque[float] = deque(maxlen=64)
        self.rectification: RowAlignment | None = None
        self.rectification_at: float | None = None
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self._obstacle_thread: threading.Thread | None = None
        self.obstacles: ObstacleReport | None = None

    # -- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        try:
            devices = build_devices(self.config)
        except (DeviceError, ValueError) as exc:
            self.error = str(exc)
            log.error("rig %s: cannot start: %s", self.name, exc)
            return
        cams = self.config.cameras
        calibration = devices.calibration
        curve = None
        if self.config.range_curve is not None:
            try:
                curve = load_range_curve(self.config.range_curve)
            except ValueError as exc:
                self.error = str(exc)
                log.error("rig %s: cannot start: %s", self.name, exc)
                return

        m = self.config.matcher
        # one adaptive range for all workers, so they agree on what to search
        adaptive = (
            AdaptiveRange(m.min_disparity, m.adaptive_min, m.num_disparities)
            if m.adaptive
            else None
        )

        cores = worker_cores(self.workers)

        def make_pipeline() -> Pipeline:
            return Pipeline(
                calibration,
                self.config.matcher,
                self.config.roi,
                self.config.scan,
                frame_prefix=self.name,
                range_curve=curve,
                adaptive=adaptive,
                cores=cores,
            )

        self._make_pipeline = make_pipeline
        self.pipeline = make_pipeline()
        self.runtime = RigRuntime(
            self.name,
            devices.left,
            devices.right,
            devices.trigger,
            self._compute,
            self._publish,
            workers=self.workers,
            gain_mirroring=getattr(cams, "gain_mirroring", False),
            nominal_latency_ms=devices.nominal_latency_ms,
        )
        self.runtime.start()
        self._stop.clear()
        self._monitor = threading.Thread(
            target=self._watch_rectification, name=f"{self.name}-rectification", daemon=True
        )
        self._monitor.start()
        if self.config.obstacles.enabled:
            self._obstacle_thread = threading.Thread(
                target=self._watch_obstacles, name=f"{self.name}-obstacles", daemon=True
            )
            self._obstacle_thread.start()

    def stop(self) -> None:
        self._stop.set()
        for thread in (self._monitor, self._obstacle_thread):
            if thread is not None:
                thread.join(timeout=5.0)
        if self.runtime is not None:
            self.runtime.stop()
        if isinstance(self.config, SimRig):
            SimWorld.remove(self.name)

    def detect_obstacles(self, latest: Latest) -> ObstacleReport:
        """Obstacles of one result (no persistence filter), and the avoidance hint."""
        assert self.pipeline is not None
        return detect_in(latest, self.pipeline, self.config.obstacles, None)

    def _watch_obstacles(self) -> None:
        """Cluster the newest result's cloud whenever the last clustering is
        done: the rate adapts to the machine and the pipeline never waits."""
        lower_priority()
        params = self.config.obstacles
        tracker = ObstacleTracker(params)
        notifier = None
        if params.udp is not None:
            host, _, port = params.udp.rpartition(":")
            notifier = UdpNotifier(host, int(port))
        seq = None
        try:
            while not self._stop.is_set():
                latest = self.wait_result(seq, timeout=0.5)
                if latest is None or latest.seq == seq or self.pipeline is None:
                    continue
                seq = latest.seq
                report = detect_in(latest, self.pipeline, params, tracker)
                self.obstacles = report
                if notifier is not None:
                    notifier.send(self.name, latest.stamp_ns, report.obstacles)
        finally:
            if notifier is not None:
                notifier.close()

    RECTIFICATION_CHECK_S = 10.0

    def _watch_rectification(self) -> None:
        """Every few seconds, how far apart the rows of the newest pair are
        (feature matches after rectification): the rig's
        ``rectification_error_px``. A rising figure means the mounts moved.

        A check costs 0.6 s of CPU (SIFT on both full views); at normal
        priority it held the pipeline up long enough to drop pairs, so this
        thread runs at the lowest priority and takes only idle time."""
        lower_priority()
        wait = 2.0
        while not self._stop.wait(wait):
            wait = self.RECTIFICATION_CHECK_S
            latest, pipeline = self._latest, self.pipeline
            if latest is None or pipeline is None:
                wait = 1.0
                continue
            if pipeline.rectifier is None:
                continue
            calib = pipeline.rectifier.calibration
            try:
                found = row_alignment(calib, latest.left_raw, latest.right_raw)
            except cv2.error as exc:
                log.warning("rig %s: rectification check failed: %s", self.name, exc)
                continue
            if found.inliers >= 12:
                self.rectification = found
                self.rectification_at = time.monotonic()

    # -- processing (the runtime's worker threads) ---------------------------------------
    def _compute(self, pair: StereoPair) -> Result:
        """Runs on any worker: each worker thread has its own pipeline, since an
        OpenCV matcher keeps scratch buffers and must not be shared."""
        pipeline = getattr(self._local, "pipeline", None)
        if pipeline is None:
            pipeline = self._local.pipeline = self._make_pipeline()
        return pipeline.process(
            pair.left.image, pair.right.image, pair.stamp_ns + self._wall_offset_ns
        )

    def _publish(self, pair: StereoPair, result: Result) -> None:
        """Runs in trigger order."""
        latest = Latest(pair.seq, result.stamp_ns, result)
        self._latency_ms.append((now_ns() - pair.stamp_ns) / 1e6)
        for stage, ms in result.timings_ms.items():
            self._stage_ms.setdefault(stage, deque(maxlen=self.LATENCY_WINDOW)).append(ms)
        self._result_times.append(time.monotonic())
        with self._new_result:
            self._latest = latest
            self._new_result.notify_all()

    # -- readers ------------------------------------------------------------------------
    @property
    def latest(self) -> Latest | None:
        return self._latest

    def wait_result(self, after_seq: int | None, timeout: float) -> Latest | None:
        """The newest result later than ``after_seq``, waiting up to ``timeout``."""
        with self._new_result:
            self._new_result.wait_for(
                lambda: (
                    self._latest is not None and (after_seq is None or self._latest.seq > after_seq)
                ),
                timeout=timeout,
            )
            return self._latest

    @property
    def state(self) -> str:
        if self.error is not None:
            return "failed"
        return self.runtime.state.value if self.runtime is not None else "stopped"

    def output_fps(self) -> float | None:
        times = list(self._result_times)
        if len(times) < 2 or time.monotonic() - times[-1] > 2.0:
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


def worker_cores(workers: int) -> int:
    """The cores each of ``workers`` processing workers may match on: each
    worker matches its own pairs, so they split the cores. (On two cores, two
    workers of one strip each sustain more pairs per second than one worker
    of two strips: benchmarks/pipeline.py, rig runs.)"""
    return max(1, (os.cpu_count() or 1) // workers)


def lower_priority() -> None:
    """Give the calling thread the lowest scheduling priority (Linux schedules
    threads on their own, so this leaves the rest of the process alone)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    except (AttributeError, OSError) as exc:  # no per-thread priorities here
        log.debug("cannot lower the priority of %s: %s", threading.current_thread().name, exc)


class RigManager:
    def __init__(self, config: ConfigFile) -> None:
        self.config = config
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self.rigs: dict[str, ManagedRig] = {
            rig.name: ManagedRig(rig, self.wall_offset_ns) for rig in config.rigs
        }
        self.started_at = time.monotonic()

    def start(self) -> None:
        for rig in self.rigs.values():
            rig.start()

    def stop(self) -> None:
        for rig in self.rigs.values():
            rig.stop()

    def get(self, name: str) -> ManagedRig | None:
        return self.rigs.get(name)
