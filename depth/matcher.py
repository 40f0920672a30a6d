"""Disparity from a rectified pair: StereoSGBM or StereoBM, on a region of interest.

OpenCV returns 16x fixed-point disparities with ``(min_disparity - 1) * 16``
for "no match". Here disparities are float32 pixels with NaN where there is
no match, so an invalid pixel can never pass for a zero disparity; pixels of
the left view without texture (:mod:`depth.texture`) are no match either.

A matcher that splits rows into strips owns a thread pool: ``close()`` it
(or use it as a context manager); a finalizer shuts the pool down if the
matcher is dropped unclosed.
"""

from __future__ import annotations

import itertools
import os
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import TracebackType

import cv2
import numpy as np

from .cores import CoreShare
from .params import MatcherParams, single_threaded
from .prefilter import apply_prefilter
from .refine import fill_rows, left_right_check, untextured
from .texture import contrast_window, local_contrast

_MODES = {
    "sgbm": cv2.StereoSGBM_MODE_SGBM,
    "hh": cv2.StereoSGBM_MODE_HH,
    "3way": cv2.StereoSGBM_MODE_SGBM_3WAY,
    "hh4": cv2.StereoSGBM_MODE_HH4,
}

Roi = tuple[int, int, int, int]  # x, y, w, h

_pool_ids = itertools.count(1)


def create_matcher(p: MatcherParams, *, speckle: bool = True) -> cv2.StereoMatcher:
    """The OpenCV matcher for ``p``; ``speckle=False`` leaves speckle filtering
    to the caller (strips are filtered together, once merged)."""
    if p.algorithm == "bm":
        bm = cv2.StereoBM.create(numDisparities=p.num_disparities, blockSize=p.block_size)
        bm.setMinDisparity(p.min_disparity)
        bm.setPreFilterType(
            cv2.StereoBM_PREFILTER_XSOBEL
            if p.pre_filter_type == "xsobel"
            else cv2.StereoBM_PREFILTER_NORMALIZED_RESPONSE
        )
        bm.setPreFilterSize(p.pre_filter_size)
        bm.setPreFilterCap(min(p.pre_filter_cap, 63))
        bm.setTextureThreshold(p.texture_threshold)
        bm.setUniquenessRatio(p.uniqueness_ratio)
        bm.setSpeckleWindowSize(p.speckle_window_size if speckle else 0)
        bm.setSpeckleRange(p.speckle_range)
        bm.setDisp12MaxDiff(p.disp12_max_diff)
        return bm
    return cv2.StereoSGBM.create(
        minDisparity=p.min_disparity,
        numDisparities=p.num_disparities,
        blockSize=p.block_size,
        P1=p.p1_value,
        P2=p.p2_value,
        disp12MaxDiff=p.disp12_max_diff,
        preFilterCap=p.pre_filter_cap,
        uniquenessRatio=p.uniqueness_ratio,
        speckleWindowSize=p.speckle_window_size if speckle else 0,
        speckleRange=p.speckle_range,
        mode=_MODES[p.mode],
    )


@dataclass(frozen=True)
class Strip:
    """Rows ``[start, stop)`` go into OpenCV; rows ``[out_start, out_stop)`` of
    the band are kept from its result."""

    start: int
    stop: int
    out_start: int
    out_stop: int


def plan_strips(rows: int, strips: int, p: MatcherParams) -> list[Strip]:
    """Split ``rows`` rows into at most ``strips`` strips of equal work.

    Why this is exact enough: in mode sgbm (one pass, top to bottom) a row
    depends only on the rows above it plus half a block, the 3x3 prefilter
    and the 3x3 median below, so the first strip is exact and each later one
    starts ``strip_overlap`` rows early, by which the path costs from above
    have settled (on the sim scenes, 16 rows leave about 60 of 180k pixels
    1/8 px off and 32 rows a few 1/16 px off; from 48, the default, the result
    is the one-strip result). Mode hh also runs bottom to top, so strips
    overlap on both sides. Fewer strips are used when a strip would keep
    fewer rows than it recomputes."""
    tail = p.block_size // 2 + 2  # half a block, the prefilter's and the median's rows
    before = p.strip_overlap + tail
    after = tail + (p.strip_overlap if p.mode == "hh" else 0)
    for n in range(max(1, strips), 0, -1):
        work = (rows + (n - 1) * (before + after)) / n  # input rows per strip
        keep = [work - (before if i else 0) - (after if i < n - 1 else 0) for i in range(n)]
        if n == 1 or min(keep) >= before + after:
            break
    bounds = [round(float(b)) for b in np.cumsum([0.0, *keep])]
    bounds[-1] = rows
    return [
        Strip(a - before if i else 0, b + after if i < n - 1 else rows, a, b)
        for i, (a, b) in enumerate(itertools.pairwise(bounds))
    ]


