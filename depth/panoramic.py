"""Depth from a catadioptric panoramic pair: two equirectangular cameras
mounted one above the other (``layout="stacked"``, the source rig) or side by
side on a horizontal baseline (``layout="side_by_side"``: the front half of
the panorama and the back half, where the cameras swap sides, are matched as
two pairs and their disparities joined again).

Their disparity is vertical, so both frames are rotated 90° (counter-
clockwise: the upper camera becomes the matcher's left view and disparities
come out positive) to make it horizontal, matched with SGBM, and the
disparity rotated back. There are no intrinsics: range comes from a fitted
disparity -> range curve (:mod:`calibration.range_curve`), and an optional
pair of row homographies (:func:`calibration.autorect.row_homographies`,
estimated on the rotated views) straightens the pair first. The horizontal
scan covers the full circle: the azimuth of a column is linear in it, 0 at
the centre column, positive to the left. Blind pairs are flagged and give no
depth, as in :class:`depth.pipeline.Pipeline`.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
from rigsync.calibration.range_curve import RangeCurve

from .cores import CoreShare
from .depth import clamp_range
from .matcher import Matcher
from .params import MatcherParams, ScanParams, matcher_preset
from .pipeline import Result, match_checked, stage_timings
from .scans import LaserScan, _band, reduce_band


def _cuts(width: int) -> tuple[int, int]:
    """Columns where the front half starts and ends: the middle half of the
    panorama (azimuth -90°..+90° around the centre column)."""
    q = width // 4
    return q, q + width // 2


def front_back_halves(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The front half (a view of the middle columns) and the back half (the
    right quarter followed by the left one: a copy, continuous across the
    panorama's seam) of an equirectangular image or disparity map."""
    a, b = _cuts(image.shape[1])
    return image[:, a:b], np.concatenate((image[:, b:], image[:, :a]), axis=1)


