"""rigsync's stereo calibration against OpenCV's own stereo_calib sample
procedure, on the same board views: RMS, rectified row error, epipolar error,
views kept, and how close each comes to the truth where the truth is known.

Without ``--left/--right`` it renders ``--views`` board pairs through the sim
rig's optics (known intrinsics, distortion and extrinsics). Prints one JSON
object.
"""

from __future__ import annotations

import argparse
import glob
import json
import time

import cv2
import numpy as np
from rigsync.calibration.board import BoardSpec, detect
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.stereo import (
    ViewPair,
    calibrate,
    epipolar_error,
    opencv_sample_calibration,
    rectified_row_error,
)
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import Board, BoardRenderer, board_poses, render_pair


def synthetic(views: int, seed: int):
    g = stereo_geometry(SimConfig(), 752, 480)
    board = Board(9, 6, 0.06)
    renderers = (BoardRenderer(g.left), BoardRenderer(g.right))
    poses = board_poses(board, [g.left, g.right], views, seed=seed, distance_m=(0.6, 1.4))
    images = [
        (f"sim{k:02d}", *render_pair(board, pose, renderers, seed=k))
        for k, pose in enumerate(poses)
    ]
    truth = StereoCalibration.of_geometry(g)
    return images, truth, BoardSpec(9, 6, 0.06)


def from_files(left: str, right: str):
    lefts, rights = sorted(glob.glob(left)), sorted(glob.glob(right))
    if not lefts or len(lefts) != len(rights):
        raise SystemExit(f"--left matches {len(lefts)} files, --right {len(rights)}")
    return [
        (a, cv2.imread(a, cv2.IMREAD_GRAYSCALE), cv2.imread(b, cv2.IMREAD_GRAYSCALE))
        for a, b in zip(lefts, rights, strict=True)
    ]


def errors_vs_truth(c: StereoCalibration, t: StereoCalibration) -> dict[str, float]:
    out = {}
    for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
        out[f"{name}_pct"] = float(100 * abs(c.K1[i, j] - t.K1[i, j]) / t.K1[i, j])
    out["baseline_pct"] = float(100 * abs(c.baseline_m - t.baseline_m) / t.baseline_m)
    out["rotation_deg"] = float(np.degrees(np.linalg.norm(cv2.Rodrigues(c.R @ t.R.T)[0])))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--left")
    ap.add_argument("--right")
    ap.add_argument("--board", default="9x6")
    ap.add_argument("--square", type=float, default=0.025)
    ap.add_argument("--views", type=int, default=18)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    truth = None
    if args.left and args.right:
        images = from_files(args.left, args.right)
        spec = BoardSpec.parse(args.board, args.square)
        source = {"left": args.left, "right": args.right}
    else:
        images, truth, spec = synthetic(args.views, args.seed)
        source = {"synthetic_views": args.views, "seed": args.seed}
    t0 = time.perf_counter()
    views = []
    for name, left, right in images:
        dl, dr = detect(left, spec), detect(right, spec)
        if dl.found and dr.found:
            views.append(ViewPair(name, dl.corners, dr.corners))
    detect_s = time.perf_counter() - t0
    size = (images[0][1].shape[1], images[0][1].shape[0])
    t0 = time.perf_counter()
    ours, report = calibrate(views, spec, size)
    ours_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sample_rms, sample = opencv_sample_calibration(views, spec, size)
    sample_s = time.perf_counter() - t0
    sample_rows = rectified_row_error(sample, sample.rectify(0.0), views)
    result = {
        "source": source,
        "image_size": list(size),
        "pairs": len(images),
        "pairs_detected": len(views),
        "detect_s": round(detect_s, 2),
        "rigsync": {
            "rms": report.rms,
            "rectified_row_err_px": report.rectified_row_err_px,
            "epipolar_err_px": report.epipolar_err_px,
            "views_used": report.pairs_used,
            "seconds": round(ours_s, 3),
        },
        "opencv_stereo_calib_sample": {
            "rms": sample_rms,
            "rectified_row_err_px": sample_rows,
            "epipolar_err_px": epipolar_error(sample, views),
            "views_used": len(views),
            "seconds": round(sample_s, 3),
        },
    }
    if truth is not None:
        result["rigsync"]["vs_truth"] = errors_vs_truth(ours, truth)
        result["opencv_stereo_calib_sample"]["vs_truth"] = errors_vs_truth(sample, truth)
    result["ratio_rms"] = report.rms / sample_rms
    result["ratio_row_err_median"] = report.rectified_row_err_px["median"] / sample_rows["median"]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
