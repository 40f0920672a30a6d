"""The ``uvc_pair`` rig family on real recordings (lossless FFV1 through the
real cv2.VideoCapture path): the size a calibration is checked against is
the one the sources deliver, a camera's own ``loop`` over the shared one,
the approximate-time tolerance of half a frame period by default, and the
capture counters where ``/rigs/{rig}/health`` lists them."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from rigsync.calibration.io import load_source, save_calibration
from rigsync.calibration.model import StereoCalibration
from rigsync.drivers.base import DeviceConfigError, DeviceNotFound
from rigsync.drivers.sim import code
from rigsync.drivers.sim.config import SimConfig
from rigsync.drivers.sim.scene import stereo_geometry
from rigsync.drivers.uvc import FAMILY, EndOfStream, UVCCamera, UvcPairCameras, UvcSettings
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app
from rigsync.server.metrics import device_counters
from rigsync.sync.strategies import make_pairer

from tests.videos import numbered_frames, render_sim_views, write_video
from tests.waiting import wait_until

UEYE_W, UEYE_H = 752, 480  # the source rig's size, not the uvc_pair default 640x480
W, H = 320, 48
BOX_M = 4.0


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Short numbered recordings: two alike (25 fps), one of another size."""
    d = tmp_path_factory.mktemp("uvc-family")
    return {
        "left": write_video(d / "left.mkv", numbered_frames(5, W, H), 25.0),
        "right": write_video(d / "right.mkv", numbered_frames(5, W, H), 25.0),
        "narrow": write_video(d / "narrow.mkv", numbered_frames(5, W - 64, H), 25.0),
        "fast": write_video(d / "fast.mkv", numbered_frames(5, W, H), 50.0),
    }


def pair_config(
    left: Path | str, right: Path | str, calibration: Path | None = None, /, **cameras: object
) -> SimpleNamespace:
    """A uvc_pair config of two devices; ``cameras`` may name ``left`` or
    ``right`` again to give a camera more keys."""
    cams = UvcPairCameras.model_validate(
        {"left": {"device": str(left)}, "right": {"device": str(right)}, **cameras}
    )
    return SimpleNamespace(
        name="pair", kind="uvc_pair", cameras=cams, calibration=calibration or Path("c.yaml")
    )


# -- (a) the size the sources deliver -------------------------------------------------


def test_a_replays_calibration_is_checked_against_the_files_size_not_the_default(
    small: dict[str, Path], tmp_path: Path
) -> None:
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(stereo_geometry(SimConfig(), W, H)))
    config = pair_config(small["left"], small["right"], calib)  # width/height left at 640x480
    assert (config.cameras.width, config.cameras.height) == (640, 480)
    parts = FAMILY.build(config)
    assert parts.calibration.image_size == (W, H)
    assert config.cameras.image_size == (W, H)  # what the server's config.image_size reads
    assert load_source(parts.calibration).image_size == (W, H)  # the check passes
    # a replay is asked for no size it was not given: nothing to "differ" from
    assert parts.left.requested == {} and parts.right.requested == {}
    with parts.left as cam:
        assert cam.info().extra["mismatch"] == []


def test_a_calibration_of_the_default_size_is_refused_for_the_files(
    small: dict[str, Path], tmp_path: Path
) -> None:
    """The control: the same check, now against the files' real size, still refuses."""
    calib = tmp_path / "default-size.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(stereo_geometry(SimConfig(), 640, 480)))
    parts = FAMILY.build(pair_config(small["left"], small["right"], calib))
    with pytest.raises(ValueError, match=rf"expected {W}x{H} \(the images\), got 640x480"):
        load_source(parts.calibration)


