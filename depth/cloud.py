"""Depth image to point cloud, outlier removal and depth-adaptive clustering.

Frames (REP 103): points are in the rectified left optical frame, x right,
y down, z forward, metres, through the pinhole model of the rectified view:
``X = (u - cx)·Z/fx``, ``Y = (v - cy)·Z/fy``. A pixel is valid when its depth
is finite and positive (``disparity_to_depth`` and ``clamp_range`` mark
everything else NaN; +inf is treated as no data too, since it has no place in
space).

Why the clustering radius grows with depth. A stereo rig samples space along
rays: neighbouring pixels at depth ``z`` are ``z/f`` apart, and the depth of
one pixel is uncertain by ``z²·σd/(f·B)``. A DBSCAN radius that joins a
surface at 2 m leaves one at 15 m as scattered noise (its points are 7.5×
farther apart), and a radius that joins the far surface merges separate near
objects. The underwater rig therefore let the radius grow linearly with depth,
``eps(z) = eps0 + eps_per_m·z``: linear follows the pixel footprint exactly
and is a compromise for the quadratic depth noise over the working range.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def _valid(depth: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0)


def organized_cloud(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Per-pixel points (H, W, 3) float32 in the optical frame; all three
    coordinates NaN where the depth is not a finite positive number, so the
    image layout (neighbours, ROIs) survives for whoever needs it."""
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {depth.shape}")
    h, w = depth.shape
    z = np.where(_valid(depth), depth, np.nan).astype(np.float32)
    u = ((np.arange(w, dtype=np.float32) - np.float32(cx)) / np.float32(fx))[None, :]
    v = ((np.arange(h, dtype=np.float32) - np.float32(cy)) / np.float32(fy))[:, None]
    out = np.empty((h, w, 3), dtype=np.float32)
    out[..., 0] = u * z
    out[..., 1] = v * z
    out[..., 2] = z
    return out


