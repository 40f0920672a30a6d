"""What a rig hands its outputs for each processed pair: :class:`RigResult`.

One object serves every reader: the HTTP routes, the streams and every sink
(:mod:`rigsync.rig.sinks`). It holds references only; the full-frame images,
the rectified views and the cloud are computed on first access, on the
reader's own thread, so a result costs the rig nothing that nobody reads.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from rigsync.calibration.model import StereoCalibration
from rigsync.depth.pipeline import Result
from rigsync.depth.scans import LaserScan

if TYPE_CHECKING:
    from rigsync.sync.pairing import StereoPair

    from .managed import ObstacleReport


@dataclass(frozen=True, eq=False)
class RigResult:
    """One processed pair of rig :attr:`rig`, as every output gets it.

    The contract third-party sinks are written against (``docs/plugins.md``):
    a sink reads these attributes and imports nothing of rigsync."""

    #: the trigger number of the pair (the device frame number or pair count
    #: where the rig has no trigger); results reach a sink in this order
    seq: int
    #: wall-clock (UNIX epoch) nanoseconds of the trigger pulse, as served in
    #: ``X-Rigsync-Stamp-Ns``
    stamp_ns: int
    #: the depth pipeline's own result (ROI bands, timings, contrast, ...)
    result: Result
    #: the rig's name
    rig: str = ""
    #: the stereo calibration in force for this pair (None: a rig with no
    #: intrinsics, the panoramic pair, whose depth comes from a range curve)
    calibration: StereoCalibration | None = None
    #: the newest obstacle report when the pair was published (its ``seq`` may
    #: be an earlier pair's: clustering runs beside the pipeline), or None
    obstacle_report: ObstacleReport | None = None
    #: the two frames with their metadata (gain, exposure, device stamps)
    pair: StereoPair | None = field(default=None, repr=False)
    #: monotonic seconds when the result was published
    published: float = field(default_factory=time.monotonic)

    def age_s(self) -> float:
        return time.monotonic() - self.published

    # -- images -----------------------------------------------------------------
    @property
    def raw(self) -> tuple[np.ndarray, np.ndarray]:
        """The raw left and right views (mono8 H×W or bgr8 H×W×3, uint8)."""
        assert self.result.raw is not None
        return self.result.raw

    @property
    def left_raw(self) -> np.ndarray:
        return self.raw[0]

    @property
    def right_raw(self) -> np.ndarray:
        return self.raw[1]

    @property
    def rectified(self) -> tuple[np.ndarray, np.ndarray]:
        """Both views rectified, full size (the raw views for a rig without
        intrinsics); computed on first access."""
        return self.result.rectified()

    @property
    def disparity(self) -> np.ndarray:
        """H×W float32 pixels, NaN for no match, full rectified-left frame."""
        return self.result.disparity

    @property
    def depth(self) -> np.ndarray:
        """H×W float32 metres, NaN for no data, full rectified-left frame."""
        return self.result.depth

    @property
    def horizontal(self) -> LaserScan:
        """The horizontal laser scan (sensor_msgs/LaserScan fields: ``ranges``,
        ``angle_min``, ``angle_increment``, ``range_min``, ``range_max``, ...)."""
        return self.result.horizontal

    @property
    def vertical(self) -> LaserScan:
        return self.result.vertical

    @cached_property
    def cloud(self) -> np.ndarray | None:
        """N×3 float32 points (metres, rectified left optical frame: x right,
        y down, z forward) of every pixel with a depth; None without
        intrinsics. Computed on first access."""
        if self.result._rectifier is None:
            return None
        points = self.result.organized_cloud().reshape(-1, 3)
        return np.ascontiguousarray(points[np.isfinite(points[:, 2])])

    @property
    def obstacles(self) -> list[Any] | None:
        """The obstacles of :attr:`obstacle_report` (each with ``to_dict()``),
        or None where the rig clusters none."""
        report = self.obstacle_report
        return report.obstacles if report is not None else None

    @property
    def roi(self) -> tuple[int, int, int, int]:
        """The matched region ``(x, y, w, h)`` of the rectified left view."""
        return self.result.roi

    @property
    def timings_ms(self) -> dict[str, float]:
        return self.result.timings_ms

    @property
    def blind(self) -> str | None:
        """Why the pair carries no information, or None."""
        return self.result.blind
