"""Stereo visual odometry against the sim rig's ground truth.

The sequence: 200 pairs along the ~10 m turning path (two 60 deg turns, roll and
pitch wobble, a height bob) through a textured room, rendered raw (with the
lens distortion and the right camera's small rotation) and rectified with the
exact calibration, as a rig would hand pairs to the odometry.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.rectify import Rectifier
from rigsync.depth.odometry import (
    OPTICAL_TO_BODY,
    OdometryParams,
    OdometryResult,
    StereoOdometry,
    quaternion_xyzw,
    rotation_angle_deg,
)
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.motion import Pose, render_sequence, room_around, turning_path
from scipy.spatial.transform import Rotation

W, H = 480, 320
PAIRS = 200


class Sequence:
    def __init__(self) -> None:
        path = turning_path()
        self.geometry = stereo_geometry(SimConfig(), W, H)
        self.calib = StereoCalibration.of_geometry(self.geometry)
        self.rectifier = Rectifier(self.calib)
        frames = list(render_sequence(room_around(path), self.geometry, path.poses(PAIRS)))
        self.pairs = [self.rectifier.rectify(f.left, f.right) for f in frames]
        self.first_raw = frames[0]
        origin = frames[0].pose
        self.truth: list[Pose] = [f.pose.relative_to(origin) for f in frames]
        self.distance = sum(
            float(np.linalg.norm(b.C - a.C)) for a, b in itertools.pairwise(self.truth)
        )

    def run(self, odo: StereoOdometry, n: int = PAIRS, imu: bool = False) -> list[OdometryResult]:
        return [
            odo.update(left, right, float(i), rotation=self.truth[i].R if imu else None)
            for i, (left, right) in enumerate(self.pairs[:n])
        ]


@pytest.fixture(scope="module")
def seq() -> Sequence:
    return Sequence()


@pytest.fixture(scope="module")
def default_run(seq: Sequence) -> list[OdometryResult]:
    return seq.run(StereoOdometry(seq.calib))


def travelled(seq: Sequence, i: int) -> float:
    """Metres along the true path to pair i."""
    return sum(float(np.linalg.norm(b.C - a.C)) for a, b in itertools.pairwise(seq.truth[: i + 1]))


def drift(seq: Sequence, result: OdometryResult, i: int) -> tuple[float, float]:
    """(translation error % of the distance travelled to pair i, rotation error deg)."""
    truth = seq.truth[i]
    error = float(np.linalg.norm(result.position - truth.C))
    return 100.0 * error / travelled(seq, i), rotation_angle_deg(result.rotation.T @ truth.R)


@pytest.mark.slow
def test_default_estimator_drifts_less_than_2_percent_and_1_degree(
    seq: Sequence, default_run: list[OdometryResult]
) -> None:
    assert 9.5 < seq.distance < 10.5
    assert all(r.ok for r in default_run)
    assert default_run[-1].resets == 0
    translation_pct, rotation_deg = drift(seq, default_run[-1], PAIRS - 1)
    assert translation_pct <= 2.0
    assert rotation_deg <= 1.0
    # and all along the way, not just by luck at the end: every pair past the first metre
    along = [drift(seq, r, i) for i, r in enumerate(default_run) if travelled(seq, i) >= 1.0]
    assert len(along) > PAIRS // 2
    assert max(t for t, _ in along) <= 2.0 and max(r for _, r in along) <= 1.0


@pytest.mark.slow
def test_a_wrong_baseline_shows_as_drift(seq: Sequence) -> None:
    """Control: the drift check can fail. A calibration whose baseline is 10 %
    long scales every triangulated point, and so the path, by 10 %."""
    g = seq.geometry
    T = g.T * 1.1
    calib = StereoCalibration(
        seq.calib.image_size, g.left.K, g.left.D, g.right.K, g.right.D, g.R, T
    )
    n = 60
    results = seq.run(StereoOdometry(calib), n=n)
    translation_pct, _ = drift(seq, results[-1], n - 1)
    assert translation_pct > 5.0


@pytest.mark.slow
def test_increments_compose_to_the_pose(default_run: list[OdometryResult]) -> None:
    """X_now = R X_prev + t for each pair's increment, and the pose maps the
    current camera into the first: so pose_k = pose_(k-1) composed with the
    inverse increment."""
    for prev, cur in itertools.pairwise(default_run[:60]):
        rot = prev.rotation @ cur.R.T
        pos = prev.position - prev.rotation @ cur.R.T @ cur.t
        np.testing.assert_allclose(rot, cur.rotation, atol=1e-9)
        np.testing.assert_allclose(pos, cur.position, atol=1e-9)
    moving = [np.linalg.norm(r.t) for r in default_run[1:60]]
    assert min(moving) > 0.02  # 5 cm steps: increments are not identities


@pytest.mark.slow
def test_json_poses_in_both_frames(seq: Sequence, default_run: list[OdometryResult]) -> None:
    i = 100  # after the first straight and the right turn
    r = default_run[i]
    doc = r.to_json()
    assert doc["position"] == pytest.approx(list(r.position))
    expected_q = Rotation.from_matrix(r.rotation).as_quat()  # scipy: (x, y, z, w)
    expected_q = expected_q if expected_q[3] >= 0 else -expected_q
    assert doc["quaternion"] == pytest.approx(list(expected_q), abs=1e-9)
    body = r.to_json("body")
    x, y, z = r.position
    assert body["position"] == pytest.approx([z, -x, -y])  # forward, left, up
    # the rig went forward and turned right: in the body frame, +x and -y
    assert body["position"][0] > 3.5 and body["position"][1] < -0.8
    yaw = Rotation.from_quat(body["quaternion"]).as_euler("ZYX", degrees=True)[0]
    truth_yaw = np.degrees(np.arctan2(seq.truth[i].R[0, 2], seq.truth[i].R[2, 2]))
    assert yaw == pytest.approx(-truth_yaw, abs=0.5)  # a right turn is a negative yaw about up
    assert doc["ok"] is True and set(doc["features"]) == {
        "left",
        "right",
        "stereo",
        "temporal",
        "tracked",
        "inliers",
    }
    c = doc["features"]
    assert c["left"] >= c["stereo"] >= c["inliers"] > 50 and c["temporal"] >= c["tracked"]
    assert 0.0 < doc["reprojection_px"] < 1.0
    np.testing.assert_allclose(OPTICAL_TO_BODY @ OPTICAL_TO_BODY.T, np.eye(3))


def test_stereo_points_lie_on_the_true_surfaces(seq: Sequence) -> None:
    """Left-right matches keep to the rectified rows with positive disparity,
    and the triangulated points match the renderer's true depth."""
    odo = StereoOdometry(seq.calib)
    uv, ur, xyz = odo.match_stereo(*seq.pairs[0])
    assert len(uv) > 200
    assert np.all(uv[:, 0] - ur > 0)
    rect = seq.rectifier.rectification
    raw = xyz @ rect.R1  # rectified -> raw left frame (R1 maps raw to rectified)
    px = seq.geometry.left.project(raw)
    depth = seq.first_raw.left_depth
    ix = np.clip(np.round(px).astype(int), 0, [W - 1, H - 1])
    truth = depth[ix[:, 1], ix[:, 0]]
    rel = np.abs(raw[:, 2] - truth) / truth
    assert np.median(rel) < 0.01
    assert np.mean(rel < 0.05) > 0.9  # a few at depth edges, where a pixel is two surfaces