def flat_cloud(
    depth: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    *,
    fraction: float = 0.1,
    seed: int = 0,
    stride: int = 1,
) -> np.ndarray:
    """The valid points (N, 3) float32, downsampled.

    ``stride`` first keeps every ``stride``-th row and column (cheap and even
    in the image); ``fraction`` then keeps that share of the remaining valid
    points, drawn uniformly without replacement (``round(fraction·n)``, at
    least one when any is valid) with ``seed``, so the same image and seed
    give the same cloud. The underwater rig kept 10 %: clustering cost grows
    with the points, and stereo oversamples near surfaces anyway. Points stay
    in raster order. ``fraction=1, stride=1`` keeps everything.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction:g}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {depth.shape}")
    sub = depth[::stride, ::stride]
    rows, cols = np.nonzero(_valid(sub))
    n = rows.size
    if n == 0:
        return np.empty((0, 3), dtype=np.float32)
    if fraction < 1.0:
        keep = max(1, round(fraction * n))
        pick = np.sort(np.random.default_rng(seed).choice(n, size=keep, replace=False))
        rows, cols = rows[pick], cols[pick]
    z = sub[rows, cols].astype(np.float32)
    u = (cols * stride).astype(np.float32)
    v = (rows * stride).astype(np.float32)
    out = np.empty((z.size, 3), dtype=np.float32)
    out[:, 0] = (u - np.float32(cx)) * z / np.float32(fx)
    out[:, 1] = (v - np.float32(cy)) * z / np.float32(fy)
    out[:, 2] = z
    return out


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite (flat_cloud gives only valid points)")
    return pts


def remove_statistical_outliers(
    points: np.ndarray,
    k: int = 16,
    std_ratio: float = 2.0,
    *,
    scale_with_depth: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """PCL's StatisticalOutlierRemoval: ``(kept points, keep mask)``, the
    kept points in the input's dtype and order.

    Each point's mean distance to its ``k`` nearest neighbours (itself not
    counted) is compared with the mean of those over the cloud plus
    ``std_ratio`` standard deviations (sample std, as PCL); points above it
    go. Isolated stereo mismatches have no neighbours near them, so their
    mean distance stands out.

    A global threshold assumes an even density. A stereo cloud is not even:
    its spacing grows with depth, so a distant real surface looks "sparse"
    next to a dense near one and is removed with the noise. With
    ``scale_with_depth`` each mean distance is divided by the point's depth
    first (floored at 0.1 m), which makes a surface's value independent of
    how far it is: use it on clouds with a wide depth span.
    """
    pts = _as_points(points)
    n = len(pts)
    keep = np.ones(n, dtype=bool)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if n < 3:
        return np.asarray(points)[keep], keep
    kk = min(k, n - 1)
    dist, _ = cKDTree(pts).query(pts, k=kk + 1)
    mean_d = dist[:, 1:].mean(axis=1)
    if scale_with_depth:
        mean_d = mean_d / np.maximum(pts[:, 2], 0.1)
    threshold = mean_d.mean() + std_ratio * mean_d.std(ddof=1)
    keep = mean_d <= threshold
    return np.asarray(points)[keep], keep


# Depth slabs for the neighbour search: within a slab every radius is at most
# _SLAB_RATIO times the smallest, so one fixed-radius pair search per slab
# (plus one against the next slab) finds every pair at a small overcount.
_SLAB_RATIO = 1.25
# No pair may skip a slab: a point of slab s and one beyond slab s+1 are at
# least slab s+1's thickness, 0.25·eps(z_s+1)/k, apart in z, which exceeds
# the far point's radius while k < 0.2; 0.16 keeps a margin. Steeper radii
# (not a stereo case) fall back to one slab at the largest radius: correct,
# just slower.
_SLAB_MAX_SLOPE = (_SLAB_RATIO - 1.0) / _SLAB_RATIO**2


def _neighbour_pairs(
    pts: np.ndarray, radii: np.ndarray, eps0_m: float, eps_per_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(order, i, j, d)``: every unordered pair with ``d <= max(r_i, r_j)``,
    each once, as indices into ``pts[order]``.

    ``order`` sorts the points by slab and, inside a slab, by k-d tree leaf,
    so neighbours sit close in memory and the per-pair gathers mostly hit
    the cache (a third off the whole clustering on a dense near wall)."""
    z = np.maximum(pts[:, 2], 0.0)
    by_z = np.argsort(z, kind="stable")
    zs = z[by_z]
    if 0.0 < eps_per_m <= _SLAB_MAX_SLOPE:
        ends = []
        za = float(zs[0])
        while za <= zs[-1]:
            za += (_SLAB_RATIO - 1.0) * (eps0_m + eps_per_m * za) / eps_per_m
            ends.append(za)
    else:
        ends = [np.inf]
    cuts = np.searchsorted(zs, np.asarray(ends[:-1]), side="left")
    slabs = [s for s in np.split(by_z, cuts) if s.size]
    slabs = [s[cKDTree(pts[s]).indices] for s in slabs]  # leaf order
    order = np.concatenate(slabs)
    q = pts[order]
    r = radii[order]
    starts = np.cumsum([0] + [s.size for s in slabs])
    trees = [cKDTree(q[a:b]) for a, b in pairwise(starts)]
    slab_r = [float(r[a:b].max()) for a, b in pairwise(starts)]

    ii: list[np.ndarray] = []
    jj: list[np.ndarray] = []
    for s, tree in enumerate(trees):
        p = tree.query_pairs(slab_r[s], output_type="ndarray")
        ii.append(p[:, 0] + starts[s])
        jj.append(p[:, 1] + starts[s])
        if s + 1 < len(trees):
            m = tree.sparse_distance_matrix(
                trees[s + 1], max(slab_r[s], slab_r[s + 1]), output_type="ndarray"
            )
            ii.append(m["i"] + starts[s])
            jj.append(m["j"] + starts[s + 1])
    i = np.concatenate(ii)
    j = np.concatenate(jj)
    d2 = np.zeros(i.size)
    for c in range(3):
        col = np.ascontiguousarray(q[:, c])
        diff = col[i] - col[j]
        d2 += diff * diff
    d = np.sqrt(d2)
    near = d <= np.maximum(r[i], r[j])
    return order, i[near], j[near], d[near]


