"""How well point-cloud filters keep the object and drop the false matches.

The underwater study scored its filters (table VII) by two shares: *object
preservation*, the share of points within 0.1 m of the true surface that a
filter keeps, and *noise removal*, the share of points farther than that
which it removes. Here the cloud is the sim rig's own (the sim pair matched
by the pipeline, so it carries the matcher's real errors), with false
matches injected at a known rate: each is a pixel of the ROI given a random
disparity in the search range, so it lies on that pixel's ray at a wrong
depth, as a stereo mismatch does. Which points are "on the surface" is
decided by geometry, not by how they were made: the distance of each point
to the nearest point of the true surface (the exact rectified depth, every
pixel), so an injected match that happens to land on a surface counts as on
it, and a matcher error off it counts as noise.

A clustering filter keeps the points it puts in a cluster (label >= 0).

The image-grid clustering (:func:`depth.cloud.cluster_grid`, obstacles'
default) needs the image layout, so it gets a case of its own
(:func:`sim_grid_case`): the centre pixel of each block of the ROI, and the
false matches replace samples, as a mismatch replaces a pixel's depth.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from rigsync.calibration.model import Rectification
from scipy.spatial import cKDTree

from .cloud import (
    block_centres,
    cluster_depth_adaptive,
    cluster_grid,
    cluster_optics,
    flat_cloud,
    grid_stride,
    remove_statistical_outliers,
)
from .evaluate import SimPair
from .obstacles import ObstacleParams
from .params import MatcherParams, matcher_preset, uav_roi
from .pipeline import Pipeline

SURFACE_M = 0.1  # within this of the true surface a point is on the object (table VII)


@dataclass
class CloudCase:
    """A cloud (N, 3) in the rectified left optical frame, each point's
    distance to the true surface, and which points were injected."""

    points: np.ndarray
    surface_dist_m: np.ndarray
    injected: np.ndarray

    @property
    def on_surface(self) -> np.ndarray:
        return self.surface_dist_m <= SURFACE_M


def surface_distance(points: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """Distance (m) from each point to the nearest of the surface's points."""
    if len(surface) == 0:
        return np.full(len(points), np.inf)
    d, _ = cKDTree(surface).query(points, k=1)
    return np.asarray(d, dtype=np.float64)


def sim_cloud_case(
    pair: SimPair,
    *,
    outlier_share: float = 0.05,
    fraction: float = 0.1,
    seed: int = 0,
    source: Literal["truth", "matched"] = "truth",
    matcher: MatcherParams | None = None,
) -> CloudCase:
    """The cloud of the sim pair's UAV ROI (``fraction`` of its points kept)
    plus ``round(outlier_share · n)`` injected false matches.

    ``source``: ``truth`` takes the exact depth, so every genuine point is on
    the surface and the table measures the filters alone; ``matched`` takes
    the pipeline's depth (``matcher``, the sim rig's by default), whose own
    errors then count too: SGBM's sub-pixel bias puts most of the 12 m wall
    more than 0.1 m (0.06 px there) off its true depth."""
    params = _case_matcher(outlier_share, source, matcher)
    depth, r, (x0, y0, rw, rh) = _roi_depth(pair, source, params)
    fx, fy, cx, cy = r.fx, r.fy, r.cx - x0, r.cy - y0
    points = flat_cloud(depth, fx, fy, cx, cy, fraction=fraction, seed=seed)
    rng = np.random.default_rng(seed + 1)
    n_out = round(outlier_share * len(points))
    u = rng.uniform(0, rw, n_out)
    v = rng.uniform(0, rh, n_out)
    z = _fake_depth(rng, n_out, params, r)
    fake = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1).astype(np.float32)
    truth = flat_cloud(pair.truth_depth, r.fx, r.fy, r.cx, r.cy, fraction=1.0)
    cloud = np.concatenate([points, fake])
    injected = np.zeros(len(cloud), dtype=bool)
    injected[len(points) :] = True
    return CloudCase(cloud, surface_distance(cloud, truth), injected)


