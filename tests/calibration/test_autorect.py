"""Automatic re-rectification against a sim rig whose right camera was turned
by a known small angle after calibration."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from rigsync.calibration.autorect import (
    correct_rotation,
    match_features,
    row_alignment,
    row_homographies,
)
from rigsync.calibration.model import StereoCalibration
from rigsync.drivers.sim import Scene, SceneView, SimConfig, stereo_geometry

W, H = 752, 480
BASE = SimConfig(ground=True)


def exact(cfg: SimConfig) -> StereoCalibration:
    g = stereo_geometry(cfg, W, H)
    return StereoCalibration.of_geometry(g)


@functools.cache
def pair(extra_deg: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The sim pair after the right camera turned by ``extra_deg`` (x, y, z)."""
    rot = tuple(a + b for a, b in zip(BASE.right_rotation_deg, extra_deg, strict=True))
    cfg = BASE.model_copy(update={"right_rotation_deg": rot})
    g = stereo_geometry(cfg, W, H)
    scene = Scene(cfg)
    rng = np.random.default_rng(1)
    out = []
    for cam in (g.left, g.right):
        radiance, _ = SceneView(scene, cam, 2).render(0.0)
        out.append(
            np.clip(radiance * 200 + rng.normal(0, 1.5, radiance.shape), 0, 255).astype(np.uint8)
        )
    return out[0], out[1]


@pytest.mark.slow
def test_row_error_of_a_good_calibration_is_small() -> None:
    assert row_alignment(exact(BASE), *pair((0.0, 0.0, 0.0))).error_px < 0.1


@pytest.mark.slow
def test_rotation_correction_restores_the_rows() -> None:
    calib = exact(BASE)  # calibrated before the mount moved
    left, right = pair((0.3, 0.0, 0.2))  # pitch and roll of the right camera
    corrected, before, after = correct_rotation(calib, left, right)
    assert before.error_px > 1.0
    assert after.error_px < 0.3
    assert after.p95_px < 0.5
    # and the correction holds on the whole image, as the matcher sees it
    assert row_alignment(corrected, left, right).error_px < 0.3
    assert corrected.meta["autorect_deg"][0] == pytest.approx(0.3, abs=0.05)


@pytest.mark.slow
def test_row_homographies_for_an_uncalibrated_pair() -> None:
    left, right = pair((0.3, 0.0, 0.2))
    H_left, H_right, before, after = row_homographies(left, right)
    assert before.error_px > 1.0
    assert after.error_px < 0.3
    # judged on the warped images themselves, with matches found afresh by
    # another detector: the rows now agree, and neither view alone was enough
    import cv2

    warped_l = cv2.warpPerspective(left, H_left, (W, H))
    warped_r = cv2.warpPerspective(right, H_right, (W, H))
    m = match_features(warped_l, warped_r, detector="orb")
    assert np.median(np.abs(m.left[:, 1] - m.right[:, 1])) < 0.5
    only_left = match_features(warped_l, right, detector="orb")
    assert np.median(np.abs(only_left.left[:, 1] - only_left.right[:, 1])) > 0.5


def test_too_few_matches_is_a_clear_error() -> None:
    blank = np.full((H, W), 120, np.uint8)
    assert len(match_features(blank, blank).left) == 0
    with pytest.raises(ValueError, match="too few feature matches"):
        correct_rotation(exact(BASE), blank, blank)
