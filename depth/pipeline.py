"""One stereo pair in, disparity, depth and laser scans out.

A pure function of the pair and the parameters (held by :class:`Pipeline` so
the rectification maps and the matcher are built once); the rig runtime only
schedules it. Only the rows of the region of interest are rectified and
matched; full rectified views are made on request (``Result.rectified()``),
since only a person looking at them needs them.

A blind pair (a view without contrast, or too few matched pixels: see
:mod:`depth.texture`) is flagged in ``Result.blind`` with the reason; it has
no disparity, no depth and scans of NaN (REP 117: invalid, not +inf), so a
covered lens can never read as free space.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from rigsync.calibration.io import load_any
from rigsync.calibration.model import Rectification, StereoCalibration
from rigsync.calibration.range_curve import RangeCurve
from rigsync.calibration.rectify import Rectifier

from .adaptive import AdaptiveRange
from .cloud import flat_cloud, organized_cloud
from .cores import CoreShare
from .depth import clamp_range, disparity_to_depth
from .matcher import Matcher, Roi
from .obstacles import Obstacle, ObstacleParams, find_obstacles, obstacles_from_depth
from .params import (
    MatcherParams,
    ScanParams,
    matcher_preset,
    uav_roi,
)
from .scans import LaserScan, horizontal_scan, vertical_scan
from .texture import blind_reason, view_contrast


@dataclass
class Result:
    """One processed pair. Disparity and depth exist for the ROI only; the
    full-frame images (NaN outside the ROI) are assembled when first asked
    for, off the hot path."""

    stamp_ns: int
    disparity_roi: np.ndarray  # float32 px, NaN = no match
    depth_roi: np.ndarray  # float32 m, NaN = no data (also outside range_min..range_max)
    roi: Roi
    image_size: tuple[int, int]
    horizontal: LaserScan
    vertical: LaserScan
    timings_ms: dict[str, float] = field(default_factory=dict)
    num_disparities: int = 0
    # with obstacle parameters: the downsampled flat cloud (N, 3) that was
    # clustered, and the obstacles of this pair alone (persistence over pairs
    # is ObstacleTracker's), both in the rectified left optical frame
    cloud: np.ndarray | None = field(default=None, repr=False)
    obstacles: list[Obstacle] | None = None
    # None when the pair carries information; else why not, in one line, e.g.
    # "left view uniform (contrast 0.4 < 2)" or "valid share 1 % < 5 %"
    blind: str | None = None
    # each view's mean local contrast over the matched region (grey levels)
    contrast: tuple[float, float] | None = None
    raw: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _rectifier: Rectifier | None = field(default=None, repr=False)
    _cache: dict[str, object] = field(default_factory=dict, repr=False)

    def _full(self, key: str, band: np.ndarray) -> np.ndarray:
        if key not in self._cache:
            w, h = self.image_size
            x, y, rw, rh = self.roi
            full = np.full((h, w), np.nan, dtype=np.float32)
            full[y : y + rh, x : x + rw] = band
            self._cache[key] = full
        return cast(np.ndarray, self._cache[key])  # _cache: one type per key

    @property
    def disparity(self) -> np.ndarray:
        """float32 px, NaN = no match, full rectified-left frame."""
        return self._full("disparity", self.disparity_roi)

    @property
    def depth(self) -> np.ndarray:
        """float32 m, NaN = no data, full rectified-left frame."""
        return self._full("depth", self.depth_roi)

    @property
    def valid_fraction(self) -> float:
        """Share of the ROI with a depth."""
        return float(np.isfinite(self.depth_roi).mean())

    def organized_cloud(self) -> np.ndarray:
        """(H, W, 3) float32 points of the ROI in the rectified left optical
        frame (NaN where there is no depth), computed on request."""
        if "organized_cloud" not in self._cache:
            assert self._rectifier is not None, "rigs without a calibration have no metric cloud"
            r = self._rectifier.rectification
            x, y, _, _ = self.roi
            self._cache["organized_cloud"] = organized_cloud(
                self.depth_roi, r.fx, r.fy, r.cx - x, r.cy - y
            )
        return cast(np.ndarray, self._cache["organized_cloud"])

    def rectified(self) -> tuple[np.ndarray, np.ndarray]:
        """Both views fully rectified (computed on first request); rigs without
        a calibration (the panoramic pair) give their raw views."""
        if "rectified" not in self._cache:
            assert self.raw is not None
            self._cache["rectified"] = (
                self._rectifier.rectify(*self.raw) if self._rectifier is not None else self.raw
            )
        return cast(tuple[np.ndarray, np.ndarray], self._cache["rectified"])


class Pipeline:
    def __init__(
        self,
        calibration: StereoCalibration | Callable[[tuple[int, int]], StereoCalibration],
        matcher: MatcherParams | None = None,
        roi: Roi | str | None = None,
        scan: ScanParams | None = None,
        *,
        frame_prefix: str = "stereo",
        alpha: float = 0.0,
        range_curve: RangeCurve | None = None,
        adaptive: AdaptiveRange | None = None,
        cores: int | None = None,
        share: CoreShare | None = None,
        obstacles: ObstacleParams | None = None,
    ) -> None:
        """``calibration`` may be a loader called with the image size of the
        first pair, for files that do not record it; ``roi="uav"`` is the UAV
        rig's band of rows for whatever size the images turn out to be;
        ``cores`` is how many cores the matcher may use at once (all by
        default), ``share`` the cores it competes for with other matchers
        (:class:`depth.matcher.Matcher`); with ``obstacles`` each result
        carries its cloud and obstacles (clustering costs about 10 ms a
        752x240 frame with ``clustering: grid`` and 0.1-0.5 s with ``cloud``;
        a running rig does it in a thread of its own instead)."""
        self.matcher_params = matcher or MatcherParams()
        self.scan = scan or ScanParams()
        self.range_curve = range_curve
        self.alpha = alpha
        self.obstacle_params = obstacles
        self.frame_h = f"{frame_prefix}_scan_horizontal"
        self.frame_v = f"{frame_prefix}_scan_vertical"
        self._roi_spec = roi
        self.roi: Roi | None = None if isinstance(roi, str) else roi
        self.matcher = Matcher(self.matcher_params, self.roi, cores=cores, share=share)
        m = self.matcher_params
        if adaptive is None and m.adaptive:
            adaptive = AdaptiveRange(m.min_disparity, m.adaptive_min, m.num_disparities)
        self.adaptive = adaptive
        self._loader = None if isinstance(calibration, StereoCalibration) else calibration
        self.rectifier: Rectifier | None = None
        if isinstance(calibration, StereoCalibration):
            self._set_calibration(calibration)

    def _set_calibration(self, calibration: StereoCalibration) -> None:
        self.rectifier = Rectifier(calibration, self.alpha)
        if self._roi_spec == "uav":
            self.roi = uav_roi(*calibration.image_size)
            self.matcher.roi = self.roi

    @property
    def rect(self) -> Rectification:
        if self.rectifier is None:
            raise RuntimeError("the calibration is loaded with the first pair")
        return self.rectifier.rectification

    @classmethod
    def from_files(
        cls,
        calib_path: Path | str,
        matcher: MatcherParams | None = None,
        roi: Roi | str | None = "uav",
        scan: ScanParams | None = None,
        *,
        obstacles: ObstacleParams | bool | None = None,
        **kwargs: Any,
    ) -> Pipeline:
        """A pipeline for a calibration file (any format rigsync reads; when the
        file has no image size it is taken from the first pair). Left out: the
        UAV rig's parameters (SGBM 3+64, block 5, ROI Rect(0,120,752,240)).
        ``obstacles``: the parameters to find obstacles with, True for the
        defaults, None or False for none. A rig config's parameters come through
        :func:`rigsync.rig.pipelines.pipeline_from_files`."""
        if obstacles is True:
            obstacles = ObstacleParams()
        return cls(
            lazy_calibration(calib_path),
            matcher if matcher is not None else MatcherParams(**matcher_preset("uav")),
            roi,
            scan if scan is not None else ScanParams(),
            obstacles=obstacles or None,
            **kwargs,
        )

    def process(self, left: np.ndarray, right: np.ndarray, stamp_ns: int = 0) -> Result:
        t = [time.perf_counter()]
        if self.rectifier is None:
            assert self._loader is not None
            self._set_calibration(self._loader((left.shape[1], left.shape[0])))
        rectifier = self.rectifier
        assert rectifier is not None
        h, w = left.shape[:2]
        x, y, rw, rh = self.roi if self.roi is not None else (0, 0, w, h)
        l_band, r_band = rectifier.rectify(left, right, rows=(y, y + rh))
        t.append(time.perf_counter())
        if self.adaptive is not None:
            self.matcher.set_num_disparities(self.adaptive.current)
        band, blind, contrast = match_checked(self.matcher, l_band, r_band, x, x + rw)
        if self.adaptive is not None:
            self.adaptive.update(band)
        t.append(time.perf_counter())
        r = rectifier.rectification
        if self.range_curve is not None:  # uncalibrated rigs: the fitted curve
            z_raw = self.range_curve.range_m(band).astype(np.float32)
        else:
            z_raw = disparity_to_depth(
                band, r.fx, r.baseline_m, r.doffs, min_disparity=self.matcher_params.min_disparity
            )
        z = clamp_range(z_raw, self.scan.range_min, self.scan.range_max)
        t.append(time.perf_counter())
        # the scans classify what lies outside the range limits, so they get the
        # unclamped depth; ROI-relative coordinates keep them on the band
        band_roi = (0, 0, rw, rh)
        hor = horizontal_scan(z_raw, r.fx, r.cx - x, band_roi, self.scan, stamp_ns, self.frame_h)
        ver = vertical_scan(z_raw, r.fy, r.cy - y, band_roi, self.scan, stamp_ns, self.frame_v)
        t.append(time.perf_counter())
        stages: tuple[str, ...] = ("rectify", "match", "depth", "scans")
        cloud = found = None
        if self.obstacle_params is not None:
            p = self.obstacle_params
            cloud = flat_cloud(z, r.fx, r.fy, r.cx - x, r.cy - y, fraction=p.downsample_fraction)
            found = (
                find_obstacles(cloud, p)  # the same cloud obstacles_from_depth would make
                if p.clustering == "cloud"
                else obstacles_from_depth(z, r.fx, r.fy, r.cx - x, r.cy - y, p)
            )
            t.append(time.perf_counter())
            stages += ("obstacles",)
        timings = stage_timings(stages, t)
        return Result(
            stamp_ns,
            band,
            z,
            (x, y, rw, rh),
            (w, h),
            hor,
            ver,
            timings,
            self.matcher.num_disparities,
            cloud=cloud,
            obstacles=found,
            blind=blind,
            contrast=contrast,
            raw=(left, right),
            _rectifier=rectifier,
        )

    def close(self) -> None:
        """Shut the matcher's strip threads down; a closed pipeline refuses pairs."""
        self.matcher.close()

    def __enter__(self) -> Pipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def match_checked(
    matcher: Matcher, left: np.ndarray, right: np.ndarray, x0: int, x1: int
) -> tuple[np.ndarray, str | None, tuple[float, float] | None]:
    """``matcher.compute_band`` with the blindness check: (disparity, the
    reason the pair is blind or None, each view's mean local contrast over
    columns ``[x0, x1)``, None when the checks are off). A blind pair's
    disparity is all NaN, so nothing downstream (depth, scans, cloud,
    obstacles) can take it for a surface."""
    p = matcher.params
    lc = contrast = None
    if p.min_contrast != 0 or p.blind_contrast > 0:
        lc = matcher.contrast(left[:, x0:x1])
        rc = matcher.contrast(right[:, x0:x1])
        contrast = (view_contrast(lc), view_contrast(rc))
    band = matcher.compute_band(left, right, x0, x1, contrast=lc)
    valid = float(np.count_nonzero(band == band)) / max(band.size, 1)  # NaN != NaN
    blind = blind_reason(contrast, valid, p)
    if blind is not None:
        band[...] = np.nan
    return band, blind, contrast


def stage_timings(names: tuple[str, ...], marks: list[float]) -> dict[str, float]:
    """Milliseconds between successive ``perf_counter`` marks, named, plus the total."""
    timings = {n: (b - a) * 1e3 for n, a, b in zip(names, marks, marks[1:], strict=False)}
    timings["total"] = (marks[-1] - marks[0]) * 1e3
    return timings


def lazy_calibration(
    calib_path: Path | str,
) -> StereoCalibration | Callable[[tuple[int, int]], StereoCalibration]:
    """The calibration of a file, or, for a file that states no image size,
    a loader the pipeline calls with the first pair's size. Files that state
    their size are checked now, not at the first pair."""
    try:
        return load_any(calib_path)
    except ValueError as exc:
        if "image size" not in str(exc):
            raise
    return lambda size: load_any(calib_path, image_size=size)


def nearest(scan: LaserScan) -> tuple[float, float] | None:
    """(range m, bearing deg) of the nearest finite return of a scan."""
    finite = np.isfinite(scan.ranges)
    if not finite.any():
        return None
    i = int(np.argmin(np.where(finite, scan.ranges, np.inf)))
    return float(scan.ranges[i]), math.degrees(scan.angle_min + i * scan.angle_increment)