def cluster_depth_adaptive(
    points: np.ndarray,
    *,
    eps0_m: float = 0.05,
    eps_per_m: float = 0.02,
    min_samples: int = 8,
) -> np.ndarray:
    """DBSCAN labels (int64, -1 = noise) with radius ``eps(z) = eps0 + eps_per_m·z``.

    Point ``i``'s neighbourhood is the ball of radius ``eps(z_i)`` (``z``
    floored at 0), itself included; it is a core point with at least
    ``min_samples`` in it. Core points either of whose balls holds the other
    share a cluster; a non-core point joins the cluster of the nearest core
    point whose ball holds it, otherwise it is noise. Clusters are numbered
    0, 1, ... in the order of their first point in the input, so the labels
    of a cloud are deterministic. The module docstring says why the radius
    grows.

    Efficiency: a single fixed-radius search at the largest radius would
    find thousands of neighbours per near point, and per-point ball queries
    build a Python list per point (a quarter second for 18k points). So the
    cloud is cut into depth slabs in which the radius varies by at most 25 %;
    each slab runs one C-level pair search at its largest radius, plus one
    against the next slab, as numpy arrays; the exact per-point radii then
    filter the pairs, core points are counted with ``bincount`` and the
    clusters are the connected components of the core-to-core graph
    (``scipy.sparse.csgraph``). No Python loop runs per point. The cost
    follows the number of neighbour pairs, i.e. how densely near surfaces
    are sampled: a 752 x 240 frame at 10 % (18k points) takes about 0.15 s
    for a scene at 1.6-12 m and 0.45 s for a wall filling the view at 1.5 m
    (one core of a shared 2-core VM); 30k points of that scene, 0.23 s.
    It matches the O(n²) definition exactly (see the tests).
    """
    _check_radius(eps0_m, eps_per_m, min_samples)
    pts = _as_points(points)
    n = len(pts)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    radii = eps0_m + eps_per_m * np.maximum(pts[:, 2], 0.0)
    order, i, j, d = _neighbour_pairs(pts, radii, eps0_m, eps_per_m)
    radii = radii[order]  # from here on every index is into pts[order]
    i_holds = d <= radii[i]  # j lies in i's ball
    j_holds = d <= radii[j]
    counts = 1 + np.bincount(i[i_holds], minlength=n) + np.bincount(j[j_holds], minlength=n)
    core = counts >= min_samples
    core_idx = np.flatnonzero(core)
    if core_idx.size == 0:
        return labels

    cc = core[i] & core[j]
    graph = csr_matrix((np.ones(int(cc.sum()), dtype=np.int8), (i[cc], j[cc])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    labels[core_idx] = comp[core_idx]

    # border points: (core, border, distance) for each ball of a core point holding one
    a = core[i] & ~core[j] & i_holds
    b = core[j] & ~core[i] & j_holds
    owner = np.concatenate([i[a], j[b]])
    member = np.concatenate([j[a], i[b]])
    if member.size:
        dist = np.concatenate([d[a], d[b]])
        by = np.lexsort((order[owner], dist, member))  # per border point, the nearest core
        _, first_of = np.unique(member[by], return_index=True)
        pick = by[first_of]
        labels[member[pick]] = labels[owner[pick]]
    out = np.full(n, -1, dtype=np.int64)
    out[order] = labels
    return _by_first_appearance(out)


def _check_radius(eps0_m: float, eps_per_m: float, min_samples: int) -> None:
    if eps0_m <= 0:
        raise ValueError(f"eps0_m must be > 0, got {eps0_m:g}")
    if eps_per_m < 0:
        raise ValueError(f"eps_per_m must be >= 0, got {eps_per_m:g}")
    if min_samples < 1:
        raise ValueError(f"min_samples must be >= 1, got {min_samples}")


def _by_first_appearance(labels: np.ndarray) -> np.ndarray:
    """``labels`` renumbered 0, 1, ... in the order of each cluster's first
    point, so the labels of a cloud are deterministic."""
    out = labels.copy()
    clustered = out >= 0
    if not clustered.any():
        return out
    uniq, first = np.unique(out[clustered], return_index=True)
    rank = np.empty(int(uniq.max()) + 1, dtype=np.int64)
    rank[uniq[np.argsort(first)]] = np.arange(uniq.size)
    out[clustered] = rank[out[clustered]]
    return out


def grid_stride(fraction: float) -> int:
    """The row and column step that keeps about ``fraction`` of an image's
    pixels (``round(fraction ** -0.5)``: 0.1 -> every 3rd, 1/9 of them)."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction:g}")
    return max(1, round(fraction**-0.5))


def block_centres(
    depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, stride: int
) -> np.ndarray:
    """The organized cloud (:func:`organized_cloud`) of the centre pixel of
    each ``stride`` x ``stride`` block of ``depth``: ``organized_cloud(depth,
    ...)[o::stride, o::stride]`` with ``o = stride // 2``, without the
    points in between. Each sample then stands for its block."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    o = stride // 2
    s = float(stride)
    return organized_cloud(depth[o::stride, o::stride], fx / s, fy / s, (cx - o) / s, (cy - o) / s)


def cluster_grid(
    grid: np.ndarray,
    *,
    eps0_m: float = 0.05,
    eps_per_m: float = 0.02,
    min_samples: int = 8,
    reach: int = 2,
) -> np.ndarray:
    """DBSCAN labels (H, W) int64 (-1 = noise or no point) of an organized
    cloud (H, W, 3) (:func:`organized_cloud`, NaN = no point), with the
    neighbourhood of :func:`cluster_depth_adaptive` cut to the image:
    point ``p``'s neighbours are the points of the ``(2·reach+1)²`` pixels
    around it that lie within ``eps(z_p)`` of it. The core, border and noise
    rules are DBSCAN's, ties to the earlier pixel in raster order, and
    clusters are numbered in raster order of their first pixel.

    Why the image: neighbours in space are neighbours in the image, except
    across a depth edge, where the ball test parts them anyway. Searching
    the image window alone makes the pair search a fixed number of array
    shifts (a dozen at reach 2) instead of a k-d tree over the cloud: on a
    752 x 240 frame kept at every 3rd pixel (20k points) it takes a few
    milliseconds, where the cloud's search over 10 % of the pixels took
    50-80 ms. What it gives up: two points farther apart in the image than
    ``reach`` grid steps are never neighbours, so a gap of ``reach`` or more
    empty samples (``reach·stride`` pixels, for :func:`block_centres`) splits
    a surface that a radius in space would bridge
    (:func:`depth.refine.fill_rows` closes the short row gaps first).
    """
    _check_radius(eps0_m, eps_per_m, min_samples)
    if reach < 1:
        raise ValueError(f"reach must be >= 1, got {reach}")
    if grid.ndim != 3 or grid.shape[2] != 3:
        raise ValueError(f"grid must have shape (H, W, 3), got {grid.shape}")
    h, w, _ = grid.shape
    valid = np.isfinite(grid).all(axis=2)
    out = np.full((h, w), -1, dtype=np.int64)
    n = int(valid.sum())
    if n == 0:
        return out
    # The grid padded by `reach` empty columns on the right and rows at the
    # bottom, flattened: the pixel (dy, dx) after another is then a fixed
    # flat offset (dy·width + dx) that never wraps onto a real pixel, and
    # each offset is two contiguous slices of the flat arrays.
    wp = w + reach
    size = (h + reach) * wp
    ok = np.zeros((h + reach, wp), dtype=bool)
    ok[:h, :w] = valid
    ok = ok.ravel()
    xyz = [np.full((h + reach, wp), np.nan, dtype=np.float32) for _ in range(3)]
    for c, plane in enumerate(xyz):
        plane[:h, :w] = np.where(valid, grid[..., c], np.nan)
    x, y, z = (plane.ravel() for plane in xyz)
    r2 = np.square(np.float32(eps0_m) + np.float32(eps_per_m) * np.maximum(z, 0))  # NaN: none
    idx = np.full(size, -1, dtype=np.int64)
    idx[ok] = np.arange(n)
    # each unordered pair of pixels within the window once: the half window
    # after a pixel in raster order
    steps = [dx for dx in range(1, reach + 1)] + [
        dy * wp + dx for dy in range(1, reach + 1) for dx in range(-reach, reach + 1)
    ]
    counts = ok.astype(np.int32)  # the points in each ball, itself included
    pairs = []
    with np.errstate(invalid="ignore"):  # NaN (no point) holds nothing
        for k in steps:
            a, b = slice(0, size - k), slice(k, size)
            d2 = np.square(x[a] - x[b])
            d2 += np.square(y[a] - y[b])
            d2 += np.square(z[a] - z[b])
            a_holds = d2 <= r2[a]  # b lies in a's ball
            b_holds = d2 <= r2[b]
            counts[a] += a_holds
            counts[b] += b_holds
            pairs.append((a, b, d2, a_holds, b_holds))
    core = ok & (counts >= min_samples)
    if not core.any():
        return out
    ii: list[np.ndarray] = []
    jj: list[np.ndarray] = []
    members: list[np.ndarray] = []  # (border pixel, core pixel whose ball holds it, distance²)
    owners: list[np.ndarray] = []
    dists: list[np.ndarray] = []
    for a, b, d2, a_holds, b_holds in pairs:
        ca, cb = core[a], core[b]
        joined = np.flatnonzero(ca & cb & (a_holds | b_holds))
        ii.append(joined + a.start)
        jj.append(joined + b.start)
        for mine, other, holds, other_core, own_core in (
            (b, a, a_holds, ca, cb),
            (a, b, b_holds, cb, ca),
        ):
            cand = np.flatnonzero(holds & other_core & ~own_core)
            members.append(cand + mine.start)
            owners.append(cand + other.start)
            dists.append(d2[cand])
    i, j = idx[np.concatenate(ii)], idx[np.concatenate(jj)]
    graph = csr_matrix((np.ones(i.size, dtype=np.int8), (i, j)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    labels = np.full(n, -1, dtype=np.int64)
    core_n = core[ok]
    labels[core_n] = comp[core_n]
    member = np.concatenate(members)
    if member.size:  # each border pixel joins the nearest core pixel, ties to the earlier
        owner = np.concatenate(owners)
        by = np.lexsort((owner, np.concatenate(dists), member))
        _, first_of = np.unique(member[by], return_index=True)
        pick = by[first_of]
        labels[idx[member[pick]]] = labels[idx[owner[pick]]]
    out[valid] = _by_first_appearance(labels)
    return out


def optics_order(
    points: np.ndarray, *, min_samples: int = 8, max_eps_m: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OPTICS (Ankerst et al. 1999): ``(ordering, reachability, core distance)``.

    Why beside DBSCAN: OPTICS orders the points so that every density level
    is visible at once (a valley in the reachability plot is a cluster at
    that density), which is what a stereo cloud, dense near and sparse far,
    needs from a single radius. Definitions as scikit-learn's: the core
    distance is the distance to the ``min_samples``-th nearest point, itself
    counted (inf beyond ``max_eps_m``); the next point processed is always
    the unprocessed one of least reachability (ties: the lower index; an
    unreached one starts a new chain); processing a core point ``p`` lowers
    each unprocessed neighbour's reachability to ``max(core(p), d(p, q))``.
    The first point of each chain has reachability inf. Neighbour balls are
    queried one point at a time (memory stays linear; about 1 s per 10k
    points on one core)."""
    if min_samples < 1:
        raise ValueError(f"min_samples must be >= 1, got {min_samples}")
    if not max_eps_m > 0:
        raise ValueError(f"max_eps_m must be > 0, got {max_eps_m:g}")
    pts = _as_points(points)
    n = len(pts)
    reach = np.full(n, np.inf)
    if n == 0:
        return np.empty(0, dtype=np.int64), reach, np.empty(0)
    tree = cKDTree(pts)
    k = min(min_samples, n)
    dist, _ = tree.query(pts, k=k)
    core = dist.reshape(n, -1)[:, -1] if n >= min_samples else np.full(n, np.inf)
    core = np.where(core <= max_eps_m, core, np.inf)
    # candidates: reachability of the unprocessed, a huge finite value while
    # unreached (so argmin takes them before processed ones, set to inf)
    unreached = np.finfo(np.float64).max
    work = np.full(n, unreached)
    ordering = np.empty(n, dtype=np.int64)
    for step in range(n):
        p = int(np.argmin(work))
        ordering[step] = p
        work[p] = np.inf
        if not np.isfinite(core[p]):
            continue
        nbrs = np.asarray(tree.query_ball_point(pts[p], max_eps_m), dtype=np.int64)
        nbrs = nbrs[np.isfinite(work[nbrs])]  # the unprocessed ones
        if nbrs.size == 0:
            continue
        d = np.sqrt(((pts[nbrs] - pts[p]) ** 2).sum(axis=1))
        new = np.maximum(d, core[p])
        better = new < reach[nbrs]
        reach[nbrs[better]] = new[better]
        work[nbrs[better]] = new[better]
    return ordering, reach, core


def cluster_optics(
    points: np.ndarray, *, min_samples: int = 8, max_eps_m: float = 0.5, eps_m: float = 0.15
) -> np.ndarray:
    """OPTICS labels (int64, -1 = noise), extracted at reachability ``eps_m``
    (scikit-learn's ``cluster_optics_dbscan``): a point whose reachability
    exceeds ``eps_m`` starts a new cluster if its core distance is within
    ``eps_m``, else it is noise. Clusters are numbered along the ordering."""
    if not 0 < eps_m <= max_eps_m:
        raise ValueError(f"eps_m must be in (0, max_eps_m={max_eps_m:g}], got {eps_m:g}")
    ordering, reach, core = optics_order(points, min_samples=min_samples, max_eps_m=max_eps_m)
    far = reach > eps_m
    near_core = core <= eps_m
    labels = np.empty(len(reach), dtype=np.int64)
    labels[ordering] = np.cumsum(far[ordering] & near_core[ordering]) - 1
    labels[far & ~near_core] = -1
    return labels
