"""rigsync's stereo calibration against OpenCV's own stereo_calib sample
procedure, on the same board views: RMS, rectified row error, epipolar error,
views kept, and how close each comes to the truth where the truth is known.

Without ``--left/--right`` it renders ``--views`` board pairs through the sim
rig's optics (known intrinsics, distortion and extrinsics); ``--spread`` below 1
crowds them towards the image centre. ``--centre N`` keeps only the N views
whose board lies nearest the image centre (a poorly covering set made from a
good one); ``--scale`` resizes the images first. rigsync is run twice: with the
full plumb_bob model forced (before model selection) and with ``model="auto"``
(after). Prints one JSON object.

``--holdout`` judges the rectification as an outsider would: every other
pair (by name) is calibrated, the rest are held out, and each calibration's
rectification is applied to the held-out pairs' corners as OpenCV's own
stereo_calib sample finds them (``findChessboardCorners``, then
``cornerSubPix`` over 11 px each side), not rigsync's. rigsync runs as
``rigsync calibrate`` does, detection included, against OpenCV's whole
procedure (its detection, then its ``stereoCalibrate``), both timed in the
same run.
"""

from __future__ import annotations

import argparse
import glob
import json
import time
from collections.abc import Callable

import cv2
import numpy as np
from rigsync.calibration.board import BoardSpec, detect
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.pairing import pair_files
from rigsync.calibration.rectify import row_diffs
from rigsync.calibration.stereo import (
    ViewPair,
    calibrate,
    coverage,
    epipolar_error,
    opencv_sample_calibration,
    rectified_row_error,
)
from rigsync.cli.files import read_image
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import BoardRenderer, board_poses, render_pair
from rigsync.drivers.sim.scene import undistort_points


def synthetic(views: int, seed: int, spread: float = 1.0):
    g = stereo_geometry(SimConfig(), 752, 480)
    board = BoardSpec(9, 6, 0.06)
    renderers = (BoardRenderer(g.left), BoardRenderer(g.right))
    distance = (0.6, 1.4) if spread >= 1.0 else (1.2, 1.8)
    poses = board_poses(
        board, [g.left, g.right], views, seed=seed, distance_m=distance, spread=spread
    )
    images = [
        (f"sim{k:02d}", *render_pair(board, pose, renderers, seed=k))
        for k, pose in enumerate(poses)
    ]
    truth = StereoCalibration.of_geometry(g)
    return images, truth, board


def from_files(left: str, right: str, scale: float = 1.0):
    lefts, rights = sorted(glob.glob(left)), sorted(glob.glob(right))
    if not lefts or not rights:
        raise SystemExit(f"--left matches {len(lefts)} files, --right {len(rights)}")
    try:
        pairs, _alone = pair_files(lefts, rights)  # by name, as rigsync calibrate pairs them
    except ValueError as exc:
        raise SystemExit(f"--left/--right: {exc}") from None

    def load(path: str):
        image = read_image(path)
        if scale != 1.0:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        return image

    return [(a, load(a), load(b)) for a, b in pairs]


def nearest_centre(views: list[ViewPair], size: tuple[int, int], keep: int) -> list[ViewPair]:
    """The ``keep`` views whose board centre (left camera) is nearest the image centre."""
    centre = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2])
    ranked = sorted(views, key=lambda v: float(np.linalg.norm(v.left.mean(axis=0) - centre)))
    return ranked[:keep]


def summary(calib: StereoCalibration, report, seconds: float, truth, views, size) -> dict:
    out = {
        "model": report.model,
        "rms": report.rms,
        "rms_all_views": report.rms_all_views,
        "rectified_row_err_px": report.rectified_row_err_px,
        "epipolar_err_px": report.epipolar_err_px,
        "views_used": report.pairs_used,
        "seconds": round(seconds, 3),
    }
    if truth is not None:
        out["vs_truth"] = errors_vs_truth(calib, truth)
    return out


def errors_vs_truth(c: StereoCalibration, t: StereoCalibration) -> dict[str, float]:
    out = {}
    for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
        out[f"{name}_pct"] = float(100 * abs(c.K1[i, j] - t.K1[i, j]) / t.K1[i, j])
    out["baseline_pct"] = float(100 * abs(c.baseline_m - t.baseline_m) / t.baseline_m)
    out["rotation_deg"] = float(np.degrees(np.linalg.norm(cv2.Rodrigues(c.R @ t.R.T)[0])))
    out["true_row_err_px"] = true_row_error(c, t)
    return out


def true_row_error(c: StereoCalibration, t: StereoCalibration) -> dict[str, float]:
    """|dy| under ``c``'s rectification of exact matches 1..10 m away spread over
    the whole image of the true rig ``t`` (not only where the board was)."""
    w, h = t.image_size
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, w, 5000), rng.uniform(0, h, 5000)])
    z = rng.uniform(1.0, 10.0, 5000)
    rays = undistort_points(uv.reshape(-1, 1, 2), t.K1, t.D1).reshape(-1, 2)
    points = np.column_stack([rays * z[:, None], z])
    left, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), t.K1, t.D1)
    rvec, _ = cv2.Rodrigues(t.R)
    right, _ = cv2.projectPoints(points, rvec, t.T, t.K2, t.D2)
    right = right.reshape(-1, 2)
    inside = (right[:, 0] >= 0) & (right[:, 0] < w) & (right[:, 1] >= 0) & (right[:, 1] < h)
    dy = np.abs(row_diffs(c, c.rectify(0.0), left.reshape(-1, 2)[inside], right[inside]))
    return {"median": float(np.median(dy)), "p95": float(np.percentile(dy, 95))}


