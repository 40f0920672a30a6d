"""Stereo calibration from board views, with the figures that tell whether it
is any good.

Procedure: each camera alone (``calibrateCamera``), then ``stereoCalibrate``
refining everything from there, under a lens model chosen by leave-one-view-out
error (``calibration.model_selection``) or forced by the caller. Views whose
reprojection error exceeds ``outlier_k`` times the median are dropped one round
at a time (never more than ``max_drop`` of them) and reported. The figures: RMS
and per-view error; coverage (the share of each image the board reached; under
50 % the lens edges are extrapolated); the epipolar error; and the rectified row error,
``|y_left - y_right|`` of matching corners after rectification, which is what
the matcher feels.
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np

from .board import BoardSpec, match_order
from .model import Rectification, StereoCalibration
from .model_selection import (
    BY_NAME,
    MODEL_NAMES,
    Candidate,
    Fit,
    Selection,
    fit,
    reprojection,
    select_model,
)
from .rectify import row_diffs

Model = Literal[
    "auto", "constrained_same_focal", "sample_rational", "constrained", "plumb_bob", "rational"
]
MODELS: tuple[str, ...] = ("auto", *MODEL_NAMES)


@dataclass(frozen=True)
class ViewPair:
    name: str
    left: np.ndarray  # (N, 2) corners
    right: np.ndarray


@dataclass
class CalibrationReport:
    image_size: tuple[int, int]
    pairs_found: int
    pairs_used: int
    rejected: list[dict[str, str]] = field(default_factory=list)
    rms: float = float("nan")  # over the views used
    rms_all_views: float = float("nan")  # over every view found, the dropped ones too
    per_view: list[dict[str, float | str]] = field(default_factory=list)
    epipolar_err_px: float = float("nan")
    rectified_row_err_px: dict[str, float] = field(default_factory=dict)
    coverage: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    model: str = "plumb_bob"
    model_selection: Selection | None = None  # None when --model forced one
    seconds: float = float("nan")

    def as_dict(self) -> dict[str, object]:
        return {
            "pairs_found": self.pairs_found,
            "pairs_used": self.pairs_used,
            "rejected": self.rejected,
            "rms": self.rms,
            "rms_all_views": self.rms_all_views,
            "per_view": self.per_view,
            "epipolar_err_px": self.epipolar_err_px,
            "rectified_row_err_px": self.rectified_row_err_px,
            "coverage": self.coverage,
            "image_size": list(self.image_size),
            "warnings": self.warnings,
            "model": self.model,
            "model_selection": self.model_selection.as_dict() if self.model_selection else None,
            "seconds": round(self.seconds, 3),
        }


def _drop_outliers(
    views: list[ViewPair],
    obj: np.ndarray,
    size: tuple[int, int],
    candidate: Candidate,
    outlier_k: float,
    max_drop: float,
) -> tuple[list[ViewPair], list[dict[str, str]], Fit]:
    """Refit without the worst view while it is an outlier (one per round)."""
    kept = list(views)
    dropped: list[dict[str, str]] = []
    while True:
        result = fit(
            candidate, [obj] * len(kept), [v.left for v in kept], [v.right for v in kept], size
        )
        errors = result.per_view.max(axis=1)
        median = float(np.median(errors))
        limit = outlier_k * median
        worst = int(np.argmax(errors))
        budget = int(max_drop * len(views)) - len(dropped)
        if errors[worst] <= limit or budget <= 0 or len(kept) <= 3:
            return kept, dropped, result
        el, er = result.per_view[worst]
        dropped.append(
            {
                "file": kept[worst].name,
                "reason": f"outlier: {errors[worst]:.2f} px > {outlier_k:g} x median "
                f"({median:.2f} px); left {el:.2f} px, right {er:.2f} px",
            }
        )
        del kept[worst]


def calibrate(
    views: list[ViewPair],
    board: BoardSpec,
    image_size: tuple[int, int],
    *,
    model: Model = "auto",
    alpha: float = 0.0,
    outlier_k: float = 3.0,
    max_drop: float = 0.2,
    max_folds: int = 12,
    pairs_found: int | None = None,
    rejected: list[dict[str, str]] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[StereoCalibration, CalibrationReport]:
    """Calibrate from corner pairs; raises ValueError with too few views.

    ``model="auto"`` drops outlier views under the full plumb_bob model, then
    lets :func:`calibration.model_selection.select_model` choose the lens model
    by leave-one-view-out error (with 4 views or more); any other name forces
    that model. ``progress(what, done, total)`` hears of each model fit of the
    selection as it ends."""
    t0 = time.perf_counter()
    if len(views) < 3:
        raise ValueError(f"need at least 3 board views seen by both cameras, got {len(views)}")
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    views = [replace(v, right=match_order(v.left, v.right, board)) for v in views]
    obj = board.object_points()
    first = BY_NAME["plumb_bob" if model == "auto" else model]
    kept, dropped, result = _drop_outliers(views, obj, image_size, first, outlier_k, max_drop)
    selection = None
    chosen = first
    if model == "auto" and len(kept) >= 4:
        selection = select_model(
            obj, [v.left for v in kept], [v.right for v in kept], image_size,
            alpha=alpha, max_folds=max_folds, progress=progress,
        )  # fmt: skip
        chosen = BY_NAME[selection.chosen]
        if chosen is not first:
            result = selection.fit
    errors = result.per_view.max(axis=1)
    fitted = result.calib
    calib = replace(
        fitted,
        rms=result.rms,
        per_view_errors=tuple(float(e) for e in errors),
        meta={
            "created_at": dt.datetime.now(dt.UTC).isoformat(),
            "alpha": alpha,
            "board": {"cols": board.cols, "rows": board.rows, "square_m": board.square_m},
            "model": chosen.name,
        },
    )
    rect = calib.rectify(alpha)
    names = {v.name for v in kept}
    report = CalibrationReport(
        image_size=image_size,
        pairs_found=len(views) if pairs_found is None else pairs_found,
        pairs_used=len(kept),
        rejected=[*(rejected or []), *dropped],
        rms=result.rms,
        rms_all_views=_rms_all(calib, obj, result, [v for v in views if v.name not in names]),
        per_view=[
            {"file": v.name, "left_px": float(e[0]), "right_px": float(e[1])}
            for v, e in zip(kept, result.per_view, strict=True)
        ],
        epipolar_err_px=epipolar_error(calib, kept),
        rectified_row_err_px=rectified_row_error(calib, rect, kept),
        coverage={
            "left": coverage([v.left for v in kept], image_size, board),
            "right": coverage([v.right for v in kept], image_size, board),
        },
        model=chosen.name,
        model_selection=selection,
    )
    for side, share in report.coverage.items():
        if share < 0.5:
            report.warnings.append(
                f"{side} coverage {share:.0%}: the board never reached much of the image; "
                "the lens model is extrapolated there"
            )
    alone = _each_camera_rms(calib, obj, kept)
    if result.rms > max(PAIRS_DISAGREE_PX, PAIRS_DISAGREE_RATIO * alone):
        report.warnings.append(
            f"the pairs disagree: each camera alone fits its views to {alone:.2f} px, the rig "
            f"to {result.rms:.2f} px; the cameras may not have taken each pair at the same "
            "moment (the board moved in between), or the rig flexed between shots"
        )
    report.seconds = time.perf_counter() - t0
    return calib, report


#: a stereo RMS above both this (px) and this many times each camera's own RMS
#: means the two images of a pair do not show one board pose
PAIRS_DISAGREE_PX = 1.0
PAIRS_DISAGREE_RATIO = 2.0


def _each_camera_rms(calib: StereoCalibration, obj: np.ndarray, views: list[ViewPair]) -> float:
    """RMS (px) of the views with the calibration's intrinsics and a board pose
    fitted in each camera on its own: what the rig's RMS would be if every pair
    showed one pose."""
    res = [reprojection(calib, obj, v.left, v.right) for v in views]
    return float(np.sqrt(np.mean(np.concatenate(res) ** 2)))


def _rms_all(
    calib: StereoCalibration, obj: np.ndarray, result: Fit, others: list[ViewPair]
) -> float:
    """RMS (px) over every view found: the fit's own residuals for the views it
    used and, for the views dropped as outliers, their residuals under the
    final calibration with one board pose fitted to both cameras (as
    ``stereoCalibrate`` has it: a pair the cameras saw at different moments is
    as wrong here as in the fit). What OpenCV's sample, which keeps every view,
    is compared against."""
    squares = [result.per_view**2]
    for v in others:
        res = stereo_residuals(calib, obj, v.left, v.right)
        squares.append(np.mean(res**2, axis=1).reshape(1, 2))
    return float(np.sqrt(np.mean(np.concatenate(squares))))


def stereo_residuals(
    calib: StereoCalibration, obj: np.ndarray, left: np.ndarray, right: np.ndarray
) -> np.ndarray:
    """Distances (px), shape ``(2, N)``, of a view's corners in each camera from
    where the calibration puts them, with one board pose for both cameras
    (``X_right = R X_left + T``) fitted by Gauss-Newton from each camera's own
    pose (solvePnP), the better start kept."""
    rvec_rt, _ = cv2.Rodrigues(calib.R)
    tvec_rt = calib.T.reshape(3, 1)

    def residuals(pose: np.ndarray) -> np.ndarray:
        rv, tv = pose[:3].reshape(3, 1), pose[3:].reshape(3, 1)
        pl, _ = cv2.projectPoints(obj, rv, tv, calib.K1, calib.D1)
        rv2, tv2 = cv2.composeRT(rv, tv, rvec_rt, tvec_rt)[:2]
        pr, _ = cv2.projectPoints(obj, rv2, tv2, calib.K2, calib.D2)
        return np.concatenate(
            [(pl.reshape(-1, 2) - left).ravel(), (pr.reshape(-1, 2) - right).ravel()]
        )

    starts = []
    ok, rv, tv = cv2.solvePnP(obj, left, calib.K1, calib.D1)
    if ok:
        starts.append(np.concatenate([rv.ravel(), tv.ravel()]))
    ok, rv, tv = cv2.solvePnP(obj, right, calib.K2, calib.D2)
    if ok:  # the right camera's pose taken back to the left camera's frame
        Rb = calib.R.T @ cv2.Rodrigues(rv)[0]
        tb = calib.R.T @ (tv.reshape(3) - calib.T)
        starts.append(np.concatenate([cv2.Rodrigues(Rb)[0].ravel(), tb]))
    if not starts:
        return np.full((2, len(obj)), np.inf)
    best = None
    for pose in starts:
        for _ in range(20):
            r = residuals(pose)
            J = np.empty((r.size, 6))
            for i in range(6):
                step = np.zeros(6)
                step[i] = 1e-6 * max(1.0, abs(pose[i]))
                J[:, i] = (residuals(pose + step) - r) / step[i]
            delta = np.linalg.lstsq(J, -r, rcond=None)[0]
            pose = pose + delta
            if np.abs(delta).max() < 1e-10:
                break
        r = residuals(pose)
        if best is None or float(r @ r) < float(best @ best):
            best = r
    assert best is not None
    return np.linalg.norm(best.reshape(2, -1, 2), axis=2)


def epipolar_error(calib: StereoCalibration, views: list[ViewPair]) -> float:
    """Mean distance (px) of each undistorted corner from the epipolar line of
    its partner, as OpenCV's stereo_calib sample reports it."""
    F = calib.F
    total, n = 0.0, 0
    for v in views:
        pl = cv2.undistortPoints(v.left.reshape(-1, 1, 2), calib.K1, calib.D1, P=calib.K1)
        pr = cv2.undistortPoints(v.right.reshape(-1, 1, 2), calib.K2, calib.D2, P=calib.K2)
        lines_r = cv2.computeCorrespondEpilines(pl, 1, F).reshape(-1, 3)
        lines_l = cv2.computeCorrespondEpilines(pr, 2, F).reshape(-1, 3)
        pl, pr = pl.reshape(-1, 2), pr.reshape(-1, 2)
        err = np.abs(np.sum(pr * lines_r[:, :2], axis=1) + lines_r[:, 2])
        err += np.abs(np.sum(pl * lines_l[:, :2], axis=1) + lines_l[:, 2])
        total += float(err.sum())
        n += 2 * len(pl)
    return total / n


