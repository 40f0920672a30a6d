"""Per-pair pipeline cost against bare OpenCV, for the source rigs'
configurations, and the threaded rig's sustained throughput.

1. ``configs``: for each source configuration, the whole pipeline (rectify,
   match, depth, scans) and the bare OpenCV matcher with the same parameters
   on the same rectified input, interleaved in one loop so both see the same
   machine state; per-stage medians and the ratio, beside the figure the
   source reported for that configuration.
   Variants: the default (left edge recovered, rows matched in strips on all
   cores, texture and blindness checks on), the left edge left blind, one
   strip (one OpenCV call), and the texture checks off (what the local
   contrast of both views costs).
2. ``rig``: the simulated UAV rig through the real runtime (capture, pairing
   and processing threads) for ``--rig-seconds`` in each ``--rig-modes``
   WORKERSxSTRIPS: pairs matched at once, and strips per pair (2xauto is
   the rig's default: each pair takes the cores free when it is matched,
   ``depth.cores``): pairs per second, pipeline drops and trigger -> scans
   latency.
3. ``adaptive_range``: the approaching box through a fixed and an adaptive
   disparity range, frame by frame: the match stage's speed-up.
4. ``clustering``: the depth-adaptive DBSCAN on a full 752x240 frame's cloud
   (a wall, a block and a post; 30k points): best of a few runs.

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.range_curve import fit_range_curve
from rigsync.depth.cloud import cluster_depth_adaptive, flat_cloud
from rigsync.depth.matcher import Matcher, create_matcher
from rigsync.depth.obstacles import ObstacleParams, obstacles_from_depth
from rigsync.depth.panoramic import PanoramicPipeline, rotate_in
from rigsync.depth.params import MatcherParams, matcher_preset
from rigsync.depth.pipeline import Pipeline
from rigsync.drivers.sim import (
    EquirectCamera,
    MovingBoxConfig,
    Scene,
    SceneView,
    SimConfig,
    stereo_geometry,
)
from rigsync.rig.config import rig_model
from rigsync.rig.managed import ManagedRig

UAV_MATCHER = matcher_preset("uav")
ZED_MATCHER = matcher_preset("zed")
PANORAMIC_MATCHER = matcher_preset("panoramic")
# the texture and blindness checks off (depth.texture)
NO_TEXTURE_CHECKS = {"min_contrast": 0.0, "blind_contrast": 0.0, "blind_valid_fraction": 0.0}


def render_pair(cfg: SimConfig, width: int, height: int, supersample: int = 1, times=(0.0,)):
    """The raw pair at each scene time (one pair: just the pair), and the
    exact calibration."""
    g = stereo_geometry(cfg, width, height)
    scene = Scene(cfg)
    rng = np.random.default_rng(0)
    views = [SceneView(scene, cam, supersample) for cam in (g.left, g.right)]
    pairs = []
    for t in times:
        images = []
        for view in views:
            radiance, _ = view.render(t)
            noisy = radiance * 200 + rng.normal(0, cfg.noise_std, radiance.shape)
            images.append(np.clip(noisy, 0, 255).astype(np.uint8))
        pairs.append(tuple(images))
    calib = StereoCalibration.of_geometry(g)
    if len(pairs) == 1:
        return pairs[0][0], pairs[0][1], calib
    return pairs, calib


def adaptive_range() -> dict[str, object]:
    """The approaching box (10 m to 1.5 m at 3 m/s, every frame at 20 fps)
    through a fixed 64-disparity pipeline and an adaptive one (16..64),
    interleaved frame by frame: the match stage's speed-up over the run."""
    cfg = SimConfig(
        box=None,
        moving_boxes=[
            MovingBoxConfig(x=(-0.4, 0.4), y=(-0.4, 0.4), z_start=10.0, z_end=1.5, speed_mps=3.0)
        ],
    )
    pairs, calib = render_pair(cfg, 752, 480, 2, times=[k / 20.0 for k in range(56)])
    pipes = {
        "fixed": Pipeline(calib, MatcherParams(**UAV_MATCHER), "uav"),
        "adaptive": Pipeline(calib, MatcherParams(**UAV_MATCHER, adaptive=True), "uav"),
    }
    match: dict[str, list[float]] = {k: [] for k in pipes}
    total: dict[str, list[float]] = {k: [] for k in pipes}
    ranges = []
    for left, right in pairs:
        for k, pipe in pipes.items():
            res = pipe.process(left, right)
            match[k].append(res.timings_ms["match"])
            total[k].append(res.timings_ms["total"])
            if k == "adaptive":
                ranges.append(res.num_disparities)
    for pipe in pipes.values():
        pipe.close()
    return {
        "frames": len(pairs),
        "num_disparities": {"mean": round(float(np.mean(ranges)), 1), "min": min(ranges)},
        "match_ms": {k: round(sum(v), 1) for k, v in match.items()},
        "match_speedup": round(sum(match["fixed"]) / sum(match["adaptive"]), 3),
        "pipeline_speedup": round(sum(total["fixed"]) / sum(total["adaptive"]), 3),
    }


