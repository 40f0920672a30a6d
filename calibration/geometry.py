"""One geometric check of a stereo calibration, whatever file or route it came by.

A file can be well formed and still describe no camera: a zero baseline, a
focal length of zero, an ``R`` of ``2·I``, a principal point off the image, or
distortion that folds back inside the image so that no undistortion map exists.
OpenCV then fails deep inside ``stereoRectify`` (a zero baseline divides by
zero) or, worse, rectifies into nonsense without a word.  Every loader (rigsync
YAML, OpenCV, ROS, ZED), the CLI and the service run :func:`check_geometry`, so
the same calibration is refused the same way, naming the field, before any of
it reaches OpenCV.
"""

from __future__ import annotations

import numpy as np

from .model import StereoCalibration

__all__ = ["CalibrationGeometryError", "check_geometry"]

# A rotation read from a file rounded to 6 significant digits must pass.
ROTATION_TOL = 1e-4
# Below a micrometre the two cameras are one: depth would be zero everywhere.
MIN_BASELINE_M = 1e-6
# The widest undistorted ray looked at (normalised radius 20: 87 deg off axis),
# and how finely the radial model is sampled out to it.
MAX_RAY_RADIUS = 20.0
RADIUS_SAMPLES = 20001
# Samples along each image edge for the distortion check.
EDGE_SAMPLES = 16


class CalibrationGeometryError(ValueError):
    """A calibration that describes no real pair of cameras; ``field`` names
    the value (``K1``, ``D2``, ``R``, ``T``, ``image_size``)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


def check_geometry(
    calib: StereoCalibration,
    image_size: tuple[int, int] | None = None,
    *,
    distortion: bool = True,
) -> None:
    """Raise :class:`CalibrationGeometryError` for the first impossible value.

    ``image_size`` (width, height), where the rig knows its cameras', must be
    the calibration's: a calibration made at another resolution rectifies
    wrongly without any other symptom. ``distortion=False`` leaves out the
    lens check: what rectification itself needs (a solver's candidate model
    may fold at the image's corners and still be compared with the others)."""
    w, h = calib.image_size
    if image_size is not None and (int(image_size[0]), int(image_size[1])) != (w, h):
        raise CalibrationGeometryError(
            "image_size", f"expected {image_size[0]}x{image_size[1]} (the cameras'), got {w}x{h}"
        )
    for name in ("K1", "D1", "K2", "D2", "R", "T"):
        if not np.all(np.isfinite(getattr(calib, name))):
            raise CalibrationGeometryError(name, "contains non-finite values")
    _check_camera(calib, "K1", calib.K1)
    _check_camera(calib, "K2", calib.K2)
    R = calib.R
    if not (
        np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOL)
        and abs(np.linalg.det(R) - 1) < ROTATION_TOL
    ):
        raise CalibrationGeometryError(
            "R", f"expected a rotation matrix (orthonormal, det +1), got {_show(R)}"
        )
    baseline = float(np.linalg.norm(calib.T))
    if baseline < MIN_BASELINE_M:
        raise CalibrationGeometryError(
            "T",
            f"expected a non-zero baseline (the translation from the left camera to the "
            f"right), got {_show(calib.T)} ({baseline:g} m)",
        )
    if distortion:
        _check_distortion(calib, "D1", calib.K1, calib.D1)
        _check_distortion(calib, "D2", calib.K2, calib.D2)


def _show(value: np.ndarray) -> str:
    return str(np.round(value, 6).tolist())


def _check_camera(calib: StereoCalibration, key: str, K: np.ndarray) -> None:
    w, h = calib.image_size
    if not (K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1 and K[1, 0] == 0):
        raise CalibrationGeometryError(
            key, f"expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {_show(K)}"
        )
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0:
        raise CalibrationGeometryError(
            key, f"expected positive focal lengths, got fx={fx:g}, fy={fy:g}"
        )
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise CalibrationGeometryError(
            key,
            f"expected the principal point inside the {w}x{h} image, got cx={cx:g}, cy={cy:g}",
        )


def _border(w: int, h: int) -> np.ndarray:
    """Points along the image's four edges, corners included (pixel centres)."""
    xs = np.linspace(0, w - 1, EDGE_SAMPLES)
    ys = np.linspace(0, h - 1, EDGE_SAMPLES)
    edges = [
        np.stack([xs, np.zeros_like(xs)], 1),
        np.stack([xs, np.full_like(xs, h - 1)], 1),
        np.stack([np.zeros_like(ys), ys], 1),
        np.stack([np.full_like(ys, w - 1), ys], 1),
    ]
    return np.concatenate(edges).astype(np.float64)


def _radial(D: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The distorted radius of undistorted normalised radius ``r`` (the radial
    part of OpenCV's model: k1 k2 [p1 p2] k3, and the rational k4 k5 k6)."""
    k = np.zeros(8)
    k[: min(D.size, 8)] = D[:8]
    k1, k2, _p1, _p2, k3, k4, k5, k6 = k
    r2 = r * r
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    return np.asarray(r * num / den)


def _fold(image_size: tuple[int, int], K: np.ndarray, D: np.ndarray) -> tuple[float, float] | None:
    """None where every image point has one undistorted ray, else (the radius
    in pixels at which the lens model turns back, the image's farthest border
    point's): the radial model must grow strictly from the centre out to that
    point. Found on the model itself, not by OpenCV's iterative
    ``undistortPoints``, which may stop short on a strong but regular lens.
    A rational model's pole shows as a fall, and is caught the same way."""
    border = _border(*image_size)
    rays = np.linalg.solve(K, np.concatenate([border, np.ones((len(border), 1))], 1).T)
    target = float(np.max(np.hypot(rays[0], rays[1])))  # normalised, distorted
    r = np.linspace(0.0, MAX_RAY_RADIUS, RADIUS_SAMPLES)
    with np.errstate(all="ignore"):
        rd = _radial(D, r)
    reached = np.nonzero(rd >= target)[0]
    upto = int(reached[0]) + 1 if reached.size else len(rd)
    grows = np.isfinite(rd[:upto]) & np.concatenate([[True], np.diff(rd[:upto]) > 0])
    if reached.size and grows.all():
        return None
    turn = int(np.argmin(grows)) - 1 if not grows.all() else upto - 1
    focal = float(np.sqrt(K[0, 0] * K[1, 1]))
    return float(np.nanmax(rd[: max(turn, 1) + 1])) * focal, target * focal


def _check_distortion(calib: StereoCalibration, key: str, K: np.ndarray, D: np.ndarray) -> None:
    """The distortion must be invertible over the whole image: the radial model
    grows all the way out to the farthest border point (no fold inside the
    image, where undistortion would have two answers or none)."""
    if not np.any(D):
        return
    fold = _fold(calib.image_size, K, D)
    if fold is not None:
        w, h = calib.image_size
        raise CalibrationGeometryError(
            key,
            f"distortion {_show(D)} cannot be inverted over the {w}x{h} image: the lens "
            f"model turns back {fold[0]:.0f} px from the principal point, short of the "
            f"image's farthest point at {fold[1]:.0f} px, so beyond it no undistortion exists",
        )
