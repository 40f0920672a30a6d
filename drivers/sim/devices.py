"""Simulated cameras and trigger that behave like the real ones.

Like python-can's virtual bus, simulated devices meet on a named channel: a
:class:`SimWorld` holds the scene and the exact stereo geometry, the
:class:`SimTrigger` on ``sim://<channel>`` pulses at its rate, and every
:class:`SimCamera` on that channel exposes an image for each pulse it does not
miss. Frames come out the way hardware-triggered cameras deliver them: late by
exposure plus read-out, stamped with the host clock, the camera's own clock
and frame counter, and *no* trigger sequence number. Which trigger exposed an
image is written only into the image itself (:mod:`drivers.sim.code`).

Without a trigger (``sim.sync: free_run``) each camera runs on its own timer
at its ``fps``, the ticks of both cameras counted from one epoch of the world,
so that tick ``k`` of either camera is "exposure ``k``" and is burnt into the
image like a trigger number. A :class:`SimStereoCamera` is one device that
renders both views of each pulse into one side-by-side frame (a ZED).

Everything a test might want to reproduce is a function of ``sim.seed`` and
the trigger sequence number: texture, sensor noise, dropped triggers and
skew jitter. Wall-clock timing is the only thing that is not.

With ``sim.motion`` the rig moves: the world is the room around a scripted
path (:mod:`drivers.sim.motion`) and each exposure is rendered from the
rig's pose at its scene time. The true poses stay in the world
(:meth:`SimWorld.true_pose`, :meth:`SimWorld.exposure_time`): a frame
carries only its image and stamps, as a real camera's does, so an estimator
fed from the rig cannot see them.

Threads: a camera's sensor thread and the trigger's timer thread each get
their own job queue or stop event when started, so one that did not end when
stopped (it is logged and listed in ``stuck_threads``) can never steal work
from, or be restarted by, the next start. Counters written from more than one
thread (a camera's ``overruns``: the trigger's thread, the sensor thread and
``stop``) are updated under the camera's counter lock; the others have one
writer each (``missed_triggers``: the trigger's thread; ``dropped_reports``:
the timer thread).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import cv2
import numpy as np

from ..base import (
    CameraBase,
    CameraInfo,
    DeviceConfigError,
    DeviceDisconnected,
    DeviceNotFound,
    DeviceTimeout,
    Frame,
    TriggerBase,
    TriggerPulse,
    put_dropping_oldest,
)
from ..clock import REAL, Clock
from . import code
from .board import Board, BoardRenderer, board_poses
from .config import SimConfig
from .motion import Pose, ScriptedMotion, _Caster, room_around, scripted_motion
from .scene import PinholeCamera, Scene, SceneView, StereoGeometry, stereo_geometry

log = logging.getLogger(__name__)

GAIN_MAX = 100.0
SIDES = ("left", "right")


def gain_factor(gain: float) -> float:
    """Signal multiplier of a uEye-style master gain (0..100 -> 1x..4x)."""
    return 1.0 + 3.0 * gain / GAIN_MAX


def _triangle(value: float, lo: float, hi: float) -> float:
    """``value`` folded back and forth into [lo, hi]."""
    span = hi - lo
    x = (value - lo) % (2 * span)
    return lo + (x if x <= span else 2 * span - x)


@dataclass(frozen=True, slots=True)
class _Job:
    seq: int
    trigger_ns: int
    scene_t: float


class SimWorld:
    """The scene, the exact geometry and the listeners of one sim channel."""

    _worlds: ClassVar[dict[str, SimWorld]] = {}
    _registry_lock: ClassVar[threading.Lock] = threading.Lock()
    EXPOSURES_KEPT = 4096  # exposure times remembered for exposure_time (a few minutes at 20 Hz)

    def __init__(
        self, channel: str, config: SimConfig, width: int, height: int, clock: Clock = REAL
    ) -> None:
        self.channel = channel
        self.config = config
        self.clock = clock  # the channel's time: its trigger's and cameras' (and their rig's)
        self.width = width
        self.height = height
        self.geometry: StereoGeometry = stereo_geometry(config, width, height)
        self.motion: ScriptedMotion | None = None
        if config.motion is not None:
            self.motion = scripted_motion(config.motion)
            self.scene = room_around(self.motion.path, seed=config.seed)
        else:
            self.scene = Scene(config)
        self._casters: dict[str, _Caster] = {}
        self._exposures: dict[int, float] = {}  # seq -> scene time, the latest EXPOSURES_KEPT
        self._views: dict[str, SceneView] = {}
        self._views_lock = threading.Lock()
        self._listeners: list[SimCamera] = []
        self._lock = threading.Lock()
        self.scene_t = 0.0  # scene time of the latest trigger pulse (or free-run tick)
        self._epoch_ns: int | None = None  # tick 0 of free-running cameras
        self.board: Board | None = None
        self.board_poses: list[tuple[np.ndarray, np.ndarray]] = []
        self._board_cache: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        self._board_renderers: dict[str, BoardRenderer] = {}
        if config.board is not None:
            b = config.board
            self.board = Board(b.cols, b.rows, b.square_m)
            g = self.geometry
            self.board_poses = board_poses(
                self.board, [g.left, g.right], b.poses, seed=config.seed, distance_m=b.distance_m
            )

    # -- the channel registry ------------------------------------------------
    @classmethod
    def create(
        cls, channel: str, config: SimConfig, width: int, height: int, clock: Clock = REAL
    ) -> SimWorld:
        """A fresh world on ``channel``; replaces one left over from an earlier rig.
        Its devices run on ``clock`` (a :class:`~..clock.SimClock` in tests)."""
        world = cls(channel, config, width, height, clock)
        with cls._registry_lock:
            cls._worlds[channel] = world
        return world

    @classmethod
    def get(cls, channel: str) -> SimWorld:
        with cls._registry_lock:
            world = cls._worlds.get(channel)
        if world is None:
            raise DeviceNotFound(f"sim://{channel}", "no simulated rig on this channel")
        return world

    @classmethod
    def remove(cls, channel: str, world: SimWorld | None = None) -> None:
        """Forget the world on ``channel``; with ``world``, only if it is still
        that one (a rig rebuilt on the same channel keeps its new world)."""
        with cls._registry_lock:
            if world is None or cls._worlds.get(channel) is world:
                cls._worlds.pop(channel, None)

    # -- rendering ------------------------------------------------------------
    def prepare(self, side: str) -> None:
        """Do the costly set-up of one camera's rendering now (cast the static
        scene, or build a moving camera's rays), not on its first exposure."""
        if self.motion is not None:
            self._caster(side)
        else:
            self.view(side)

    def _camera(self, side: str) -> PinholeCamera:
        return self.geometry.left if side == "left" else self.geometry.right

    def _caster(self, side: str) -> _Caster:
        with self._views_lock:
            if side not in self._casters:
                self._casters[side] = _Caster(self.scene, self._camera(side))
            return self._casters[side]

    def view(self, side: str) -> SceneView:
        """The (cached) view of one camera; built on first use since casting
        the static scene takes a moment."""
        with self._views_lock:
            if side not in self._views:
                cam = self.geometry.left if side == "left" else self.geometry.right
                self._views[side] = SceneView(self.scene, cam, self.config.supersample)
            return self._views[side]

    def radiance(self, side: str, scene_t: float) -> np.ndarray:
        """What one camera sees at ``scene_t``: the scene, and the board (in
        front of everything) where one is configured. The board pose changes
        every ``hold_s``; each pose is rendered once per camera. A moving
        rig's camera is rendered from the rig's pose at ``scene_t``."""
        if self.motion is not None:
            # the rig's camera (x_cam = cam.R (X_left - cam.C)) carried by the left camera's pose
            pose, cam = self.true_pose(scene_t), self._camera(side)
            image, _ = self._caster(side).render(pose.R @ cam.R.T, pose.C + pose.R @ cam.C)
            return image
        image, _ = self.view(side).render(max(scene_t, 0.0))
        if self.board is None or self.config.board is None:
            return image
        index = int(max(scene_t, 0.0) / self.config.board.hold_s) % len(self.board_poses)
        with self._views_lock:
            cached = self._board_cache.get(side)
            if cached is None or cached[0] != index:
                if side not in self._board_renderers:
                    cam = self.geometry.left if side == "left" else self.geometry.right
                    self._board_renderers[side] = BoardRenderer(cam)
                value, mask = self._board_renderers[side].render(
                    self.board, *self.board_poses[index]
                )
                cached = (index, value * mask, 1.0 - mask)
                self._board_cache[side] = cached
        _, premultiplied, keep = cached
        return premultiplied + image * keep

    # -- ground truth (for tests and benchmarks; never on a frame) ---------------
    def true_pose(self, t_s: float) -> Pose:
        """The left camera's true pose at scene time ``t_s``, in the world
        frame (its own optical frame at scene time 0: ``X_world = R X_cam + C``,
        metres). A rig without ``motion`` stands still at the origin."""
        if self.motion is None:
            return Pose(np.eye(3), np.zeros(3))
        return self.motion.pose(t_s)

    def exposure_time(self, seq: int) -> float:
        """Scene time of exposure ``seq`` (the trigger number burnt into its
        images, :func:`drivers.sim.code.decode`): the left camera's; a right
        camera with ``skew_ms`` exposes that much later. Only the latest
        :attr:`EXPOSURES_KEPT` are remembered."""
        with self._lock:
            t = self._exposures.get(seq)
        if t is None:
            raise KeyError(
                f"seq {seq}: no exposure with this number on sim://{self.channel} "
                f"(not fired yet, or older than the last {self.EXPOSURES_KEPT})"
            )
        return t

    def true_pose_of(self, seq: int) -> Pose:
        """The left camera's true pose at exposure ``seq``."""
        return self.true_pose(self.exposure_time(seq))

    def _note_exposure(self, seq: int, scene_t: float) -> None:
        with self._lock:
            self._exposures[seq] = scene_t
            if len(self._exposures) > self.EXPOSURES_KEPT:
                del self._exposures[next(iter(self._exposures))]  # the oldest noted

    def illumination(self, scene_t: float, base_gain: float) -> float:
        """Scene lighting, which changes so that an auto-gain camera starting at
        ``base_gain`` must move its gain at ``gain_drift_per_s`` to keep up."""
        drift = self.config.gain_drift_per_s
        if drift == 0.0:
            return 1.0
        return gain_factor(base_gain) / gain_factor(self.auto_gain(scene_t, base_gain))

    def auto_gain(self, scene_t: float, base_gain: float) -> float:
        return _triangle(base_gain + self.config.gain_drift_per_s * scene_t, 0.0, GAIN_MAX)

    # -- trigger fan-out ------------------------------------------------------
    def add_listener(self, camera: SimCamera) -> None:
        with self._lock:
            if camera not in self._listeners:
                self._listeners.append(camera)

    def remove_listener(self, camera: SimCamera) -> None:
        with self._lock, contextlib.suppress(ValueError):
            self._listeners.remove(camera)

    def fire(self, job: _Job) -> None:
        """Expose every listening camera for ``job``. A moving rig's cameras
        miss the pulse together while any of them is still a frame behind:
        rendering a moving view can cost more than a trigger period, and
        cameras that each dropped their own backlog would leave few triggers
        seen by both (a static view costs nothing, so there it never
        happens)."""
        self.scene_t = job.scene_t
        self._note_exposure(job.seq, job.scene_t)
        with self._lock:
            listeners = list(self._listeners)
        behind = self.motion is not None and any(cam.backlogged for cam in listeners)
        for camera in listeners:
            camera.on_trigger(job, missed=behind)

    def free_run_epoch(self) -> int:
        """When tick 0 of every free-running camera on this channel is (host
        clock): set by the first camera that starts, shared by the others."""
        with self._lock:
            if self._epoch_ns is None:
                self._epoch_ns = self.clock.monotonic_ns() + 50_000_000
            return self._epoch_ns

    def disconnected(self, side: str, scene_t: float) -> bool:
        at = self.config.disconnect_left_at_s
        return (
            side == "left" and at is not None and at <= scene_t < at + self.config.disconnect_for_s
        )

    def trigger_silent(self, scene_t: float) -> bool:
        """The trigger fires no camera and reports no pulse at ``scene_t``;
        its timer (sequence numbers, scene time) runs on, so the pulses lost
        are a gap in the sequence when it comes back."""
        at = self.config.trigger_silent_at_s
        return at is not None and at <= scene_t < at + self.config.trigger_silent_for_s

    def covered(self, side: str, scene_t: float) -> bool:
        """The lens of ``side`` is covered (a hand, a lens cap, mud): the
        camera keeps streaming, but sees no light."""
        cfg = self.config
        at = cfg.cover_at_s
        return side == cfg.cover_side and at is not None and at <= scene_t < at + cfg.cover_for_s

    def rng(self, *key: int) -> np.random.Generator:
        return np.random.default_rng([self.config.seed, *key])


