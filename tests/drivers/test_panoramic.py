"""The panoramic pair driver: band crop, rotation, the two layouts, pairing
on host time, and the family's parts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError
from rigsync.calibration.range_curve import fit_range_curve
from rigsync.depth.matcher import Matcher
from rigsync.depth.panoramic import (
    PanoramicPipeline,
    front_back_halves,
    join_halves,
    rotate_in,
    rotate_out,
    side_by_side_views,
)
from rigsync.depth.params import MatcherParams, matcher_preset
from rigsync.drivers.base import CameraBase, CameraInfo, DeviceConfigError, Frame
from rigsync.drivers.panoramic import (
    FAMILY,
    BandCamera,
    PanoramicPairCameras,
    PanoramicPairFields,
    Rect,
    default_band,
)
from rigsync.sync.strategies import make_pairer

from tests import panoramic_videos as pv

MS = 1_000_000


class StubCamera(CameraBase):
    """Hands out the frames it was given, one per read."""

    driver = "stub"

    def __init__(self, name: str, frames: list[Frame]) -> None:
        super().__init__(name)
        self.frames = list(frames)

    def _open(self) -> None: ...
    def _close(self) -> None: ...
    def _start(self) -> None: ...
    def _stop(self) -> None: ...

    def _read(self, timeout: float) -> Frame:
        return self.frames.pop(0)

    def get_gain(self) -> float:
        return 3.0

    def set_gain(self, value: float) -> None: ...
    def get_exposure_ms(self) -> float:
        return 5.0

    def set_exposure_ms(self, value: float) -> None: ...
    def get_auto_gain(self) -> bool:
        return False

    def set_auto_gain(self, on: bool) -> None: ...
    def info(self) -> CameraInfo:
        return CameraInfo(self.name, self.driver, "stub", "S1", 1920, 1080, 30.0)


def row_coded(height: int, width: int) -> np.ndarray:
    """Each pixel holds ``row * 8 + column % 8``, so a crop's origin can be read
    off its pixels."""
    rows = np.arange(height, dtype=np.uint16)[:, None]
    cols = np.arange(width, dtype=np.uint16)[None, :]
    return (rows * 8 + cols % 8).astype(np.uint16)


# -- band crop -------------------------------------------------------------------


def test_default_band_is_the_source_rect_on_1080_frames_and_the_whole_panorama_otherwise() -> None:
    assert default_band(1920, 1080) == Rect(0, 380, 1920, 320)
    assert default_band(6480, 1080) == Rect(0, 380, 6480, 320)
    assert default_band(1920, 320) == Rect(0, 0, 1920, 320)


def test_band_camera_cuts_the_band_as_a_view_and_keeps_the_stamp() -> None:
    full = row_coded(1080, 1920)
    frame = Frame(full, 123_456, "inner", frame_no=9, gain=2.0)
    cam = BandCamera(
        "rig.top", StubCamera("inner", [frame]), Rect(0, 380, 1920, 320), position="top"
    )
    with cam:
        cam.start()
        out = cam.read(1.0)
    assert out.image.shape == (320, 1920)
    assert out.image[0, 0] == 380 * 8 and out.image[319, 13] == 699 * 8 + 5
    assert np.shares_memory(out.image, full)  # no copy on the hot path
    assert (out.host_ts_ns, out.frame_no, out.gain, out.camera) == (123_456, 9, 2.0, "rig.top")
    info = cam.info()
    assert (info.width, info.height) == (1920, 320)
    assert info.extra["band"] == [0, 380, 1920, 320] and info.extra["frame_size"] == [1920, 1080]


def test_band_camera_refuses_a_frame_the_band_does_not_fit() -> None:
    frame = Frame(np.zeros((720, 1280), np.uint8), 1, "inner")
    cam = BandCamera(
        "rig.top", StubCamera("inner", [frame]), Rect(0, 380, 1920, 320), position="top"
    )
    with cam:
        cam.start()
        with pytest.raises(DeviceConfigError, match=r"\[0, 380, 1920, 320\].*1280x720"):
            cam.read(1.0)
    assert cam.stats.errors == 1


@pytest.mark.parametrize(
    "band",
    [[0, 380, 1921, 320], [0, 800, 1920, 320], [-1, 0, 100, 100], [0, 0, 0, 320]],
)
def test_a_band_outside_the_frame_is_refused_naming_it(band: list[int]) -> None:
    with pytest.raises(ValidationError, match=r"band: must lie inside the 1920x1080 frame"):
        PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"}, band=band)


def test_a_configured_band_inside_the_frame_is_used() -> None:
    cams = PanoramicPairCameras(
        top={"device": "0"}, bottom={"device": "1"}, band=[8, 0, 1912, 1080]
    )
    assert cams.band_rect == Rect(8, 0, 1912, 1080)


# -- rotation ----------------------------------------------------------------------


def test_rotation_round_trip_and_vertical_disparity_becomes_horizontal() -> None:
    rng = np.random.default_rng(1)
    top = rng.integers(0, 255, (32, 48), np.uint8)
    assert np.array_equal(rotate_out(rotate_in(top)), top)
    assert rotate_in(top).shape == (48, 32)
    # the lower camera sees a point d rows higher: after rotation the right
    # view shows it d columns to the left, a positive disparity
    d = 3
    bottom = np.roll(top, -d, axis=0)  # bottom[r] = top[r + d]
    a, b = rotate_in(top), rotate_in(bottom)
    assert np.array_equal(b[:, : -d - 1], a[:, d:-1])
    assert not np.array_equal(b[:, : -d - 1], a[:, : -d - 1])


def band_views(scene: pv.Scene) -> tuple[np.ndarray, np.ndarray]:
    band = default_band(scene.width, scene.height)
    top, bottom = pv.views(scene)
    return band.crop(top), band.crop(bottom)


def sector_medians(disparity: np.ndarray, scene: pv.Scene) -> tuple[float, float]:
    """Median disparity inside the near sector and over the far wall, away
    from the sectors' edges (SGBM's window straddles them) and from the band's
    first rows (the rotated left edge, where the search runs off the image)."""
    a, b = scene.near_cols
    rows = slice(80, 300)
    near = disparity[rows, a + 20 : b - 20]
    far = disparity[rows, b + 100 : b + 700]
    return float(np.nanmedian(near)), float(np.nanmedian(far))


@pytest.mark.slow
def test_stacked_pair_matched_rotated_gives_the_scenes_disparity_and_depends_on_the_order() -> None:
    scene = pv.Scene()
    curve = fit_range_curve([4.0, 10.0, 20.0], [10.0, 4.0, 2.0], "inverse")
    top, bottom = band_views(scene)
    with PanoramicPipeline(curve, cores=1) as pipe:
        near, far = sector_medians(pipe.process(top, bottom).disparity, scene)
        # the control: the cameras swapped, the disparities change sign
        s_near, s_far = sector_medians(pipe.process(bottom, top).disparity, scene)
    assert near == pytest.approx(scene.d_near, abs=0.5)
    assert far == pytest.approx(scene.d_far, abs=0.5)
    assert s_near == pytest.approx(-scene.d_near, abs=0.5)
    assert s_far == pytest.approx(-scene.d_far, abs=0.5)


# -- the side-by-side layout ---------------------------------------------------------


@pytest.mark.parametrize("width", [1920, 1922, 6480])
def test_halves_cut_and_join_back_exactly(width: int) -> None:
    image = np.tile(np.arange(width), (4, 1))  # each pixel holds its column
    front, back = front_back_halves(image)
    q = width // 4
    assert front.shape[1] == width // 2 and np.shares_memory(front, image)
    assert front[0, 0] == q  # the front half starts a quarter in (azimuth +90°)
    # the back half runs on across the seam: column k is column (q + w/2 + k) mod w
    assert np.array_equal(back[0], (q + width // 2 + np.arange(back.shape[1])) % width)
    assert np.array_equal(join_halves(front, back), image)


def test_join_halves_refuses_halves_of_different_panoramas() -> None:
    with pytest.raises(ValueError, match="960 columns wide, got 900"):
        join_halves(np.zeros((4, 900)), np.zeros((4, 1020)))


def side_by_side_scene(width: int = 1920, height: int = 240) -> tuple[np.ndarray, np.ndarray, dict]:
    """Two cameras on a horizontal baseline, ``left`` at -x. A point at
    azimuth phi (positive to the left, 0 at the centre column) shifts by
    b·cos(phi)/z between them: to the right camera's left in front, to its
    right behind. The scene's distance is chosen so that the shift is a
    whole number of pixels per sector: 12 px in front, 6 px behind."""
    step = 2 * math.pi / width
    u = np.arange(width)
    phi = (width / 2 - 0.5 - u) * step
    shift = np.where(np.cos(phi) >= 0, 12, -6)  # right[u] = left[u + shift]
    left = pv.texture(height, width, seed=3)
    right = left[:, (u + shift) % width]
    truth = {"front": 12, "back": 6}
    return left, right, truth


def test_side_by_side_front_and_back_pairs_both_give_positive_disparity() -> None:
    left, right, truth = side_by_side_scene()
    params = MatcherParams(
        **{**matcher_preset("panoramic"), "min_disparity": 0, "num_disparities": 32}
    )
    with Matcher(params, cores=1) as m:
        (fl, fr), (bl, br) = side_by_side_views(left, right)
        front, back = m.compute(fl, fr), m.compute(bl, br)
        unswapped = m.compute(*front_back_halves(left)[1:], *front_back_halves(right)[1:])
    panorama = join_halves(front, back)
    w = left.shape[1]
    inner = slice(40, 200)
    # away from the sector edges at +-90 degrees (columns w/4 and 3w/4)
    assert np.nanmedian(panorama[inner, w // 4 + 80 : 3 * w // 4 - 80]) == pytest.approx(
        truth["front"], abs=0.5
    )
    behind = np.concatenate(
        (panorama[inner, 3 * w // 4 + 80 :], panorama[inner, : w // 4 - 80]), axis=1
    )
    assert np.nanmedian(behind) == pytest.approx(truth["back"], abs=0.5)
    # the control: behind the rig, the cameras as mounted find no positive 6 px match
    assert np.nanmedian(unswapped[inner, 80:-80]) != pytest.approx(truth["back"], abs=2.0)


# -- config --------------------------------------------------------------------------


def test_stacked_needs_top_and_bottom_and_side_by_side_left_and_right() -> None:
    stacked = PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"})
    assert list(stacked.devices) == ["top", "bottom"]
    sbs = PanoramicPairCameras(layout="side_by_side", left={"device": "a"}, right={"device": "b"})
    assert [d.device for d in sbs.devices.values()] == ["a", "b"]
    with pytest.raises(
        ValidationError, match="bottom: layout stacked needs cameras top and bottom"
    ):
        PanoramicPairCameras(top={"device": "0"})
    with pytest.raises(
        ValidationError, match="left: layout stacked names its cameras top and bottom"
    ):
        PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"}, left={"device": "2"})
    with pytest.raises(ValidationError, match="left and right: layout side_by_side needs"):
        PanoramicPairCameras(layout="side_by_side", top={"device": "0"}, bottom={"device": "1"})


def test_frame_size_limits_and_tolerance_within_a_period() -> None:
    with pytest.raises(ValidationError, match="width"):
        PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"}, width=1280)
    with pytest.raises(ValidationError, match=r"sync_tolerance_ms: must be shorter than a frame"):
        PanoramicPairCameras(
            top={"device": "0"}, bottom={"device": "1"}, fps=30, sync_tolerance_ms=40
        )


def test_the_rig_model_is_the_panoramic_kind_with_its_matcher_preset() -> None:
    assert FAMILY.config_models == {"panoramic_pair": PanoramicPairFields}
    assert PanoramicPairFields.MATCHER_PRESET == "panoramic"
    rig = PanoramicPairFields(
        kind="panoramic_pair", cameras={"top": {"device": "0"}, "bottom": {"device": "1"}}
    )
    assert rig.cameras.band_rect == Rect(0, 380, 1920, 320)
    with pytest.raises(ValidationError):
        PanoramicPairFields(kind="zed", cameras={"top": {"device": "0"}, "bottom": {"device": "1"}})


# -- the family and pairing ----------------------------------------------------------


class _Config:
    def __init__(self, name: str, cameras: PanoramicPairCameras) -> None:
        self.name, self.kind, self.cameras = name, "panoramic_pair", cameras


def test_family_builds_two_band_cameras_paired_on_host_time_with_no_calibration(
    tmp_path: Path,
) -> None:
    cams = PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"}, fps=25)
    parts = FAMILY.build(_Config("pano", cams))
    assert parts.pairing == "free_run" and parts.processing == "panoramic"
    assert parts.calibration is None and parts.trigger is None
    assert parts.pairing_params == {"fps": 25}
    assert isinstance(parts.left, BandCamera) and isinstance(parts.right, BandCamera)
    assert (parts.left.name, parts.right.name) == ("pano.top", "pano.bottom")
    assert parts.left.band == Rect(0, 380, 1920, 320)
    tol = FAMILY.build(
        _Config(
            "pano",
            PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"}, sync_tolerance_ms=8),
        )
    )
    assert tol.pairing_params == {"fps": 30.0, "tolerance_ns": 8 * MS}


def test_a_side_by_side_rig_builds_left_and_right_and_its_pipeline_joins_both_halves() -> None:
    """The side-by-side mount through the pipeline the service runs: the
    front half matched as mounted, the back half with the cameras swapped,
    the two disparity maps joined into one panorama-wide map whose ranges
    follow the scene (12 px in front, 6 px behind, through z = 24/d)."""
    cams = PanoramicPairCameras(layout="side_by_side", left={"device": "0"}, right={"device": "1"})
    parts = FAMILY.build(_Config("pano", cams))
    assert (parts.left.name, parts.right.name) == ("pano.left", "pano.right")
    assert parts.processing == "panoramic" and parts.calibration is None
    left, right, truth = side_by_side_scene()
    d = np.array([2.0, 4.0, 8.0, 16.0, 32.0])
    curve = fit_range_curve(d, 24.0 / d, model="inverse")
    params = MatcherParams(
        **{**matcher_preset("panoramic"), "min_disparity": 0, "num_disparities": 32}
    )
    with PanoramicPipeline(curve, params, layout="side_by_side", cores=1) as pipe:
        res = pipe.process(left, right)
    w = left.shape[1]
    assert res.disparity.shape == left.shape and res.blind is None
    inner = slice(40, 200)
    front = res.disparity[inner, w // 4 + 80 : 3 * w // 4 - 80]
    back = np.concatenate(
        (res.disparity[inner, 3 * w // 4 + 80 :], res.disparity[inner, : w // 4 - 80]), axis=1
    )
    assert np.nanmedian(front) == pytest.approx(truth["front"], abs=0.5)
    assert np.nanmedian(back) == pytest.approx(truth["back"], abs=0.5)
    assert np.nanmedian(res.depth[inner, w // 2 - 100 : w // 2 + 100]) == pytest.approx(
        24.0 / truth["front"], rel=0.05
    )
    with pytest.raises(ValueError, match="layout must be one of stacked, side_by_side"):
        PanoramicPipeline(curve, params, layout="diagonal")


def test_two_free_running_streams_3ms_apart_pair_frame_for_frame_with_their_skew() -> None:
    """Two cameras at 30 fps whose frames reach the host 3 ms apart, each
    with up to 1 ms of delivery jitter; every pair is one exposure of both
    (the frame numbers match) and the pairer records the skew."""
    cams = PanoramicPairCameras(top={"device": "0"}, bottom={"device": "1"}, fps=30)
    parts = FAMILY.build(_Config("pano", cams))
    pairer = make_pairer(parts.pairing, **parts.pairing_params)
    period = round(1e9 / 30)
    rng = np.random.default_rng(5)
    img = np.zeros((4, 4), np.uint8)
    pairs = []
    n = 200
    for k in range(n):
        t = 1_000_000_000 + k * period
        jitter = rng.integers(-MS // 2, MS // 2, 2)
        pairs += pairer.push("left", Frame(img, t + int(jitter[0]), "top", frame_no=k))
        pairs += pairer.push("right", Frame(img, t + 3 * MS + int(jitter[1]), "bottom", frame_no=k))
    pairs += pairer.flush()
    assert len(pairs) == n
    assert all(p.left.frame_no == p.right.frame_no for p in pairs)
    skews = [(p.right.host_ts_ns - p.left.host_ts_ns) / MS for p in pairs]
    assert np.mean(skews) == pytest.approx(3.0, abs=0.2)
    stats = pairer.stats.as_dict()
    assert stats["pairs"] == n
    skew = stats["skew_ms"]
    assert skew["mean"] == pytest.approx(3.0, abs=0.2)
    assert skew["p50"] == pytest.approx(3.0, abs=0.5)
    assert 3.0 <= skew["max"] <= 4.0
    # all within (2, 5] ms in the histogram
    assert skew["histogram"]["le_5ms"] == n


def test_a_configured_tolerance_below_the_skew_pairs_nothing_and_counts_every_frame() -> None:
    cams = PanoramicPairCameras(
        top={"device": "0"}, bottom={"device": "1"}, fps=30, sync_tolerance_ms=2
    )
    parts = FAMILY.build(_Config("pano", cams))
    pairer = make_pairer(parts.pairing, **parts.pairing_params)
    period = round(1e9 / 30)
    img = np.zeros((4, 4), np.uint8)
    got = []
    n = 20
    for k in range(n):
        t = 1_000_000_000 + k * period
        got += pairer.push("left", Frame(img, t, "top", frame_no=k))
        got += pairer.push("right", Frame(img, t + 3 * MS, "bottom", frame_no=k))
    got += pairer.flush()
    assert got == []
    stats = pairer.stats.as_dict()
    assert stats["pairs"] == 0
    assert stats["frames_in"] == {"left": n, "right": n}
    dropped = stats["dropped"]
    assert sum(dropped["left"].values()) == n and sum(dropped["right"].values()) == n


# -- replays through the UVC capture -------------------------------------------------


@pytest.mark.slow
def test_a_replayed_capture_reaches_the_pipeline_as_its_band(tmp_path: Path) -> None:
    scene = pv.Scene()
    top, bottom = pv.write_pair(tmp_path, scene, frames=2, fps=20.0)
    cams = PanoramicPairCameras(top={"device": str(top)}, bottom={"device": str(bottom)}, fps=20)
    parts = FAMILY.build(_Config("pano", cams))
    want_top, want_bottom = band_views(scene)
    for cam, want in ((parts.left, want_top), (parts.right, want_bottom)):
        assert cam is not None
        with cam:
            cam.start()
            frame = cam.read(5.0)
        assert frame.image.shape == (320, 1920)
        assert np.array_equal(frame.image, want)  # lossless, mono, rows 380..699


def test_replays_without_a_size_are_taken_at_the_files_size(tmp_path: Path) -> None:
    image = pv.texture(320, 1920, seed=1)
    a = pv.write_video(tmp_path / "a.mkv", image, 1, 10.0)
    b = pv.write_video(tmp_path / "b.mkv", image, 1, 10.0)
    parts = FAMILY.build(
        _Config("pano", PanoramicPairCameras(top={"device": str(a)}, bottom={"device": str(b)}))
    )
    assert isinstance(parts.left, BandCamera)
    assert parts.left.band == Rect(0, 0, 1920, 320)  # already the panorama: no crop
    c = pv.write_video(tmp_path / "c.mkv", pv.texture(1080, 1920, seed=1), 1, 10.0)
    with pytest.raises(DeviceConfigError, match=r"differ in size .*a.mkv is 1920x320.*1920x1080"):
        FAMILY.build(
            _Config("pano", PanoramicPairCameras(top={"device": str(a)}, bottom={"device": str(c)}))
        )
    with pytest.raises(
        DeviceConfigError, match=r"cameras.band: \[0, 380, 1920, 320\] does not fit"
    ):
        FAMILY.build(
            _Config(
                "pano",
                PanoramicPairCameras(
                    top={"device": str(a)}, bottom={"device": str(b)}, band=[0, 380, 1920, 320]
                ),
            )
        )
