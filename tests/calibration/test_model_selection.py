"""The lens model chosen by what the views can support, judged against the sim
rig's true geometry: the row error of matching points spread over the whole
image (not only where the board was), the focal length and the baseline."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from rigsync.calibration.board import BoardSpec, detect
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.model_selection import BY_NAME, fit, fold_indices
from rigsync.calibration.rectify import row_diffs
from rigsync.calibration.stereo import ViewPair, calibrate, coverage
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import BoardRenderer, board_poses, render_pair
from rigsync.drivers.sim.scene import undistort_points

W, H = 752, 480
# One board: the sim renders the target that calibration detects.
BOARD = BoardSpec(9, 6, 0.06)


@functools.cache
def geometry():
    return stereo_geometry(SimConfig(), W, H)


@functools.cache
def views(count: int, spread: float, near: float, far: float) -> tuple[ViewPair, ...]:
    g = geometry()
    renderers = (BoardRenderer(g.left), BoardRenderer(g.right))
    poses = board_poses(
        BOARD, [g.left, g.right], count, seed=3, distance_m=(near, far), spread=spread
    )
    out = []
    for k, pose in enumerate(poses):
        left, right = render_pair(BOARD, pose, renderers, seed=k)
        dl, dr = detect(left, BOARD), detect(right, BOARD)
        assert dl.found and dr.found, (k, dl.reason, dr.reason)
        out.append(ViewPair(f"view{k:02d}", dl.corners, dr.corners))
    return tuple(out)


def crowded() -> list[ViewPair]:
    """A hurried calibration: 12 small boards near the middle of the image."""
    return list(views(12, 0.25, 1.2, 1.8))


def spread_out() -> list[ViewPair]:
    """A careful one: 18 views over every region, tilted, near and far."""
    return list(views(18, 1.0, 0.6, 1.4))


@functools.cache
def true_matches() -> tuple[np.ndarray, np.ndarray]:
    """Matching raw pixels of points 1..10 m away seen anywhere in both images."""
    g = geometry()
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, W, 5000), rng.uniform(0, H, 5000)])
    z = rng.uniform(1.0, 10.0, 5000)
    rays = undistort_points(uv.reshape(-1, 1, 2), g.left.K, g.left.D).reshape(-1, 2)
    points = np.column_stack([rays * z[:, None], z])
    left, right = g.left.project(points), g.right.project(points)
    inside = (right[:, 0] >= 0) & (right[:, 0] < W) & (right[:, 1] >= 0) & (right[:, 1] < H)
    return left[inside], right[inside]


def true_row_error(calib: StereoCalibration) -> float:
    """Median |dy| of the true matches under ``calib``'s rectification."""
    left, right = true_matches()
    return float(np.median(np.abs(row_diffs(calib, calib.rectify(0.0), left, right))))


def test_the_truth_rectifies_its_own_matches() -> None:
    """The yardstick itself: exact calibration, (almost) zero row error."""
    assert true_row_error(StereoCalibration.of_geometry(geometry())) < 1e-3


@pytest.mark.slow
def test_poor_coverage_chooses_a_constrained_model() -> None:
    vs = crowded()
    assert coverage([v.left for v in vs], (W, H), BOARD) < 0.2  # the set is what it says
    chosen, report = calibrate(vs, BOARD, (W, H))
    forced, _ = calibrate(vs, BOARD, (W, H), model="plumb_bob")
    assert report.model.startswith("constrained"), report.model_selection.why
    assert report.model_selection.chosen == report.model
    # the choice is right by the truth: rows over the whole image, focal length, baseline
    truth = StereoCalibration.of_geometry(geometry())
    assert true_row_error(chosen) < 0.5 * true_row_error(forced)
    assert true_row_error(chosen) < 0.1
    assert chosen.K1[0, 0] == pytest.approx(truth.K1[0, 0], rel=0.005)
    assert chosen.baseline_m == pytest.approx(truth.baseline_m, rel=0.005)


@pytest.mark.slow
def test_well_spread_views_choose_the_full_model() -> None:
    vs = spread_out()
    chosen, report = calibrate(vs, BOARD, (W, H))
    assert report.model == "plumb_bob", report.model_selection.why
    constrained, _ = calibrate(vs, BOARD, (W, H), model="constrained")
    # the sim's lenses have a tangential term the constrained model cannot hold
    assert true_row_error(chosen) < 0.5 * true_row_error(constrained)
    truth = StereoCalibration.of_geometry(geometry())
    assert chosen.K1[0, 0] == pytest.approx(truth.K1[0, 0], rel=0.002)
    assert chosen.baseline_m == pytest.approx(truth.baseline_m, rel=0.002)


@pytest.mark.slow
def test_the_report_lists_every_candidate_with_held_out_scores() -> None:
    _calib, report = calibrate(crowded(), BOARD, (W, H))
    doc = report.as_dict()["model_selection"]
    assert [c["model"] for c in doc["candidates"]] == list(BY_NAME)
    assert doc["chosen"] in BY_NAME and doc["chosen"] in doc["why"]
    for c in doc["candidates"]:
        rows = c["heldout_row_err_px"]
        assert 0 < rows["median"] <= rows["p95"] and rows["rms"] > 0
        assert 0 < c["heldout_reproj_px"] < 1.0
    assert doc["folds"] == 12


@pytest.mark.slow
def test_a_forced_model_skips_the_selection() -> None:
    calib, report = calibrate(crowded(), BOARD, (W, H), model="rational")
    assert report.model == "rational" and report.model_selection is None
    assert calib.D1.size == 8 and calib.meta["model"] == "rational"
    with pytest.raises(ValueError, match="model must be one of auto"):
        calibrate(crowded(), BOARD, (W, H), model="fisheye")  # type: ignore[arg-type]


def test_constraints_hold_in_the_fit() -> None:
    vs = crowded()
    args = ([BOARD.object_points()] * len(vs), [v.left for v in vs], [v.right for v in vs])
    same = fit(BY_NAME["constrained_same_focal"], *args, (W, H)).calib
    assert same.K1[0, 0] == same.K1[1, 1] == same.K2[0, 0] == same.K2[1, 1]
    assert same.D1[2] == same.D1[3] == same.D1[4] == 0.0
    # OpenCV's stereo_calib sample model: k1 k2 and the rational k6 only
    sample = fit(BY_NAME["sample_rational"], *args, (W, H)).calib
    assert sample.K1[0, 0] == sample.K1[1, 1] == sample.K2[0, 0] == sample.K2[1, 1]
    assert sample.D1.size == 8 and not np.any(sample.D1[2:7]) and not np.any(sample.D2[2:7])
    assert sample.D1[7] != 0.0 and sample.D2[7] != 0.0
    full = fit(BY_NAME["plumb_bob"], *args, (W, H)).calib
    assert full.K1[0, 0] != full.K1[1, 1] and full.D1[2] != 0.0


def test_folds_are_capped_and_spread() -> None:
    assert fold_indices(5, 12) == [0, 1, 2, 3, 4]
    folds = fold_indices(30, 12)
    assert len(folds) == 12 and folds[0] == 0 and folds[-1] == 29