def rigsync_corners(image: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """The board's corners as ``rigsync calibrate`` finds them."""
    found = detect(image, board)
    return found.corners if found.found else None


def view_pairs(
    images: list, board: BoardSpec, corners: Callable[[np.ndarray, BoardSpec], np.ndarray | None]
) -> list[ViewPair]:
    """The pairs whose board ``corners`` finds in both views."""
    views = []
    for name, left, right in images:
        a, b = corners(left, board), corners(right, board)
        if a is not None and b is not None:
            views.append(ViewPair(name, a, b))
    return views


def opencv_corners(image: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """The board's corners as OpenCV's stereo_calib sample finds them."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, board.size, flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_MAX_ITER + cv2.TERM_CRITERIA_EPS, 30, 0.01)
    return cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria).reshape(-1, 2)


def judge(calib: StereoCalibration, views: list[ViewPair]) -> dict[str, float]:
    """|dy| of the held-out corners under ``calib``'s rectification."""
    rect = calib.rectify(0.0)
    dy = np.abs(np.concatenate([row_diffs(calib, rect, v.left, v.right) for v in views]))
    return {"median": float(np.median(dy)), "p95": float(np.percentile(dy, 95))}


def holdout(images: list, spec: BoardSpec) -> dict:
    """rigsync and OpenCV's procedure calibrated on every other pair, judged on
    the others with OpenCV's own corners (see the module docstring)."""
    train = images[1::2]
    test = images[0::2]
    size = (images[0][1].shape[1], images[0][1].shape[0])
    judged = view_pairs(test, spec, opencv_corners)
    t0 = time.perf_counter()
    theirs = view_pairs(train, spec, opencv_corners)
    _rms, sample = opencv_sample_calibration(theirs, spec, size)
    sample.rectify(0.0)
    opencv_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = view_pairs(train, spec, rigsync_corners)
    calib, report = calibrate(ours, spec, size, model="auto")
    rigsync_s = time.perf_counter() - t0
    mine, sample_rows = judge(calib, judged), judge(sample, judged)
    return {
        "pairs_calibrated": len(train),
        "pairs_judged": len(judged),
        "rigsync": {
            "heldout_row_err_px": mine,
            "model": report.model,
            "views_used": report.pairs_used,
            "seconds": round(rigsync_s, 2),
        },
        "opencv_stereo_calib_sample": {
            "heldout_row_err_px": sample_rows,
            "views_used": len(theirs),
            "seconds": round(opencv_s, 2),
        },
        "ratio_median": mine["median"] / sample_rows["median"],
        "ratio_p95": mine["p95"] / sample_rows["p95"],
        "ratio_seconds": rigsync_s / opencv_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--left")
    ap.add_argument("--right")
    ap.add_argument("--board", default="9x6")
    ap.add_argument("--square", type=float, default=0.025)
    ap.add_argument("--views", type=int, default=18)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--spread", type=float, default=1.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--centre", type=int, default=0, help="keep the N views nearest the centre")
    ap.add_argument(
        "--holdout", action="store_true", help="calibrate on every other pair, judge on the rest"
    )
    args = ap.parse_args()
    truth = None
    if args.left and args.right:
        images = from_files(args.left, args.right, args.scale)
        spec = BoardSpec.parse(args.board, args.square)
        source = {"left": args.left, "right": args.right, "scale": args.scale}
    else:
        images, truth, spec = synthetic(args.views, args.seed, args.spread)
        source = {"synthetic_views": args.views, "seed": args.seed, "spread": args.spread}
    if args.holdout:
        print(json.dumps({"source": source, "holdout": holdout(images, spec)}, indent=2))
        return
    t0 = time.perf_counter()
    views = view_pairs(images, spec, rigsync_corners)
    detect_s = time.perf_counter() - t0
    size = (images[0][1].shape[1], images[0][1].shape[0])
    if args.centre:
        views = nearest_centre(views, size, args.centre)
        source["centre_views"] = args.centre
    runs = {}
    for label, model in (("before_plumb_bob", "plumb_bob"), ("after_auto", "auto")):
        t0 = time.perf_counter()
        calib, report = calibrate(views, spec, size, model=model)
        runs[label] = summary(calib, report, time.perf_counter() - t0, truth, views, size)
        if report.model_selection is not None:
            runs[label]["model_selection"] = report.model_selection.as_dict()
    t0 = time.perf_counter()
    sample_rms, sample = opencv_sample_calibration(views, spec, size)
    sample_s = time.perf_counter() - t0
    sample_rows = rectified_row_error(sample, sample.rectify(0.0), views)
    result = {
        "source": source,
        "image_size": list(size),
        "pairs": len(images),
        "pairs_detected": len(views),
        "coverage_left": coverage([v.left for v in views], size, spec),
        "detect_s": round(detect_s, 2),
        "rigsync": runs["after_auto"],  # the model chosen by leave-one-view-out error
        "rigsync_plumb_bob": runs["before_plumb_bob"],  # the full model forced: the old default
        "opencv_stereo_calib_sample": {
            "rms": sample_rms,
            "rectified_row_err_px": sample_rows,
            "epipolar_err_px": epipolar_error(sample, views),
            "views_used": len(views),
            "seconds": round(sample_s, 3),
        },
    }
    if truth is not None:
        result["opencv_stereo_calib_sample"]["vs_truth"] = errors_vs_truth(sample, truth)
    after = runs["after_auto"]
    result["ratio_rms"] = after["rms"] / sample_rms
    result["ratio_row_err_median"] = after["rectified_row_err_px"]["median"] / sample_rows["median"]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
