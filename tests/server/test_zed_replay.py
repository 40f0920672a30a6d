"""A ``kind: zed`` rig replaying a side-by-side recording through the whole
service: the sim scene (the box's front face 4.0 m ahead) rendered at its
exact geometry, written as a lossless FFV1 video, read back through
cv2.VideoCapture by the ZED driver, split by the side_by_side strategy,
matched with the ZED defaults (StereoBM) and served as depth and scans."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rigsync.calibration.io import save_calibration
from rigsync.calibration.model import StereoCalibration
from rigsync.drivers.sim.config import SimConfig
from rigsync.drivers.sim.scene import stereo_geometry
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app

from tests.videos import render_sim_views, write_side_by_side
from tests.videos import write_video as write_video_file
from tests.waiting import wait_until

EYE_W, EYE_H = 640, 480
BOX_M = 4.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, np.ndarray]:
    d = tmp_path_factory.mktemp("zed-replay")
    views = render_sim_views(EYE_W, EYE_H, SimConfig())
    video = write_side_by_side(d / "sbs.mkv", [views.left] * 6, [views.right] * 6, 15.0)
    calib = d / "sim-exact.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(views.geometry))
    box = np.abs(views.depth_left - BOX_M) < 0.01
    assert box.sum() > 5000, "the box is not in view: the test would prove nothing"
    # away from the box's edges, where a 21-pixel block straddles box and wall
    inner = cv2.erode(box.astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)
    return video, calib, inner


def test_zed_replay_depth_of_the_box_through_the_service(
    recording: tuple[Path, Path, np.ndarray],
) -> None:
    video, calib, inner = recording
    rig = rig_model("zed").model_validate(
        {
            "kind": "zed",
            "name": "zed-replay",
            "cameras": {"device": str(video), "loop": True},
            "calibration": str(calib),
        }
    )
    assert rig.matcher.algorithm == "bm" and rig.matcher.block_size == 21
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        base = f"/rigs/{rig.name}"
        wait_until(lambda: client.get(f"{base}/scans/latest").status_code == 200, 90, "a scan")
        detail = wait_until(
            lambda: (d := client.get(base).json())["health"]["pairing"]["pairs"] >= 3 and d,
            60,
            "three pairs",
        )
        assert detail["state"] == "running", detail
        resp = client.get(f"{base}/depth/latest", params={"format": "npy"})
        assert resp.status_code == 200
        depth = np.load(io.BytesIO(resp.content))
        scans = client.get(f"{base}/scans/latest").json()
    assert depth.shape == (EYE_H, EYE_W) and depth.dtype == np.float32
    at_box = depth[inner]
    valid = at_box[np.isfinite(at_box)]
    assert valid.size > 0.5 * at_box.size, f"{valid.size} of {at_box.size} box pixels have depth"
    assert float(np.median(valid)) == pytest.approx(BOX_M, rel=0.02)
    ranges = [r for r in scans["horizontal"]["ranges"] if r is not None]
    assert min(ranges) == pytest.approx(BOX_M, rel=0.02)


def test_a_calibration_of_another_size_fails_the_rig_naming_both(
    recording: tuple[Path, Path, np.ndarray], tmp_path: Path
) -> None:
    video, _, _ = recording
    other = tmp_path / "other.yaml"
    save_calibration(other, StereoCalibration.of_geometry(stereo_geometry(SimConfig(), 320, 240)))
    rig = rig_model("zed").model_validate(
        {
            "kind": "zed",
            "name": "zed-wrong",
            "cameras": {"device": str(video)},
            "calibration": str(other),
        }
    )
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        detail = wait_until(
            lambda: (d := client.get("/rigs/zed-wrong").json())["state"] == "failed" and d,
            30,
            "the rig failed",
        )
    assert f"{EYE_W}x{EYE_H}" in detail["reason"] and "320x240" in detail["reason"]


def test_a_uvc_pair_replays_two_recordings_paired_on_host_time(tmp_path: Path) -> None:
    """Two plain UVC cameras as two files: each replayed in real time by its
    own capture thread, paired by arrival time within half a frame period
    (the approximate-time strategy), matched and served like any pair."""
    views = render_sim_views(EYE_W, EYE_H, SimConfig())
    left = write_video_file(tmp_path / "left.mkv", [views.left] * 6, 15.0)
    right = write_video_file(tmp_path / "right.mkv", [views.right] * 6, 15.0)
    calib = tmp_path / "sim-exact.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(views.geometry))
    rig = rig_model("uvc_pair").model_validate(
        {
            "kind": "uvc_pair",
            "name": "uvc-replay",
            "cameras": {
                "left": {"device": str(left)},
                "right": {"device": str(right)},
                "width": EYE_W,
                "height": EYE_H,
                "fps": 15.0,
                "loop": True,
            },
            "calibration": str(calib),
        }
    )
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        base = f"/rigs/{rig.name}"
        wait_until(lambda: client.get(f"{base}/scans/latest").status_code == 200, 90, "a scan")
        health = wait_until(
            lambda: (h := client.get(f"{base}/health").json())["pairs"] >= 5 and h, 60, "5 pairs"
        )
        scans = client.get(f"{base}/scans/latest").json()
    assert health["skew"]["max_s"] < 0.5 / 15.0  # every pair within half a frame period
    ranges = [r for r in scans["horizontal"]["ranges"] if r is not None]
    assert min(ranges) == pytest.approx(BOX_M, rel=0.03)