class SimCamera(CameraBase):
    """A hardware-triggered mono camera on a sim channel (uEye-like units);
    with ``free_run`` it exposes on its own timer at ``fps`` instead."""

    driver = "sim"
    READOUT_MS = 18.0  # 752x480 at 20 MHz pixel clock
    TRANSFER_MS = 2.0
    QUEUE = 8

    def __init__(
        self,
        name: str,
        *,
        channel: str,
        side: str,
        fps: float = 20.0,
        exposure_ms: float = 0.2,
        gain: float = 0.0,
        auto_gain: bool = False,
        free_run: bool = False,
        join_timeout_s: float = 2.0,
    ) -> None:
        super().__init__(name)
        self.join_timeout_s = join_timeout_s
        self.free_run = free_run
        if free_run and not fps > 0:
            raise DeviceConfigError(name, f"fps must be positive for a free-running camera: {fps}")
        if side not in SIDES:
            raise DeviceConfigError(name, f"side must be one of {SIDES}, got {side!r}")
        self.channel = channel
        self.side = side
        self.fps = fps
        self._side_id = SIDES.index(side)
        self._exposure_ms = exposure_ms
        self._exposure_ref_ms = exposure_ms
        self._render_buffers: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._gain = float(gain)
        self._base_gain = float(gain)
        self._auto_gain = auto_gain
        self._world: SimWorld | None = None
        self._clock: Clock = REAL  # the world's, from open
        self._jobs: queue.Queue[_Job | None] = queue.Queue(maxsize=4)
        self._out: queue.Queue[Frame] = queue.Queue(maxsize=self.QUEUE)
        self._worker: threading.Thread | None = None
        self._timer: threading.Thread | None = None
        self._timer_stop = threading.Event()
        self._counts_lock = threading.Lock()
        self._frame_no = 0
        self._stale_pending = False
        self._clock_offset_ns = 0
        self._lost = False
        # what the camera itself would count
        self.missed_triggers = 0
        self.overruns = 0

    # -- CameraBase hooks -----------------------------------------------------
    def _open(self) -> None:
        world = SimWorld.get(self.channel)
        if world.width < code.WIDTH or world.height < code.BLOCK:
            raise DeviceConfigError(
                self.name,
                f"image {world.width}x{world.height} cannot hold the trigger code "
                f"(at least {code.WIDTH}x{code.BLOCK})",
            )
        if world.disconnected(self.side, world.scene_t):
            raise DeviceNotFound(self.name, "camera not on the bus (simulated disconnect)")
        self._world = world
        if world.clock is not self._clock:
            self._clock = world.clock
            self._out = world.clock.queue(self.QUEUE)
        world.prepare(self.side)  # render the static scene now, not on the first trigger
        rng = world.rng(self._side_id, 0xC10C)
        self._clock_offset_ns = int(rng.integers(1, 10**12))
        if world.config.sync == "frame_counter":
            # a real camera numbers frames from its own start, again after each open
            self._frame_no = int(world.rng(self._side_id, 0xF7A3E).integers(0, 50_000))
        self._lost = False

    def _close(self) -> None:
        self._world = None

    def _start(self) -> None:
        assert self._world is not None
        self._drain(self._out)
        self._stale_pending = self._world.config.stale_first_frame and self.side == "left"
        clock = self._clock
        self._jobs = clock.queue(4)  # this worker's own: see the module docstring
        self._worker = clock.thread(self._run, args=(self._jobs,), name=f"{self.name}-sensor")
        self._worker.start()
        if self.free_run:
            self._timer_stop = clock.event()  # this timer's own, as the jobs queue
            self._timer = clock.thread(
                self._tick, args=(self._timer_stop, self._world), name=f"{self.name}-timer"
            )
            self._timer.start()
        else:
            self._world.add_listener(self)

    def _stop(self) -> None:
        if self._world is not None:
            self._world.remove_listener(self)
        timer, self._timer = self._timer, None
        if timer is not None:
            self._timer_stop.set()
            self._join(timer, self.join_timeout_s)
        worker, self._worker = self._worker, None
        if worker is not None:
            self._put_job(None)
            self._join(worker, self.join_timeout_s)
        self._drain(self._out)

    def _read(self, timeout: float) -> Frame:
        if self._lost:
            raise DeviceDisconnected(self.name, "camera dropped off the bus (simulated disconnect)")
        try:
            return self._clock.get(self._out, timeout)
        except queue.Empty:
            if self._lost:
                raise DeviceDisconnected(
                    self.name, "camera dropped off the bus (simulated disconnect)"
                ) from None
            raise DeviceTimeout(self.name, f"no frame within {timeout * 1000:.0f} ms") from None

    # -- parameters ------------------------------------------------------------
    def get_gain(self) -> float:
        return self._gain

    def set_gain(self, value: float) -> None:
        if not 0.0 <= value <= GAIN_MAX:
            raise DeviceConfigError(self.name, f"gain must be in 0..{GAIN_MAX:g}, got {value}")
        self._gain = float(value)

    def get_exposure_ms(self) -> float:
        return self._exposure_ms

    def set_exposure_ms(self, value: float) -> None:
        limit = 1000.0 / self.fps
        if not 0.0 < value <= limit:
            raise DeviceConfigError(
                self.name, f"exposure_ms must be in (0, {limit:g}], got {value}"
            )
        self._exposure_ms = float(value)

    def get_auto_gain(self) -> bool:
        return self._auto_gain

    def set_auto_gain(self, on: bool) -> None:
        self._auto_gain = bool(on)

    def info(self) -> CameraInfo:
        world = self._world
        width, height = (world.width, world.height) if world else (0, 0)
        return CameraInfo(
            name=self.name,
            driver=self.driver,
            model="simulated uEye ML",
            serial=f"SIM{self._side_id + 1}",
            width=width,
            height=height,
            fps=self.fps,
            extra={
                "channel": self.channel,
                "side": self.side,
                "missed_triggers": self.missed_triggers,
                "overruns": self.overruns,
            },
        )

    # -- the simulated sensor ----------------------------------------------------
    @property
    def backlogged(self) -> bool:
        """An exposure is waiting for the sensor to finish the one before."""
        return self._jobs.qsize() > 0

    def on_trigger(self, job: _Job, missed: bool = False) -> None:
        """Called by the trigger for every pulse (from the trigger's thread);
        ``missed``: the sensor is still busy (see :meth:`SimWorld.fire`)."""
        world = self._world
        if world is None or not self.streaming:
            return
        if world.disconnected(self.side, job.scene_t):
            if not self._lost:
                log.warning("%s: simulated disconnect at t=%.2fs", self.name, job.scene_t)
            self._lost = True
            return
        p = world.config.drop_left if self.side == "left" else world.config.drop_right
        if missed or (p > 0.0 and world.rng(self._side_id, job.seq, 1).random() < p):
            self.missed_triggers += 1
            return
        self._put_job(job)

    def _tick(self, stop: threading.Event, world: SimWorld) -> None:
        """The free-running camera's own timer: tick ``k`` at the world's
        epoch plus ``k`` periods, offered like a trigger pulse (so drops,
        skew and disconnects apply as they do to a triggered camera)."""
        clock = world.clock
        period_ns = int(1e9 / self.fps)
        epoch = world.free_run_epoch()
        k = max(0, -(-(clock.monotonic_ns() - epoch) // period_ns))  # the next tick from now
        while not stop.is_set():
            due = epoch + k * period_ns
            delay = (due - clock.monotonic_ns()) / 1e9
            if delay > 0 and clock.wait(stop, delay):
                return
            if stop.is_set():
                return
            scene_t = k / self.fps
            world.scene_t = max(world.scene_t, scene_t)
            world._note_exposure(k, scene_t)
            self.on_trigger(_Job(k, due, scene_t))
            k += 1
            late = clock.monotonic_ns() - (epoch + k * period_ns)
            if late > period_ns:  # fell far behind: skip, do not burst
                k += int(late // period_ns)

    def _put_job(self, job: _Job | None) -> None:
        if put_dropping_oldest(self._jobs, job):
            self._count_overrun()

    def _count_overrun(self) -> None:
        with self._counts_lock:
            self.overruns += 1

    @staticmethod
    def _drain(q: queue.Queue) -> None:
        while True:
            try:
                q.get_nowait()
            except queue.Empty:
                break

    def _run(self, jobs: queue.Queue[_Job | None]) -> None:
        while True:
            job = self._clock.get(jobs)
            if job is None or self._worker is not threading.current_thread():
                return
            world = self._world
            if world is None:
                return
            try:
                self._expose(world, job)
            except Exception:  # a bug in the sensor model must not kill the thread silently
                log.exception("%s: simulated exposure failed", self.name)

    def _skew_s(self, world: SimWorld, seq: int) -> float:
        if self.side != "right":
            return 0.0
        cfg = world.config
        jitter = 0.0
        if cfg.skew_jitter_ms > 0.0:
            jitter = float(world.rng(self._side_id, seq, 2).normal(0.0, cfg.skew_jitter_ms))
        return max(0.0, cfg.skew_ms + jitter) / 1000.0

    def _expose(self, world: SimWorld, job: _Job) -> None:
        skew = self._skew_s(world, job.seq)
        start_ns = job.trigger_ns + int(skew * 1e9)
        if self._stale_pending:
            self._stale_pending = False
            stale = self._image(world, job.seq - 1, -1.0, self._gain)
            self._deliver(stale, start_ns - 3_600 * 10**9, job.trigger_ns + 500_000)
        scene_t = job.scene_t + skew
        gain = world.auto_gain(scene_t, self._base_gain) if self._auto_gain else self._gain
        if self._auto_gain:
            self._gain = gain
        image = self._image(world, job.seq, scene_t, gain)
        ready_ns = start_ns + int((self._exposure_ms + self.READOUT_MS + self.TRANSFER_MS) * 1e6)
        self._deliver(image, start_ns, ready_ns, gain)

    def _image(self, world: SimWorld, seq: int, scene_t: float, gain: float) -> np.ndarray:
        return self._view_image(world, self.side, self._side_id, seq, scene_t, gain)

    def _view_image(
        self, world: SimWorld, side: str, side_id: int, seq: int, scene_t: float, gain: float
    ) -> np.ndarray:
        """One view as ``side``'s sensor records it, the trigger code burnt in."""
        radiance = world.radiance(side, scene_t)
        scale = 200.0 * gain_factor(gain) / gain_factor(self._base_gain)
        scale *= (
            world.illumination(scene_t, self._base_gain) * self._exposure_ms / self._exposure_ref_ms
        )
        # into buffers kept per view (only the sensor thread renders): a fresh
        # full-frame array per step costs its page faults, 3.6 ms a frame in the
        # service (whose malloc maps big blocks afresh) against 1.1 ms
        signal, noise = self._buffers(side, radiance.shape)
        level = np.float32(0.0 if world.covered(side, scene_t) else scale)
        np.multiply(radiance, level, out=signal)
        if world.config.noise_std > 0.0:
            # OpenCV's generator is per thread and 4x faster than numpy's here;
            # seeding it per (seed, camera, trigger) keeps every image reproducible
            cv2.setRNGSeed(hash((world.config.seed, side_id, seq & 0xFFFFFFFF)) & 0x7FFFFFFF)
            # mean and stddev as numbers, which the binding takes (InputArray
            # scalars) and the stubs, typing them as arrays only, do not allow
            cv2.randn(noise, 0.0, world.config.noise_std)  # type: ignore[call-overload]
            signal += noise
        signal += np.float32(0.5)
        image = np.clip(signal, 0, 255, out=signal).astype(np.uint8)
        code.stamp(image, seq)
        return image

    def _buffers(self, side: str, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The float32 signal and noise buffers of ``side``'s view."""
        bufs = self._render_buffers.get(side)
        if bufs is None or bufs[0].shape != shape:
            bufs = (np.empty(shape, np.float32), np.empty(shape, np.float32))
            self._render_buffers[side] = bufs
        return bufs

    def _deliver(
        self, image: np.ndarray, exposure_ns: int, ready_ns: int, gain: float | None = None
    ) -> None:
        self._clock.sleep_until_ns(ready_ns)
        frame = Frame(
            image=image,
            # stamped when the frame was complete, as a UVC or uEye driver stamps its
            # buffers in the kernel, not when this thread got to hand it over: a busy
            # host delays the delivery, not the stamp
            host_ts_ns=ready_ns,
            camera=self.name,
            device_ts_ns=exposure_ns + self._clock_offset_ns,
            frame_no=self._frame_no,
            trigger_seq=None,
            gain=self._gain if gain is None else gain,
            exposure_ms=self._exposure_ms,
        )
        self._frame_no += 1
        if self._worker is not threading.current_thread():
            return  # stopped while exposing: the frame belongs to no stream
        if put_dropping_oldest(self._out, frame):
            self._count_overrun()


class SimStereoCamera(SimCamera):
    """One simulated device with two sensors whose frame holds both views
    side by side (left, then right), as a ZED delivers them: both views are
    rendered from the same exposure, each with the trigger code in its own
    top-left corner. It is the ``left`` unit for the faults (drops,
    disconnects, a stale first frame): one device, so both views go together.
    """

    def __init__(self, name: str, *, channel: str, **settings: Any) -> None:
        super().__init__(name, channel=channel, side="left", **settings)

    def _image(self, world: SimWorld, seq: int, scene_t: float, gain: float) -> np.ndarray:
        views = [self._view_image(world, s, i, seq, scene_t, gain) for i, s in enumerate(SIDES)]
        return np.hstack(views)

    def _open(self) -> None:
        super()._open()
        assert self._world is not None
        self._world.prepare("right")  # both views' static scene now, not on the first trigger

    def info(self) -> CameraInfo:
        base = super().info()
        return CameraInfo(
            name=base.name,
            driver=base.driver,
            model="simulated side-by-side stereo camera",
            serial="SIM-STEREO",
            width=2 * base.width,
            height=base.height,
            fps=base.fps,
            extra={**base.extra, "side": "both"},
        )


class SimTrigger(TriggerBase):
    """The simulated pulse generator of a sim channel (``port: sim://<channel>``).

    Each pulse is fanned out to the channel's cameras and reported to the host
    like the Arduino reports it: sequence number, host time, device time. The
    lifecycle, state errors and pulse counters are :class:`TriggerBase`'s; this
    class is only the timer. A rate changed while started takes effect one new
    period after the last pulse, as a microcontroller's timer reload does.

    ``sim://`` with no channel is a timer of its own, with no simulated rig
    behind it: a rig of real (or fake-SDK) cameras timed by simulated pulses,
    which reach them through :meth:`add_listener` as a trigger board's do.
    """

    driver = "sim"
    QUEUE = 256

    def __init__(
        self,
        channel: str,
        *,
        rate_hz: float = 20.0,
        width_us: float = 500.0,
        join_timeout_s: float = 2.0,
        clock: Clock = REAL,
    ) -> None:
        super().__init__(
            f"sim://{channel}", rate_hz=rate_hz, width_us=width_us, join_timeout_s=join_timeout_s
        )
        self.channel = channel
        self._world: SimWorld | None = None
        self._own_clock = clock  # a channel's trigger runs on its world's clock instead
        self._clock = clock
        self._pulses: queue.Queue[TriggerPulse] = clock.queue(self.QUEUE)
        self._thread: threading.Thread | None = None
        self._stop_evt = clock.event()
        self._seq = 0
        self._scene_t = 0.0
        self.dropped_reports = 0
        self._listeners: list[Callable[[TriggerPulse], None]] = []

    def add_listener(self, callback: Callable[[TriggerPulse], None]) -> None:
        """Call ``callback(pulse)`` from the timer thread at each pulse; quick,
        and never raising into the timer (an exception is logged)."""
        self._listeners.append(callback)

    # -- TriggerBase hooks ------------------------------------------------------
    def _open(self) -> None:
        self._world = SimWorld.get(self.channel) if self.channel else None
        clock = self._world.clock if self._world is not None else self._own_clock
        if clock is not self._clock:
            self._clock, self._pulses = clock, clock.queue(self.QUEUE)

    def _close(self) -> None:
        self._world = None

    def _start(self) -> None:
        self._stop_evt = self._clock.event()  # this thread's own: see the module docstring
        self._thread = self._clock.thread(
            self._run, args=(self._stop_evt,), name=f"{self.name}-timer"
        )
        self._thread.start()

    def _stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop_evt.set()
            self._join(thread, self.join_timeout_s)

    def _read_pulse(self, timeout: float) -> TriggerPulse:
        try:
            return self._clock.get(self._pulses, timeout)
        except queue.Empty:
            raise DeviceTimeout(self.name, f"no pulse within {timeout * 1000:.0f} ms") from None

    def _set_rate(self, rate_hz: float) -> None:
        """Nothing to tell: the timer thread reads :attr:`rate_hz` before each pulse."""

    # -- the timer ------------------------------------------------------------------
    def _run(self, stop: threading.Event) -> None:
        clock = self._clock
        rate = self._rate_hz
        period_ns = int(1e9 / rate)
        # the trigger's own clock starts at its first pulse
        origin = t0 = clock.monotonic_ns() + 5_000_000
        k = 0
        while not stop.is_set():
            if self._rate_hz != rate:  # set_rate while started: from the last pulse on
                rate = self._rate_hz
                last = t0 + (k - 1) * period_ns
                period_ns = int(1e9 / rate)
                t0, k = last + period_ns, 0
            due = t0 + k * period_ns
            delay = (due - clock.monotonic_ns()) / 1e9
            if delay > 0 and clock.wait(stop, delay):
                return
            world = self._world
            if (world is None and self.channel) or stop.is_set():
                return
            if world is None or not world.trigger_silent(self._scene_t):
                if world is not None:
                    world.fire(_Job(self._seq, due, self._scene_t))
                pulse = TriggerPulse(seq=self._seq, host_ts_ns=due, device_ts_ns=due - origin)
                if put_dropping_oldest(self._pulses, pulse):
                    self.dropped_reports += 1
                for callback in list(self._listeners):
                    try:
                        callback(pulse)
                    except Exception:  # a listener's bug must not stop the timer
                        log.exception("%s: pulse listener failed", self.name)
            self._seq += 1
            self._scene_t += 1.0 / rate
            k += 1
            late = clock.monotonic_ns() - (t0 + k * period_ns)
            if late > period_ns:  # fell far behind (machine suspended): skip, do not burst
                skipped = late // period_ns
                k += int(skipped)
                self._seq += int(skipped)
                self._scene_t += skipped / rate


def open_sim_trigger(
    port: str,
    *,
    rate_hz: float,
    width_us: float,
    polarity: str = "high",
    ready_timeout: float = 0.0,
    latency_floor_us: float = 0.0,
) -> SimTrigger:
    """The trigger factory of ``sim://CHANNEL`` ports. A family that builds
    its trigger from a rig's ``trigger:`` block passes the board's settings as
    well; they mean nothing here (a simulated pulse has no line level, no boot
    banner and no USB)."""
    del polarity, ready_timeout, latency_floor_us
    return SimTrigger(port.split("://", 1)[1], rate_hz=rate_hz, width_us=width_us)