def test_quaternion_matches_an_independent_conversion() -> None:
    rng = np.random.default_rng(3)
    for q in Rotation.random(50, random_state=rng):
        R = q.as_matrix()
        expected = q.as_quat()
        expected = expected if expected[3] >= 0 else -expected
        np.testing.assert_allclose(quaternion_xyzw(R), expected, atol=1e-12)


@pytest.mark.slow
def test_ome6_tracks_a_short_stretch(seq: Sequence) -> None:
    n = 30
    results = seq.run(StereoOdometry(seq.calib, estimator="ome6"), n=n)
    assert all(r.ok for r in results) and results[-1].estimator == "ome6"
    translation_pct, rotation_deg = drift(seq, results[-1], n - 1)
    assert translation_pct < 3.0 and rotation_deg < 0.5


@pytest.mark.slow
def test_ome3_keeps_the_given_rotation(seq: Sequence) -> None:
    n = 30
    results = seq.run(StereoOdometry(seq.calib, estimator="ome3"), n=n, imu=True)
    for i, r in enumerate(results):
        assert rotation_angle_deg(r.rotation.T @ seq.truth[i].R) < 0.01
    translation_pct, _ = drift(seq, results[-1], n - 1)
    assert translation_pct < 3.0
    odo = StereoOdometry(seq.calib, estimator="ome3")
    with pytest.raises(ValueError, match=r"rotation: the ome3 estimator needs .* pair 0$"):
        odo.update(*seq.pairs[0], 0.0)
    odo.update(*seq.pairs[0], 0.0, rotation=np.eye(3))
    with pytest.raises(ValueError, match=r"rotation: the ome3 estimator needs .* pair 1$"):
        odo.update(*seq.pairs[1], 1.0)


