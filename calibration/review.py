"""What a person looks at to judge a calibration: the difference from another
one, and the rectified pair drawn with row lines."""

from __future__ import annotations

import cv2
import numpy as np

from .model import StereoCalibration
from .rectify import Rectifier


def compare(calib: StereoCalibration, other: StereoCalibration) -> dict[str, float]:
    """Percent difference of each intrinsic and of the baseline: (ours - other) / other."""
    out: dict[str, float] = {}
    for cam, K, K_o in (("left", calib.K1, other.K1), ("right", calib.K2, other.K2)):
        for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            out[f"{cam}.{name}"] = 100.0 * (K[i, j] - K_o[i, j]) / K_o[i, j]
    out["baseline"] = 100.0 * (calib.baseline_m - other.baseline_m) / other.baseline_m
    return out


def preview_image(
    calib: StereoCalibration, alpha: float, left: np.ndarray, right: np.ndarray
) -> np.ndarray:
    """The rectified pair side by side (BGR) with horizontal lines every 24 rows:
    rows that line up show at a glance."""
    lr, rr = Rectifier(calib, alpha).rectify(left, right)
    pair = np.hstack([lr, rr])
    canvas = cv2.cvtColor(pair, cv2.COLOR_GRAY2BGR) if pair.ndim == 2 else pair.copy()
    for k, y in enumerate(range(12, canvas.shape[0], 24)):
        colour = (0, 200, 0) if k % 2 else (0, 140, 255)
        cv2.line(canvas, (0, y), (canvas.shape[1] - 1, y), colour, 1, cv2.LINE_AA)
    return canvas
