"""The renderer: geometry exact, disparity right, code readable, output reproducible."""

from __future__ import annotations

import numpy as np
import pytest
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.rectify import Rectifier
from rigsync.depth.matcher import Matcher
from rigsync.depth.params import MatcherParams
from rigsync.drivers.sim import Scene, SceneView, SimConfig, code, stereo_geometry
from rigsync.drivers.sim.devices import SimCamera, SimWorld

W, H = 752, 480


def exact_calibration(cfg: SimConfig) -> StereoCalibration:
    g = stereo_geometry(cfg, W, H)
    return StereoCalibration.of_geometry(g)


def render_pair(cfg: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left and right 8-bit images with sensor noise, and the left true depth."""
    g = stereo_geometry(cfg, W, H)
    scene = Scene(cfg)
    rng = np.random.default_rng(cfg.seed)
    views = [SceneView(scene, cam, cfg.supersample).render(0.0) for cam in (g.left, g.right)]
    images = [
        np.clip(
            radiance * 200 + rng.standard_normal(radiance.shape) * cfg.noise_std, 0, 255
        ).astype(np.uint8)
        for radiance, _ in views
    ]
    return images[0], images[1], views[0][1]


def test_default_scene_is_the_uav_rig() -> None:
    g = stereo_geometry(SimConfig(), W, H)
    f = g.left.K[0, 0]
    assert f == pytest.approx(376 / np.tan(np.radians(42)))
    assert f * 0.2155 / 30.0 == pytest.approx(3.0, abs=0.01)  # 30 m -> 3 px
    assert f * 0.2155 / 1.5 == pytest.approx(60.0, abs=0.1)  # 1.5 m -> 60 px
    assert np.linalg.norm(g.T) == pytest.approx(0.2155)


def test_projection_inverts_ray_casting() -> None:
    """A ray cast through a distorted pixel projects back onto that pixel."""
    g = stereo_geometry(SimConfig(), W, H)
    for cam in (g.left, g.right):
        rays = cam.rays(1)
        vs, us = np.mgrid[0:H:37, 0:W:41]
        points = cam.C + 7.0 * rays[vs.ravel(), us.ravel()]
        px = cam.project(points)
        assert np.abs(px[:, 0] - us.ravel()).max() < 1e-3
        assert np.abs(px[:, 1] - vs.ravel()).max() < 1e-3


@pytest.mark.slow
def test_ground_truth_depth_of_the_default_scene() -> None:
    _, _, depth = render_pair(SimConfig(noise_std=0.0))
    cx, cy = W // 2, H // 2
    assert depth[cy, cx] == pytest.approx(4.0, abs=1e-4)  # the box face
    assert depth[cy, 5] == pytest.approx(12.0, abs=1e-4)  # the wall, far left


@pytest.mark.parametrize("z", [4.0, 8.0, 12.0])
@pytest.mark.slow
def test_plane_disparity_matches_fB_over_Z(z: float) -> None:
    """SGBM on the rectified rendered pair finds f·B/Z for a plane at Z."""
    cfg = SimConfig(box=None, wall_distance_m=z)
    left, right, _ = render_pair(cfg)
    rect = Rectifier(exact_calibration(cfg))
    lr, rr = rect.rectify(left, right)
    params = MatcherParams()
    disp = Matcher(params, (0, 120, W, 240)).compute(lr, rr)
    # right of the band OpenCV leaves blind (min_disparity + num_disparities columns)
    seen = disp[120:360, params.min_disparity + params.num_disparities :]
    expected = rect.rectification.fx * rect.rectification.baseline_m / z
    valid = seen[np.isfinite(seen)]
    assert valid.size > 0.97 * seen.size
    assert abs(float(np.median(valid)) - expected) < 0.25


def test_code_round_trip() -> None:
    img = np.full((H, W), 128, np.uint8)
    for seq in (0, 1, 5, 0x80000001, 123456789, 2**32 - 1):
        code.stamp(img, seq)
        assert code.decode(img) == seq
    code.stamp(img, 2**32 + 7)  # 32 bits: wraps
    assert code.decode(img) == 7


def test_code_layout() -> None:
    img = np.full((16, 300), 128, np.uint8)
    code.stamp(img, 0b101 << 29)  # bits 31 and 29 set
    assert (img[:8, 0:8] == 255).all()
    assert (img[:8, 8:16] == 0).all()
    assert (img[:8, 16:24] == 255).all()
    assert (img[:8, 24:256] == 0).all()
    assert (img[8:, :] == 128).all() and (img[:, 256:] == 128).all()


@pytest.mark.slow
def test_images_are_reproducible_for_a_seed() -> None:
    def image(seed: int) -> np.ndarray:
        world = SimWorld.create(f"repro-{seed}", SimConfig(seed=seed), W, H)
        cam = SimCamera("c", channel=world.channel, side="right")
        cam.open()
        try:
            return cam._image(world, 42, 2.1, 0.0)
        finally:
            cam.close()
            SimWorld.remove(world.channel)

    a, b, c = image(3), image(3), image(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert code.decode(a) == 42


def test_moving_box_approaches() -> None:
    from rigsync.drivers.sim import MovingBoxConfig

    box = MovingBoxConfig(z_start=10.0, z_end=2.0, speed_mps=2.0)
    cfg = SimConfig(box=None, moving_boxes=[box])
    g = stereo_geometry(cfg, W, H)
    view = SceneView(Scene(cfg), g.left, 1)
    for t, z in ((0.0, 10.0), (1.0, 8.0), (3.5, 3.0)):
        _, depth = view.render(t)
        assert depth[H // 2, W // 2] == pytest.approx(z, abs=1e-3)
    _, depth = view.render(4.0)  # reached z_end: starts over
    assert depth[H // 2, W // 2] == pytest.approx(10.0, abs=1e-3)


def test_a_static_render_is_shared_only_by_views_of_the_same_scene_and_camera() -> None:
    """A rebuilt rig's views reuse the static render (seconds at 752x480); a
    scene or camera that differs in anything renders afresh."""
    cfg = SimConfig()
    g = stereo_geometry(cfg, 160, 120)
    first = SceneView(Scene(cfg), g.left, 1).render(0.0)[0]
    again = SceneView(Scene(cfg), g.left, 1).render(0.0)[0]
    assert again is first  # the same arrays, not a copy rendered again
    with pytest.raises(ValueError):
        first[0, 0] = 0.0  # read-only: no view can change another's
    nearer = cfg.model_copy(update={"box": cfg.box.model_copy(update={"z": 3.0})})
    others = [
        SceneView(Scene(nearer), g.left, 1).render(0.0)[0],  # the box moved
        SceneView(Scene(cfg), g.right, 1).render(0.0)[0],  # the other camera
        SceneView(Scene(cfg), g.left, 2).render(0.0)[0],  # supersampled
    ]
    assert all(o is not first for o in others)
    assert not np.array_equal(others[0], first) and not np.array_equal(others[1], first)
    by_hand = Scene(cfg)
    by_hand.add_static([])  # surfaces the config does not describe: never shared
    assert SceneView(by_hand, g.left, 1).render(0.0)[0] is not first