class Matcher:
    """A configured matcher that fills a full-size disparity image from a ROI.

    The left edge: OpenCV leaves the first ``min_disparity + num_disparities``
    columns of its input without a disparity, since their right-view partner
    could lie outside the image. On the UAV rig that is 67 of 752 columns,
    the leftmost 7.5° of an 84° scan, where an obstacle would be invisible.
    With ``left_edge: pad`` the views are extended on the left (by real
    pixels left of the ROI where there are any, else by replicating the
    border) before matching and cropped after, so those columns get a
    disparity whenever their partner's block is inside the image
    (d <= column - block_size // 2); a disparity that would reach into the
    padding is discarded.

    Strips: OpenCV matches SGBM modes sgbm and hh in one thread, so the rows
    are split into ``strips`` strips (``auto``: one per core, or per free
    core of a :class:`depth.cores.CoreShare`) matched at once,
    each by its own OpenCV matcher (OpenCV releases the GIL); speckles are
    filtered once over the merged result, as OpenCV would. The strips run on
    a pool of ``strips - 1`` threads named ``thread_name_prefix``, made at
    the first split match and shut down by :meth:`close`.

    Refinement (:mod:`depth.refine`): a left-right check on the mirrored
    pair (``lr_check``), a texture gate (pixels of the left view whose block
    has no texture beyond its noise, or, with ``min_contrast`` set, a local
    contrast below it, get no disparity) and row hole filling
    (``fill_gap``). The texture is measured on the views as they came, since a pre-filter
    (``prefilter``, :mod:`depth.prefilter`, applied to the matched columns
    just before matching) can stretch sensor noise into apparent texture.
    """

    def __init__(
        self,
        params: MatcherParams,
        roi: Roi | None = None,
        *,
        cores: int | None = None,
        share: CoreShare | None = None,
    ) -> None:
        """``cores``: how many cores ``strips: auto`` may use (default: all, or
        the share's total). With ``share`` (:mod:`depth.cores`), ``auto``
        strips are the cores free when each match starts, up to that many:
        a pair matched alone gets every core, pairs matched at once split
        them. An explicit strip count is kept as it is."""
        self.params = params
        self.roi = roi
        self.num_disparities = params.num_disparities
        self._share: CoreShare | None = None
        if params.strips == "auto":
            if cores is None:
                cores = share.total if share is not None else (os.cpu_count() or 1)
            if single_threaded(params.algorithm, params.mode):
                self.strips = max(1, cores)
                self._share = share
            else:
                self.strips = 1
        else:
            self.strips = params.strips
        self.last_strips = 0  # the strips of the latest match (0: none yet)
        self._matcher = create_matcher(params)
        self._strip_matchers: list[cv2.StereoMatcher] = []
        self._pool: ThreadPoolExecutor | None = None
        self._finalizer: weakref.finalize | None = None
        self._closed = False
        self.thread_name_prefix = f"rigsync-strip-{next(_pool_ids)}"

    def close(self) -> None:
        """Shut the strip pool down and wait for its threads; a closed matcher
        refuses to match. Twice is fine."""
        self._closed = True
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Matcher:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(
                self.strips - 1, thread_name_prefix=self.thread_name_prefix
            )
            # the pool's own method, not one of self's: the finalizer must not
            # keep the matcher alive; it may run in any thread, so it does not wait
            self._finalizer = weakref.finalize(self, self._pool.shutdown, wait=False)
        return self._pool

    def set_num_disparities(self, n: int) -> None:
        """Change the search range in place (adaptive range); cheap in OpenCV."""
        if n != self.num_disparities:
            for m in (self._matcher, *self._strip_matchers):
                m.setNumDisparities(n)
            self.num_disparities = n

    @property
    def reach(self) -> int:
        """How far left of a pixel its partner may lie: the band a view is padded by."""
        return max(0, self.params.min_disparity + self.num_disparities)

    @property
    def pad(self) -> int:
        return self.reach if self.params.left_edge == "pad" else 0

    def contrast(self, band: np.ndarray) -> np.ndarray:
        """The local contrast :meth:`compute_band` masks with, of a band's columns."""
        return local_contrast(band, contrast_window(self.params))

    def compute_band(
        self,
        left: np.ndarray,
        right: np.ndarray,
        x0: int,
        x1: int,
        *,
        contrast: np.ndarray | None = None,
    ) -> np.ndarray:
        """Disparity (float32 px, NaN = none) of columns ``[x0, x1)`` of two
        rectified bands of rows (full image width). ``contrast``: the local
        contrast of ``left[:, x0:x1]`` (:meth:`contrast`), when the caller has
        it already; otherwise it is computed here (unless the gate is off)."""
        if self._closed:
            raise RuntimeError("matcher is closed")
        pad = self.pad
        start = max(0, x0 - pad)
        real = x0 - start  # real pixels available left of the ROI
        extra = pad - real
        lv, rv = apply_prefilter(self.params.prefilter, left[:, start:x1], right[:, start:x1])
        if self.params.algorithm == "bm" and lv.ndim == 3:
            lv = cv2.cvtColor(lv, cv2.COLOR_BGR2GRAY)
            rv = cv2.cvtColor(rv, cv2.COLOR_BGR2GRAY)
        if extra > 0:
            lv = cv2.copyMakeBorder(lv, 0, 0, extra, 0, cv2.BORDER_REPLICATE)
            rv = cv2.copyMakeBorder(rv, 0, 0, extra, 0, cv2.BORDER_REPLICATE)
        p = self.params
        disp = fixed_to_float(self._compute_fixed(lv, rv), p.min_disparity)[:, pad:]
        if extra > 0:
            # the partner must lie inside the real image, with its whole block
            reach = np.arange(x1 - x0, dtype=np.float32) + real - p.block_size // 2
            with np.errstate(invalid="ignore"):
                disp[disp > reach[None, :]] = np.nan
        if p.lr_check:
            left_right_check(disp, self._right_disparity(lv, rv)[:, pad:], p.lr_tolerance)
        gate = self._untextured(left[:, x0:x1], contrast)
        if gate is not None:
            disp[gate] = np.nan
        if p.fill_gap > 0:
            fill_rows(disp, p.fill_gap, x0, p.block_size)
            if gate is not None:  # a fill reaches no pixel the gate took
                disp[gate] = np.nan
        return disp

    def _right_disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """The right view's disparity (float px) of two matcher inputs: the
        mirrored pair matched, padded on the mirrored left (the right edge)
        whatever ``left_edge`` says, so the right view's edge has a disparity
        to check the left view's against."""
        pad = self.reach
        ml, mr = right[:, ::-1], left[:, ::-1]
        if pad:
            ml = cv2.copyMakeBorder(ml, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
            mr = cv2.copyMakeBorder(mr, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        else:
            ml, mr = ml.copy(), mr.copy()
        raw = self._compute_fixed(ml, mr)[:, pad:]
        return fixed_to_float(raw, self.params.min_disparity)[:, ::-1]

    def _untextured(self, band: np.ndarray, contrast: np.ndarray | None) -> np.ndarray | None:
        """The texture gate's mask of a band's columns, None when it is off."""
        p = self.params
        if p.min_contrast == 0:
            return None
        if contrast is None:
            contrast = self.contrast(band)
        if p.min_contrast is not None:
            return contrast < np.float32(p.min_contrast)
        return untextured(band, contrast, contrast_window(p), p.noise_factor)

    def _compute_fixed(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """OpenCV's 16x fixed-point disparity of two views, strip by strip."""
        if self._share is None or self.strips == 1:
            return self._compute_strips(left, right, self.strips)
        with self._share.cores(self.strips) as n:
            return self._compute_strips(left, right, n)

    def _compute_strips(self, left: np.ndarray, right: np.ndarray, strips: int) -> np.ndarray:
        plan = plan_strips(left.shape[0], strips, self.params)
        self.last_strips = len(plan)
        if len(plan) == 1:
            return self._matcher.compute(left, right)
        while len(self._strip_matchers) < len(plan):
            m = create_matcher(self.params, speckle=False)
            m.setNumDisparities(self.num_disparities)
            self._strip_matchers.append(m)
        pool = self._executor()

        def rows(s: Strip) -> tuple[np.ndarray, np.ndarray]:
            return left[s.start : s.stop], right[s.start : s.stop]

        first, *rest = zip(self._strip_matchers, plan, strict=False)
        jobs = [pool.submit(m.compute, *rows(s)) for m, s in rest]
        parts = [first[0].compute(*rows(first[1])), *(j.result() for j in jobs)]
        out = np.empty(left.shape[:2], dtype=np.int16)
        for s, part in zip(plan, parts, strict=True):
            out[s.out_start : s.out_stop] = part[s.out_start - s.start : s.out_stop - s.start]
        p = self.params
        if p.speckle_window_size > 0:
            cv2.filterSpeckles(
                out, (p.min_disparity - 1) * 16, p.speckle_window_size, 16 * p.speckle_range
            )
        return out

    def compute(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Disparity in pixels (float32, NaN = no match), the size of ``left``;
        outside the ROI everything is NaN."""
        h, w = left.shape[:2]
        x, y, rw, rh = self.roi if self.roi is not None else (0, 0, w, h)
        out = np.full((h, w), np.nan, dtype=np.float32)
        out[y : y + rh, x : x + rw] = self.compute_band(
            left[y : y + rh], right[y : y + rh], x, x + rw
        )
        return out


def fixed_to_float(raw: np.ndarray, min_disparity: int) -> np.ndarray:
    """OpenCV's 16x fixed-point disparity to float pixels, NaN where unmatched."""
    disp = raw.astype(np.float32) * np.float32(1.0 / 16.0)
    disp[raw < min_disparity * 16] = np.nan
    return disp
