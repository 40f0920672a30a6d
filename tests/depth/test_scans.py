"""Depth to laser scans on synthetic depth images with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError
from rigsync.depth.depth import clamp_range, disparity_to_depth, to_millimetres
from rigsync.depth.params import ScanParams
from rigsync.depth.scans import LaserScanMessage, horizontal_scan, reduce_band, vertical_scan

W, H, F = 752, 480, 417.6
CX, CY = (W - 1) / 2, (H - 1) / 2
ROI = (0, 120, W, 240)


def params(**kw) -> ScanParams:
    return ScanParams(**kw)


def test_reducers() -> None:
    band = np.array(
        [[4.00, 9.0], [4.01, 9.0], [4.02, 5.0], [7.0, 5.0], [7.01, np.nan]], dtype=np.float32
    )
    # mode: 4.0x bin holds three values; column 2 ties 9 vs 5 -> the nearer
    assert reduce_band(band, params(reducer="mode")).tolist() == pytest.approx([4.01, 5.0])
    assert reduce_band(band, params(reducer="min")).tolist() == pytest.approx([4.0, 5.0])
    assert reduce_band(band, params(reducer="median")).tolist() == pytest.approx([4.02, 7.0])


def test_rep117_classification() -> None:
    p = params(range_min=1.5, range_max=30.0)
    band = np.array(
        [[1.0, 40.0, np.nan, 1.0, 5.0], [np.nan, 50.0, np.nan, 40.0, 1.0]], dtype=np.float32
    )
    out = reduce_band(band, p)
    assert out[0] == -np.inf  # only too close
    assert out[1] == np.inf  # only too far
    assert math.isnan(out[2])  # nothing measured
    assert out[3] == -np.inf  # too close outranks too far
    assert out[4] == pytest.approx(5.0)  # a valid return wins


def plane_depth(z: float) -> np.ndarray:
    return np.full((H, W), z, dtype=np.float32)


def test_horizontal_scan_geometry_and_fields() -> None:
    depth = plane_depth(10.0)
    depth[:, :200] = 5.0  # something to the left (small u)
    scan = horizontal_scan(depth, F, CX, ROI, params(), 1_700_000_000_123_456_789, "rig_h")
    assert scan.angle_increment == pytest.approx(1 / F)
    assert scan.angle_max == pytest.approx(math.radians(42), abs=scan.angle_increment)
    assert scan.angle_min == pytest.approx(-math.radians(42), abs=scan.angle_increment)
    a = scan.angles
    # positive angles are to the left, where the near object is
    left = scan.ranges[a > math.atan((CX - 190) / F)]
    # within half a bin of the ray: 0.2 % at the edge of the field
    assert np.allclose(left, 5.0 / np.cos(a[a > math.atan((CX - 190) / F)]), rtol=2e-3)
    right = a < 0
    assert np.allclose(scan.ranges[right], 10.0 / np.cos(a[right]), rtol=2e-3)
    assert np.isfinite(scan.ranges).all(), "empty bins inside the field"
    d = scan.to_dict()
    assert d["header"] == {
        "stamp": {"sec": 1_700_000_000, "nanosec": 123_456_789},
        "frame_id": "rig_h",
    }
    assert set(d) == {
        "header",
        "angle_min",
        "angle_max",
        "angle_increment",
        "time_increment",
        "scan_time",
        "range_min",
        "range_max",
        "ranges",
        "intensities",
    }


def test_horizontal_scan_uses_the_band_around_the_middle_row() -> None:
    depth = plane_depth(np.nan)
    mid = ROI[1] + ROI[3] // 2
    depth[mid - 5 : mid + 6, :] = 8.0  # exactly the 11 rows
    scan = horizontal_scan(depth, F, CX, ROI, params(), 0, "h")
    assert np.isfinite(scan.ranges).all()
    depth[mid - 5 : mid + 6, :] = np.nan
    depth[mid + 6, :] = 8.0  # one row outside the band
    scan = horizontal_scan(depth, F, CX, ROI, params(), 0, "h")
    assert np.isnan(scan.ranges).all()


def test_vertical_scan_positive_up_and_json_nulls() -> None:
    depth = plane_depth(6.0)
    depth[: int(CY) - 40, :] = 40.0  # above: beyond range_max
    scan = vertical_scan(depth, F, CY, ROI, params(), 0, "rig_v")
    a = scan.angles
    assert scan.angle_max == pytest.approx(math.atan((CY - 120) / F), abs=1 / F)
    up = a > math.atan(41 / F)
    assert np.isposinf(scan.ranges[up]).all()
    down = a < 0
    assert np.allclose(scan.ranges[down], 6.0 / np.cos(a[down]), rtol=1e-3)
    ranges = json.loads(json.dumps(scan.to_dict()))["ranges"]
    assert ranges[-1] is None and ranges[0] == pytest.approx(6.0 / math.cos(a[0]), rel=1e-3)


def test_field_is_limited_by_hor_angle() -> None:
    scan = horizontal_scan(plane_depth(10.0), F, CX, ROI, params(hor_angle_deg=40), 0, "h")
    assert scan.angle_max == pytest.approx(math.radians(20), abs=1 / F)
    assert scan.angle_min == pytest.approx(-math.radians(20), abs=1 / F)


def test_depth_conversions() -> None:
    disp = np.array([[22.5, np.nan, 0.0, -1.0, 3.0]], dtype=np.float32)
    z = disparity_to_depth(disp, 400.0, 0.225)
    assert z[0, 0] == pytest.approx(4.0)
    assert np.isnan(z[0, 1:4]).all()
    assert z[0, 4] == pytest.approx(30.0)
    clamped = clamp_range(z, 1.5, 25.0)
    assert clamped[0, 0] == pytest.approx(4.0) and np.isnan(clamped[0, 4])
    mm = to_millimetres(np.array([[4.0, np.nan, 70.0, 0.0001]], dtype=np.float32))
    assert mm.dtype == np.uint16 and mm.tolist() == [[4000, 0, 0, 0]]


def test_the_message_model_is_the_json_form() -> None:
    depth = plane_depth(10.0)
    depth[:, :100] = np.nan  # invalid
    depth[:, 600:] = 50.0  # beyond range
    scan = horizontal_scan(depth, F, CX, ROI, params(), 1_700_000_000_000_000_001, "rig_h")
    d = scan.to_dict()
    msg = LaserScanMessage.model_validate(d)
    assert msg.model_dump() == d  # every key of to_dict is a field, and nothing else
    assert scan.to_message() == msg
    assert msg.header.stamp.nanosec == 1 and msg.header.frame_id == "rig_h"
    assert None in msg.ranges and any(isinstance(r, float) for r in msg.ranges)
    schema = LaserScanMessage.model_json_schema()
    assert set(schema["required"]) == set(d)
    with pytest.raises(ValidationError, match="nanosec"):
        LaserScanMessage.model_validate(
            {**d, "header": {**d["header"], "stamp": {"sec": 0, "nanosec": -1}}}
        )