def interleave(runs: dict[str, Callable[[], object]], iterations: int) -> dict[str, list[float]]:
    for f in runs.values():  # warm up
        f()
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(iterations):
        for name, f in runs.items():
            t0 = time.perf_counter()
            f()
            times[name].append((time.perf_counter() - t0) * 1e3)
    return times


def stereo_config(
    name: str,
    cfg: SimConfig,
    size: tuple[int, int],
    matcher: dict,
    roi,
    iterations: int,
    source: dict,
) -> dict[str, object]:
    left, right, calib = render_pair(cfg, *size, supersample=2 if size[0] <= 800 else 1)
    # the default (left edge recovered, strips auto), then each change alone
    variants: dict[str, dict[str, object]] = {
        "default": {},
        "left_edge_none": {"left_edge": "none"},
    }
    with Matcher(MatcherParams(**matcher)) as probe:
        if probe.strips > 1:
            variants["one_strip"] = {"strips": 1}
    variants["texture_checks_off"] = NO_TEXTURE_CHECKS
    pipes = {
        k: Pipeline(calib, MatcherParams(**{**matcher, **v}), roi) for k, v in variants.items()
    }
    lr, rr = pipes["default"].rectifier.rectify(left, right)
    x, y, w, h = roi if roi is not None else (0, 0, *size)
    l_roi, r_roi = (
        np.ascontiguousarray(lr[y : y + h, x : x + w]),
        np.ascontiguousarray(rr[y : y + h, x : x + w]),
    )
    bare = create_matcher(MatcherParams(**matcher))
    out: dict[str, object] = {
        "config": name,
        "image": list(size),
        "matched_region": [w, h],
        "matcher": {
            k: matcher[k] for k in ("algorithm", "min_disparity", "num_disparities", "block_size")
        },
        **compare(lambda: bare.compute(l_roi, r_roi), pipes, variants, (left, right), iterations),
    }
    out["source_reported"] = source
    return out


def panoramic_config(iterations: int) -> dict[str, object]:
    cfg = SimConfig(ground=True)
    scene = Scene(cfg)
    images = []
    for y in (-0.15, 0.15):
        radiance, _ = SceneView(
            scene, EquirectCamera(1920, 320, 60.0, np.array([0, y, 0.0])), 1
        ).render(0.0)
        images.append((radiance * 200).astype(np.uint8))
    curve = fit_range_curve([10.0, 20.0, 40.0], [9.0, 4.5, 2.25], "inverse")
    pipes = {
        "default": PanoramicPipeline(curve, vfov_deg=60.0),
        "one_strip": PanoramicPipeline(
            curve, MatcherParams(**PANORAMIC_MATCHER, strips=1), vfov_deg=60.0
        ),
    }
    a, b = rotate_in(images[0]), rotate_in(images[1])
    bare = create_matcher(MatcherParams(**PANORAMIC_MATCHER))
    pipes["texture_checks_off"] = PanoramicPipeline(
        curve, MatcherParams(**PANORAMIC_MATCHER, **NO_TEXTURE_CHECKS), vfov_deg=60.0
    )
    variants: dict[str, dict[str, object]] = {
        "default": {},
        "one_strip": {"strips": 1},
        "texture_checks_off": NO_TEXTURE_CHECKS,
    }
    return {
        "config": "panoramic 1920x320 equirectangular, rotated, SGBM full DP -39+96 block 5",
        **compare(lambda: bare.compute(a, b), pipes, variants, tuple(images), iterations),
        "source_reported": {"fps": 1.56},
    }


