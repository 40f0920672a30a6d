"""The UVC camera on lossless FFV1 recordings, through the real
cv2.VideoCapture path: each frame carries its index in the sim's code, so
the test reads from the pixels which frame the camera handed out."""

from __future__ import annotations

import itertools
import logging
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rigsync.drivers.base import DeviceConfigError, DeviceDisconnected, DeviceNotFound, Frame
from rigsync.drivers.sim import code
from rigsync.drivers.uvc import (
    FAMILY,
    EndOfStream,
    UVCCamera,
    UvcPairCameras,
    UvcPairFields,
    VideoSource,
    fourcc_name,
)

from tests.videos import numbered_frames, write_video
from tests.waiting import wait_until

W, H = 320, 48


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("uvc")
    return {
        "short": write_video(d / "short.mkv", numbered_frames(5, W, H), 50.0),
        "paced": write_video(d / "paced.mkv", numbered_frames(200, W, H), 25.0),
        "fast": write_video(d / "fast.mkv", numbered_frames(400, W, H), 100.0),
        "color": write_video(d / "color.mkv", numbered_frames(3, W, H, color=True), 20.0),
    }


def read_all(cam: UVCCamera, n: int, timeout: float = 30.0) -> list[Frame]:
    return [cam.read(timeout) for _ in range(n)]


def test_frames_come_through_videocapture_in_order_and_mono(videos: dict[str, Path]) -> None:
    with UVCCamera("cam", str(videos["short"])) as cam:
        cam.start()
        frames = read_all(cam, 5)
        info = cam.info()
    assert [code.decode(f.image) for f in frames] == [0, 1, 2, 3, 4]
    assert all(f.image.shape == (H, W) and f.image.dtype == np.uint8 for f in frames)
    # the pixels are those written (FFV1 is lossless; BGR -> mono keeps grey exactly)
    assert np.array_equal(frames[2].image, numbered_frames(5, W, H)[2])
    assert [f.frame_no for f in frames] == [0, 1, 2, 3, 4]
    assert info.extra["replay"] is True and (info.width, info.height) == (W, H)
    assert fourcc_name(0x31564646) == "FFV1"


def test_colour_on_request(videos: dict[str, Path]) -> None:
    with UVCCamera("cam", str(videos["color"]), color=True) as cam:
        cam.start()
        frame = cam.read(5.0)
    assert frame.image.shape == (H, W, 3)
    with UVCCamera("cam", str(videos["color"])) as cam:
        cam.start()
        assert cam.read(5.0).image.shape == (H, W)


@pytest.mark.slow
def test_replay_is_paced_at_the_files_rate(videos: dict[str, Path]) -> None:
    period_ns = 1e9 / 25.0
    frames: list[Frame] = []
    with UVCCamera("cam", str(videos["paced"])) as cam:
        started_ns = time.monotonic_ns()  # the host clock frames are stamped with
        cam.start()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            frames.append(cam.read(5.0))
        elapsed = time.monotonic() - t0
        assert cam.info().fps == 25.0
    # decoding alone would hand out all 200 frames in a fraction of a second
    assert len(frames) <= elapsed * 25.0 + 2, f"{len(frames)} frames in {elapsed:.2f}s"
    assert len(frames) >= 5
    # frame k is never handed out before its time in the recording: k periods after the
    # start (measured from the start, not from the first frame read, whose own stamp a
    # loaded machine may have made late, so that the next, punctual one looks early)
    for f in frames:
        k = code.decode(f.image)
        assert f.host_ts_ns - started_ns >= k * period_ns - 2e6, (k, f.host_ts_ns - started_ns)


def test_replay_fps_overrides_the_files_rate(videos: dict[str, Path]) -> None:
    with UVCCamera("cam", str(videos["paced"]), replay_fps=5.0) as cam:
        started_ns = time.monotonic_ns()
        cam.start()
        frames = read_all(cam, 3)
        assert cam.info().fps == 5.0
    # frame k no sooner than k periods of 5 fps after the start (at the file's 25 fps,
    # frame 2 would come 80 ms after it); from the start, not from frame 0's stamp,
    # which a loaded machine can make late (CI-like load saw frame 2 397.6 ms after it)
    for f in frames:
        k = code.decode(f.image)
        assert f.host_ts_ns - started_ns >= k * 0.2e9 - 2e6, (k, f.host_ts_ns - started_ns)
    assert code.decode(frames[2].image) >= 2


