"""Truth files, metrics on hand-made cases with known answers, the sim's truth
and the sweep's building blocks."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from rigsync.depth.evaluate import (
    Reference,
    SweepSource,
    combinations,
    disparity_from_depth,
    disparity_metrics,
    flat_row,
    load_mask,
    load_truth,
    matcher_for,
    measure_references,
    nonoccluded_mask,
    parse_param,
    read_pfm,
    read_references,
    render_sim,
    run_one,
    sweep,
    write_pfm,
)
from rigsync.depth.params import matcher_preset


def test_pfm_written_by_hand_reads_top_row_first(tmp_path: Path) -> None:
    """A big-endian PFM (positive scale) as another tool writes it: rows stored
    bottom first, so the file's first row is the image's last."""
    rows_bottom_first = [[1.0, 2.0, 3.0], [4.0, 5.0, math.inf]]
    raster = b"".join(struct.pack(">3f", *row) for row in rows_bottom_first)
    path = tmp_path / "disp0.pfm"
    path.write_bytes(b"Pf\n3 2\n1.0\n" + raster)
    img = read_pfm(path)
    assert img.dtype == np.float32
    assert img.tolist() == [[4.0, 5.0, math.inf], [1.0, 2.0, 3.0]]
    truth = load_truth(path)  # Middlebury's inf is "unknown"
    assert np.isnan(truth[0, 2]) and np.isfinite(truth).sum() == 5


def test_pfm_round_trip_little_endian(tmp_path: Path) -> None:
    img = np.arange(12, dtype=np.float32).reshape(3, 4) * 0.5
    write_pfm(tmp_path / "a.pfm", img)
    data = (tmp_path / "a.pfm").read_bytes()
    assert data.startswith(b"Pf\n4 3\n-1.0\n")
    assert struct.unpack("<f", data[-4:])[0] == 1.5  # the last value stored: the top row's last
    assert np.array_equal(read_pfm(tmp_path / "a.pfm"), img)
    colour = np.random.default_rng(0).random((2, 3, 3)).astype(np.float32)
    write_pfm(tmp_path / "c.pfm", colour)
    assert np.array_equal(read_pfm(tmp_path / "c.pfm"), colour)


def test_not_a_pfm_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "x.pfm"
    path.write_bytes(b"P5\n3 2\n255\n" + bytes(6))
    with pytest.raises(ValueError, match=r"x\.pfm: not a PFM file \(magic b'P5'"):
        read_pfm(path)
    path.write_bytes(b"Pf\n3 2\n-1.0\n" + bytes(8))
    with pytest.raises(ValueError, match="raster is 8 bytes, expected 24"):
        read_pfm(path)


def test_png_truth_scales(tmp_path: Path) -> None:
    raw = np.array([[0, 256, 512], [1000, 2500, 65535]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "t.png"), raw)
    disp = load_truth(tmp_path / "t.png", "disparity")  # KITTI: value / 256 px
    assert np.isnan(disp[0, 0])
    assert disp[0, 1] == 1.0 and disp[0, 2] == 2.0
    depth = load_truth(tmp_path / "t.png", "depth")  # rigsync: millimetres
    assert depth[1, 0] == pytest.approx(1.0) and depth[1, 1] == pytest.approx(2.5)
    assert load_truth(tmp_path / "t.png", "disparity", png_scale=0.5)[1, 0] == 500.0
    cv2.imwrite(str(tmp_path / "eight.png"), raw.astype(np.uint8))
    with pytest.raises(ValueError, match=r"eight\.png: expected a 16-bit"):
        load_truth(tmp_path / "eight.png")


def test_npy_truth_and_mask(tmp_path: Path) -> None:
    np.save(tmp_path / "t.npy", np.array([[1.5, 0.0], [-2.0, np.nan]]))
    t = load_truth(tmp_path / "t.npy")
    assert t[0, 0] == 1.5 and np.isnan(t[0, 1]) and np.isnan(t[1, 0]) and np.isnan(t[1, 1])
    cv2.imwrite(str(tmp_path / "m.png"), np.array([[0, 255], [1, 0]], np.uint8))
    assert load_mask(tmp_path / "m.png").tolist() == [[False, True], [True, False]]
    with pytest.raises(ValueError, match=r"t\.txt: truth must be \.pfm, \.npy or \.png"):
        load_truth(tmp_path / "t.txt")


def test_metrics_on_a_hand_made_case() -> None:
    truth = np.full((2, 6), 10.0, dtype=np.float32)
    truth[1, 5] = np.nan  # unknown: not evaluated
    disp = np.array(
        [
            [10.0, 10.5, 12.0, 7.5, 15.0, np.nan],  # exact, 0.5, 2, 2.5, 5 off, no match
            [10.0, 9.0, 30.0, np.nan, 11.0, 99.0],  # exact, 1, 20 off, none, 1, (unknown truth)
        ],
        dtype=np.float32,
    )
    m = disparity_metrics(disp, truth)
    # 11 evaluated; 9 matched with errors 0 .5 2 2.5 5 0 1 20 1
    errors = np.array([0, 0.5, 2, 2.5, 5, 0, 1, 20, 1])
    assert m["evaluated_px"] == 11
    assert m["density"] == pytest.approx(9 / 11)
    assert m["rmse_px"] == pytest.approx(math.sqrt((errors**2).mean()))
    assert m["within_1px"] == pytest.approx(5 / 11)  # 0, .5, 0, 1, 1
    assert m["within_3px"] == pytest.approx(7 / 11)  # and 2, 2.5
    assert m["noise"] == pytest.approx(2 / 9)  # 5 and 20 px off, of the 9 matched
    # Middlebury's bad 2.0: 2.5, 5 and 20 px off (2 is not bad), of the matched / of all
    assert m["bad_2px"] == pytest.approx(3 / 9)
    assert m["bad_2px_all"] == pytest.approx((3 + 2) / 11)  # the two holes count
    assert m["avg_err_px"] == pytest.approx(errors.mean())

    mask = np.zeros_like(truth, dtype=bool)
    mask[0, :3] = True
    masked = disparity_metrics(disp, truth, mask)
    assert masked["evaluated_px"] == 3 and masked["within_1px"] == pytest.approx(2 / 3)
    assert masked["noise"] == 0.0


def test_metrics_of_nothing_matched_are_nan_not_zero() -> None:
    truth = np.full((3, 3), 5.0, dtype=np.float32)
    m = disparity_metrics(np.full((3, 3), np.nan, dtype=np.float32), truth)
    assert m["density"] == 0.0 and m["within_3px"] == 0.0
    assert math.isnan(m["rmse_px"]) and math.isnan(m["noise"])
    with pytest.raises(ValueError, match=r"disparity is \(2, 2\) but truth is \(3, 3\)"):
        disparity_metrics(np.zeros((2, 2)), truth)


def test_depth_error_of_the_depth_images() -> None:
    truth_z = np.array([[2.0, 4.0, 8.0, np.nan]], dtype=np.float32)
    z = np.array([[2.2, 4.0, 7.6, 3.0]], dtype=np.float32)
    d = disparity_from_depth(truth_z, 400.0, 0.2)
    assert d[0, :3].tolist() == pytest.approx([40.0, 20.0, 10.0])
    m = disparity_metrics(d, d, depth=z, truth_depth=truth_z)
    assert m["depth_rel_err_median"] == pytest.approx(0.05)  # of 0.1, 0, 0.05


def test_references_from_csv(tmp_path: Path) -> None:
    path = tmp_path / "ref.csv"
    path.write_text("u,v,distance_m,w,h,label\n2,1,4.0,3,3,box\n7,0,12,,,wall\n")
    refs = read_references(path)
    assert refs == [Reference(2, 1, 4.0, 3, 3, "box"), Reference(7, 0, 12.0, 1, 1, "wall")]
    disp = np.full((4, 8), np.nan, dtype=np.float32)
    depth = np.full((4, 8), np.nan, dtype=np.float32)
    disp[0:3, 1:4] = [[20, 21, 22], [20, 21, 22], [20, 21, 90]]  # median 21 over the region
    depth[0:3, 1:4] = 4.1
    out = measure_references(disp, depth, refs)
    assert out[0]["disparity_px"] == 21.0
    assert out[0]["depth_err_m"] == pytest.approx(0.1)
    assert out[1]["disparity_px"] is None and out[1]["depth_err_m"] is None


def test_bad_reference_csv_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "ref.csv"
    path.write_text("u,v,distance\n1,2,3\n")
    with pytest.raises(ValueError, match=r"ref\.csv: columns distance_m missing"):
        read_references(path)
    path.write_text("u,v,distance_m\n1,2,3\n1,x,3\n")
    with pytest.raises(ValueError, match=r"ref.csv:3: expected whole-number"):
        read_references(path)
    path.write_text("u,v,distance_m\n1,2,-3\n")
    with pytest.raises(ValueError, match=r"ref.csv:2: expected distance_m > 0"):
        read_references(path)


def test_nonoccluded_mask_by_hand() -> None:
    # a near strip (d=4) at columns 6..7 of the left view, the far plane at d=2;
    # the right view sees the strip at 2..3 and the plane elsewhere
    d_left = np.full((1, 10), 2.0, dtype=np.float32)
    d_left[0, 6:8] = 4.0
    d_right = np.full((1, 10), 2.0, dtype=np.float32)
    d_right[0, 2:4] = 4.0
    m = nonoccluded_mask(d_left, d_right)
    # left columns 4 and 5 (plane, d=2) map to right 2 and 3, where the strip hides
    # them; columns 0 and 1 map outside the right view
    assert m[0].tolist() == [False, False, True, True, False, False, True, True, True, True]


def test_parse_param() -> None:
    assert parse_param("block_size=5,13,21") == ("block_size", [5, 13, 21])
    assert parse_param("algorithm=bm,sgbm") == ("algorithm", ["bm", "sgbm"])
    assert parse_param("min_contrast=0,2.5") == ("min_contrast", [0, 2.5])
    # null: the key's default rule (here the noise-aware gate), against fixed thresholds
    assert parse_param("min_contrast=null,None,2") == ("min_contrast", [None, None, 2])
    assert matcher_for({}, {"min_contrast": None}).min_contrast is None
    assert parse_param("adaptive=true,false") == ("adaptive", [True, False])
    with pytest.raises(ValueError, match="'blocksize' is no matcher key"):
        parse_param("blocksize=5")
    with pytest.raises(ValueError, match="expected name=value"):
        parse_param("block_size")


def test_combinations_and_invalid_ones() -> None:
    grid = {"block_size": [5, 21], "algorithm": ["bm", "sgbm"]}
    assert combinations(grid) == [
        {"block_size": 5, "algorithm": "bm"},
        {"block_size": 5, "algorithm": "sgbm"},
        {"block_size": 21, "algorithm": "bm"},
        {"block_size": 21, "algorithm": "sgbm"},
    ]
    with pytest.raises(ValueError, match="combination block_size=4: block_size: must be odd"):
        matcher_for(matcher_preset("uav"), {"block_size": 4})


@pytest.fixture(scope="module")
def small_sim():
    return render_sim(376, 240)


def test_sim_truth_is_the_scene(small_sim) -> None:
    """The box's front face is 4 m ahead and the wall 12 m: in the rectified
    frame (rotated by a fraction of a degree) the truth says so."""
    r = small_sim.calibration.rectify()
    z = small_sim.truth_depth
    h, w = z.shape
    assert z[h // 2, w // 2] == pytest.approx(4.0, rel=0.005)
    assert z[h // 2, 5] == pytest.approx(12.0, rel=0.01) or z[h // 2, 5] > 12.0
    d = small_sim.truth_disparity[h // 2, w // 2]
    assert d == pytest.approx(r.fx * r.baseline_m / 4.0, rel=0.005)
    # occlusion: only a thin band beside the box's left edge, plus the left border
    assert 0.9 < small_sim.nonoccluded.mean() < 1.0


def test_a_matched_sim_pair_scores_against_its_truth(small_sim) -> None:
    """StereoBM (sub-pixel fitting unbiased on this scene) lands on the truth:
    the truth is in the rectified frame, pixel for pixel; a truth one pixel off
    is caught by the metrics."""
    source = SweepSource(
        "sim",
        small_sim.calibration,
        small_sim.capture,
        small_sim.truth_disparity,
        small_sim.truth_depth,
        small_sim.nonoccluded,
    )
    run = run_one(source, {"algorithm": "bm", "block_size": 15}, repeat=1)
    m = run.metrics
    assert m["within_1px"] > 0.8 and m["noise"] < 0.02 and m["rmse_px"] < 1.0
    assert m["depth_rel_err_median"] < 0.02
    assert set(run.timings_ms) == {"load", "rectify", "match", "depth", "scans", "total"}
    assert all(v > 0 for v in run.timings_ms.values())
    row = flat_row(run)
    assert row["params.algorithm"] == "bm" and row["metrics.rmse_px"] == m["rmse_px"]

    off = SweepSource(
        "sim",
        small_sim.calibration,
        small_sim.capture,
        small_sim.truth_disparity + np.float32(1.5),
        None,
        small_sim.nonoccluded,
    )
    wrong = run_one(off, {"algorithm": "bm", "block_size": 15}, repeat=1).metrics
    assert wrong["within_1px"] < 0.2


def test_a_reference_outside_the_image_is_refused_before_the_sweep(small_sim) -> None:
    """A point the rectified image does not hold would only ever be "not
    found": the sweep refuses it, naming it, before any combination runs."""
    source = SweepSource("sim", small_sim.calibration, small_sim.capture)
    ran: list = []
    inside = Reference(10, 10, 4.0, 1, 1, "box")
    for bad in (Reference(376, 10, 4.0, 1, 1, "far"), Reference(10, -1, 4.0, 1, 1, "")):
        with pytest.raises(ValueError, match=r"u=.*outside the 376x240 rectified image"):
            sweep(source, {"block_size": [15]}, repeat=1, references=[inside, bad],
                  progress=lambda *a: ran.append(a))  # fmt: skip
    assert ran == []


def test_right_gain_scales_only_the_right_camera(small_sim) -> None:
    left1, right1 = small_sim.capture()
    small_sim.right_gain = 0.5
    try:
        left2, right2 = small_sim.capture()
    finally:
        small_sim.right_gain = 1.0
    assert left2.mean() == pytest.approx(left1.mean(), rel=0.01)
    assert right2.mean() == pytest.approx(0.5 * right1.mean(), rel=0.02)