def compare(
    bare: Callable[[], object],
    pipes: dict[str, Pipeline | PanoramicPipeline],
    variants: dict[str, dict[str, object]],
    pair: tuple[np.ndarray, np.ndarray],
    iterations: int,
) -> dict[str, object]:
    """Bare OpenCV and each pipeline variant, interleaved: medians, per-stage
    medians and each variant's ratio to bare: the median of the per-iteration
    ratios, since bare and pipeline run back to back there and the machine's
    drift (here up to 30 % between minutes) cancels out."""
    stages: dict[str, dict[str, list[float]]] = {k: {} for k in pipes}

    def run(name: str) -> Callable[[], None]:
        def f() -> None:
            for k, v in pipes[name].process(*pair).timings_ms.items():
                stages[name].setdefault(k, []).append(v)

        return f

    times = interleave({"bare": bare, **{k: run(k) for k in pipes}}, iterations)
    bare_ms = statistics.median(times["bare"])
    out: dict[str, object] = {"bare_opencv_ms": round(bare_ms, 2)}
    for k, pipe in pipes.items():
        total = statistics.median(times[k])
        out[f"pipeline_{k}"] = {
            "changes": variants[k],
            "strips": pipe.matcher.strips,
            "stages_ms": {s: round(statistics.median(t), 2) for s, t in stages[k].items()},
            "total_ms": round(total, 2),
            "ratio_to_bare": round(
                statistics.median(a / b for a, b in zip(times[k], times["bare"], strict=True)), 3
            ),
            "fps": round(1000 / total, 2),
        }
        pipe.close()
    return out


def clustering(runs: int) -> dict[str, object]:
    """The depth-adaptive DBSCAN on a full frame's cloud: a wall at 12 m, a
    block at 3 m and a post at 1.6 m filling 752x240, 1/6 of it clustered;
    then the obstacles of that frame with each ``clustering`` (grid: the
    image's neighbours, every 3rd pixel; cloud: 10 % of the points, outlier
    removal and a k-d tree), interleaved."""
    w, h, f = 752, 240, 417.6
    cx, cy = (w - 1) / 2, (h - 1) / 2
    depth = np.full((h, w), 12.0, dtype=np.float32)
    for (x0, x1), (y0, y1), z in (((-2.0, 0.5), (-0.4, 0.4), 3.0), ((0.3, 0.5), (-0.5, 0.5), 1.6)):
        u0, u1 = (round(cx + f * v / z) for v in (x0, x1))
        v0, v1 = (round(cy + f * v / z) for v in (y0, y1))
        depth[v0:v1, u0:u1] = z
    rng = np.random.default_rng(1)
    depth += (0.0005 * depth**2 * rng.standard_normal(depth.shape)).astype(np.float32)
    pts = flat_cloud(depth, f, f, cx, cy, fraction=1 / 6)
    times, clusters = [], 0
    for _ in range(max(1, runs)):
        t0 = time.perf_counter()
        labels = cluster_depth_adaptive(pts)
        times.append((time.perf_counter() - t0) * 1e3)
        clusters = int(labels.max()) + 1
    out: dict[str, object] = {
        "points": len(pts),
        "clusters": clusters,
        "best_ms": round(min(times), 1),
    }
    methods = {m: ObstacleParams(clustering=m) for m in ("grid", "cloud")}
    found = {m: len(obstacles_from_depth(depth, f, f, cx, cy, p)) for m, p in methods.items()}
    spent = interleave(
        {m: lambda p=p: obstacles_from_depth(depth, f, f, cx, cy, p) for m, p in methods.items()},
        max(3, runs),
    )
    out["obstacles_from_depth"] = {
        m: {"obstacles": found[m], "median_ms": round(statistics.median(spent[m]), 1)}
        for m in methods
    }
    out["obstacles_grid_to_cloud"] = round(
        statistics.median(spent["grid"]) / statistics.median(spent["cloud"]), 3
    )
    return out


