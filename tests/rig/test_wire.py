"""A processed pair as one agent-to-service payload: what survives each codec."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rigsync.depth.obstacles import Obstacle
from rigsync.depth.pipeline import Result
from rigsync.depth.scans import LaserScan
from rigsync.rig.managed import ObstacleReport
from rigsync.rig.result import RigResult
from rigsync.rig.wire import PartCodecs, decode_payload, encode_result

W, H = 64, 48
ROI = (0, 8, 64, 32)


def _scan(frame: str, ranges: list[float]) -> LaserScan:
    return LaserScan(
        stamp_ns=123,
        frame_id=frame,
        angle_min=-0.5,
        angle_max=0.5,
        angle_increment=1.0 / (len(ranges) - 1),
        time_increment=0.0,
        scan_time=0.05,
        range_min=0.3,
        range_max=30.0,
        ranges=np.array(ranges, np.float32),
    )


def _result(seed: int = 1) -> RigResult:
    rng = np.random.default_rng(seed)
    _, _, w, h = ROI
    depth = rng.uniform(0.5, 20.0, (h, w)).astype(np.float32)
    depth[3, 5] = np.nan  # no data stays no data
    disparity = (100.0 / depth).astype(np.float32)
    left = rng.integers(0, 256, (H, W), dtype=np.uint8)
    right = np.roll(left, 3, axis=1)
    result = Result(
        stamp_ns=1_700_000_000_123_456_789,
        disparity_roi=disparity,
        depth_roi=depth,
        roi=ROI,
        image_size=(W, H),
        horizontal=_scan("sim_scan_horizontal", [4.0, math.inf, math.nan, 3.5]),
        vertical=_scan("sim_scan_vertical", [2.0, 2.5, -math.inf]),
        timings_ms={"match": 12.5, "scan": 0.5},
        num_disparities=64,
        blind=None,
        contrast=(7.5, 7.25),
        raw=(left, right),
    )
    obstacle = Obstacle(4, (0.1, -0.2, 4.0), 3.9, 4.0, -1.5, 2.0, (0.5, math.nan, 0.4), 120)
    report = ObstacleReport(41, 1_700_000_000_000_000_000, [obstacle], {"clear": False}, True, 0.0)
    return RigResult(42, result.stamp_ns, result, rig="sim", obstacle_report=report)


def test_raw_parts_come_back_bit_for_bit_with_the_scans_and_obstacles() -> None:
    sent = _result()
    got = decode_payload(encode_result(sent))
    h, a = got.header, got.arrays
    assert (h["seq"], h["stamp_ns"], h["rig"]) == (42, sent.stamp_ns, "sim")
    assert tuple(h["roi"]) == ROI and tuple(h["image_size"]) == (W, H)
    assert h["timings_ms"] == {"match": 12.5, "scan": 0.5} and h["contrast"] == [7.5, 7.25]
    np.testing.assert_array_equal(a["depth"], sent.result.depth_roi)  # NaN where NaN
    np.testing.assert_array_equal(a["disparity"], sent.result.disparity_roi)
    np.testing.assert_array_equal(a["view.left"], sent.raw[0])
    np.testing.assert_array_equal(a["view.right"], sent.raw[1])
    # REP 117 ranges: +inf, NaN and -inf each stay what they were
    np.testing.assert_array_equal(a["horizontal.ranges"], sent.horizontal.ranges)
    np.testing.assert_array_equal(a["vertical.ranges"], sent.vertical.ranges)
    assert h["scans"]["vertical"]["frame_id"] == "sim_scan_vertical"
    assert h["scans"]["horizontal"]["angle_increment"] == pytest.approx(1 / 3)
    (obstacle,) = h["obstacles"]["obstacles"]
    assert obstacle["id"] == 4 and obstacle["range_m"] == 3.9
    assert obstacle["extent_m"][1] is None  # a non-finite extent as JSON's null


def test_zstd_depth_keeps_millimetres_and_no_data_and_is_smaller() -> None:
    sent = _result()
    raw = encode_result(sent)
    small = encode_result(sent, PartCodecs(depth="zstd", disparity="zstd", images="png"))
    got = decode_payload(small).arrays
    depth = got["depth"]
    assert math.isnan(depth[3, 5])
    finite = np.isfinite(sent.result.depth_roi)
    assert np.abs(depth[finite] - sent.result.depth_roi[finite]).max() <= 0.0005 + 1e-6
    disparity = got["disparity"]  # in the 1/16 px steps of the matcher
    assert np.isnan(disparity[3, 5]) and np.isnan(sent.result.disparity_roi[3, 5])
    finite = np.isfinite(sent.result.disparity_roi)
    assert np.abs(disparity[finite] - sent.result.disparity_roi[finite]).max() <= 1 / 32 + 1e-6
    assert np.isfinite(disparity[finite]).all()
    np.testing.assert_array_equal(got["view.left"], sent.raw[0])  # PNG is lossless
    sizes = [
        {a["name"]: a["length"] for a in decode_payload(p).header["arrays"]} for p in (raw, small)
    ]
    assert sizes[1]["depth"] <= 0.55 * sizes[0]["depth"], sizes  # 16 bits, then zstd


def test_jpeg_views_are_close() -> None:
    sent = _result()
    smooth = np.tile(np.linspace(0, 255, W, dtype=np.uint8), (H, 1))
    sent.result.raw = (smooth, smooth)
    got = decode_payload(encode_result(sent, PartCodecs(images="jpeg", jpeg_quality=95))).arrays
    assert got["view.left"].shape == (H, W)
    assert np.abs(got["view.left"].astype(int) - smooth).mean() < 2.0


def test_depth_and_disparity_off_send_the_scans_with_no_data_in_the_images() -> None:
    sent = _result()
    sent.result.raw = (np.zeros((2, 2), np.uint8), np.zeros((2, 2), np.uint8))
    payload = encode_result(sent, PartCodecs(depth="off", disparity="off"))
    got = decode_payload(payload).arrays
    assert len(payload) < 2000  # the header, two scans of a few rays and two tiny views
    assert got["depth"].shape == sent.result.depth_roi.shape and np.isnan(got["depth"]).all()
    assert np.isnan(got["disparity"]).all()
    np.testing.assert_array_equal(got["horizontal.ranges"], sent.horizontal.ranges)


@pytest.mark.parametrize(
    ("codecs", "message"),
    [
        ({"images": "gif"}, "images: expected one of raw, png, jpeg, got 'gif'"),
        ({"depth": "png"}, "depth: expected one of raw, zstd, off, got 'png'"),
        ({"jpeg_quality": 0}, "jpeg_quality: expected 1..100, got 0"),
    ],
)
def test_a_codec_that_does_not_fit_its_part_is_named(codecs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PartCodecs(**codecs)


def test_a_truncated_or_foreign_payload_is_refused() -> None:
    payload = encode_result(_result())
    with pytest.raises(ValueError, match="no RSR1 magic"):
        decode_payload(b"{}" + payload)
    with pytest.raises(ValueError, match="runs past the payload"):
        decode_payload(payload[: len(payload) - 10])