def rectified_row_error(
    calib: StereoCalibration, rect: Rectification, views: list[ViewPair]
) -> dict[str, float]:
    """|y_left - y_right| of matching corners after rectification: median and p95 (px)."""
    diffs = np.abs(np.concatenate([row_diffs(calib, rect, v.left, v.right) for v in views]))
    return {"median": float(np.median(diffs)), "p95": float(np.percentile(diffs, 95))}


def coverage(corner_sets: list[np.ndarray], image_size: tuple[int, int], board: BoardSpec) -> float:
    """Share of the image inside the outline of the board's corners in at least one view."""
    w, h = image_size
    mask = np.zeros((h, w), np.uint8)
    c, r = board.cols, board.rows
    outline_idx = [0, c - 1, r * c - 1, (r - 1) * c]
    for corners in corner_sets:
        quad = np.round(corners[outline_idx]).astype(np.int32)
        cv2.fillConvexPoly(mask, quad, 1)
    return float(mask.mean())


def opencv_sample_calibration(
    views: list[ViewPair], board: BoardSpec, image_size: tuple[int, int]
) -> tuple[float, StereoCalibration]:
    """OpenCV's own samples/cpp/stereo_calib.cpp procedure (initCameraMatrix2D,
    then stereoCalibrate with its fixed flags), the bar rigsync must clear."""
    obj = [board.object_points()] * len(views)
    left = [v.left for v in views]
    right = [v.right for v in views]
    K1 = cv2.initCameraMatrix2D(obj, left, image_size, 0)
    K2 = cv2.initCameraMatrix2D(obj, right, image_size, 0)
    flags = (
        cv2.CALIB_FIX_ASPECT_RATIO
        | cv2.CALIB_ZERO_TANGENT_DIST
        | cv2.CALIB_USE_INTRINSIC_GUESS
        | cv2.CALIB_SAME_FOCAL_LENGTH
        | cv2.CALIB_RATIONAL_MODEL
        | cv2.CALIB_FIX_K3
        | cv2.CALIB_FIX_K4
        | cv2.CALIB_FIX_K5
    )
    # distCoeffs None (zeros to start from), which the binding takes and the stubs do not allow
    rms, K1, D1, K2, D2, R, T, _E, _F = cv2.stereoCalibrate(  # type: ignore[call-overload]
        obj,
        left,
        right,
        K1,
        None,
        K2,
        None,
        image_size,
        flags=flags,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-5),
    )
    return float(rms), StereoCalibration(
        image_size, K1, D1.ravel()[:8], K2, D2.ravel()[:8], R, T.ravel(), rms=float(rms)
    )
