"""Accuracy of the whole pipeline against the sim scene's known geometry: the
distorted, slightly rotated raw pair goes through rectification, SGBM with the
UAV rig's parameters, depth and both scans."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from rigsync.calibration.model import StereoCalibration
from rigsync.depth.params import MatcherParams
from rigsync.depth.pipeline import Pipeline
from rigsync.drivers.sim import (
    BoxConfig,
    MovingBoxConfig,
    PinholeCamera,
    Scene,
    SceneView,
    SimConfig,
    stereo_geometry,
)

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

W, H = 752, 480
ROI = (0, 120, W, 240)


def calibration(cfg: SimConfig) -> StereoCalibration:
    g = stereo_geometry(cfg, W, H)
    return StereoCalibration.of_geometry(g)


class Rendered:
    """Raw pairs of a scene over time, and the true depth in the rectified frame."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        g = stereo_geometry(cfg, W, H)
        self.scene = Scene(cfg)
        self.views = [SceneView(self.scene, c, 2) for c in (g.left, g.right)]
        self.calib = calibration(cfg)
        r = self.calib.rectify()
        rect_cam = PinholeCamera(r.P1[:3, :3].copy(), np.zeros(5), W, H, r.R1.copy(), np.zeros(3))
        self.truth_view = SceneView(self.scene, rect_cam, 1)
        self.rng = np.random.default_rng(cfg.seed)

    def pair(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        out = []
        for view in self.views:
            radiance, _ = view.render(t)
            noisy = radiance * 200 + self.rng.normal(0, self.cfg.noise_std, radiance.shape)
            out.append(np.clip(noisy, 0, 255).astype(np.uint8))
        return out[0], out[1]

    def truth(self, t: float) -> np.ndarray:
        return self.truth_view.render(t)[1]


@functools.cache
def default_scene() -> tuple[Rendered, object]:
    scene = Rendered(SimConfig())
    result = Pipeline(scene.calib, roi=ROI).process(*scene.pair(0.0))
    return scene, result


def test_box_depth_within_1_percent() -> None:
    scene, res = default_scene()
    truth = scene.truth(0.0)
    on_box = np.abs(truth - 4.0) < 0.05  # the box's front face, in the rectified frame
    on_box[: ROI[1]] = on_box[ROI[1] + ROI[3] :] = False
    z = res.depth[on_box]
    assert np.isfinite(z).mean() > 0.9
    assert np.nanmedian(z) == pytest.approx(np.median(truth[on_box]), rel=0.01)


def test_scans_at_the_box_bearings_within_2_percent() -> None:
    _, res = default_scene()
    for scan, lo, hi in ((res.horizontal, -6.0, 11.5), (res.vertical, -10.0, 10.0)):
        ang = np.radians(np.degrees(scan.angles))
        sel = (np.degrees(ang) > lo) & (np.degrees(ang) < hi)
        # the box face at z = 4: range sqrt(x² + z²) = 4 / cos(angle)
        expected = 4.0 / np.cos(ang[sel])
        got = scan.ranges[sel]
        assert np.isfinite(got).mean() > 0.95
        assert np.nanmax(np.abs(got / expected - 1)) < 0.02


def test_wall_within_5_percent_everywhere_it_is_seen() -> None:
    _, res = default_scene()
    scan = res.horizontal
    ang = scan.angles
    wall = np.abs(np.degrees(ang)) > 15.0
    expected = 12.0 / np.cos(ang[wall])
    got = scan.ranges[wall]
    assert np.isfinite(got).mean() > 0.95  # the left edge included
    assert np.nanmax(np.abs(got / expected - 1)) < 0.05


def test_left_edge_band_is_recovered_without_harming_the_rest() -> None:
    """The leftmost min_disparity + num_disparities columns (67 on the UAV rig)
    get depths with left_edge: pad; everything right of them is unchanged."""
    cfg = SimConfig(box=BoxConfig(x=(-3.2, -2.2), y=(-0.8, 0.8), z=4.0))
    scene = Rendered(cfg)
    left, right = scene.pair(0.0)
    truth = scene.truth(0.0)[120:360]
    band = 3 + 64
    stats = {}
    for edge in ("pad", "none"):
        res = Pipeline(scene.calib, MatcherParams(left_edge=edge), ROI).process(left, right)
        z = res.depth[120:360]
        for region, cols in (("band", slice(0, band)), ("rest", slice(band, W))):
            zz, tt = z[:, cols], truth[:, cols]
            ok = np.isfinite(zz)
            rel = np.abs(zz[ok] / tt[ok] - 1)
            stats[edge, region] = (ok.mean(), float(np.median(rel)) if rel.size else math.nan)
    assert stats["none", "band"][0] == 0.0
    density, err = stats["pad", "band"]
    assert density > 0.6 and err < 0.03
    assert stats["pad", "rest"][0] == pytest.approx(stats["none", "rest"][0], abs=0.002)
    assert stats["pad", "rest"][1] == pytest.approx(stats["none", "rest"][1], abs=0.002)


def tolerance(z: float, calib: StereoCalibration) -> float:
    """1 % plus what 0.3 px of disparity is worth at z: SGBM's sub-pixel
    estimate is pulled towards whole pixels by up to about that much."""
    r = calib.rectify()
    return 0.01 * z + z * z * 0.3 / (r.fx * r.baseline_m)


def test_approaching_box_is_tracked_frame_by_frame() -> None:
    cfg = SimConfig(
        box=None,
        moving_boxes=[
            MovingBoxConfig(x=(-0.4, 0.4), y=(-0.4, 0.4), z_start=10.0, z_end=1.5, speed_mps=3.0)
        ],
    )
    scene = Rendered(cfg)
    pipe = Pipeline(scene.calib, roi=ROI)
    cy, cx = H // 2, W // 2
    for k in range(0, 56, 3):  # 20 fps: 2.8 s from 10 m to 1.5 m
        t = k / 20.0
        true_z = scene.scene.moving_box_z(0, t)
        res = pipe.process(*scene.pair(t))
        z = np.nanmedian(res.depth[cy - 5 : cy + 6, cx - 5 : cx + 6])
        tol = tolerance(true_z, scene.calib)
        assert z == pytest.approx(true_z, abs=tol), f"t={t:.2f}s"
        assert res.horizontal.range_at(0.0) == pytest.approx(true_z, abs=tol)


def test_adaptive_range_never_loses_the_approaching_box() -> None:
    cfg = SimConfig(
        box=None,
        moving_boxes=[
            MovingBoxConfig(x=(-0.4, 0.4), y=(-0.4, 0.4), z_start=10.0, z_end=1.5, speed_mps=3.0)
        ],
    )
    scene = Rendered(cfg)
    adaptive = Pipeline(scene.calib, MatcherParams(adaptive=True, adaptive_min=16), ROI)
    cy, cx = H // 2, W // 2
    ranges = []
    for k in range(56):  # every frame: the range must widen in time
        t = k / 20.0
        true_z = scene.scene.moving_box_z(0, t)
        res = adaptive.process(*scene.pair(t))
        ranges.append(res.num_disparities)
        z = np.nanmedian(res.depth[cy - 5 : cy + 6, cx - 5 : cx + 6])
        tol = tolerance(true_z, scene.calib)
        assert z == pytest.approx(true_z, abs=tol), f"t={t:.2f}s range={res.num_disparities}"
    assert min(ranges) < 64 and ranges[-1] == 64  # narrowed while far, wide when near
    assert adaptive.adaptive.narrowed > 0 and adaptive.adaptive.widened > 0
