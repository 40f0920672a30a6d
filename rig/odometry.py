"""A rig's visual odometry, run beside the rig and never in its way.

Odometry (:class:`rigsync.depth.odometry.StereoOdometry`) costs tens of
milliseconds a pair and needs the full rectified views, which the depth
pipeline does not make (it rectifies only its band of rows). Run on the rig's
processing threads it would lower the rig's pair rate; so the rig's publishing
thread only hands each published pair to a one-slot mailbox (a reference, no
copy), and a worker thread of its own, at the lowest priority, rectifies and
tracks the newest pair whenever it is free. A pair replaced in the mailbox
before the worker took it is *skipped*, and counted: a machine too slow for
odometry at the pair rate gets a pose for fewer pairs, never a slower rig.

Tracking needs consecutive pairs close together; a skipped pair only makes
the step between two tracked pairs longer (the estimator tracks against a
keyframe, so that is how it copes with motion anyway).

The rotation input (an IMU's orientation of the left camera relative to its
first pose) is held as given and used, with the ``ome3`` estimator, for every
pair tracked until the next one comes.

The origin of every pose is the first pair tracked after the odometry started
or was reset (``origin_seq``). A new calibration (an upload, or autorect
turning the right camera back) needs a new estimator, since the rectified
model changes; its poses are carried on from the last pose of the old one, so
the trajectory goes on instead of jumping back to zero.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from rigsync.calibration.model import StereoCalibration
from rigsync.depth.odometry import OdometryResult, StereoOdometry
from rigsync.depth.rotation import matrix_from_quaternion

if TYPE_CHECKING:
    from .config import OdometryConfig
    from .result import RigResult

log = logging.getLogger(__name__)

WAIT_S = 0.5  # how long the worker waits for a pair before checking whether to stop
UNIT_TOLERANCE = 1e-3  # |‖q‖ - 1| a rotation input may be off by (rounded IMU output)
ORTHO_TOLERANCE = 1e-3  # max |R Rᵀ - I| of a rotation matrix input


@dataclass(frozen=True)
class OdometryPose:
    """One tracked pair: the rig's pair (``seq``, ``stamp_ns``) and its odometry."""

    seq: int
    stamp_ns: int
    result: OdometryResult
    resets: int  # tracking lost since the rig's odometry started (over manual resets)
    origin_seq: int  # the pair whose pose is the origin (the first since the start or a reset)
    published: float = field(default_factory=time.monotonic)

    def age_s(self) -> float:
        return time.monotonic() - self.published

    def to_json(self, frame: str) -> dict[str, Any]:
        """The estimator's JSON entry with the rig's pair sequence and stamp
        (``{"sec", "nanosec"}``, as every other result of the service)."""
        body = self.result.to_json(frame)  # type: ignore[arg-type]
        sec, nsec = divmod(self.stamp_ns, 1_000_000_000)
        body.update(
            seq=self.seq,
            stamp={"sec": sec, "nanosec": nsec},
            resets=self.resets,
            origin_seq=self.origin_seq,
            estimator=self.result.estimator,
            elapsed_ms=self.result.elapsed_ms,
        )
        return body


def _array(value: Any, field: str, expected: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # ragged lists, text
        raise ValueError(f"{field}: expected {expected}, got {value!r:.80}") from None


def rotation_from_quaternion(q: Any) -> np.ndarray:
    """The rotation matrix of a unit quaternion ``[x, y, z, w]``; ValueError
    naming ``quaternion`` when it is not four finite numbers of norm 1."""
    v = _array(q, "quaternion", "four finite numbers [x, y, z, w]")
    if v.shape != (4,) or not np.all(np.isfinite(v)) or np.abs(v).max() > 2.0:
        raise ValueError(f"quaternion: expected four finite numbers [x, y, z, w], got {q!r:.80}")
    norm = float(np.linalg.norm(v))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise ValueError(
            f"quaternion: expected a unit quaternion (norm 1 within {UNIT_TOLERANCE:g}), "
            f"got norm {norm:.6g}"
        )
    return matrix_from_quaternion(v / norm)


def checked_matrix(m: Any) -> np.ndarray:
    """A 3x3 rotation matrix (orthonormal, determinant +1, finite); ValueError
    naming ``matrix`` otherwise."""
    R = _array(m, "matrix", "3 rows of 3 finite numbers")
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"matrix: expected 3 rows of 3 finite numbers, got {m!r:.80}")
    if np.abs(R).max() > 1.0 + ORTHO_TOLERANCE:  # checked first: R Rᵀ of huge entries overflows
        raise ValueError(
            f"matrix: expected a rotation (every entry within -1..1), got {np.abs(R).max():.3g}"
        )
    off = float(np.abs(R @ R.T - np.eye(3)).max())
    if off > ORTHO_TOLERANCE or np.linalg.det(R) < 0:
        raise ValueError(
            f"matrix: expected a rotation (R Rᵀ = I within {ORTHO_TOLERANCE:g}, det +1), got "
            f"max |R Rᵀ - I| {off:.3g}, det {np.linalg.det(R):.3g}"
        )
    return R


