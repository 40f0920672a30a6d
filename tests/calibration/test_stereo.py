"""Stereo calibration on board views rendered through the sim rig's optics,
whose intrinsics, distortion and extrinsics are known exactly."""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest
from rigsync.calibration.board import BoardSpec, detect
from rigsync.calibration.model_selection import reprojection
from rigsync.calibration.stereo import (
    ViewPair,
    calibrate,
    opencv_sample_calibration,
    rectified_row_error,
    stereo_residuals,
)
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import BoardRenderer, board_poses, pose_from, render_pair

W, H = 752, 480
# One board: the sim renders the target that calibration detects.
BOARD = BoardSpec(9, 6, 0.06)


@functools.cache
def rig():
    g = stereo_geometry(SimConfig(), W, H)
    return g, (BoardRenderer(g.left), BoardRenderer(g.right))


@functools.cache
def views(count: int = 18, seed: int = 3) -> tuple[ViewPair, ...]:
    g, renderers = rig()
    out = []
    for k, pose in enumerate(
        board_poses(BOARD, [g.left, g.right], count, seed=seed, distance_m=(0.6, 1.4))
    ):
        left, right = render_pair(BOARD, pose, renderers, seed=k)
        dl, dr = detect(left, BOARD), detect(right, BOARD)
        assert dl.found and dr.found, (k, dl.reason, dr.reason)
        out.append(ViewPair(f"view{k:02d}", dl.corners, dr.corners))
    return tuple(out)


def test_detected_corners_are_where_the_board_projects() -> None:
    g, renderers = rig()
    R, t = pose_from((15.0, -20.0, 5.0), (0.05, 0.02, 0.9), BOARD)
    left, _ = render_pair(BOARD, (R, t), renderers)
    found = detect(left, BOARD)
    truth = g.left.project(BOARD.object_points().astype(np.float64) @ R.T + t)
    assert found.found and found.method == "sb"
    assert np.abs(found.corners - truth).max() < 0.15


@pytest.mark.slow
def test_recovers_the_true_intrinsics_and_baseline() -> None:
    g, _ = rig()
    calib, report = calibrate(list(views()), BOARD, (W, H))
    assert report.rms < 0.3
    for K_est, cam in ((calib.K1, g.left), (calib.K2, g.right)):
        for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)):  # fx, fy, cx, cy
            assert K_est[i, j] == pytest.approx(cam.K[i, j], rel=0.005)
    assert calib.baseline_m == pytest.approx(0.2155, rel=0.005)
    R_err = np.degrees(np.arccos(np.clip((np.trace(calib.R.T @ g.R) - 1) / 2, -1, 1)))
    assert R_err < 0.05
    assert report.rectified_row_err_px["median"] < 0.1
    assert report.rectified_row_err_px["p95"] < 0.4
    assert report.epipolar_err_px < 0.2
    assert report.pairs_used == 18 and report.rejected == []
    # nothing dropped: the RMS over all views is OpenCV's own RMS of the fit,
    # recomputed here from the per-view errors
    assert report.rms_all_views == pytest.approx(report.rms, rel=1e-6)
    assert 0.3 < report.coverage["left"] <= 1.0


@pytest.mark.slow
def test_at_least_as_good_as_the_opencv_sample_procedure() -> None:
    vs = list(views())
    _calib, report = calibrate(vs, BOARD, (W, H))
    rms, sample = opencv_sample_calibration(vs, BOARD, (W, H))
    sample_rows = rectified_row_error(sample, sample.rectify(0.0), vs)
    assert report.rms <= rms * 1.001
    # the sample's constraints (one focal length for both, no tangential
    # distortion) happen to be true of the sim rig, which puts both at the
    # noise floor here (~0.03 px); within 5 % of it counts as as good
    assert report.rectified_row_err_px["median"] <= sample_rows["median"] * 1.05
    assert report.pairs_used >= len(vs) - 1


@pytest.mark.slow
def test_rational_model() -> None:
    calib, report = calibrate(list(views()), BOARD, (W, H), model="rational")
    assert calib.D1.size == 8 and report.rms < 0.3


@pytest.mark.slow
def test_an_outlier_view_is_dropped_and_reported() -> None:
    vs = list(views())
    bad = vs[4]
    shuffled = bad.right.copy()
    shuffled[10:20] += np.random.default_rng(0).normal(0, 4.0, (10, 2)).astype(np.float32)
    vs[4] = ViewPair(bad.name, bad.left, shuffled)
    _calib, report = calibrate(vs, BOARD, (W, H))
    assert [r["file"] for r in report.rejected] == [bad.name]
    reason = report.rejected[0]["reason"]
    assert reason.startswith("outlier:")
    # the reason says which camera: the right one's corners were disturbed
    left_px, right_px = (float(x) for x in re.findall(r"(?:left|right) ([\d.]+) px", reason))
    assert right_px > 1.0 > left_px
    assert report.pairs_used == len(vs) - 1
    assert report.rms < 0.3
    # the dropped view counts in the RMS over all views found
    assert report.rms_all_views > 1.5 * report.rms


