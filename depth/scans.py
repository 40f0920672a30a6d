"""Depth image to laser scans, the way a navigation stack wants them.

The horizontal scan takes ``num_lines_h`` rows centred on the middle row of
the ROI, the vertical scan ``num_lines_v`` columns centred on its middle
column. Each column (row) of the band is reduced to one range: ``mode`` (the
most frequent depth, in bins of ``mode_bin_m``, ties to the nearer: the UAV
design), ``min`` (the nearest valid return, as ROS depthimage_to_laserscan)
or ``median``.

Frames (REP 103). The depth image is in the rectified left optical frame
(x right, y down, z forward). A LaserScan's angles are counter-clockwise
about its frame's +z with 0 along +x, so:

* the horizontal scan is in a frame with x forward, y left, z up: angle 0 on
  the optical axis, positive to the left, ``atan((cx - u) / fx)``; its ranges
  lie in the scan plane, ``sqrt(x² + z²)``;
* the vertical scan is in a frame with x forward, y up, z right: angle 0 on
  the axis, positive up, ``atan((cy - v) / fy)``; ranges ``sqrt(y² + z²)``.

Ranges follow REP 117: finite inside [range_min, range_max]; -inf when the
only returns were too close, +inf when they were all too far, NaN when there
was no valid measurement at all (no texture, no match, a blind pair): +inf
says "seen, and nothing in range", which only a measurement can say. Bins
are ``1/f`` radians wide (one pixel on the axis), the widest a pixel gets,
so no bin inside the field is left empty.

The message. :class:`LaserScan` is what the pipeline computes with (ranges
as a numpy array, REP 117 values inside); :class:`LaserScanMessage` is its
JSON form, ``LaserScan.to_dict()``, as a pydantic model: the one definition
of the LaserScan message, to use as an API response model and JSON schema.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, Field

from .params import ScanParams

Roi = tuple[int, int, int, int]


def _finite_or_none(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values.tolist()]


class Stamp(BaseModel):
    """builtin_interfaces/Time."""

    sec: int
    nanosec: int = Field(ge=0, lt=1_000_000_000)


class Header(BaseModel):
    """std_msgs/Header."""

    stamp: Stamp
    frame_id: str


class LaserScanMessage(BaseModel):
    """sensor_msgs/LaserScan in JSON. Inside rigsync ranges follow REP 117
    (-inf too close, +inf nothing in range, NaN invalid); JSON has no
    non-finite numbers, so each of those is ``null`` here."""

    header: Header
    angle_min: float = Field(description="radians, first ray (rightmost / lowest)")
    angle_max: float = Field(description="radians, last ray (leftmost / highest)")
    angle_increment: float = Field(description="radians between rays")
    time_increment: float = Field(description="seconds between rays")
    scan_time: float = Field(description="seconds between scans")
    range_min: float = Field(description="metres")
    range_max: float = Field(description="metres")
    ranges: list[float | None] = Field(description="metres; null: too close, too far or invalid")
    intensities: list[float | None]


@dataclass
class LaserScan:
    """The fields of sensor_msgs/LaserScan."""

    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    intensities: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def range_at(self, angle_rad: float) -> float:
        """The range of the bin holding ``angle_rad``."""
        i = round((angle_rad - self.angle_min) / self.angle_increment)
        return float(self.ranges[i]) if 0 <= i < len(self.ranges) else math.nan

    def to_dict(self) -> dict[str, object]:
        """JSON-ready, non-finite ranges as null: the fields of
        :class:`LaserScanMessage` (built directly, without validation, since
        this runs for every scan served)."""
        sec, nsec = divmod(self.stamp_ns, 1_000_000_000)
        return {
            "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": self.frame_id},
            "angle_min": self.angle_min,
            "angle_max": self.angle_max,
            "angle_increment": self.angle_increment,
            "time_increment": self.time_increment,
            "scan_time": self.scan_time,
            "range_min": self.range_min,
            "range_max": self.range_max,
            "ranges": _finite_or_none(self.ranges),
            "intensities": _finite_or_none(self.intensities),
        }

    def to_message(self) -> LaserScanMessage:
        """The validated message."""
        return LaserScanMessage.model_validate(self.to_dict())


def reduce_band(ranges: np.ndarray, params: ScanParams) -> np.ndarray:
    """One range per column of ``ranges`` (rows, cols), REP 117 for the rest."""
    lo, hi = params.range_min, params.range_max
    with np.errstate(invalid="ignore"):
        valid = (ranges >= lo) & (ranges <= hi)
        too_close = ranges < lo
        too_far = ranges > hi
    any_valid = valid.any(axis=0)
    masked = np.where(valid, ranges, np.nan)
    if params.reducer == "min":
        out = np.min(np.where(valid, ranges, np.inf), axis=0)
    elif params.reducer == "median":
        out = np.full(ranges.shape[1], np.nan, dtype=np.float32)
        if any_valid.any():
            out[any_valid] = np.nanmedian(masked[:, any_valid], axis=0)
    else:
        out = _mode(masked, valid, params.mode_bin_m)
    out = out.astype(np.float32)
    out[~any_valid] = np.nan
    none_valid = ~any_valid
    out[none_valid & too_far.any(axis=0)] = np.inf
    out[none_valid & too_close.any(axis=0)] = -np.inf  # too close wins: it is the danger
    return out


def _mode(masked: np.ndarray, valid: np.ndarray, bin_m: float) -> np.ndarray:
    """Per column, the mean of the values in the most populated bin; ties go
    to the nearer bin. Vectorized over columns: each column is sorted, so a
    bin is a run of equal bin numbers and the mode is the longest run (the
    first of equal runs is the nearest)."""
    rows = masked.shape[0]
    values = np.sort(np.where(valid, masked, np.inf), axis=0)  # invalid sink to the end
    ok = np.isfinite(values)
    bins = np.where(ok, np.floor(np.where(ok, values, 0.0) / bin_m), -1.0)
    start = np.ones_like(ok)
    start[1:] = bins[1:] != bins[:-1]
    idx = np.arange(rows)[:, None]
    run_start = np.maximum.accumulate(np.where(start, idx, 0), axis=0)
    length = np.where(ok, idx - run_start + 1, 0)
    end = np.argmax(length, axis=0)  # first longest run: the nearest bin
    winner = np.take_along_axis(bins, end[None, :], axis=0)
    in_bin = ok & (bins == winner)
    n = in_bin.sum(axis=0)
    total = np.where(in_bin, values, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / n


def _bin_scan(
    angles: np.ndarray, band: np.ndarray, half_fov: float, increment: float, params: ScanParams
) -> tuple[float, float, np.ndarray]:
    """Equal angle bins over the field, each reduced over every pixel of the
    columns (rows) that fall into it: near the edge of a wide field one bin
    holds two or three columns, and reducing them together keeps the bin as
    robust as one in the middle."""
    a_min = -min(half_fov, float(-angles.min()))
    a_max = min(half_fov, float(angles.max()))
    n = math.floor((a_max - a_min) / increment + 1e-9) + 1
    idx = np.rint((angles - a_min) / increment).astype(np.int64)
    keep = np.flatnonzero((idx >= 0) & (idx < n))
    idx = idx[keep]
    counts = np.bincount(idx, minlength=n)
    k = max(int(counts.max()), 1)
    # (k, n) table of the columns in each bin, -1 where a bin has fewer than k
    order = np.argsort(idx, kind="stable")
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(idx.size) - first[idx[order]]
    table = np.full((k, n), -1, dtype=np.int64)
    table[slot, idx[order]] = keep[order]
    padded = np.concatenate([band, np.full((band.shape[0], 1), np.nan, band.dtype)], axis=1)
    gathered = padded[:, table]  # (rows, k, n); -1 picks the NaN column
    ranges = reduce_band(gathered.reshape(-1, n), params)
    return a_min, a_min + (n - 1) * increment, ranges


def _band(center: int, count: int, limit: int) -> slice:
    start = min(max(center - count // 2, 0), max(limit - count, 0))
    return slice(start, min(start + count, limit))


def _scan(
    depth: np.ndarray,
    f: float,
    c: float,
    roi: Roi | None,
    lines: int,
    fov_deg: float,
    params: ScanParams,
    stamp_ns: int,
    frame_id: str,
) -> LaserScan:
    """The one scan: ``lines`` rows around the ROI's middle row, one range per
    bin of columns, angle ``atan((c - u) / f)`` (positive towards small u).
    The vertical scan is this on the transposed image."""
    h, w = depth.shape
    x, y, rw, rh = roi if roi is not None else (0, 0, w, h)
    rows = _band(y + rh // 2, lines, h)
    cols = np.arange(x, x + rw)
    tan = (cols - c) / f
    band = depth[rows, x : x + rw] * np.sqrt(1.0 + tan * tan).astype(np.float32)[None, :]
    a_min, a_max, ranges = _bin_scan(
        np.arctan(-tan), band, math.radians(fov_deg) / 2, 1.0 / f, params
    )
    return LaserScan(
        stamp_ns,
        frame_id,
        a_min,
        a_max,
        1.0 / f,
        0.0,
        params.scan_time_s,
        params.range_min,
        params.range_max,
        ranges,
    )


def horizontal_scan(
    depth: np.ndarray,
    fx: float,
    cx: float,
    roi: Roi | None,
    params: ScanParams,
    stamp_ns: int,
    frame_id: str,
) -> LaserScan:
    """The horizontal scan of a depth image (metres, NaN = no data, *not*
    clamped to the range limits: the scan classifies what lies outside)."""
    return _scan(
        depth, fx, cx, roi, params.num_lines_h, params.hor_angle_deg, params, stamp_ns, frame_id
    )


def vertical_scan(
    depth: np.ndarray,
    fy: float,
    cy: float,
    roi: Roi | None,
    params: ScanParams,
    stamp_ns: int,
    frame_id: str,
) -> LaserScan:
    """The vertical scan: columns around the ROI's middle column, positive up
    (the horizontal scan of the transposed image, whose small u is up)."""
    t_roi = None if roi is None else (roi[1], roi[0], roi[3], roi[2])
    return _scan(
        depth.T, fy, cy, t_roi, params.num_lines_v, params.ver_angle_deg, params, stamp_ns, frame_id
    )
