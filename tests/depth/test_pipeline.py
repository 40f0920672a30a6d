"""The per-pair pipeline on the sim rig's exact calibration."""

from __future__ import annotations

import numpy as np
import pytest
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.range_curve import fit_range_curve
from rigsync.depth.obstacles import ObstacleParams
from rigsync.depth.pipeline import Pipeline
from rigsync.drivers.sim import Scene, SceneView, SimConfig, stereo_geometry

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

W, H = 752, 480
ROI = (0, 120, W, 240)


def sim_pair(cfg: SimConfig):
    g = stereo_geometry(cfg, W, H)
    scene = Scene(cfg)
    images = [
        (SceneView(scene, c, 2).render(0.0)[0] * 200).astype(np.uint8) for c in (g.left, g.right)
    ]
    calib = StereoCalibration.of_geometry(g)
    return images, calib


def test_box_depth_and_timings() -> None:
    (left, right), calib = sim_pair(SimConfig())
    res = Pipeline(calib, roi=ROI).process(left, right, stamp_ns=123)
    box = res.depth[200:280, 320:400]
    assert np.nanmedian(box) == pytest.approx(4.0, rel=0.01)
    assert res.depth.shape == (H, W) and np.isnan(res.depth[:120]).all()
    assert set(res.timings_ms) == {"rectify", "match", "depth", "scans", "total"}
    assert res.horizontal.stamp_ns == 123


def test_obstacle_parameters_add_the_cloud_and_the_obstacles() -> None:
    (left, right), calib = sim_pair(SimConfig())
    plain = Pipeline(calib, roi=ROI).process(left, right)
    assert plain.cloud is None and plain.obstacles is None
    res = Pipeline(calib, roi=ROI, obstacles=ObstacleParams()).process(left, right)
    assert "obstacles" in res.timings_ms
    valid = int(np.isfinite(res.depth_roi).sum())
    assert res.cloud is not None and res.cloud.shape == (round(0.1 * valid), 3)
    assert res.obstacles and res.obstacles[0].range_m == pytest.approx(4.0, rel=0.03)
    # the cloud is in the rectified left frame: its depths are the image's
    assert set(np.round(res.cloud[:, 2], 4)) <= set(
        np.round(res.depth_roi[np.isfinite(res.depth_roi)], 4)
    )


def test_organized_cloud_is_the_roi_in_the_rectified_left_frame() -> None:
    (left, right), calib = sim_pair(SimConfig())
    res = Pipeline(calib, roi=ROI).process(left, right)
    cloud = res.organized_cloud()
    assert cloud.shape == (ROI[3], ROI[2], 3)
    r = calib.rectify()
    v, u = 100, 360  # on the box, in the ROI
    z = res.depth_roi[v, u]
    assert np.isfinite(z)
    np.testing.assert_allclose(
        cloud[v, u],
        [(u - r.cx) * z / r.fx, (v + ROI[1] - r.cy) * z / r.fy, z],
        rtol=1e-5,
    )
    assert np.isnan(cloud[~np.isfinite(res.depth_roi)]).all()


def test_a_fitted_range_curve_replaces_fB_over_d() -> None:
    (left, right), calib = sim_pair(SimConfig())
    rect = calib.rectify()
    fb = rect.fx * rect.baseline_m
    d = np.array([4.0, 6.0, 10.0, 20.0, 40.0, 60.0])
    curve = fit_range_curve(d, fb / d, "inverse")  # the same law, learnt from points
    with_curve = Pipeline(calib, roi=ROI, range_curve=curve).process(left, right)
    plain = Pipeline(calib, roi=ROI).process(left, right)
    both = np.isfinite(with_curve.depth) & np.isfinite(plain.depth)
    assert both.mean() > 0.4
    np.testing.assert_allclose(with_curve.depth[both], plain.depth[both], rtol=1e-3)


def test_from_files_with_an_opencv_file_without_image_size(tmp_path) -> None:
    import cv2

    (left, right), calib = sim_pair(SimConfig())
    path = tmp_path / "stereo_calib.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in (
        ("M1", calib.K1),
        ("D1", calib.D1.reshape(1, -1)),
        ("M2", calib.K2),
        ("D2", calib.D2.reshape(1, -1)),
        ("R", calib.R),
        ("T", calib.T.reshape(3, 1)),
    ):
        fs.write(key, value)
    fs.release()
    pipe = Pipeline.from_files(path)  # UAV defaults; the size comes with the first pair
    assert pipe.rectifier is None
    res = pipe.process(left, right)
    assert pipe.roi == ROI and pipe.matcher_params.num_disparities == 64
    assert np.nanmedian(res.depth[200:280, 320:400]) == pytest.approx(4.0, rel=0.01)
