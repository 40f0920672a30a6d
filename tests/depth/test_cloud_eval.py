"""Cloud-filter scores on clouds whose outliers are known, and OPTICS against
its definition."""

from __future__ import annotations

import heapq

import numpy as np
import pytest
from rigsync.depth.cloud import cluster_depth_adaptive, cluster_optics, optics_order
from rigsync.depth.cloud_eval import (
    SURFACE_M,
    CloudCase,
    case_summary,
    evaluate_filters,
    evaluate_grid,
    preservation_and_removal,
    sim_cloud_case,
    sim_grid_case,
    surface_distance,
)
from rigsync.depth.evaluate import render_sim


def test_preservation_and_removal_by_hand() -> None:
    on = np.array([True, True, True, True, False, False])
    keep = np.array([True, True, False, True, False, True])
    kept_on, removed_off = preservation_and_removal(keep, on)
    assert kept_on == 0.75  # 3 of the 4 surface points kept
    assert removed_off == 0.5  # 1 of the 2 others removed
    assert np.isnan(preservation_and_removal(keep, np.ones(6, bool))[1])


def test_surface_distance_to_a_plane() -> None:
    g = np.linspace(-1, 1, 201)
    xx, yy = np.meshgrid(g, g)
    plane = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, 5.0)], axis=1)
    pts = np.array([[0.0, 0.0, 5.0], [0.3, -0.2, 5.05], [0.0, 0.5, 4.8], [0.1, 0.1, 7.0]])
    d = surface_distance(pts, plane)
    assert d == pytest.approx([0.0, 0.05, 0.2, 2.0], abs=1e-6)


