"""Automatic re-rectification: measure how far the rows of a rig have drifted
apart, and correct it from the images alone.

Rigs move: mounts roll, a bracket bends, a lens is knocked. Features matched
between the two views (ORB or SIFT, Lowe's ratio test, RANSAC on the
fundamental matrix) show it: after rectification a matched point must sit on
the same row in both views, so the median ``|y_left - y_right|`` of the
inliers is the live figure ``rectification_error_px``. The correction is a
small rotation of the right camera (calibrated rigs: three angles fitted by
least squares so that the re-rectified rows agree), or, for an uncalibrated
pair such as the panoramic rig, a row homography split half onto each view.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from scipy.optimize import least_squares

from .model import Rectification, StereoCalibration
from .rectify import row_diffs

Detector = Literal["orb", "sift"]


@dataclass(frozen=True)
class Matches:
    left: np.ndarray  # (N, 2) pixels in the images matched
    right: np.ndarray
    candidates: int  # matches before RANSAC


@dataclass(frozen=True)
class RowAlignment:
    """How well rows agree: signed median offset and median / p95 of |dy| (px)."""

    inliers: int
    offset_px: float
    error_px: float
    p95_px: float

    def as_dict(self) -> dict[str, float | int]:
        return {
            "inliers": self.inliers,
            "offset_px": self.offset_px,
            "error_px": self.error_px,
            "p95_px": self.p95_px,
        }


def match_features(
    left: np.ndarray,
    right: np.ndarray,
    *,
    detector: Detector = "sift",
    max_features: int = 3000,
    ratio: float = 0.75,
    ransac_px: float = 1.0,
) -> Matches:
    """Feature matches between two views, kept only if they pass Lowe's ratio
    test and fit one fundamental matrix."""
    if detector == "sift":
        det: cv2.Feature2D = cv2.SIFT.create(nfeatures=max_features)
        norm = cv2.NORM_L2
    else:
        det = cv2.ORB.create(nfeatures=max_features, scaleFactor=1.2, nlevels=8, fastThreshold=10)
        norm = cv2.NORM_HAMMING
    kl, dl = det.detectAndCompute(left, None)
    kr, dr = det.detectAndCompute(right, None)
    empty = np.zeros((0, 2), np.float32)
    if dl is None or dr is None or len(kl) < 8 or len(kr) < 8:
        return Matches(empty, empty, 0)
    pairs = cv2.BFMatcher(norm).knnMatch(dl, dr, k=2)
    good = [m for m, *rest in pairs if rest and m.distance < ratio * rest[0].distance]
    if len(good) < 8:
        return Matches(empty, empty, len(good))
    pl = np.array([kl[m.queryIdx].pt for m in good], dtype=np.float32)
    pr = np.array([kr[m.trainIdx].pt for m in good], dtype=np.float32)
    _, mask = cv2.findFundamentalMat(pl, pr, cv2.FM_RANSAC, ransac_px, 0.999)
    if mask is None:
        return Matches(empty, empty, len(good))
    keep = mask.ravel().astype(bool)
    return Matches(pl[keep], pr[keep], len(good))


def _row_diffs(calib: StereoCalibration, rect: Rectification, m: Matches) -> np.ndarray:
    return row_diffs(calib, rect, m.left, m.right)


def _summary(dy: np.ndarray) -> RowAlignment:
    if dy.size == 0:
        return RowAlignment(0, float("nan"), float("nan"), float("nan"))
    a = np.abs(dy)
    return RowAlignment(
        int(dy.size), float(np.median(dy)), float(np.median(a)), float(np.percentile(a, 95))
    )


def row_alignment(
    calib: StereoCalibration,
    left_raw: np.ndarray,
    right_raw: np.ndarray,
    *,
    alpha: float = 0.0,
    matches: Matches | None = None,
    detector: Detector = "sift",
) -> RowAlignment:
    """Row agreement of a raw pair under ``calib``'s rectification."""
    m = matches if matches is not None else match_features(left_raw, right_raw, detector=detector)
    return _summary(_row_diffs(calib, calib.rectify(alpha), m))


def _rotate(calib: StereoCalibration, angles: np.ndarray) -> StereoCalibration:
    d, _ = cv2.Rodrigues(np.asarray(angles, dtype=np.float64).reshape(3, 1))
    return replace(calib, R=d @ calib.R, T=d @ calib.T)


def correct_rotation(
    calib: StereoCalibration,
    left_raw: np.ndarray,
    right_raw: np.ndarray,
    *,
    alpha: float = 0.0,
    detector: Detector = "sift",
    max_angle_deg: float = 3.0,
) -> tuple[StereoCalibration, RowAlignment, RowAlignment]:
    """A calibration whose right camera is rotated so the rows agree again.

    Fits three small angles (robust least squares, soft-L1 loss) of a rotation
    applied to the right camera about its own centre; returns the corrected
    calibration and the row alignment before and after."""
    m = match_features(left_raw, right_raw, detector=detector)
    if len(m.left) < 12:
        raise ValueError(f"too few feature matches to re-rectify ({len(m.left)} inliers, need 12)")
    before = _summary(_row_diffs(calib, calib.rectify(alpha), m))

    def residuals(angles: np.ndarray) -> np.ndarray:
        c = _rotate(calib, angles)
        return _row_diffs(c, c.rectify(alpha), m)

    limit = np.radians(max_angle_deg)
    fit = least_squares(
        residuals, np.zeros(3), loss="soft_l1", f_scale=0.5, bounds=(-limit, limit), x_scale=1e-3
    )
    corrected = _rotate(calib, fit.x)
    corrected = replace(
        corrected, meta={**calib.meta, "autorect_deg": np.degrees(fit.x).round(4).tolist()}
    )
    after = _summary(_row_diffs(corrected, corrected.rectify(alpha), m))
    return corrected, before, after


def row_homographies(
    left: np.ndarray, right: np.ndarray, *, detector: Detector = "sift"
) -> tuple[np.ndarray, np.ndarray, RowAlignment, RowAlignment]:
    """For an uncalibrated pair: homographies for the left and right images that
    bring matched rows together, the correction split half onto each view.

    The vertical offset is modelled as ``dy = a·x + b·y + c`` over the image
    (offset, scale and roll), fitted robustly to the inliers; the left view
    moves by -dy/2 and the right by +dy/2."""
    m = match_features(left, right, detector=detector)
    if len(m.left) < 12:
        raise ValueError(f"too few feature matches to align rows ({len(m.left)} inliers, need 12)")
    dy = (m.left[:, 1] - m.right[:, 1]).astype(np.float64)
    xy = (m.left + m.right) / 2.0
    A = np.column_stack([xy[:, 0], xy[:, 1], np.ones(len(xy))])

    def res(p: np.ndarray) -> np.ndarray:
        return A @ p - dy

    p = least_squares(res, np.zeros(3), loss="soft_l1", f_scale=0.5).x
    half = p / 2.0
    H_left = np.array([[1.0, 0, 0], [-half[0], 1.0 - half[1], -half[2]], [0, 0, 1.0]])
    H_right = np.array([[1.0, 0, 0], [half[0], 1.0 + half[1], half[2]], [0, 0, 1.0]])
    after_l = cv2.perspectiveTransform(m.left.reshape(-1, 1, 2), H_left).reshape(-1, 2)
    after_r = cv2.perspectiveTransform(m.right.reshape(-1, 1, 2), H_right).reshape(-1, 2)
    return (
        H_left,
        H_right,
        _summary(dy),
        _summary((after_l[:, 1] - after_r[:, 1]).astype(np.float64)),
    )
