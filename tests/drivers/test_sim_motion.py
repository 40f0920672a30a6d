"""Scripted motion: the path is the geometry it claims, and the fast moving-camera
renderer draws what the reference renderer draws."""

from __future__ import annotations

import numpy as np
import pytest
from rigsync.drivers.sim import SceneView, SimConfig, stereo_geometry
from rigsync.drivers.sim.motion import (
    Arc,
    Pose,
    ScriptedPath,
    Straight,
    _Caster,
    _wrapped_texels,
    render_sequence,
    room_around,
    turning_path,
)
from rigsync.drivers.sim.scene import PinholeCamera, Scene


@pytest.fixture(scope="module")
def room() -> Scene:
    return room_around(turning_path())


def test_straight_then_arc_ends_where_the_circle_does() -> None:
    path = ScriptedPath((Straight(1.0), Arc(2.0, 60.0)))
    assert path.length_m == pytest.approx(1.0 + 2.0 * np.pi / 3.0)
    end = path.pose_at(path.length_m)
    # a right turn of 60 deg on a 2 m circle from (0, 0, 1) heading +z:
    # centre at (2, 0, 1); end at centre - 2 (cos 60, 0, -sin 60)
    expected = [2.0 - 2.0 * np.cos(np.pi / 3), 0.0, 1.0 + 2.0 * np.sin(np.pi / 3)]
    np.testing.assert_allclose(end.C, expected, atol=1e-9)
    # heading 60 deg to the right: the camera's z axis in the world
    assert end.R[:, 2] == pytest.approx([np.sin(np.pi / 3), 0.0, np.cos(np.pi / 3)])
    assert end.R[:, 1] == pytest.approx([0.0, 1.0, 0.0])  # no wobble: y stays down


def test_poses_are_evenly_spaced_from_the_origin() -> None:
    path = turning_path()
    poses = path.poses(101)
    np.testing.assert_allclose(poses[0].C, np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(poses[0].R, np.eye(3), atol=1e-12)
    steps = np.linalg.norm(np.diff([p.C for p in poses], axis=0), axis=1)
    # chords of an arc are a little shorter than the arc, the bob adds a little
    assert steps.sum() == pytest.approx(path.length_m, rel=0.01)
    assert steps.max() - steps.min() < 0.01 * steps.mean()
    tilt = [np.degrees(np.arccos(np.clip(p.R[1, 1], -1, 1))) for p in poses]
    assert 1.0 < max(tilt) < 3.0  # the wobble is there, and small (2 deg roll, 1.5 pitch)
    with pytest.raises(ValueError, match="n must be at least 2"):
        path.poses(1)


def test_relative_pose_is_the_pose_in_the_first_camera_frame() -> None:
    path = turning_path()
    a, b = path.pose_at(3.0), path.pose_at(5.0)
    rel = b.relative_to(a)
    X_cam = np.array([0.3, -0.2, 2.0])
    # the same world point through b directly, and through a after rel
    assert a.R @ (rel.R @ X_cam + rel.C) + a.C == pytest.approx(b.R @ X_cam + b.C)


@pytest.mark.parametrize("distance", [0.0, 4.3])
@pytest.mark.slow
def test_fast_renderer_matches_the_reference_renderer(room: Scene, distance: float) -> None:
    path = turning_path()
    scene = room
    geometry = stereo_geometry(SimConfig(), 160, 120)
    pose = path.pose_at(distance)
    (frame,) = render_sequence(scene, geometry, [pose], noise_std=0.0)
    cam = geometry.left
    posed = PinholeCamera(cam.K, cam.D, cam.width, cam.height, pose.R.T, pose.C)
    radiance, depth = SceneView(scene, posed, 1).render(0.0)
    expected = np.clip(radiance * 200.0 + 0.5, 0, 255).astype(np.uint8)
    close = np.abs(frame.left.astype(int) - expected.astype(int)) <= 1
    assert close.mean() > 0.99
    finite = np.isfinite(depth)
    assert finite.mean() > 0.99  # a closed room: every ray hits something
    assert frame.left_depth[finite] == pytest.approx(depth[finite], rel=1e-4)


def test_right_view_is_the_left_view_shifted_by_the_baseline(room: Scene) -> None:
    """The right camera's ground truth: rendering the left camera moved to the
    right camera's pose gives the right image (the rig is carried rigidly)."""
    path = turning_path()
    scene = room
    cfg = SimConfig(right_rotation_deg=(0.0, 0.0, 0.0), distortion=(0.0,) * 5)
    geometry = stereo_geometry(cfg, 160, 120)
    pose = path.pose_at(2.0)
    (pair,) = render_sequence(scene, geometry, [pose], noise_std=0.0)
    moved = Pose(pose.R, pose.C + pose.R @ np.array([cfg.baseline_m, 0.0, 0.0]))
    (shifted,) = render_sequence(scene, geometry, [moved], noise_std=0.0)
    assert np.array_equal(pair.right, shifted.left)
    assert not np.array_equal(pair.right, pair.left)


def test_wrapped_texels_are_numpys_float_modulo() -> None:
    """The fast wrap claims numpy's exact numbers for a power-of-two tile."""
    rng = np.random.default_rng(3)
    coords = np.concatenate(
        [rng.standard_normal(200_000) * scale for scale in (1e-3, 0.5, 20.0, 1e4)]
        + [np.array([0.0, 512 * 0.02, -512 * 0.02, 3 * 512 * 0.02, -1e-12])]
    )
    for texel in (0.01, 0.015, 0.02):
        want = np.mod(coords / texel, 512).astype(np.float32)
        assert np.array_equal(_wrapped_texels(coords, texel, 512), want)
    # the control: a plain subtraction of the integer part is not the same numbers
    naive = (coords / 0.02 - 512 * np.trunc(coords / 0.02 / 512)).astype(np.float32)
    assert not np.array_equal(naive, np.mod(coords / 0.02, 512).astype(np.float32))


def test_box_windows_never_cut_a_box(room: Scene, monkeypatch: pytest.MonkeyPatch) -> None:
    """Testing each box only inside its window draws what testing every
    pixel draws, along the whole path and for the right camera too."""
    path = turning_path()
    geometry = stereo_geometry(SimConfig(), 160, 120)
    poses = path.poses(24)
    windowed = list(render_sequence(room, geometry, poses, noise_std=0.0))
    full = (slice(0, 120), slice(0, 160))
    monkeypatch.setattr(_Caster, "_window", lambda self, box, R, C: full)
    everywhere = list(render_sequence(room, geometry, poses, noise_std=0.0))
    for a, b in zip(windowed, everywhere, strict=True):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
        assert np.array_equal(a.left_depth, b.left_depth)
