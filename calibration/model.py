"""The stereo calibration of a rig and the rectification derived from it.

Conventions are OpenCV's: ``X_right = R X_left + T``; ``K`` 3x3, ``D`` the
distortion coefficients (plumb_bob k1 k2 p1 p2 k3, or the rational model's 8).
Rectification is ``stereoRectify`` with zero disparity at infinity, so the
rectified left camera has ``P1 = [f 0 cx 0; 0 f cy 0; 0 0 1 0]`` and the
right ``P2`` with ``P2[0, 3] = -f·B``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np


def _rect(r: Sequence[int]) -> tuple[int, int, int, int]:
    """An OpenCV ``Rect`` (typed a sequence) as the (x, y, w, h) it is."""
    x, y, w, h = r
    return x, y, w, h


@dataclass(frozen=True)
class Rectification:
    image_size: tuple[int, int]  # (width, height)
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    roi1: tuple[int, int, int, int]
    roi2: tuple[int, int, int, int]

    @property
    def fx(self) -> float:
        return float(self.P1[0, 0])

    @property
    def fy(self) -> float:
        return float(self.P1[1, 1])

    @property
    def cx(self) -> float:
        return float(self.P1[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P1[1, 2])

    @property
    def baseline_m(self) -> float:
        """Distance between the rectified optical centres."""
        return float(-self.P2[0, 3] / self.P2[0, 0])

    @property
    def doffs(self) -> float:
        """cx_right - cx_left of the rectified pair (0 with zero-disparity rectification)."""
        return float(self.P2[0, 2] - self.P1[0, 2])


@dataclass(frozen=True)
class StereoCalibration:
    image_size: tuple[int, int]  # (width, height)
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    rms: float | None = None
    per_view_errors: tuple[float, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, shape in (("K1", (3, 3)), ("K2", (3, 3)), ("R", (3, 3)), ("T", (3,))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.size != int(np.prod(shape)):
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value.reshape(shape))
        for name in ("D1", "D2"):
            value = np.asarray(getattr(self, name), dtype=np.float64).ravel()
            if value.size not in (4, 5, 8, 12, 14):
                raise ValueError(
                    f"{name} must have 4, 5, 8, 12 or 14 coefficients, got {value.size}"
                )
            object.__setattr__(self, name, value)
        w, h = self.image_size
        if w <= 0 or h <= 0:
            raise ValueError(f"image_size must be positive, got {self.image_size}")
        object.__setattr__(self, "image_size", (int(w), int(h)))

    @classmethod
    def of_geometry(cls, geometry: Any, **meta: Any) -> StereoCalibration:
        """The exact calibration of a known stereo geometry (the sim rig's
        ``StereoGeometry``: ``left``/``right`` cameras with ``K``, ``D``,
        ``width``, ``height``, and the extrinsic ``R``, ``T``)."""
        left, right = geometry.left, geometry.right
        return cls(
            (left.width, left.height),
            left.K,
            left.D,
            right.K,
            right.D,
            geometry.R,
            geometry.T,
            meta=dict(meta),
        )

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T))

    @property
    def E(self) -> np.ndarray:
        t = self.T
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        return tx @ self.R

    @property
    def F(self) -> np.ndarray:
        return np.linalg.inv(self.K2).T @ self.E @ np.linalg.inv(self.K1)

    def rectify(self, alpha: float = 0.0) -> Rectification:
        """OpenCV's rectification of the pair; a calibration that describes no
        real pair of cameras (see :mod:`.geometry`; the lens check aside) raises
        :class:`~.geometry.CalibrationGeometryError` naming the field instead
        of reaching ``stereoRectify``, which fails or rectifies into nonsense."""
        from .geometry import check_geometry  # it imports this module

        check_geometry(self, distortion=False)
        R1, R2, P1, P2, Q, roi1, roi2 = cv2.stereoRectify(
            self.K1,
            self.D1,
            self.K2,
            self.D2,
            self.image_size,
            self.R,
            self.T.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY,
            alpha=alpha,
        )
        return Rectification(self.image_size, R1, R2, P1, P2, Q, _rect(roi1), _rect(roi2))