def test_a_configured_size_the_files_do_not_have_is_a_warning_not_an_error(
    small: dict[str, Path], caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="rigsync.drivers.uvc"):
        parts = FAMILY.build(pair_config(small["left"], small["right"], width=640, height=480))
        with parts.left as cam:
            info = cam.info()
    assert parts.calibration.image_size == (W, H)
    # what was asked is still recorded beside what the file gave
    assert info.extra["requested"] == {"width": 640, "height": 480}
    assert info.extra["actual"]["width"] == W and info.extra["actual"]["height"] == H
    assert sorted(info.extra["mismatch"]) == ["height", "width"]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("640x480" in m and f"{W}x{H}" in m for m in warnings), warnings


def test_two_replays_of_different_sizes_are_refused_naming_both(small: dict[str, Path]) -> None:
    with pytest.raises(DeviceConfigError) as err:
        FAMILY.build(pair_config(small["left"], small["narrow"]))
    message = str(err.value)
    assert f"{W}x{H}" in message and f"{W - 64}x{H}" in message
    assert str(small["narrow"]) in message


def test_a_missing_replay_fails_the_build_and_the_config_keeps_its_size(tmp_path: Path) -> None:
    config = pair_config(tmp_path / "gone.mkv", tmp_path / "gone.mkv", width=800, height=600)
    with pytest.raises(DeviceNotFound, match=r"gone\.mkv"):
        FAMILY.build(config)
    assert config.cameras.image_size == (800, 600)  # asked of a config: no exception


def test_a_live_camera_is_checked_against_the_size_asked_for() -> None:
    parts = FAMILY.build(pair_config("/dev/video0", "/dev/video2", width=800, height=600))
    assert parts.calibration.image_size == (800, 600)
    assert parts.left.expect_size == (800, 600) and parts.right.expect_size == (800, 600)
    assert parts.left.requested == {"width": 800, "height": 600, "fps": 30.0}


def test_a_source_that_reads_back_another_size_is_refused_at_open(
    small: dict[str, Path],
) -> None:
    """A device that gives another size than its calibration's is refused at
    open with both sizes (a file stands in: what it reads back is its size)."""
    cam = UVCCamera("cam", str(small["left"]), width=640, height=480, expect_size=(640, 480))
    with pytest.raises(DeviceConfigError) as err:
        cam.open()
    message = str(err.value)
    assert f"gives {W}x{H}" in message and "expected 640x480" in message
    assert "asked for 640x480" in message and str(small["left"]) in message
    assert cam._cap is None  # released, not left open
    with UVCCamera("cam", str(small["left"]), expect_size=(W, H)) as ok:  # the control
        ok.start()
        assert ok.read(5.0).image.shape == (H, W)


# -- (c) a camera's own loop ----------------------------------------------------------


def test_a_cameras_own_loop_overrides_the_shared_one(small: dict[str, Path]) -> None:
    parts = FAMILY.build(pair_config(small["left"], small["right"], loop=False))
    assert (parts.left.loop, parts.right.loop) == (False, False)
    own_off = {"device": str(small["left"]), "loop": False}
    parts = FAMILY.build(pair_config(small["left"], small["right"], loop=True, left=own_off))
    assert (parts.left.loop, parts.right.loop) == (False, True)
    own_on = {"device": str(small["left"]), "loop": True}
    parts = FAMILY.build(pair_config(small["left"], small["right"], left=own_on))
    assert (parts.left.loop, parts.right.loop) == (True, False)
    # and it does loop: seven frames from a five-frame file, while the other ends
    with parts.left as left, parts.right as right:
        left.start()
        right.start()
        codes = [code.decode(left.read(5.0).image) for _ in range(7)]
        with pytest.raises(EndOfStream):
            for _ in range(7):
                right.read(5.0)
    assert len(codes) == 7 and set(codes) <= {0, 1, 2, 3, 4}