def test_rejection_reasons() -> None:
    _g, renderers = rig()
    blank = np.full((H, W), 110, np.uint8)
    assert detect(blank, BOARD).reason == "not found"
    R, t = pose_from((0.0, 0.0, 0.0), (0.05, 0.0, 0.7), BOARD)
    left, _ = render_pair(BOARD, (R, t), renderers)
    cut = left.copy()
    cut[:, 430:] = 110  # the board's right third leaves the image
    assert detect(cut, BOARD).reason.startswith("partial: only part of the board is in view")
    blurred, _ = render_pair(BOARD, (R, t), renderers, blur_sigma=3.0)
    reason = detect(blurred, BOARD).reason
    assert reason is not None and reason.startswith("blurred"), reason


def test_a_soft_view_is_kept_with_its_corners_where_the_sharp_one_has_them() -> None:
    """Blur is judged against the size of the squares: edges about 4 px wide on
    35 px squares (softer than OpenCV's own sample views, 2.5-3.6 px) still
    locate every corner, and a fixed 4 px limit would throw such a set away."""
    _g, renderers = rig()
    R, t = pose_from((0.0, 0.0, 0.0), (0.05, 0.0, 0.7), BOARD)
    sharp, _ = render_pair(BOARD, (R, t), renderers)
    soft, _ = render_pair(BOARD, (R, t), renderers, blur_sigma=1.5)
    a, b = detect(sharp, BOARD), detect(soft, BOARD)
    assert b.found, b.reason
    assert b.sharpness_px is not None and b.sharpness_px > 4.0  # softer than the old limit
    assert np.abs(a.corners - b.corners).max() < 0.1
    # an explicit limit is still honoured, and named in the reason
    strict = detect(soft, BOARD, max_blur_px=3.0)
    assert not strict.found and "> 3.0 px, the limit" in (strict.reason or "")


def test_too_few_views() -> None:
    with pytest.raises(ValueError, match="at least 3 board views"):
        calibrate(list(views())[:2], BOARD, (W, H))


def test_board_spec_parsing() -> None:
    assert BoardSpec.parse("9x6", 0.025).size == (9, 6)
    with pytest.raises(ValueError, match="COLSxROWS"):
        BoardSpec.parse("9-6", 0.025)


def test_a_view_is_judged_with_one_board_pose_for_both_cameras() -> None:
    """A kept view's residuals are the fit's own; a pair whose cameras saw the
    board at two different moments fits each camera alone but not the rig."""
    vs = list(views())
    calib, report = calibrate(vs, BOARD, (W, H), model="plumb_bob")
    obj = BOARD.object_points()
    for v, fitted in zip(vs[:3], report.per_view[:3], strict=True):
        res = stereo_residuals(calib, obj, v.left, v.right)
        rms = np.sqrt(np.mean(res**2, axis=1))
        assert rms == pytest.approx([fitted["left_px"], fitted["right_px"]], rel=0.02)
    moved = ViewPair("moved", vs[0].left, vs[1].right)  # the board moved in between
    each_alone = reprojection(calib, obj, moved.left, moved.right)
    assert each_alone.max() < 0.5
    assert np.sqrt(np.mean(stereo_residuals(calib, obj, moved.left, moved.right) ** 2)) > 5.0
    _calib, with_moved = calibrate([*vs, moved], BOARD, (W, H), model="plumb_bob")
    assert [r["file"] for r in with_moved.rejected] == ["moved"]
    assert with_moved.rms_all_views > 3 * with_moved.rms


def test_pairs_taken_at_different_moments_are_called_out() -> None:
    """Every right view shifted a few pixels (the board moved between the two
    exposures): each camera alone still fits, the rig does not, and the report
    says so; the clean set says nothing of the kind."""
    vs = list(views())
    rng = np.random.default_rng(1)
    moved = [
        ViewPair(v.name, v.left, v.right + rng.uniform(-4, 4, 2).astype(np.float32)) for v in vs
    ]
    _calib, report = calibrate(moved, BOARD, (W, H), model="plumb_bob")
    disagree = [w for w in report.warnings if w.startswith("the pairs disagree")]
    assert len(disagree) == 1, report.warnings
    alone, rig = (float(x) for x in re.findall(r"to ([\d.]+) px", disagree[0]))
    assert alone < 0.5 and rig > 1.0 and rig == pytest.approx(report.rms, abs=0.01)
    _calib, clean = calibrate(vs, BOARD, (W, H), model="plumb_bob")
    assert not [w for w in clean.warnings if w.startswith("the pairs disagree")]
