"""The features of :mod:`rigsync.depth.odometry`: stereo matches on the
rectified rows, matches to a keyframe by descriptor, and their refinement to
a fraction of a pixel.

A detector places a corner anew in each image, to a pixel or so at its
coarser pyramid levels; depth from a disparity that is a pixel out is metres
out at range, and a pose from such corners wanders. So each stereo match's
right column is refined by matching the left feature's patch along its row,
and each keyframe match is moved onto the keyframe feature's own patch by
Lucas-Kanade: every 3-D point then belongs to the exact left pixel it was
seen at, and a landmark's observations in successive keyframes agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from .odometry import OdometryParams


def _sample(image: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """``image`` bilinearly at (xs, ys), each (m, ...): one remap of the grids
    flattened to a 2-D map, back in their shape."""
    m = len(xs)
    flat = cv2.remap(
        image,
        xs.reshape(m, -1).astype(np.float32),
        ys.reshape(m, -1).astype(np.float32),
        cv2.INTER_LINEAR,
    )
    return flat.reshape(xs.shape)


def gray(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


@dataclass
class Features:
    """The stereo features of one pair: left pixel, right column, 3-D point
    (rectified left camera frame) and left descriptor, matched rows only."""

    uv: np.ndarray  # (N, 2) left
    ur: np.ndarray  # (N,) right column
    xyz: np.ndarray  # (N, 3)
    desc: np.ndarray
    counts: dict[str, int]
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class FeatureMatcher:
    """Detection and matching for one :class:`OdometryParams`, with the
    rectified model's ``Q`` for triangulation."""

    def __init__(self, params: OdometryParams, Q: np.ndarray) -> None:
        self.params = params
        self.Q = np.asarray(Q, dtype=np.float64)
        if params.features == "orb":
            self._detector: cv2.Feature2D = cv2.ORB.create(
                nfeatures=params.n_features, fastThreshold=10
            )
            self._norm = cv2.NORM_HAMMING
        else:
            self._detector = cv2.SIFT.create(nfeatures=params.n_features)
            self._norm = cv2.NORM_L2
        self._matcher = cv2.BFMatcher(self._norm)

    def _detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        kps, desc = self._detector.detectAndCompute(gray(image), None)
        pts = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
        return pts, desc

    def stereo(self, left: np.ndarray, right: np.ndarray) -> Features:
        """Left-right matches on the rectified rows: |dy| <= max_row_diff_px,
        positive disparity, best descriptor (ratio test among the candidates
        on the row band), then the disparity refined to a fraction of a pixel
        by matching a patch along the row (the 3-D point then belongs to the
        left feature's exact position)."""
        p = self.params
        pl, dl = self._detect(left)
        pr, dr = self._detect(right)
        counts = {"left": len(pl), "right": len(pr), "stereo": 0}
        empty = Features(
            np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 32), np.uint8), counts
        )
        if dl is None or dr is None or len(pl) == 0 or len(pr) == 0:
            return empty
        pairs = self._matcher.knnMatch(dl, dr, k=2, mask=self._row_mask(pl, pr))
        li, ri, dist = [], [], []
        for m in pairs:
            if not m:
                continue
            best = m[0]
            if self._norm == cv2.NORM_HAMMING and best.distance > p.max_descriptor_distance:
                continue
            if len(m) > 1 and best.distance > p.ratio * m[1].distance:
                continue
            li.append(best.queryIdx)
            ri.append(best.trainIdx)
            dist.append(best.distance)
        if not li:
            return empty
        li_a, ri_a = np.array(li), np.array(ri)
        # one right feature for one left feature: the nearest descriptor keeps it
        order = np.argsort(dist, kind="stable")
        _, first = np.unique(ri_a[order], return_index=True)
        keep = np.sort(order[first])
        li_a, ri_a = li_a[keep], ri_a[keep]
        uv = pl[li_a]
        ur = self._refine_right(left, right, uv, pr[ri_a, 0])
        d = uv[:, 0] - ur
        ok = np.isfinite(ur) & (d >= p.min_disparity_px)
        xyz = self.triangulate(uv, d)
        ok &= (xyz[:, 2] > 0) & (xyz[:, 2] <= p.max_depth_m)
        counts["stereo"] = int(ok.sum())
        return Features(uv[ok], ur[ok], xyz[ok], dl[li_a][ok], counts)

    def _row_mask(self, pl: np.ndarray, pr: np.ndarray) -> np.ndarray:
        """(N_left, N_right) uint8: 1 where a right feature lies within
        max_row_diff_px of the left one's row, at a positive disparity. Only the
        band of right features on each row is looked at (sorted by row)."""
        p = self.params
        mask = np.zeros((len(pl), len(pr)), np.uint8)
        order = np.argsort(pr[:, 1], kind="stable")
        rows = pr[order, 1]
        lo = np.searchsorted(rows, pl[:, 1] - p.max_row_diff_px, side="left")
        hi = np.searchsorted(rows, pl[:, 1] + p.max_row_diff_px, side="right")
        # every (left, right in its band) at once: the bands laid end to end
        lengths = hi - lo
        left = np.repeat(np.arange(len(pl)), lengths)
        starts = np.repeat(lo - (np.cumsum(lengths) - lengths), lengths)
        right = order[starts + np.arange(len(left))]
        ahead = pl[left, 0] - pr[right, 0] >= p.min_disparity_px
        mask[left[ahead], right[ahead]] = 1
        return mask

    @staticmethod
    def _refine_right(
        left: np.ndarray, right: np.ndarray, uv: np.ndarray, ur: np.ndarray, r: int = 4
    ) -> np.ndarray:
        """Right columns refined by SSD of a (2r+1)^2 patch around the left point,
        searched +-2 px along the same row, with a parabola through the best three
        (NaN where the patch leaves the image or the best is at the search's end).
        All patches are sampled (bilinear) in one remap per view."""
        lf, rf = gray(left).astype(np.float32), gray(right).astype(np.float32)
        h, w = lf.shape
        search = 2
        n = len(uv)
        out = np.full(n, np.nan)
        if n == 0:
            return out
        x, y, xr = uv[:, 0], uv[:, 1], np.asarray(ur, np.float64)
        inside = (
            (x >= r + search + 1)
            & (x < w - r - search - 1)
            & (xr >= r + search + 1)
            & (xr < w - r - search - 1)
            & (y >= r + 1)
            & (y < h - r - 1)
        )
        if not inside.any():
            return out
        x, y, xr = x[inside], y[inside], xr[inside]
        d = np.arange(-r, r + 1, dtype=np.float64)
        ds = np.arange(-(r + search), r + search + 1, dtype=np.float64)
        side = len(d)
        # (m, side, side) left and (m, side, wide) right samples
        ly = (y[:, None, None] + d[None, :, None]) + 0 * d[None, None, :]
        lx = (x[:, None, None] + d[None, None, :]) + 0 * d[None, :, None]
        ry = (y[:, None, None] + d[None, :, None]) + 0 * ds[None, None, :]
        rx = (xr[:, None, None] + ds[None, None, :]) + 0 * d[None, :, None]
        m = len(x)
        lp = _sample(lf, lx, ly)
        rp = _sample(rf, rx, ry)
        cost = np.stack(
            [((rp[:, :, k : k + side] - lp) ** 2).sum(axis=(1, 2)) for k in range(2 * search + 1)],
            axis=1,
        )
        k = np.argmin(cost, axis=1)
        interior = (k > 0) & (k < 2 * search)
        kc = np.clip(k, 1, 2 * search - 1)
        rows = np.arange(m)
        a, b, c = cost[rows, kc - 1], cost[rows, kc], cost[rows, kc + 1]
        den = a - 2.0 * b + c
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(den > 0, 0.5 * (a - c) / den, 0.0)
        refined = np.where(interior, xr + (k - search) + frac, np.nan)
        out[np.flatnonzero(inside)] = refined
        return out

    def triangulate(self, uv: np.ndarray, disparity: np.ndarray) -> np.ndarray:
        """3-D points (rectified left frame) through Q: [X Y Z W] = Q [x y d 1]."""
        h = np.column_stack([uv, disparity, np.ones(len(uv))]) @ self.Q.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return h[:, :3] / h[:, 3:4]

    def temporal(self, ref: Features, cur: Features) -> tuple[np.ndarray, np.ndarray]:
        """Indices (ref, cur) of features matched by descriptor with the ratio
        test, each reference feature used once."""
        if len(ref.uv) < 2 or len(cur.uv) < 2:
            return np.zeros(0, int), np.zeros(0, int)
        pairs = self._matcher.knnMatch(cur.desc, ref.desc, k=2)
        ci, ri, dist = [], [], []
        p = self.params
        for m in pairs:
            if len(m) < 2:
                continue
            a, b = m
            if self._norm == cv2.NORM_HAMMING and a.distance > p.max_descriptor_distance:
                continue
            if a.distance > p.ratio * b.distance:
                continue
            ci.append(a.queryIdx)
            ri.append(a.trainIdx)
            dist.append(a.distance)
        if not ci:
            return np.zeros(0, int), np.zeros(0, int)
        ci_a, ri_a = np.array(ci), np.array(ri)
        order = np.argsort(dist, kind="stable")
        _, first = np.unique(ri_a[order], return_index=True)
        keep = order[first]
        return ri_a[keep], ci_a[keep]

    def track(
        self,
        kf_left: np.ndarray,
        kf_uv: np.ndarray,
        feats: Features,
        ri: np.ndarray,
        ci: np.ndarray,
        left: np.ndarray,
        right: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Descriptor matches moved onto the keyframe feature's exact image
        position by pyramidal Lucas-Kanade (seeded with the match), and the
        right column refined there. A detector places a corner anew in every
        image, to a pixel or so at its coarser scales; the patch it came from
        is found again to a tenth of one, so each landmark's observations in
        successive keyframes agree, which is what the bundle adjustment needs.
        Matches that LK moves by more than 2 px (a wrong match) are dropped."""
        cur = gray(left)
        p0 = kf_uv[ri].astype(np.float32).reshape(-1, 1, 2)
        init = feats.uv[ci].astype(np.float32).reshape(-1, 1, 2)
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            kf_left,
            cur,
            p0,
            init.copy(),
            winSize=(15, 15),
            maxLevel=2,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        uv = p1.reshape(-1, 2).astype(np.float64)
        moved = np.linalg.norm(uv - feats.uv[ci], axis=1)
        good = (status.ravel() == 1) & (moved < 2.0)
        ur = self._refine_right(left, right, uv, feats.ur[ci] + (uv[:, 0] - feats.uv[ci, 0]))
        d = uv[:, 0] - ur
        good &= np.isfinite(ur) & (d >= self.params.min_disparity_px)
        xyz = self.triangulate(uv, np.where(good, d, 1.0))
        good &= (xyz[:, 2] > 0) & (xyz[:, 2] <= self.params.max_depth_m)
        sel = ci[good]
        feats.uv[sel], feats.ur[sel], feats.xyz[sel] = uv[good], ur[good], xyz[good]
        return ri[good], ci[good]