def test_a_cameras_loop_is_validated_as_the_shared_one_is(small: dict[str, Path]) -> None:
    body = {"left": {"device": str(small["left"])}, "right": {"device": str(small["right"])}}
    with pytest.raises(ValidationError) as shared:
        UvcPairCameras.model_validate({**body, "loop": "sometimes"})
    with pytest.raises(ValidationError) as own:
        UvcPairCameras.model_validate(
            {**body, "left": {"device": str(small["left"]), "loop": "sometimes"}}
        )
    assert [e["loc"] for e in shared.value.errors()] == [("loop",)]
    assert [e["loc"] for e in own.value.errors()] == [("left", "loop")]
    assert own.value.errors()[0]["type"] == shared.value.errors()[0]["type"] == "bool_parsing"
    with pytest.raises(ValidationError, match="extra"):  # other keys are still refused
        UvcPairCameras.model_validate(
            {**body, "left": {"device": str(small["left"]), "looping": True}}
        )


# -- (d) the tolerance: half a frame period by default --------------------------------


def test_the_default_tolerance_is_half_the_configured_period() -> None:
    field = UvcSettings.model_fields["sync_tolerance_ms"]
    assert field.default is None and "half a frame period" in (field.description or "")
    parts = FAMILY.build(pair_config("/dev/video0", "/dev/video2", fps=20.0))
    pairer = make_pairer(parts.pairing, **parts.pairing_params)
    assert pairer.tolerance_ns == 25_000_000  # half of 50 ms
    parts = FAMILY.build(pair_config("/dev/video0", "/dev/video2", sync_tolerance_ms=4.0))
    assert make_pairer(parts.pairing, **parts.pairing_params).tolerance_ns == 4_000_000


def test_two_replays_pair_within_half_the_period_they_are_handed_out_at(
    small: dict[str, Path],
) -> None:
    parts = FAMILY.build(pair_config(small["left"], small["right"]))  # cameras.fps 30
    assert make_pairer(parts.pairing, **parts.pairing_params).tolerance_ns == 20_000_000  # 25 fps
    parts = FAMILY.build(pair_config(small["left"], small["right"], replay_fps=10.0))
    assert make_pairer(parts.pairing, **parts.pairing_params).tolerance_ns == 50_000_000


def test_replays_of_two_rates_pair_at_the_configured_one_and_say_so(
    small: dict[str, Path], caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="rigsync.drivers.uvc"):
        parts = FAMILY.build(pair_config(small["left"], small["fast"], fps=20.0))
    assert parts.pairing_params == {"fps": 20.0}
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("25 fps" in m and "50 fps" in m and "replay_fps" in m for m in warnings), warnings


def test_image_sequences_are_paced_at_the_configured_rate(tmp_path: Path) -> None:
    """A sequence of images has no rate of its own: cameras.fps paces it."""
    import cv2

    for side in ("l", "r"):
        for i, img in enumerate(numbered_frames(3, W, H)):
            cv2.imwrite(str(tmp_path / f"{side}{i:03d}.png"), img)
    seq = {side: str(tmp_path / f"{side}%03d.png") for side in ("l", "r")}
    parts = FAMILY.build(pair_config(seq["l"], seq["r"]))  # cameras.fps left at 30
    assert parts.calibration.image_size == (W, H)
    assert parts.pairing_params == {"fps": 30.0}
    with parts.left as cam:
        cam.start()
        assert code.decode(cam.read(5.0).image) == 0
        assert cam.info().fps == 30.0
    parts = FAMILY.build(pair_config(seq["l"], seq["r"], fps=12.0))
    with parts.right as cam:
        assert cam.info().fps == 12.0


# -- (b) what the device gave, where the service shows it ------------------------------


def test_the_capture_counters_are_among_the_devices_counters(small: dict[str, Path]) -> None:
    with UVCCamera("cam", str(small["left"]), loop=True) as cam:
        cam.start()
        for _ in range(7):
            cam.read(5.0)
        cam.stop()  # the thread ended: its counters hold still
        counters = device_counters(cam)
        stats = cam.capture_stats.as_dict()
    assert counters["captured"] >= 7 and counters["loops"] >= 1
    assert {k: counters[k] for k in ("captured", "dropped", "loops")} == stats


# -- the reviewer's rig, end to end ---------------------------------------------------


