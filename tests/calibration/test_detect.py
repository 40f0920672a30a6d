"""Board detection on the images real rigs give: tiny squares from a 320x240
camera, large images from a 3-megapixel one, and boards whose two corner
orders look alike."""

from __future__ import annotations

import functools
from dataclasses import replace

import cv2
import numpy as np
import pytest
from rigsync.calibration import board as board_module
from rigsync.calibration.board import BoardSpec, detect, match_order
from rigsync.calibration.model_selection import BY_NAME, fit
from rigsync.calibration.stereo import ViewPair, calibrate
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import BoardRenderer, board_poses, pose_from, render_pair

SMALL = BoardSpec(8, 6, 0.03)  # cols + rows even: the two orders look alike
BOARD = BoardSpec(9, 6, 0.06)
EVEN = BoardSpec(8, 6, 0.06)


@functools.cache
def rig(w: int, h: int):
    g = stereo_geometry(SimConfig(), w, h)
    return g, (BoardRenderer(g.left), BoardRenderer(g.right))


def test_a_sharp_view_of_small_squares_is_kept_and_its_edges_measured() -> None:
    """On squares of about 6 px OpenCV cannot measure the edges at all (it
    answers 9999); read as a width that rejected every view of a 320x240 rig."""
    g, renderers = rig(320, 240)
    R, t = pose_from((10.0, -15.0, 0.0), (0.05, 0.0, 0.8), SMALL)
    sharp, _ = render_pair(SMALL, (R, t), renderers)
    found = detect(sharp, SMALL)
    assert found.found, found.reason
    raw = cv2.estimateChessboardSharpness(sharp, SMALL.size, found.corners.reshape(-1, 1, 2))
    assert raw[0][0] == 9999.0  # the case this test is about
    assert found.sharpness_px is not None and 0.5 < found.sharpness_px < 2.5
    truth = g.left.project(SMALL.object_points().astype(np.float64) @ R.T + t)
    assert np.abs(found.corners - truth).max() < 0.2
    # the magnified measurement is a real one: a blurred view measures wider
    soft, _ = render_pair(SMALL, (R, t), renderers, blur_sigma=2.0)
    blurred = detect(soft, SMALL, max_blur_px=2.5)
    assert blurred.sharpness_px is not None and blurred.sharpness_px > found.sharpness_px + 0.5
    assert not blurred.found and (blurred.reason or "").startswith("blurred")


@pytest.mark.slow
def test_a_large_image_is_searched_reduced_and_its_corners_refined_at_full_size(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    g, renderers = rig(752, 480)
    R, t = pose_from((15.0, -20.0, 5.0), (0.05, 0.02, 0.9), BOARD)
    left, _ = render_pair(BOARD, (R, t), renderers)
    big = cv2.resize(left, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)  # 1504x960
    truth = 2 * g.left.project(BOARD.object_points().astype(np.float64) @ R.T + t) + 0.5
    searched: list[tuple[int, int]] = []
    sector = cv2.findChessboardCornersSB

    def spy(image, *args, **kwargs):
        searched.append(image.shape)
        return sector(image, *args, **kwargs)

    monkeypatch.setattr(cv2, "findChessboardCornersSB", spy)
    found = detect(big, BOARD)
    assert found.found and found.method == "sb"
    assert searched[0] == (654, 1024)  # searched with its longest side 1024 px
    # refined at full size: the same corners as a search of the whole image
    # finds, as close to the truth as the 2x image allows (2 x 0.15 px)
    monkeypatch.setattr(board_module, "DETECT_MAX_SIDE", 4096)
    searched.clear()
    whole = detect(big, BOARD)
    assert searched[0] == big.shape
    assert np.abs(found.corners - whole.corners).max() < 0.01
    assert np.abs(found.corners - truth).max() < 0.3


def test_match_order_turns_a_reversed_right_view_back() -> None:
    left = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]], np.float32)
    right = left - [30.0, 0.5]
    board = BoardSpec(2, 2, 0.03)
    np.testing.assert_array_equal(match_order(left, right[::-1], board), right)
    np.testing.assert_array_equal(match_order(left, right, board), right)
    # where the squares' colours tell the orders apart, each camera's own order stands
    odd = BoardSpec(3, 2, 0.03)
    six = np.arange(12, dtype=np.float32).reshape(6, 2)
    np.testing.assert_array_equal(match_order(six, six[::-1], odd), six[::-1])


@functools.cache
def small_board_views() -> tuple[ViewPair, ...]:
    g, renderers = rig(752, 480)
    out = []
    for k, pose in enumerate(board_poses(EVEN, [g.left, g.right], 10, seed=4)):
        left, right = render_pair(EVEN, pose, renderers, seed=k)
        dl, dr = detect(left, EVEN), detect(right, EVEN)
        assert dl.found and dr.found, (k, dl.reason, dr.reason)
        out.append(ViewPair(f"view{k:02d}", dl.corners, dr.corners))
    return tuple(out)


@pytest.mark.slow
def test_a_pair_whose_cameras_numbered_a_symmetric_board_differently_is_kept() -> None:
    """One view with the right camera's corners in the other order: fitted as
    given, the stereo RMS is ruined; calibrate numbers them as the left's and
    keeps the view."""
    vs = list(small_board_views())
    vs[3] = replace(vs[3], right=vs[3].right[::-1].copy())
    obj = [EVEN.object_points()] * len(vs)
    as_given = fit(
        BY_NAME["plumb_bob"], obj, [v.left for v in vs], [v.right for v in vs], (752, 480)
    )
    assert as_given.rms > 2.0  # the control: the reversed view does ruin a fit
    _calib, report = calibrate(vs, EVEN, (752, 480), model="plumb_bob")
    assert report.pairs_used == len(vs) and report.rejected == []
    assert report.rms < 0.3