def _case_matcher(
    outlier_share: float, source: str, matcher: MatcherParams | None
) -> MatcherParams:
    """A case's arguments checked, and its matcher (the sim rig's by default)."""
    if not 0.0 <= outlier_share < 1.0:
        raise ValueError(f"outlier_share must be in [0, 1), got {outlier_share:g}")
    if source not in ("truth", "matched"):
        raise ValueError(f"source: expected 'truth' or 'matched', got {source!r}")
    return matcher or MatcherParams(**matcher_preset("uav"))


def _roi_depth(
    pair: SimPair, source: str, params: MatcherParams
) -> tuple[np.ndarray, Rectification, tuple[int, int, int, int]]:
    """The depth of the sim pair's UAV ROI (exact, or the pipeline's), its
    rectification and the ROI."""
    w, h = pair.calibration.image_size
    roi = uav_roi(w, h)
    x0, y0, rw, rh = roi
    if source == "matched":
        with Pipeline(pair.calibration, params, roi) as pipe:
            return pipe.process(*pair.capture()).depth_roi, pipe.rect, roi
    # the exact depth: no matching, so no pipeline
    return pair.truth_depth[y0 : y0 + rh, x0 : x0 + rw], pair.calibration.rectify(), roi


def _fake_depth(
    rng: np.random.Generator, n: int, params: MatcherParams, r: Rectification
) -> np.ndarray:
    """Depths of ``n`` false matches: a random disparity in the search range."""
    d = rng.uniform(max(params.min_disparity, 1), params.max_disparity, n)
    return r.fx * r.baseline_m / (d + r.doffs)


@dataclass
class GridCase:
    """The ROI's block-centre samples as an organized cloud (H, W, 3), NaN
    where none, each sample's distance to the true surface, which samples
    were replaced by false matches, and the grid step in pixels."""

    grid: np.ndarray
    surface_dist_m: np.ndarray
    injected: np.ndarray
    stride: int