def join_halves(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """The panorama :func:`front_back_halves` cut ``front`` and ``back`` from."""
    if front.shape[0] != back.shape[0] or front.shape[2:] != back.shape[2:]:
        raise ValueError(
            f"front and back halves must have the same rows and channels, got "
            f"{front.shape} and {back.shape}"
        )
    width = front.shape[1] + back.shape[1]
    a, b = _cuts(width)
    if front.shape[1] != b - a:
        raise ValueError(
            f"a front half of a {width}-wide panorama is {b - a} columns wide, "
            f"got {front.shape[1]} (back {back.shape[1]})"
        )
    out = np.empty((front.shape[0], width, *front.shape[2:]), front.dtype)
    out[:, a:b] = front
    out[:, b:] = back[:, : width - b]
    out[:, :a] = back[:, width - b :]
    return out


def side_by_side_views(
    left: np.ndarray, right: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The two matcher pairs (left view, right view) of a side-by-side mount:
    the front halves as mounted, the back halves with the cameras swapped
    (looking back, the ``right`` camera is on the viewer's left). Their
    disparity maps go back together with :func:`join_halves`."""
    lf, lb = front_back_halves(left)
    rf, rb = front_back_halves(right)
    return (lf, rf), (rb, lb)


def rotate_in(image: np.ndarray) -> np.ndarray:
    return cv2.rotate(image, cv2.ROTATE_90_COUNTERCLOCKWISE)


def rotate_out(image: np.ndarray) -> np.ndarray:
    return cv2.rotate(image, cv2.ROTATE_90_CLOCKWISE)


LAYOUTS = ("stacked", "side_by_side")


class PanoramicPipeline:
    def __init__(
        self,
        range_curve: RangeCurve,
        matcher: MatcherParams | None = None,
        scan: ScanParams | None = None,
        *,
        homographies: tuple[np.ndarray, np.ndarray] | None = None,
        vfov_deg: float = 60.0,
        frame_prefix: str = "panoramic",
        cores: int | None = None,
        share: CoreShare | None = None,
        layout: str = "stacked",
    ) -> None:
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        if layout != "stacked" and homographies is not None:
            raise ValueError("homographies straighten a stacked pair's rotated views only")
        self.layout = layout
        self.range_curve = range_curve
        self.matcher_params = matcher or MatcherParams(**matcher_preset("panoramic"))
        self.scan = scan or ScanParams(hor_angle_deg=179.999, ver_angle_deg=vfov_deg * 0.999)
        self.matcher = Matcher(self.matcher_params, cores=cores, share=share)
        self.homographies = homographies
        self.vfov_deg = vfov_deg
        self.frame_h = f"{frame_prefix}_scan_horizontal"
        self.frame_v = f"{frame_prefix}_scan_vertical"

    def process(self, top: np.ndarray, bottom: np.ndarray, stamp_ns: int = 0) -> Result:
        t = [time.perf_counter()]
        h, w = top.shape[:2]
        if self.layout == "side_by_side":  # ``top`` is the left camera, ``bottom`` the right
            (fl, fr), (bl, br) = side_by_side_views(top, bottom)
            t.append(time.perf_counter())
            front, blind, contrast = match_checked(self.matcher, fl, fr, 0, fl.shape[1])
            back, blind_back, _ = match_checked(self.matcher, bl, br, 0, bl.shape[1])
            blind = blind or blind_back
            disparity = join_halves(front, back)
        else:
            a, b = rotate_in(top), rotate_in(bottom)
            if self.homographies is not None:
                size = (a.shape[1], a.shape[0])
                a = cv2.warpPerspective(a, self.homographies[0], size, flags=cv2.INTER_LINEAR)
                b = cv2.warpPerspective(b, self.homographies[1], size, flags=cv2.INTER_LINEAR)
            t.append(time.perf_counter())
            band, blind, contrast = match_checked(self.matcher, a, b, 0, a.shape[1])
            disparity = rotate_out(band)
        t.append(time.perf_counter())
        z_raw = self.range_curve.range_m(disparity).astype(np.float32)
        z = clamp_range(z_raw, self.scan.range_min, self.scan.range_max)
        t.append(time.perf_counter())
        hor = self._scan(z_raw, axis=1, stamp_ns=stamp_ns)
        ver = self._scan(z_raw, axis=0, stamp_ns=stamp_ns)
        t.append(time.perf_counter())
        timings = stage_timings(("rotate", "match", "depth", "scans"), t)
        return Result(
            stamp_ns,
            disparity,
            z,
            (0, 0, w, h),
            (w, h),
            hor,
            ver,
            timings,
            self.matcher.num_disparities,
            blind=blind,
            contrast=contrast,
            raw=(top, bottom),
        )

    def close(self) -> None:
        """Shut the matcher's strip threads down; a closed pipeline refuses pairs."""
        self.matcher.close()

    def __enter__(self) -> PanoramicPipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _scan(self, z: np.ndarray, *, axis: int, stamp_ns: int) -> LaserScan:
        """Horizontal (axis 1): the full circle from rows around the middle;
        vertical (axis 0): the elevation range from columns around the centre."""
        h, w = z.shape
        if axis == 1:
            band = z[_band(h // 2, self.scan.num_lines_h, h), :]
            step = 2 * math.pi / w
            # column u has azimuth (w/2 - 0.5 - u)·step: ranges run from the right (-pi)
            ranges = reduce_band(band, self.scan)[::-1]
            a_min = -(w / 2 - 0.5) * step
            frame = self.frame_h
        else:
            band = z[:, _band(w // 2, self.scan.num_lines_v, w)].T
            step = math.radians(self.vfov_deg) / h
            ranges = reduce_band(band, self.scan)[::-1]
            a_min = -(h / 2 - 0.5) * step
            frame = self.frame_v
        return LaserScan(
            stamp_ns,
            frame,
            a_min,
            a_min + (len(ranges) - 1) * step,
            step,
            0.0,
            self.scan.scan_time_s,
            self.scan.range_min,
            self.scan.range_max,
            ranges.astype(np.float32),
        )