class OdometryWorker:
    """The odometry of one running rig: fed by :meth:`offer` (the rig's
    publishing thread), run by :meth:`step` (its own thread, in a loop),
    read by the routes."""

    def __init__(self, rig: str, config: OdometryConfig) -> None:
        self.rig = rig
        self.config = config
        self._lock = threading.Condition()
        self._pending: RigResult | None = None
        self._odometry: StereoOdometry | None = None
        self._calibration: StereoCalibration | None = None
        self._rotation: np.ndarray | None = None
        self._reset_asked = False
        self._generation = 0  # bumped by each reset: a pose of an older one is not kept
        self._resets_before = 0  # tracking losses of estimators replaced since
        self._origin_seq = -1
        self._offset: tuple[np.ndarray, np.ndarray] | None = None  # pose at a calibration change
        self.latest: OdometryPose | None = None
        self.offered = 0  # pairs published since the worker started
        self.thinned = 0  # pairs left out by every_n_pairs
        self.processed = 0
        self.skipped = 0  # due pairs replaced before the worker was free
        self.waiting_rotation = 0  # ome3 pairs left out: no rotation given yet
        self.manual_resets = 0
        self.rotations = 0  # rotation inputs received
        self.last_ms: float | None = None
        self.unavailable: str | None = None  # why no pose can come (no intrinsics)
        #: called with each new pose on the worker's thread (the WebSocket hub); quick
        self.on_pose: list[Callable[[OdometryPose], None]] = []

    # -- the rig's publishing thread --------------------------------------------------------
    def offer(self, latest: RigResult) -> None:
        """Quick and non-blocking: the newest pair into the mailbox."""
        with self._lock:
            self.offered += 1
            if (self.offered - 1) % self.config.every_n_pairs:
                self.thinned += 1
                return
            if self._pending is not None:
                self.skipped += 1
            self._pending = latest
            self._lock.notify()

    # -- the worker's thread ----------------------------------------------------------------
    def step(self) -> None:
        """Track the newest pair, waiting up to :data:`WAIT_S` for one."""
        with self._lock:
            self._lock.wait_for(lambda: self._pending is not None, timeout=WAIT_S)
            latest, self._pending = self._pending, None
            rotation = self._rotation
            reset, self._reset_asked = self._reset_asked, False
            generation = self._generation
        if latest is None:
            return
        rectifier = latest.result._rectifier
        if rectifier is None:  # a panoramic pair: no intrinsics to triangulate with
            self.unavailable = "the rig has no intrinsics (no calibration rectifies its pairs)"
            return
        cfg = self.config
        if cfg.estimator == "ome3" and rotation is None:
            self.waiting_rotation += 1
            return
        odo = self._odometry
        if reset or odo is None or rectifier.calibration is not self._calibration:
            # a new calibration (uploaded, or autorect's) needs a new estimator; the
            # pose goes on from where the old one left it, only a reset is a new origin
            before = self.latest if odo is not None and not reset else None
            if odo is not None:
                self._resets_before += odo.resets
            odo = self._odometry = StereoOdometry(
                rectifier.rectification, estimator=cfg.estimator, features=cfg.features
            )
            self._calibration = rectifier.calibration
            if before is None:
                self._offset = None
                self._origin_seq = latest.seq
            else:
                self._offset = (before.result.rotation, before.result.position)
        began = time.perf_counter()  # the full views' rectification is odometry's cost too
        left, right = latest.result.rectified()
        result = odo.update(left, right, stamp=latest.stamp_ns / 1e9, rotation=rotation)
        if self._offset is not None:  # X_origin = R0 X_switch + p0, X_switch = R X_now + p
            R0, p0 = self._offset
            result = replace(
                result, rotation=R0 @ result.rotation, position=R0 @ result.position + p0
            )
        resets = self._resets_before + odo.resets
        pose = OdometryPose(latest.seq, latest.stamp_ns, result, resets, self._origin_seq)
        with self._lock:
            self.last_ms = (time.perf_counter() - began) * 1e3
            self.processed += 1
            if generation != self._generation:
                return  # reset while this pair was tracked: the next pair is the origin
            self.latest = pose
            self._lock.notify_all()
        for hook in self.on_pose:
            hook(pose)

    # -- the routes -------------------------------------------------------------------------
    def reset(self) -> None:
        """The next tracked pair is the new origin (the pose starts again at zero)."""
        with self._lock:
            self._reset_asked = True
            self._generation += 1
            self.manual_resets += 1
            self.latest = None

    def set_rotation(self, rotation: np.ndarray) -> None:
        """The left camera's orientation relative to its first pose (an IMU's),
        used by ``ome3`` from the next pair on."""
        with self._lock:
            self._rotation = np.array(rotation, dtype=np.float64)
            self.rotations += 1

    @property
    def rotation(self) -> np.ndarray | None:
        return self._rotation

    def status(self) -> dict[str, Any]:
        """The counters ``/rigs/{rig}`` shows."""
        with self._lock:
            latest = self.latest
            waiting = None
            if self.unavailable is not None:
                waiting = self.unavailable
            elif self.config.estimator == "ome3" and self._rotation is None:
                waiting = f"a rotation (PUT /rigs/{self.rig}/odometry/rotation): ome3 needs one"
            return {
                "enabled": True,
                "estimator": self.config.estimator,
                "features": self.config.features,
                "frame": self.config.frame,
                "every_n_pairs": self.config.every_n_pairs,
                "offered": self.offered,
                "processed": self.processed,
                "skipped": self.skipped,
                "thinned": self.thinned,
                "waiting_rotation": self.waiting_rotation,
                "resets": latest.resets if latest is not None else self._resets_total(),
                "manual_resets": self.manual_resets,
                "rotations": self.rotations,
                "last_ms": self.last_ms,
                "last_seq": latest.seq if latest is not None else None,
                "ok": latest.result.ok if latest is not None else None,
                "waiting_for": waiting,
            }

    def _resets_total(self) -> int:
        odo = self._odometry
        return self._resets_before + (odo.resets if odo is not None else 0)