def replays_of_the_sim(tmp_path: Path, name: str, **cameras: object) -> Any:
    """A uvc_pair rig replaying 752x480 recordings of the sim's views (looping),
    with their exact 752x480 calibration; ``cameras`` adds shared keys."""
    views = render_sim_views(UEYE_W, UEYE_H, SimConfig())
    left = write_video(tmp_path / "left.mkv", [views.left] * 4, 15.0)
    right = write_video(tmp_path / "right.mkv", [views.right] * 4, 15.0)
    calib = tmp_path / "sim.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(views.geometry))
    return rig_model("uvc_pair").model_validate(
        {
            "kind": "uvc_pair",
            "name": name,
            "cameras": {
                **cameras,
                "left": {"device": str(left), "loop": True},
                "right": {"device": str(right), "loop": True},
            },
            "calibration": str(calib),
        }
    )


@pytest.mark.slow
def test_a_uvc_pair_replaying_752x480_files_at_the_default_size_runs(tmp_path: Path) -> None:
    """Two 752x480 recordings, cameras.width/height left at 640x480: the rig
    runs on the files' size, with its 752x480 calibration, to the box's depth."""
    rig = replays_of_the_sim(tmp_path, "uvc-752")
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        base = f"/rigs/{rig.name}"
        wait_until(lambda: client.get(f"{base}/scans/latest").status_code == 200, 90, "a scan")
        detail = client.get(base).json()
        # 3 pairs, and the 4-frame files looped at least once (all 4 frames read)
        health = wait_until(
            lambda: (
                (h := client.get(f"{base}/health").json())["pairs"] >= 3
                and h["devices"]["left"]["counters"]["loops"] >= 1
                and h
            ),
            60,
            "3 pairs and a loop",
        )
        scans = client.get(f"{base}/scans/latest").json()
    assert detail["error"] is None and detail["image_size"] == [UEYE_W, UEYE_H], detail
    assert health["skew"]["max_s"] < 0.5 / 15.0  # within half the files' period
    counters = health["devices"]["left"]["counters"]
    assert counters["captured"] >= 4 and counters["loops"] >= 1, counters
    ranges = [r for r in scans["horizontal"]["ranges"] if r is not None]
    assert min(ranges) == pytest.approx(BOX_M, rel=0.03)


@pytest.mark.slow
def test_health_shows_what_each_camera_was_asked_for_and_gave(tmp_path: Path) -> None:
    """Issue 12: what the device really gave is recorded: a 640 px width asked of
    752 px recordings is in /rigs/{rig}/health beside what the files give."""
    rig = replays_of_the_sim(tmp_path, "uvc-asked", width=640)
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        base = f"/rigs/{rig.name}"
        wait_until(lambda: client.get(f"{base}/scans/latest").status_code == 200, 90, "a scan")
        devices = client.get(f"{base}/health").json()["devices"]
    for side in ("left", "right"):
        fmt = devices[side]["format"]
        assert fmt["requested"]["width"] == 640, fmt
        assert (fmt["actual"]["width"], fmt["actual"]["height"]) == (UEYE_W, UEYE_H), fmt
        assert fmt["mismatch"] == ["width"], fmt


def test_a_roi_is_checked_against_the_files_size(tmp_path: Path) -> None:
    """A ROI as wide as 752 px recordings fits them, though not the 640 px default."""
    left = write_video(tmp_path / "l.mkv", numbered_frames(3, UEYE_W, H), 25.0)
    right = write_video(tmp_path / "r.mkv", numbered_frames(3, UEYE_W, H), 25.0)
    doc = {
        "kind": "uvc_pair",
        "name": "uvc-roi",
        "cameras": {"left": {"device": str(left)}, "right": {"device": str(right)}},
        "roi": [0, 0, UEYE_W, H],
    }
    rig = rig_model("uvc_pair").model_validate(doc)
    assert list(rig.roi) == [0, 0, UEYE_W, H]
    with pytest.raises(ValidationError, match=r"must lie inside the 752x48 image"):
        rig_model("uvc_pair").model_validate({**doc, "roi": [0, 0, UEYE_W + 1, H]})