@pytest.mark.slow
def test_ome3_takes_the_given_rotation_after_a_gap_in_a_turn(seq: Sequence) -> None:
    """Tracking lost for 15 pairs while the camera turns: the map starts again at
    the rotation the IMU gives for that pair, not at the one held over the gap."""
    gap = 15
    start = next(
        i
        for i in range(5, PAIRS - gap - 10)
        if rotation_angle_deg(seq.truth[i].R.T @ seq.truth[i + gap].R) > 5.0
    )
    odo = StereoOdometry(seq.calib, estimator="ome3")
    blank = np.full((H, W), 128, np.uint8)
    out = []
    for i in range(start + gap + 11):
        left, right = seq.pairs[i] if not start <= i < start + gap else (blank, blank)
        out.append(odo.update(left, right, float(i), rotation=seq.truth[i].R))
    a, b = start + gap, start + gap + 10
    assert odo.resets >= 1 and all(r.ok for r in out[a:])
    assert rotation_angle_deg(out[b].rotation.T @ seq.truth[b].R) < 0.01
    # the way travelled since the map started again: direction and length
    moved, true = out[b].position - out[a].position, seq.truth[b].C - seq.truth[a].C
    assert np.linalg.norm(moved - true) < 0.05 * np.linalg.norm(true), (moved, true)


def test_lost_tracking_is_flagged_counted_and_recovered(seq: Sequence) -> None:
    odo = StereoOdometry(seq.calib)
    for i in range(5):
        odo.update(*seq.pairs[i], float(i))
    held = odo.last
    assert held is not None and held.ok
    blank = np.full((H, W), 128, np.uint8)
    lost = odo.update(blank, blank, 5.0)
    assert (lost.ok, lost.resets, lost.features["stereo"]) == (False, 1, 0)
    np.testing.assert_allclose(lost.position, held.position)  # the pose holds
    again = [odo.update(*seq.pairs[i], float(i)) for i in range(6, 12)]
    assert all(r.ok for r in again) and again[-1].resets == 1
    # tracking starts over from the held pose: the path resumes from there
    step = np.linalg.norm(again[-1].position - held.position)
    assert 0.05 < step < 0.5


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("estimator", "lm", "estimator must be one of"),
        ("features", "surf", "features must be one of"),
        ("ratio", 1.5, "ratio must be in"),
        ("min_tracked", 2, "min_tracked must be at least 6"),
    ],
)
def test_bad_parameters_name_the_field(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message) as exc:
        OdometryParams(**{field: value})
    assert repr(value) in str(exc.value) or str(value) in str(exc.value)


def test_sift_on_request(seq: Sequence) -> None:
    odo = StereoOdometry(seq.calib, features="sift")
    results = [odo.update(*seq.pairs[i], float(i)) for i in range(4)]
    assert odo.params.features == "sift" and all(r.ok for r in results)
    translation = np.linalg.norm(results[-1].position - seq.truth[3].C)
    assert translation < 0.02  # 15 cm travelled
