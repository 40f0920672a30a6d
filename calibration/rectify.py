"""Rectification maps, built once and applied to every pair.

Maps are fixed-point (CV_16SC2 plus interpolation table), which remaps about
twice as fast as float maps; they are built once per calibration, never per
frame. ``rows`` rectifies only a band of rows (the matcher's region of
interest) by remapping with a slice of the maps: the output is exactly those
rows of the full rectified image, at a fraction of the cost.
"""

from __future__ import annotations

import cv2
import numpy as np

from .model import Rectification, StereoCalibration


class Rectifier:
    def __init__(self, calibration: StereoCalibration, alpha: float = 0.0) -> None:
        self.calibration = calibration
        self.alpha = alpha
        self.rectification: Rectification = calibration.rectify(alpha)
        c, r = calibration, self.rectification
        size = c.image_size
        self._left = cv2.initUndistortRectifyMap(c.K1, c.D1, r.R1, r.P1, size, cv2.CV_16SC2)
        self._right = cv2.initUndistortRectifyMap(c.K2, c.D2, r.R2, r.P2, size, cv2.CV_16SC2)

    def _check(self, left: np.ndarray, right: np.ndarray) -> None:
        w, h = self.calibration.image_size
        for name, img in (("left", left), ("right", right)):
            if img.shape[1] != w or img.shape[0] != h:
                raise ValueError(
                    f"{name} image is {img.shape[1]}x{img.shape[0]}, calibration is for {w}x{h}"
                )

    def rectify(
        self, left: np.ndarray, right: np.ndarray, rows: tuple[int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both views rectified (rows ``[y0, y1)`` only, when given); raises
        ValueError when the images do not have the calibrated size."""
        self._check(left, right)
        y0, y1 = rows if rows is not None else (0, self.calibration.image_size[1])
        (l1, l2), (r1, r2) = self._left, self._right
        return (
            cv2.remap(left, l1[y0:y1], l2[y0:y1], cv2.INTER_LINEAR),
            cv2.remap(right, r1[y0:y1], r2[y0:y1], cv2.INTER_LINEAR),
        )


def rectify_points(
    calib: StereoCalibration, rect: Rectification, left: np.ndarray, right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rectified coordinates (N, 2) of matching raw points (N, 2) of both cameras."""
    pl = cv2.undistortPoints(
        np.asarray(left, np.float64).reshape(-1, 1, 2), calib.K1, calib.D1, R=rect.R1, P=rect.P1
    )
    pr = cv2.undistortPoints(
        np.asarray(right, np.float64).reshape(-1, 1, 2), calib.K2, calib.D2, R=rect.R2, P=rect.P2
    )
    return pl.reshape(-1, 2), pr.reshape(-1, 2)


def row_diffs(
    calib: StereoCalibration, rect: Rectification, left: np.ndarray, right: np.ndarray
) -> np.ndarray:
    """Signed ``y_left - y_right`` (px) of matching raw points after rectification:
    zero for a perfect calibration, whatever the scene. The one definition used by
    the calibration report, model selection and automatic re-rectification."""
    a, b = rectify_points(calib, rect, left, right)
    return (a[:, 1] - b[:, 1]).astype(np.float64)