def sim_grid_case(
    pair: SimPair,
    *,
    outlier_share: float = 0.05,
    fraction: float = 0.1,
    seed: int = 0,
    source: Literal["truth", "matched"] = "truth",
    matcher: MatcherParams | None = None,
) -> GridCase:
    """The sim pair's UAV ROI sampled as obstacles sample it (the centre of
    each block ``grid_stride(fraction)`` pixels square), with
    ``round(outlier_share · n)`` of its ``n`` valid samples given a random
    disparity in the search range (:func:`sim_cloud_case` says why)."""
    params = _case_matcher(outlier_share, source, matcher)
    depth, r, (x0, y0, _, _) = _roi_depth(pair, source, params)
    s = grid_stride(fraction)
    depth = np.array(depth, dtype=np.float32)  # a copy: the false matches go in
    sampled = depth[s // 2 :: s, s // 2 :: s]  # the pixels block_centres takes (a view)
    rng = np.random.default_rng(seed + 1)
    valid = np.flatnonzero(np.isfinite(sampled))
    hit = rng.choice(valid, size=round(outlier_share * valid.size), replace=False)
    sampled.flat[hit] = _fake_depth(rng, hit.size, params, r)
    injected = np.zeros(sampled.shape, dtype=bool)
    injected.flat[hit] = True
    grid = block_centres(depth, r.fx, r.fy, r.cx - x0, r.cy - y0, s)
    truth = flat_cloud(pair.truth_depth, r.fx, r.fy, r.cx, r.cy, fraction=1.0)
    ok = np.isfinite(grid).all(axis=2)
    dist = np.full(sampled.shape, np.inf)
    dist[ok] = surface_distance(grid[ok], truth)
    return GridCase(grid, dist, injected, s)


def evaluate_grid(case: GridCase) -> dict[str, Any]:
    """The row of the image-grid depth-adaptive DBSCAN (obstacles' defaults)
    on its own case, as :func:`evaluate_filters` makes them, plus that case's
    summary (``cloud``)."""
    o = ObstacleParams()
    params: dict[str, Any] = {
        "eps0_m": o.eps0_m,
        "eps_per_m": o.eps_per_m,
        "min_samples": o.min_samples,
        "reach": o.grid_reach,
    }
    t0 = time.perf_counter()
    labels = cluster_grid(case.grid, **params)
    ms = (time.perf_counter() - t0) * 1e3
    ok = np.isfinite(case.grid).all(axis=2)
    samples = CloudCase(case.grid[ok], case.surface_dist_m[ok], case.injected[ok])
    keep = labels[ok] >= 0
    kept_on, removed_off = preservation_and_removal(keep, samples.on_surface)
    return {
        "filter": "depth-adaptive dbscan, image grid",
        "params": {**params, "stride": case.stride},
        "object_preservation": kept_on,
        "noise_removal": removed_off,
        "kept": int(np.count_nonzero(keep)),
        "time_ms": ms,
        "cloud": case_summary(samples),
    }


def preservation_and_removal(keep: np.ndarray, on_surface: np.ndarray) -> tuple[float, float]:
    """(object preservation, noise removal): the share of on-surface points
    kept and the share of off-surface points removed (NaN when there are none)."""
    keep = np.asarray(keep, dtype=bool)
    on = np.asarray(on_surface, dtype=bool)
    kept_on = float(keep[on].mean()) if on.any() else float("nan")
    removed_off = float((~keep[~on]).mean()) if (~on).any() else float("nan")
    return kept_on, removed_off


Filter = Callable[[np.ndarray], np.ndarray]  # points -> keep mask


def default_filters() -> dict[str, tuple[dict[str, Any], Filter]]:
    """The filters of table VII as rigsync has them, with their parameters:
    name -> (parameters, points -> keep mask)."""

    def statistical(k: int, std_ratio: float, scaled: bool) -> Filter:
        return lambda p: remove_statistical_outliers(p, k, std_ratio, scale_with_depth=scaled)[1]

    def dbscan(eps0: float, per_m: float, min_samples: int) -> Filter:
        return lambda p: (
            cluster_depth_adaptive(p, eps0_m=eps0, eps_per_m=per_m, min_samples=min_samples) >= 0
        )

    def optics(min_samples: int, max_eps: float, eps: float) -> Filter:
        return lambda p: (
            cluster_optics(p, min_samples=min_samples, max_eps_m=max_eps, eps_m=eps) >= 0
        )

    return {
        "statistical": ({"k": 16, "std_ratio": 2.0}, statistical(16, 2.0, False)),
        "statistical (depth-scaled)": (
            {"k": 16, "std_ratio": 2.0, "scale_with_depth": True},
            statistical(16, 2.0, True),
        ),
        "dbscan": ({"eps_m": 0.13, "min_samples": 8}, dbscan(0.13, 0.0, 8)),
        "depth-adaptive dbscan": (
            {"eps0_m": 0.05, "eps_per_m": 0.02, "min_samples": 8},
            dbscan(0.05, 0.02, 8),
        ),
        "optics": (
            {"min_samples": 8, "max_eps_m": 0.5, "eps_m": 0.13},
            optics(8, 0.5, 0.13),
        ),
    }


def evaluate_filters(
    case: CloudCase, filters: dict[str, tuple[dict[str, Any], Filter]] | None = None
) -> list[dict[str, Any]]:
    """One row per filter: its parameters, preservation, removal, points kept and time."""
    rows = []
    on = case.on_surface
    for name, (params, keep_of) in (filters or default_filters()).items():
        t0 = time.perf_counter()
        keep = keep_of(case.points)
        ms = (time.perf_counter() - t0) * 1e3
        kept_on, removed_off = preservation_and_removal(keep, on)
        rows.append(
            {
                "filter": name,
                "params": params,
                "object_preservation": kept_on,
                "noise_removal": removed_off,
                "kept": int(np.count_nonzero(keep)),
                "time_ms": ms,
            }
        )
    return rows


def case_summary(case: CloudCase) -> dict[str, Any]:
    """What the cloud holds: points, on/off the surface, and how many were injected."""
    on = case.on_surface
    return {
        "points": len(case.points),
        "on_surface": int(on.sum()),
        "off_surface": int((~on).sum()),
        "injected": int(case.injected.sum()),
        "injected_off_surface": int((case.injected & ~on).sum()),
        "surface_m": SURFACE_M,
    }
