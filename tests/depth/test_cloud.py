"""Point clouds, outlier removal and depth-adaptive DBSCAN on synthetic scenes
whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest
from rigsync.depth.cloud import (
    block_centres,
    cluster_depth_adaptive,
    cluster_grid,
    flat_cloud,
    grid_stride,
    organized_cloud,
    remove_statistical_outliers,
)

W, H, F = 752, 240, 417.6
CX, CY = (W - 1) / 2, (H - 1) / 2


def add_patch(depth: np.ndarray, x: tuple[float, float], y: tuple[float, float], z: float) -> None:
    """A fronto-parallel rectangle at depth ``z`` covering ``x`` by ``y`` metres."""
    u0, u1 = (round(CX + F * v / z) for v in x)
    v0, v1 = (round(CY + F * v / z) for v in y)
    depth[v0:v1, u0:u1] = z


def stereo_noise(depth: np.ndarray, seed: int = 1, k: float = 0.0005) -> np.ndarray:
    """Depth noise growing with z², as disparity noise gives."""
    rng = np.random.default_rng(seed)
    out = depth.copy()
    ok = np.isfinite(out)
    out[ok] += (k * out[ok] ** 2 * rng.standard_normal(int(ok.sum()))).astype(np.float32)
    return out


def two_near_one_far() -> tuple[np.ndarray, dict[str, tuple]]:
    """Two 0.5 m plates 0.2 m apart at 2 m, one 2 x 3 m plate at 15 m."""
    depth = np.full((H, W), np.nan, dtype=np.float32)
    boxes = {
        "left": ((-0.6, -0.1), (-0.25, 0.25), 2.0),
        "right": ((0.1, 0.6), (-0.25, 0.25), 2.0),
        "far": ((-7.0, -5.0), (-1.5, 1.5), 15.0),
    }
    for x, y, z in boxes.values():
        add_patch(depth, x, y, z)
    return stereo_noise(depth), boxes


def member(points: np.ndarray, box: tuple) -> np.ndarray:
    (x0, x1), (y0, y1), z = box
    tol = 0.05 * z  # pixel rounding and the depth noise
    return (
        (points[:, 0] > x0 - tol)
        & (points[:, 0] < x1 + tol)
        & (points[:, 1] > y0 - tol)
        & (points[:, 1] < y1 + tol)
        & (np.abs(points[:, 2] - z) < 0.5 + 0.01 * z**2)
    )


# --- clouds ------------------------------------------------------------------


def test_organized_cloud_of_a_plane() -> None:
    depth = np.full((H, W), 4.0, dtype=np.float32)
    depth[10, 20] = np.nan
    depth[11, 21] = np.inf
    depth[12, 22] = 0.0
    cloud = organized_cloud(depth, F, F * 1.01, CX, CY)
    assert cloud.shape == (H, W, 3) and cloud.dtype == np.float32
    good = np.isfinite(depth) & (depth > 0)
    assert (cloud[..., 2][good] == 4.0).all()
    assert cloud[0, 0, 0] == pytest.approx((0 - CX) * 4.0 / F, rel=1e-6)
    assert cloud[0, W - 1, 0] == pytest.approx((W - 1 - CX) * 4.0 / F, rel=1e-6)
    assert cloud[0, 5, 1] == pytest.approx((0 - CY) * 4.0 / (F * 1.01), rel=1e-6)
    assert cloud[H - 1, 5, 1] == pytest.approx((H - 1 - CY) * 4.0 / (F * 1.01), rel=1e-6)
    assert cloud[0, 0, 0] < 0 and cloud[0, 0, 1] < 0  # top left: x left of, y above the axis
    for v, u in ((10, 20), (11, 21), (12, 22)):
        assert np.isnan(cloud[v, u]).all()
    assert np.isfinite(cloud[good]).all()


def test_flat_cloud_fraction_determinism_and_pixels() -> None:
    depth = np.full((H, W), 5.0, dtype=np.float32)
    depth[:, :100] = np.nan
    n_valid = int(np.isfinite(depth).sum())
    a = flat_cloud(depth, F, F, CX, CY, fraction=0.1, seed=3)
    b = flat_cloud(depth, F, F, CX, CY, fraction=0.1, seed=3)
    c = flat_cloud(depth, F, F, CX, CY, fraction=0.1, seed=4)
    assert a.shape == (round(0.1 * n_valid), 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # every point is a valid pixel back-projected, no pixel twice
    u = a[:, 0] * F / a[:, 2] + CX
    v = a[:, 1] * F / a[:, 2] + CY
    np.testing.assert_allclose(u, np.rint(u), atol=1e-3)
    np.testing.assert_allclose(v, np.rint(v), atol=1e-3)
    assert (np.rint(u) >= 100).all()
    assert len({(int(x), int(y)) for x, y in zip(np.rint(u), np.rint(v), strict=True)}) == len(a)
    # uniform: both halves of the valid area get about their share
    left = (np.rint(u) < 100 + (W - 100) / 2).mean()
    assert left == pytest.approx(0.5, abs=0.03)


def test_flat_cloud_stride_and_limits() -> None:
    depth = np.full((H, W), 3.0, dtype=np.float32)
    every = flat_cloud(depth, F, F, CX, CY, fraction=1.0)
    assert len(every) == H * W
    grid = flat_cloud(depth, F, F, CX, CY, fraction=1.0, stride=4)
    assert len(grid) == (H // 4) * (W // 4)
    u = np.rint(grid[:, 0] * F / grid[:, 2] + CX)
    assert (u % 4 == 0).all()
    assert flat_cloud(np.full((4, 4), np.nan, np.float32), F, F, 1, 1).shape == (0, 3)
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\], got 0"):
        flat_cloud(depth, F, F, CX, CY, fraction=0.0)
    with pytest.raises(ValueError, match="stride must be >= 1, got 0"):
        flat_cloud(depth, F, F, CX, CY, stride=0)


# --- outliers ----------------------------------------------------------------


def test_outlier_removal_drops_sprinkled_points_and_keeps_the_box() -> None:
    rng = np.random.default_rng(0)
    box = rng.uniform([-0.25, -0.25, 2.75], [0.25, 0.25, 3.25], (3000, 3))
    sprinkled = rng.uniform([-5, -5, 1], [5, 5, 12], (60, 3))
    pts = np.vstack([box, sprinkled])
    kept, keep = remove_statistical_outliers(pts, k=16, std_ratio=2.0)
    assert keep.shape == (len(pts),) and keep.dtype == bool
    np.testing.assert_array_equal(kept, pts[keep])
    assert keep[:3000].mean() > 0.97
    assert keep[3000:].mean() < 0.1


def test_depth_scaled_outlier_statistic_keeps_far_surfaces() -> None:
    """A global threshold takes a far, sparser surface for noise; dividing by
    depth does not (why ObstacleParams turns it on)."""
    depth, boxes = two_near_one_far()
    pts = flat_cloud(depth, F, F, CX, CY)
    far = member(pts, boxes["far"])
    _, plain = remove_statistical_outliers(pts)
    _, scaled = remove_statistical_outliers(pts, scale_with_depth=True)
    assert plain[far].mean() < 0.6  # most of the far plate thrown away (39 % kept)
    assert scaled[far].mean() > 0.75  # 82 %: its z²-noise still thickens it
    assert scaled[~far].mean() > 0.95


# --- clustering --------------------------------------------------------------


def brute_force_dbscan(
    pts: np.ndarray, eps0: float, k: float, min_samples: int, allowed: np.ndarray | None = None
) -> np.ndarray:
    """The definition, O(n²): the reference for the fast versions. ``allowed``
    (n, n): the pairs that may be neighbours at all (all when None)."""
    n = len(pts)
    r = eps0 + k * np.maximum(pts[:, 2], 0)
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    holds = dist <= r[:, None]  # row i's ball holds j
    if allowed is not None:
        holds &= allowed
    core = holds.sum(axis=1) >= min_samples
    adj = (holds | holds.T) & core[:, None] & core[None, :]
    labels = np.full(n, -1)
    c = 0
    for s in range(n):
        if core[s] and labels[s] < 0:
            labels[s] = c
            stack = [s]
            while stack:
                for t in np.flatnonzero(adj[stack.pop()]):
                    if labels[t] < 0:
                        labels[t] = c
                        stack.append(t)
            c += 1
    for b in np.flatnonzero(~core):
        owners = np.flatnonzero(core & holds[:, b])
        if owners.size:
            labels[b] = labels[owners[np.argmin(dist[owners, b])]]
    # number by first appearance, as cluster_depth_adaptive does
    remap: dict[int, int] = {}
    return np.array([-1 if x < 0 else remap.setdefault(x, len(remap)) for x in labels])


@pytest.mark.parametrize(
    ("eps0", "k", "min_samples"), [(0.05, 0.02, 8), (0.2, 0.0, 4), (0.05, 0.1, 5), (0.1, 0.3, 3)]
)
def test_dbscan_matches_the_definition(eps0: float, k: float, min_samples: int) -> None:
    rng = np.random.default_rng(int(eps0 * 100 + k * 1000 + min_samples))
    centres = rng.uniform([-2, -2, 1], [2, 2, 20], (6, 3))
    blobs = [c + rng.normal(0, 0.3 * (0.05 + 0.02 * c[2]), (70, 3)) for c in centres]
    pts = np.vstack([rng.uniform([-2, -2, 0.5], [2, 2, 25], (300, 3)), *blobs])
    labels = cluster_depth_adaptive(pts, eps0_m=eps0, eps_per_m=k, min_samples=min_samples)
    np.testing.assert_array_equal(labels, brute_force_dbscan(pts, eps0, k, min_samples))
    assert labels.max() >= 1 and (labels == -1).any()  # the case is not trivial


@pytest.mark.parametrize(
    ("eps0", "k", "min_samples", "reach"),
    [(0.05, 0.02, 8, 2), (0.2, 0.0, 4, 1), (0.05, 0.1, 5, 3), (0.1, 0.3, 3, 2)],
)
def test_grid_dbscan_matches_the_definition_within_the_window(
    eps0: float, k: float, min_samples: int, reach: int
) -> None:
    """Random surfaces at several depths with holes and scattered outliers:
    the labels are the definition's with neighbours cut to the window, in
    raster order."""
    rng = np.random.default_rng(int(eps0 * 100 + k * 1000 + min_samples + reach))
    h, w, f = 20, 24, 60.0
    patches = rng.choice([1.0, 2.5, 6.0], size=(h // 4, w // 4))  # 4 x 4 pixel surfaces
    depth = np.kron(patches, np.ones((4, 4))) + rng.normal(0, 0.02, (h, w))
    depth[rng.uniform(size=(h, w)) < 0.15] = np.nan  # holes
    odd = rng.uniform(size=(h, w)) < 0.1
    depth[odd] = rng.uniform(0.5, 8.0, int(odd.sum()))  # mismatches
    grid = organized_cloud(depth, f, f, (w - 1) / 2, (h - 1) / 2)
    labels = cluster_grid(grid, eps0_m=eps0, eps_per_m=k, min_samples=min_samples, reach=reach)

    ok = np.isfinite(depth)
    rows, cols = np.nonzero(ok)  # raster order
    allowed = (np.abs(rows[:, None] - rows[None]) <= reach) & (
        np.abs(cols[:, None] - cols[None]) <= reach
    )
    want = brute_force_dbscan(grid[ok].astype(np.float64), eps0, k, min_samples, allowed)
    np.testing.assert_array_equal(labels[ok], want)
    assert (labels[~ok] == -1).all()
    assert labels.max() >= 1 and (labels[ok] == -1).any()  # the case is not trivial


def test_grid_neighbours_never_wrap_across_the_image_edge() -> None:
    """Three points at one place in space, at the end of row 0 and the start
    of row 1 (and the end of row 2): flat neighbours in memory, two and
    three columns apart in the image, so none are neighbours at reach 1."""
    grid = np.full((3, 4, 3), np.nan, dtype=np.float32)
    for r, c in ((0, 3), (1, 0), (2, 3)):
        grid[r, c] = (0.0, 0.0, 1.0)
    assert (cluster_grid(grid, min_samples=2, reach=1) == -1).all()
    grid[1, 1] = grid[1, 0]  # a real neighbour: now a cluster of two
    assert cluster_grid(grid, min_samples=2, reach=1).tolist()[1][:2] == [0, 0]


def test_grid_border_point_between_two_cores_joins_the_earlier() -> None:
    """The middle point lies in both outer points' balls at the same
    distance; neither outer point holds the other, so they are two clusters
    and the tie goes to the earlier one in raster order."""
    grid = np.array([[(-0.1, 0.0, 0.2), (0.0, 0.0, 0.05), (0.1, 0.0, 0.2)]], dtype=np.float32)
    labels = cluster_grid(grid, eps0_m=0.001, eps_per_m=1.0, min_samples=2, reach=1)
    assert labels.tolist() == [[0, 0, 1]]


@pytest.mark.parametrize("stride", [1, 2, 3, 4])
def test_block_centres_are_the_centre_pixels_of_the_full_cloud(stride: int) -> None:
    depth, _ = two_near_one_far()
    full = organized_cloud(depth, F, F, CX, CY)
    o = stride // 2
    np.testing.assert_allclose(
        block_centres(depth, F, F, CX, CY, stride), full[o::stride, o::stride], atol=1e-5
    )
    with pytest.raises(ValueError, match="stride must be >= 1, got 0"):
        block_centres(depth, F, F, CX, CY, 0)


def test_grid_clustering_edge_cases() -> None:
    empty = np.full((4, 5, 3), np.nan, dtype=np.float32)
    assert (cluster_grid(empty) == -1).all()
    assert cluster_grid(empty).shape == (4, 5)
    one = organized_cloud(np.array([[np.nan, 2.0]], dtype=np.float32), F, F, 0, 0)
    assert cluster_grid(one).tolist() == [[-1, -1]]
    assert cluster_grid(one, min_samples=1).tolist() == [[-1, 0]]
    with pytest.raises(ValueError, match=r"shape \(H, W, 3\)"):
        cluster_grid(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="reach must be >= 1, got 0"):
        cluster_grid(one, reach=0)
    with pytest.raises(ValueError, match="eps_per_m must be >= 0, got -1"):
        cluster_grid(one, eps_per_m=-1.0)
    assert [grid_stride(f) for f in (1.0, 0.3, 0.25, 0.1, 0.01)] == [1, 2, 2, 3, 10]
    with pytest.raises(ValueError, match=r"must be in \(0, 1\], got 1.5"):
        grid_stride(1.5)


def test_grid_clustering_parts_near_plates_and_keeps_the_far_wall_whole() -> None:
    """The scene of the adaptive-radius test, every 3rd pixel: each plate is
    one cluster of all its points, and the 0.2 m gap between the near plates
    is kept even though only empty pixels lie between them."""
    depth, boxes = two_near_one_far()
    s = grid_stride(0.1)
    grid = organized_cloud(depth[::s, ::s], F / s, F / s, CX / s, CY / s)
    labels = cluster_grid(grid)
    ok = np.isfinite(grid).all(axis=2)
    pts, got = grid[ok], labels[ok]
    seen = set()
    for box in boxes.values():
        mine = got[member(pts, box)]
        assert mine.size > 100 and mine[0] >= 0 and (mine == mine[0]).all()
        seen.add(int(mine[0]))
    assert len(seen) == 3 and got.max() == 2


def test_adaptive_radius_finds_near_and_far_where_a_fixed_one_fails() -> None:
    depth, boxes = two_near_one_far()
    pts = flat_cloud(depth, F, F, CX, CY)
    masks = {name: member(pts, box) for name, box in boxes.items()}
    assert all(m.sum() > 300 for m in masks.values())

    def dominant(labels: np.ndarray, mask: np.ndarray) -> tuple[int, float]:
        values, counts = np.unique(labels[mask], return_counts=True)
        best = int(np.argmax(counts))
        return int(values[best]), counts[best] / mask.sum()

    adaptive = cluster_depth_adaptive(pts, eps0_m=0.05, eps_per_m=0.02, min_samples=8)
    found = {name: dominant(adaptive, m) for name, m in masks.items()}
    assert all(label >= 0 and share > 0.95 for label, share in found.values())
    assert len({label for label, _ in found.values()}) == 3  # one cluster each
    for name, (label, _) in found.items():
        assert (masks[name][adaptive == label]).all()  # and nothing else in it

    # the near radius alone: the far plate's points are too far apart to be core
    near_only = cluster_depth_adaptive(pts, eps0_m=0.05, eps_per_m=0.0, min_samples=8)
    assert dominant(near_only, masks["left"])[1] > 0.95
    far_label, far_share = dominant(near_only, masks["far"])
    assert far_label == -1 or far_share < 0.5
    assert (near_only[masks["far"]] == -1).mean() > 0.5

    # the far radius everywhere: it bridges the 0.2 m gap between the near plates
    far_only = cluster_depth_adaptive(pts, eps0_m=0.05 + 0.02 * 15, eps_per_m=0.0, min_samples=8)
    assert dominant(far_only, masks["far"])[1] > 0.95
    assert dominant(far_only, masks["left"])[0] == dominant(far_only, masks["right"])[0]


def test_cluster_edge_cases() -> None:
    assert cluster_depth_adaptive(np.empty((0, 3))).shape == (0,)
    lone = np.array([[0.0, 0.0, 1.0], [5.0, 0.0, 1.0]])
    assert cluster_depth_adaptive(lone).tolist() == [-1, -1]
    assert cluster_depth_adaptive(lone, min_samples=1).tolist() == [0, 1]
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        cluster_depth_adaptive(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        cluster_depth_adaptive(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(ValueError, match="eps0_m must be > 0, got 0"):
        cluster_depth_adaptive(lone, eps0_m=0.0)


def test_cluster_a_full_stereo_frame() -> None:
    """752 x 240 all valid: a wall at 12 m, a block at 3 m, a post at 1.6 m;
    10 % is ~18k points, at 1/6 (the brief's ~30k) 30k. Each object is one
    cluster of all its points. (How long it takes is benchmarks/pipeline.py's
    ``clustering``.)"""
    depth = np.full((H, W), 12.0, dtype=np.float32)
    add_patch(depth, (-2.0, 0.5), (-0.4, 0.4), 3.0)
    add_patch(depth, (0.3, 0.5), (-0.5, 0.5), 1.6)
    pts = flat_cloud(stereo_noise(depth), F, F, CX, CY, fraction=1 / 6)
    assert len(pts) == pytest.approx(30_000, rel=0.01)
    labels = cluster_depth_adaptive(pts)
    assert labels.max() + 1 == 3
    found = set()
    for z in (12.0, 3.0, 1.6):
        mine = labels[np.abs(pts[:, 2] - z) < 0.1 * z]
        assert mine.size > 50 and (mine == mine[0]).all() and mine[0] >= 0
        found.add(int(mine[0]))
    assert len(found) == 3