def plates_with_outliers(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two dense plates (2 m and 10 m, spacing growing with depth as a stereo
    rig samples) and 100 scattered points at least 0.5 m from either."""
    rng = np.random.default_rng(seed)
    pts = []
    for z, step in ((2.0, 0.02), (10.0, 0.05)):
        g = np.arange(-0.5, 0.5, step)
        xx, yy = np.meshgrid(g, g)
        pts.append(np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)], axis=1))
    surface = np.concatenate(pts)
    out = []
    while len(out) < 100:
        p = rng.uniform([-3, -3, 1], [3, 3, 14])
        if surface_distance(p[None, :], surface)[0] > 0.5:
            out.append(p)
    return surface, np.array(out)


def test_filters_on_a_synthetic_cloud_with_known_outliers() -> None:
    surface, outliers = plates_with_outliers()
    cloud = np.concatenate([surface, outliers])
    injected = np.r_[np.zeros(len(surface), bool), np.ones(len(outliers), bool)]
    case = CloudCase(cloud, surface_distance(cloud, surface), injected)
    assert case_summary(case)["off_surface"] == 100 and case_summary(case)["injected"] == 100
    rows = {r["filter"]: r for r in evaluate_filters(case)}
    assert set(rows) == {
        "statistical",
        "statistical (depth-scaled)",
        "dbscan",
        "depth-adaptive dbscan",
        "optics",
    }
    adaptive = rows["depth-adaptive dbscan"]
    assert adaptive["object_preservation"] == 1.0  # both plates are dense at their depth
    assert adaptive["noise_removal"] == 1.0  # no scattered point has 8 neighbours
    # a fixed 0.13 m radius keeps the near plate (2 cm spacing) and the far one
    # (5 cm: 21 points in a 0.13 m disc), so both plates survive it too
    assert rows["dbscan"]["object_preservation"] == 1.0
    # OPTICS cut at DBSCAN's radius is DBSCAN on this cloud (every plate point is core)
    assert (rows["optics"]["object_preservation"], rows["optics"]["noise_removal"]) == (1.0, 1.0)
    # the statistical filter: a plate point's 16 neighbours lie within centimetres, a
    # scattered point's half a metre or more away, far past mean + 2 std of the cloud
    stat = rows["statistical"]
    assert stat["object_preservation"] == 1.0 and stat["noise_removal"] >= 0.9
    # scaled with depth it keeps both plates too, but forgives far scattered points
    scaled = rows["statistical (depth-scaled)"]
    assert scaled["object_preservation"] == 1.0
    assert scaled["noise_removal"] < stat["noise_removal"]
    for r in rows.values():  # kept = surface points kept + scattered points not removed
        assert r["kept"] == round(r["object_preservation"] * len(surface)) + round(
            (1 - r["noise_removal"]) * len(outliers)
        )


def test_fixed_radius_loses_the_far_surface_the_adaptive_one_keeps() -> None:
    """At 10 m with 15 cm spacing a 0.13 m ball holds 5 points (fewer than 8):
    fixed DBSCAN removes the far plate as noise; eps(10 m) = 0.25 m keeps it."""
    g = np.arange(-1.5, 1.5, 0.15)
    xx, yy = np.meshgrid(g, g)
    far = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, 10.0)], axis=1)
    case = CloudCase(far, np.zeros(len(far)), np.zeros(len(far), bool))
    rows = {r["filter"]: r for r in evaluate_filters(case)}
    assert rows["dbscan"]["object_preservation"] == 0.0
    assert rows["depth-adaptive dbscan"]["object_preservation"] == 1.0


def brute_optics(pts: np.ndarray, min_samples: int, max_eps: float):
    """OPTICS as the paper states it, O(n²), with a heap (ties: lower index)."""
    n = len(pts)
    dist = np.sqrt(((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1))
    core = np.sort(dist, axis=1)[:, min_samples - 1]
    core[core > max_eps] = np.inf
    reach = np.full(n, np.inf)
    done = np.zeros(n, bool)
    order = []
    for start in range(n):
        if done[start]:
            continue
        heap = [(np.inf, start)]
        while heap:
            r, p = heapq.heappop(heap)
            if done[p] or r > reach[p]:  # a stale entry
                continue
            done[p] = True
            order.append(p)
            if not np.isfinite(core[p]):
                continue
            for q in np.flatnonzero((dist[p] <= max_eps) & ~done):
                new = max(core[p], dist[p, q])
                if new < reach[q]:
                    reach[q] = new
                    heapq.heappush(heap, (new, q))
    return np.array(order), reach, core


def test_optics_reachability_matches_the_definition() -> None:
    rng = np.random.default_rng(3)
    pts = np.concatenate(
        [
            rng.normal([0, 0, 3], 0.05, (40, 3)),
            rng.normal([1, 0, 3], 0.15, (40, 3)),
            rng.uniform([-2, -2, 1], [2, 2, 6], (15, 3)),
        ]
    )
    order, reach, core = optics_order(pts, min_samples=5, max_eps_m=0.6)
    b_order, b_reach, b_core = brute_optics(pts, 5, 0.6)
    assert np.allclose(core, b_core)
    assert np.allclose(reach, b_reach)
    assert sorted(order.tolist()) == list(range(len(pts)))
    # the ordering may differ where reachabilities tie; the reachability plot may not
    assert np.allclose(reach[order], b_reach[b_order])


def test_optics_cut_equals_dbscan_on_core_points() -> None:
    """Extracted at eps, OPTICS gives DBSCAN(eps)'s clusters for every core
    point (border points may go to either neighbouring cluster)."""
    rng = np.random.default_rng(4)
    pts = np.concatenate(
        [
            rng.normal([0, 0, 3], 0.06, (150, 3)),
            rng.normal([0.6, 0, 3], 0.06, (150, 3)),
            rng.uniform([-2, -2, 1], [2, 2, 6], (40, 3)),
        ]
    )
    eps, k = 0.08, 6
    optics = cluster_optics(pts, min_samples=k, max_eps_m=0.5, eps_m=eps)
    dbscan = cluster_depth_adaptive(pts, eps0_m=eps, eps_per_m=0.0, min_samples=k)
    _, _, core = optics_order(pts, min_samples=k, max_eps_m=0.5)
    is_core = core <= eps
    assert is_core.sum() > 200 and len(np.unique(dbscan[is_core])) >= 2
    pairs = set(zip(optics[is_core].tolist(), dbscan[is_core].tolist(), strict=True))
    # a one-to-one map between the two labellings of the core points
    assert len(pairs) == len({a for a, _ in pairs}) == len({b for _, b in pairs})
    assert (optics[~is_core] == -1).sum() >= (dbscan[~is_core] == -1).sum() - 5


@pytest.mark.slow
def test_sim_cloud_case_injects_false_matches_off_the_surface() -> None:
    pair = render_sim(376, 240)
    case = sim_cloud_case(pair, outlier_share=0.1, fraction=0.2, seed=2)
    genuine = ~case.injected
    assert case.injected.sum() == round(0.1 * genuine.sum())
    assert (case.surface_dist_m[genuine] <= 1e-3).all()  # the exact depth's own points
    # a random disparity in 3..66 px lands on a surface only by chance
    assert (case.surface_dist_m[case.injected] > SURFACE_M).mean() > 0.9
    rows = {r["filter"]: r for r in evaluate_filters(case)}
    assert rows["depth-adaptive dbscan"]["object_preservation"] > 0.97
    assert rows["depth-adaptive dbscan"]["noise_removal"] > 0.9


@pytest.mark.slow
def test_sim_grid_case_replaces_block_centres_with_false_matches() -> None:
    pair = render_sim(376, 240)
    case = sim_grid_case(pair, outlier_share=0.1, fraction=0.25, seed=2)
    assert case.stride == 2 and case.grid.shape == (60, 188, 3)  # the ROI's 120 x 376, halved
    ok = np.isfinite(case.grid).all(axis=2)
    genuine = ok & ~case.injected
    assert case.injected.sum() == round(0.1 * ok.sum()) and (ok | ~case.injected).all()
    assert (case.surface_dist_m[genuine] <= 1e-3).all()  # block centres of the exact depth
    assert (case.surface_dist_m[case.injected] > SURFACE_M).mean() > 0.9
    row = evaluate_grid(case)
    assert row["cloud"]["injected"] == case.injected.sum()
    assert row["object_preservation"] > 0.97 and row["noise_removal"] > 0.9
    with pytest.raises(ValueError, match=r"outlier_share must be in \[0, 1\), got 1"):
        sim_grid_case(pair, outlier_share=1.0)