def test_two_replays_at_one_rate_share_their_phase_however_late_one_starts(
    videos: dict[str, Path],
) -> None:
    """Two recordings replayed side by side hand out frames together, as the
    cameras that made them did: the second thread starting 20 ms late (half
    a 25 fps period) must not leave its frames 20 ms from the first's for
    ever, which no pairing tolerance below a half period could then pair."""
    with (
        UVCCamera("left", str(videos["paced"])) as left,
        UVCCamera("right", str(videos["paced"])) as right,
    ):
        left.start()
        time.sleep(0.020)
        right.start()
        a: list[int] = []
        b: list[int] = []
        for _ in range(12):  # in turn: each camera hands out only its newest frame
            a.append(left.read(5.0).host_ts_ns)
            b.append(right.read(5.0).host_ts_ns)
    gaps = sorted(min(abs(t - u) for u in a) for t in b[2:])  # each right frame's nearest left
    median_gap_ms = gaps[len(gaps) // 2] / 1e6
    assert median_gap_ms < 8.0, f"right frames {median_gap_ms:.1f} ms from the nearest left one"


def test_loop_starts_over_and_the_device_clock_runs_on(videos: dict[str, Path]) -> None:
    with UVCCamera("cam", str(videos["short"]), loop=True) as cam:
        cam.start()
        frames = read_all(cam, 13)
        loops = cam.capture_stats.loops
    codes = [code.decode(f.image) for f in frames]
    assert loops >= 2
    assert any(b < a for a, b in itertools.pairwise(codes)), codes
    assert set(codes) <= {0, 1, 2, 3, 4}
    stamps = [f.device_ts_ns for f in frames]
    assert all(s is not None for s in stamps)
    assert all(b > a for a, b in itertools.pairwise(stamps)), stamps


def test_end_of_a_file_is_end_of_stream_after_the_last_frame(videos: dict[str, Path]) -> None:
    seen: list[int] = []
    with UVCCamera("cam", str(videos["short"])) as cam:
        cam.start()
        deadline = time.monotonic() + 10
        with pytest.raises(EndOfStream) as err:
            while time.monotonic() < deadline:
                seen.append(code.decode(cam.read(5.0).image))
        # it stays ended: a second read says so again, at once
        with pytest.raises(EndOfStream):
            cam.read(5.0)
    assert isinstance(err.value, DeviceDisconnected)
    assert "end of file" in str(err.value) and str(videos["short"]) in str(err.value)
    assert seen[-1] == 4  # the newest frame is handed out before the end is reported


def test_a_slow_reader_gets_the_newest_frame_and_drops_are_counted(
    videos: dict[str, Path],
) -> None:
    got: list[tuple[Frame, int]] = []
    cam = UVCCamera("cam", str(videos["fast"]))
    with cam:
        cam.start()
        for _ in range(5):
            time.sleep(0.1)  # the slow consumer under test, not a wait for a condition
            before = cam.capture_stats.captured
            got.append((cam.read(5.0), before))
        cam.stop()
        stats = cam.capture_stats.as_dict()
    for frame, captured_before in got:
        # the newest frame there was when the read began (or one captured since)
        assert frame.frame_no >= captured_before - 2, (frame.frame_no, captured_before)
        assert code.decode(frame.image) == frame.frame_no
    numbers = [f.frame_no for f, _ in got]
    assert numbers == sorted(set(numbers))
    assert stats["dropped"] >= 1
    # every frame captured was handed out, dropped, or left waiting (one at most)
    assert stats["captured"] - len(got) - stats["dropped"] in (0, 1), stats


def test_requested_format_is_read_back_and_the_difference_logged(
    videos: dict[str, Path], caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="rigsync.drivers.uvc"):
        cam = UVCCamera("cam", str(videos["short"]), width=640, height=H, fps=30.0, fourcc="MJPG")
        cam.open()
    try:
        info = cam.info()
    finally:
        cam.close()
    extra = info.extra
    assert extra["requested"] == {"width": 640, "height": H, "fps": 30.0, "fourcc": "MJPG"}
    assert extra["actual"]["width"] == W and extra["actual"]["height"] == H
    assert extra["actual"]["fps"] == 50.0 and extra["actual"]["fourcc"].upper() == "FFV1"
    assert sorted(extra["mismatch"]) == ["fourcc", "fps", "width"]  # the height was given
    assert (info.width, info.height, info.fps) == (W, H, 50.0)  # paced at what the file has
    warning = " ".join(r.getMessage() for r in caplog.records if r.levelno == logging.WARNING)
    assert "fps 30.0" in warning and "fps 50.0" in warning and "width 640" in warning


def test_a_file_has_no_gain_control(videos: dict[str, Path]) -> None:
    with UVCCamera("cam", str(videos["short"]), gain=10.0) as cam:
        assert "gain" in cam.info().extra["unsupported"]
        with pytest.raises(DeviceConfigError, match="gain"):
            cam.set_gain(20.0)
        with pytest.raises(DeviceConfigError, match="exposure"):
            cam.set_exposure_ms(5.0)


@pytest.mark.parametrize(
    "path", ["/dev/video987", "/dev/v4l/by-id/usb-Nobody_Camera-video-index0", "/no/such.mkv"]
)
def test_a_missing_device_or_file_is_device_not_found(path: str) -> None:
    with pytest.raises(DeviceNotFound) as err:
        UVCCamera("cam", path).open()
    assert path in str(err.value)


def test_an_index_without_a_camera_is_device_not_found() -> None:
    assert VideoSource.parse(63).label == "/dev/video63"
    with pytest.raises(DeviceNotFound, match="/dev/video63"):
        UVCCamera("cam", 63).open()


def test_an_image_sequence_replays(tmp_path: Path) -> None:
    import cv2

    for i, img in enumerate(numbered_frames(3, W, H, start=7)):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), img)
    with UVCCamera("cam", str(tmp_path / "f%03d.png"), fps=50.0) as cam:
        cam.start()
        codes = [code.decode(f.image) for f in read_all(cam, 3)]
    assert codes == [7, 8, 9]
    with pytest.raises(DeviceNotFound, match="image sequence"):
        UVCCamera("cam", str(tmp_path / "g%03d.png")).open()