def rig_run(seconds: float, workers: int, strips: int | str) -> dict[str, object]:
    config = rig_model("sim")(
        name="benchrig", kind="sim", matcher={**UAV_MATCHER, "strips": strips}
    )
    rig = ManagedRig(config, time.time_ns() - time.monotonic_ns(), workers=workers)
    budget: dict[str, list[float]] = {"frames": [], "waiting": [], "processing": [], "total": []}

    def account(rig: ManagedRig, pair, result) -> None:
        """Where a published pair's time went, from its trigger pulse: until
        both frames were complete (exposure, read-out, transfer), processing
        (rectify, match, depth, scans) and the rest (pairing, the worker
        queue, waiting to publish in trigger order, publishing)."""
        total = (rig.clock.monotonic_ns() - pair.stamp_ns) / 1e6
        frames = (max(pair.left.host_ts_ns, pair.right.host_ts_ns) - pair.stamp_ns) / 1e6
        processing = result.timings_ms["total"]
        spent = (frames, total - frames - processing, processing, total)
        for k, v in zip(budget, spent, strict=True):
            budget[k].append(v)

    rig.on_publish.append(account)
    rig.start()
    assert rig.runtime is not None
    time.sleep(3.0)  # past start-up
    rt = rig.runtime

    def counts() -> dict[str, int]:
        c = rt.counters
        return {
            "pairs": rt.pairer.stats.pairs,
            "processed": c.processed,
            "pipeline_drops": c.pipeline_drops,
            "process_errors": c.process_errors,
            "publish_errors": c.publish_errors,
        }

    before = counts()
    rig._latency_ms.clear()
    for v in budget.values():
        v.clear()
    t0 = time.monotonic()
    time.sleep(seconds)
    elapsed = time.monotonic() - t0
    delta = {k: v - before[k] for k, v in counts().items()}
    out = {
        "workers": workers,
        "strips": strips,
        "seconds": round(elapsed, 1),
        "trigger_hz": rt.trigger.rate_hz,
        "pairs_per_s": round(delta["pairs"] / elapsed, 2),
        "processed_per_s": round(delta["processed"] / elapsed, 2),
        # every pair made in the window is processed, dropped, failed or still
        # in flight at either end of it: at most the pair queue (2 per worker),
        # one in each worker, a finished one per other worker waiting to be
        # published in order, and one between the pairer and the queue
        "counts": delta,
        "in_flight_max": 4 * workers + 1,
        "pipeline_drops": delta["pipeline_drops"],
        "frame_queue_drops": rt.counters.queue_drops,
        "latency_trigger_to_scans_ms": {
            k: (round(v, 1) if v is not None else None) for k, v in rig.latency_summary().items()
        },
        "stage_ms": {k: round(v, 2) for k, v in rig.stage_summary().items()},
        "budget_ms": {
            k: {f"p{q}": round(float(np.percentile(v, q)), 1) for q in (50, 99)} if v else None
            for k, v in budget.items()
        },
        "dropped_left": rt.pairer.stats.dropped_left,
        "dropped_right": rt.pairer.stats.dropped_right,
    }
    rig.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--rig-seconds", type=float, default=60.0, help="0 skips the rig runs")
    ap.add_argument("--quick", action="store_true", help="the UAV configuration only")
    ap.add_argument(
        "--rig-modes",
        nargs="+",
        default=["2xauto", "2x1", "1x2", "1x1"],
        help="rig runs as WORKERSxSTRIPS: pairs matched at once x strips per pair "
        "(auto: the cores free when a pair is matched, the rig's default)",
    )
    ap.add_argument("--no-configs", action="store_true", help="the rig runs only")
    args = ap.parse_args()
    n = args.iterations
    uav = rig_model("sim")(name="uav", kind="sim")
    zed = SimConfig(hfov_deg=90.0, baseline_m=0.12)
    configs = [
        stereo_config(
            "uav: 752x480, ROI 752x240, SGBM 3+64 block 5",
            uav.sim,
            (752, 480),
            UAV_MATCHER,
            uav.roi,
            n,
            {"ms_per_752x240_frame": 75.0},
        )
    ]
    if not args.quick and not args.no_configs:
        configs += [
            stereo_config(
                "zed 1080p: 1920x1080 per eye, BM 0+64 block 21",
                zed,
                (1920, 1080),
                ZED_MATCHER,
                None,
                max(n // 4, 5),
                {"ms_block_matching": 47.7},
            ),
            stereo_config(
                "zed vga: 672x376 per eye, BM 0+64 block 21",
                zed,
                (672, 376),
                ZED_MATCHER,
                None,
                n,
                {},
            ),
            panoramic_config(max(n // 6, 5)),
        ]
    report: dict[str, object] = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "opencv": cv2.__version__,
            "opencv_threads": cv2.getNumThreads(),
        },
        "configs": configs,
    }
    if not args.quick and not args.no_configs:
        report["adaptive_range"] = adaptive_range()
    if not args.no_configs:
        report["clustering"] = clustering(max(3, n // 20))
    if args.rig_seconds > 0:
        modes = [m.split("x") for m in args.rig_modes]
        report["rig"] = [
            rig_run(args.rig_seconds, int(w), s if s == "auto" else int(s)) for w, s in modes
        ]
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