def test_stop_and_start_again_streams(videos: dict[str, Path]) -> None:
    with UVCCamera("cam", str(videos["paced"])) as cam:
        cam.start()
        cam.read(5.0)
        cam.stop()
        assert not cam.stuck_threads
        cam.start()
        wait_until(lambda: cam.capture_stats.captured >= 3, 10, "frames after a restart")
        assert cam.read(5.0).image.shape == (H, W)


def _pair_config(**cameras: object) -> SimpleNamespace:
    cams = UvcPairCameras.model_validate(
        {"left": {"device": "/dev/video0"}, "right": {"device": "/dev/video2"}, **cameras}
    )
    return SimpleNamespace(name="pair", kind="uvc_pair", cameras=cams, calibration=None)


def test_uvc_pair_needs_its_calibration_file() -> None:
    with pytest.raises(DeviceConfigError, match="calibration"):
        FAMILY.build(_pair_config())


def test_uvc_pair_is_two_cameras_paired_on_host_time(tmp_path: Path) -> None:
    config = _pair_config(fps=15.0, sync_tolerance_ms=20.0, width=800, height=600)
    config.calibration = tmp_path / "calib.yaml"
    parts = FAMILY.build(config)
    assert parts.pairing == "free_run"
    assert parts.pairing_params == {"fps": 15.0, "tolerance_ns": 20_000_000}
    assert isinstance(parts.left, UVCCamera) and isinstance(parts.right, UVCCamera)
    assert parts.left.source == "/dev/video0" and parts.right.source == "/dev/video2"
    assert parts.left.requested == {"width": 800, "height": 600, "fps": 15.0}
    assert parts.calibration.kind == "file" and parts.calibration.image_size == (800, 600)
    assert UvcPairFields.model_fields["kind"].annotation.__args__ == ("uvc_pair",)
