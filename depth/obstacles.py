"""Obstacles from the point cloud, a persistence filter, an avoidance hint
and a fire-and-forget UDP notifier.

Frames (REP 103): points and centroids are in the rectified left optical
frame, x right, y down, z forward, metres. Angles are given the way a pilot
reads them: bearing positive to the left, ``atan2(-x, z)`` (the horizontal
scan's convention), elevation positive up, ``atan2(-y, hypot(x, z))``.

Ranges. A reactive avoidance layer cares about the nearest surface, not
about the middle of an object it can hit long before reaching the middle,
so :attr:`Obstacle.range_m` is the distance of the cluster's nearest point
and :attr:`Obstacle.centroid_range_m` that of its centroid. Bearing and
elevation are the centroid's (the direction of the object as a whole; the
nearest point of a wide object can lie at its edge).

Everything here is pure computation except :class:`UdpNotifier`, which owns
a non-blocking socket and never blocks or raises in :meth:`UdpNotifier.send`.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
from collections import Counter
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from .cloud import (
    block_centres,
    cluster_depth_adaptive,
    cluster_grid,
    flat_cloud,
    grid_stride,
    remove_statistical_outliers,
)
from .scans import LaserScan

Vec3 = tuple[float, float, float]

# Default clear range of :func:`avoidance_hint` as a share of the scan's
# range_max; see there.
CLEAR_RANGE_FRACTION = 0.5
# Largest datagram the notifier sends: under UDP's 65,507-byte payload limit
# (IPv4) with a margin, as the brief's "about 60 kB".
MAX_DATAGRAM_BYTES = 60_000


def _positive(v: float) -> float:
    if not v > 0:
        raise ValueError(f"must be > 0, got {v:g}")
    return v


class ObstacleParams(BaseModel):
    """The ``obstacles:`` block: the underwater rig's values as defaults."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    # grid: DBSCAN over the depth image's own neighbours (cluster_grid), every
    # grid_stride(downsample_fraction)-th pixel, a few ms a frame; cloud: over
    # a random downsample_fraction of the points with a k-d tree after the
    # statistical outlier removal, ten times that (obstacles_from_depth)
    clustering: Literal["grid", "cloud"] = "grid"
    # grid: the window's half width in samples; its memory grows with its area
    grid_reach: Annotated[int, Field(ge=1, le=4)] = 2
    # cloud: the share of the valid pixels clustered; grid: about the share of
    # all pixels sampled (every grid_stride(fraction)-th row and column)
    downsample_fraction: float = 0.1
    outlier_k: Annotated[int, Field(ge=1, le=1000)] = 16  # cloud only, as the two below
    outlier_std_ratio: float = 2.0
    # divide the outlier statistic by depth, so a far (sparser) surface is
    # not taken for noise next to a dense near one: see remove_statistical_outliers
    outlier_scale_with_depth: bool = True
    eps0_m: float = 0.05
    eps_per_m: Annotated[float, Field(ge=0.0, le=1.0)] = 0.02
    min_samples: Annotated[int, Field(ge=1, le=10_000)] = 8
    min_points: Annotated[int, Field(ge=1)] = 30  # smaller clusters are ignored
    persist_frames: Annotated[int, Field(ge=1, le=1000)] = 2
    match_radius_m: float = 0.5
    # the tracker's gate grows with range like the depth noise does:
    # match_radius_m + match_radius_per_m · centroid range
    match_radius_per_m: Annotated[float, Field(ge=0.0, le=1.0)] = 0.05
    # avoidance_hint's keywords, kept here so a rig config holds them all
    stop_distance_m: float = 0.5
    free_sector_min_deg: float = 10.0
    clear_range_m: float | None = None  # None: CLEAR_RANGE_FRACTION · the scan's range_max
    range_min_m: Annotated[float, Field(ge=0.0)] = 0.0  # points nearer are dropped
    range_max_m: float | None = Field(default=None, validate_default=True)  # None: no limit

    @field_validator("downsample_fraction")
    @classmethod
    def _fraction(cls, v: float) -> float:
        if not 0.0 < v <= 1.0:
            raise ValueError(f"must be in (0, 1], got {v:g}")
        return v

    @field_validator("outlier_std_ratio", "eps0_m", "match_radius_m", "stop_distance_m")
    @classmethod
    def _positive(cls, v: float) -> float:
        return _positive(v)

    @field_validator("clear_range_m")
    @classmethod
    def _clear_range(cls, v: float | None) -> float | None:
        return v if v is None else _positive(v)

    @field_validator("free_sector_min_deg")
    @classmethod
    def _sector(cls, v: float) -> float:
        if not 0.0 < v < 360.0:
            raise ValueError(f"must be in (0, 360), got {v:g}")
        return v

    @field_validator("range_max_m")
    @classmethod
    def _range_order(cls, v: float | None, info: ValidationInfo) -> float | None:
        lo = info.data.get("range_min_m")
        if v is not None and lo is not None and not v > lo:
            raise ValueError(f"must be greater than range_min_m ({lo:g}), got {v:g}")
        return v


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


@dataclass(frozen=True)
class Obstacle:
    """One cluster of the cloud. ``id`` is -1 until a tracker confirms it."""

    id: int
    centroid: Vec3
    range_m: float  # nearest point of the cluster
    centroid_range_m: float
    bearing_deg: float  # centroid, positive to the left
    elevation_deg: float  # centroid, positive up
    extent_m: Vec3  # bounding box size along x, y, z
    points: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; non-finite numbers as None (null)."""
        return {
            "id": self.id,
            "centroid": [_num(c) for c in self.centroid],
            "range_m": _num(self.range_m),
            "centroid_range_m": _num(self.centroid_range_m),
            "bearing_deg": _num(self.bearing_deg),
            "elevation_deg": _num(self.elevation_deg),
            "extent_m": [_num(e) for e in self.extent_m],
            "points": self.points,
        }


def _obstacle(pts: np.ndarray, footprint: tuple[float, float] = (0.0, 0.0)) -> Obstacle:
    """``footprint``: the x and y size per metre of depth that each point
    stands for beyond itself (a grid sample's block), added to the extent."""
    x, y, z = (float(c) for c in pts.mean(axis=0))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    hi[0] += footprint[0] * z
    hi[1] += footprint[1] * z
    return Obstacle(
        id=-1,
        centroid=(x, y, z),
        range_m=float(np.sqrt((pts * pts).sum(axis=1)).min()),
        centroid_range_m=math.sqrt(x * x + y * y + z * z),
        bearing_deg=math.degrees(math.atan2(-x, z)),
        elevation_deg=math.degrees(math.atan2(-y, math.hypot(x, z))),
        extent_m=(float(hi[0] - lo[0]), float(hi[1] - lo[1]), float(hi[2] - lo[2])),
        points=len(pts),
    )


def find_obstacles(points: np.ndarray, params: ObstacleParams | None = None) -> list[Obstacle]:
    """Clusters of ``points`` (N, 3) as obstacles, nearest (``range_m``) first.

    Non-finite points and points outside ``[range_min_m, range_max_m]``
    (Euclidean range) are dropped, then statistical outliers (isolated
    mismatches), then the depth-adaptive DBSCAN runs and clusters with fewer
    than ``min_points`` are ignored. ``points`` is expected downsampled
    already (:func:`flat_cloud`; :func:`obstacles_from_depth` does both).
    """
    p = params or ObstacleParams()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    pts = pts[np.isfinite(pts).all(axis=1)]
    dist = np.sqrt((pts * pts).sum(axis=1))
    keep = dist >= p.range_min_m
    if p.range_max_m is not None:
        keep &= dist <= p.range_max_m
    pts = pts[keep]
    if len(pts) < p.min_points:
        return []
    pts, _ = remove_statistical_outliers(
        pts, p.outlier_k, p.outlier_std_ratio, scale_with_depth=p.outlier_scale_with_depth
    )
    labels = cluster_depth_adaptive(
        pts, eps0_m=p.eps0_m, eps_per_m=p.eps_per_m, min_samples=p.min_samples
    )
    return _clusters(pts, labels, p.min_points)


def _clusters(
    pts: np.ndarray,
    labels: np.ndarray,
    min_points: int,
    footprint: tuple[float, float] = (0.0, 0.0),
) -> list[Obstacle]:
    """The obstacles of labelled points (-1: none), nearest first."""
    clustered = labels >= 0
    if not clustered.any():
        return []
    lab = labels[clustered]
    by = np.argsort(lab, kind="stable")
    groups = np.split(pts[clustered][by].astype(np.float64), np.flatnonzero(np.diff(lab[by])) + 1)
    found = [_obstacle(g, footprint) for g in groups if len(g) >= min_points]
    found.sort(key=lambda o: (o.range_m, o.centroid_range_m))
    return found


def obstacles_from_depth(
    depth: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    params: ObstacleParams | None = None,
    *,
    seed: int = 0,
) -> list[Obstacle]:
    """The obstacles of a depth image (intrinsics of its pixel grid), nearest first.

    ``clustering: grid`` (the default): the centre pixel of each block of
    ``grid_stride(downsample_fraction)`` pixels square (3 at 0.1), points
    outside the range limits dropped, then :func:`cluster_grid`: DBSCAN with
    the same radius, its neighbours cut to ``grid_reach`` samples around
    each point in the image. Isolated mismatches are noise to DBSCAN
    already, so no outlier removal runs; extents count each sample's block.
    ``cloud``: :func:`flat_cloud` at ``downsample_fraction`` (``seed``),
    then :func:`find_obstacles`. On the simulated UAV frame (752 x 240, 97 %
    valid) beside its running rig on 2 cores, grid took 8-15 ms a frame and
    cloud 110 ms, so the rig's obstacles keep up with its 20 pairs/s.
    """
    p = params or ObstacleParams()
    if p.clustering == "cloud":
        pts = flat_cloud(depth, fx, fy, cx, cy, fraction=p.downsample_fraction, seed=seed)
        return find_obstacles(pts, p)
    s = grid_stride(p.downsample_fraction)
    grid = block_centres(depth, fx, fy, cx, cy, s)
    dist = np.sqrt(np.square(grid).sum(axis=2))
    with np.errstate(invalid="ignore"):
        out = dist < p.range_min_m
        if p.range_max_m is not None:
            out |= dist > p.range_max_m
    grid[out] = np.nan
    labels = cluster_grid(
        grid, eps0_m=p.eps0_m, eps_per_m=p.eps_per_m, min_samples=p.min_samples, reach=p.grid_reach
    )
    # each sample stands for its block, so an extent spans one block more
    # than the samples' centres do (the pixels' own extent, to a pixel)
    footprint = ((s - 1) / fx, (s - 1) / fy)
    return _clusters(grid.reshape(-1, 3), labels.ravel(), p.min_points, footprint)


@dataclass
class _Track:
    centroid: np.ndarray
    hits: int
    id: int = -1


class ObstacleTracker:
    """Reports an obstacle only once it has been seen in ``persist_frames``
    consecutive updates, under an id that stays with it while it is seen.

    Why: a passing fish or a burst of stereo noise makes a cluster for one
    frame; a reactive layer that swerves at each of those is worse than
    none. Matching is greedy on centroid distance, closest pairs first,
    within ``match_radius_m + match_radius_per_m · range`` (the centroid of a
    far object jitters more). A track not matched in an update is dropped at
    once, so "consecutive" holds and a vanished object is never reported
    from memory. Ids are handed out on confirmation, from 1 upward.
    """

    def __init__(self, params: ObstacleParams | None = None) -> None:
        self.params = params or ObstacleParams()
        self._tracks: list[_Track] = []
        self._next_id = 1

    def reset(self) -> None:
        self._tracks = []

    def update(self, obstacles: list[Obstacle]) -> list[Obstacle]:
        """Feed one frame's obstacles; get the confirmed ones, nearest first."""
        p = self.params
        dets = [np.asarray(o.centroid, dtype=np.float64) for o in obstacles]
        pairs: list[tuple[float, int, int]] = []
        for d, (o, c) in enumerate(zip(obstacles, dets, strict=True)):
            gate = p.match_radius_m + p.match_radius_per_m * o.centroid_range_m
            for t, track in enumerate(self._tracks):
                dist = float(np.linalg.norm(track.centroid - c))
                if dist <= gate:
                    pairs.append((dist, t, d))
        pairs.sort()
        track_of: dict[int, _Track] = {}
        used: set[int] = set()
        for _, t, d in pairs:
            if t in used or d in track_of:
                continue
            used.add(t)
            track = self._tracks[t]
            track.centroid = dets[d]
            track.hits += 1
            track_of[d] = track
        for d, c in enumerate(dets):
            if d not in track_of:
                track_of[d] = _Track(c, 1)
        self._tracks = [track_of[d] for d in range(len(dets))]

        confirmed: list[Obstacle] = []
        for d, o in enumerate(obstacles):
            track = track_of[d]
            if track.hits < p.persist_frames:
                continue
            if track.id < 0:
                track.id = self._next_id
                self._next_id += 1
            confirmed.append(replace(o, id=track.id))
        confirmed.sort(key=lambda o: (o.range_m, o.centroid_range_m))
        return confirmed


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges of the True runs of ``mask``."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def avoidance_hint(
    scan: LaserScan,
    *,
    stop_distance_m: float = 0.5,
    free_sector_min_deg: float = 10.0,
    clear_range_m: float | None = None,
) -> dict[str, Any]:
    """What to do about a horizontal scan, after the curve-fitting paper's rule.

    1. Nearest return: the smallest finite range; -inf ("too close" in REP
       117) counts as 0 m, nearer than anything; NaN (no measurement) and
       +inf (nothing in range) are not returns. Below ``stop_distance_m`` ->
       ``{"action": "reverse_and_turn", "nearest_m", "nearest_bearing_deg",
       "turn"}``: back off, turning away from the side of that return
       (``"right"`` when it lies at or left of the axis).
    2. Otherwise the widest free sector: a run of consecutive bins whose
       range is +inf or farther than the clear range. NaN bins are *not*
       free: unknown is not open water. The clear range defaults to
       ``CLEAR_RANGE_FRACTION`` (half) of the scan's ``range_max``: steering
       wants room to move, not a sensor-limited void, and stereo depth error
       grows with z², so at half range it is a quarter of that at
       ``range_max`` and a return beyond is both far and unsure. A sector
       spans its bins' widths (``bins · angle_increment``); ties go to the
       sector nearer the axis. At least ``free_sector_min_deg`` wide ->
       ``{"action": "steer", "bearing_deg": its centre (positive left),
       "sector_deg", "free_distance_m": its smallest range (+inf counts as
       range_max), "nearest_m"}``.
    3. No free sector wide enough, but one would be if the NaN bins were
       free: the scan does not know what lies where it would steer, so ->
       ``{"action": "unknown", "reason", "nearest_m", "widest_sector_deg",
       "unknown_deg"}`` (``unknown_deg``: how much of the field is NaN). A
       scan with no information at all (a blind pair) says so here.
    4. Otherwise the returns themselves block every way: ->
       ``{"action": "stop", "nearest_m", "widest_sector_deg"}``.

    Values are JSON-ready: a non-finite ``nearest_m`` (no return at all) is
    None. Angles are the scan's (bins from ``angle_min`` by
    ``angle_increment``); a full-circle scan's wrap-around is not joined.
    """
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    angles = np.asarray(scan.angles, dtype=np.float64)
    returns = np.where(ranges == -np.inf, 0.0, ranges)
    finite = np.isfinite(returns)
    nearest = float(returns[finite].min()) if finite.any() else math.inf
    if nearest < stop_distance_m:
        at = int(np.flatnonzero(finite & (returns == nearest))[0])
        bearing = math.degrees(float(angles[at]))
        return {
            "action": "reverse_and_turn",
            "nearest_m": nearest,
            "nearest_bearing_deg": bearing,
            "turn": "right" if bearing >= 0 else "left",
        }

    clear = CLEAR_RANGE_FRACTION * scan.range_max if clear_range_m is None else clear_range_m
    with np.errstate(invalid="ignore"):
        free = (ranges == np.inf) | (np.isfinite(ranges) & (ranges > clear))
    unknown = np.isnan(ranges)
    step_deg = math.degrees(abs(scan.angle_increment))
    best = _widest(free, angles, step_deg)
    widest = -best[0] if best is not None else 0.0
    if best is not None and widest >= free_sector_min_deg:
        _, _, a, b = best
        inside = np.where(np.isfinite(ranges[a:b]), ranges[a:b], scan.range_max)
        return {
            "action": "steer",
            "bearing_deg": math.degrees(float(angles[a] + angles[b - 1]) / 2),
            "sector_deg": widest,
            "free_distance_m": float(inside.min()),
            "nearest_m": _num(nearest),
        }
    maybe = _widest(free | unknown, angles, step_deg)
    if maybe is not None and -maybe[0] >= free_sector_min_deg:
        unknown_deg = int(unknown.sum()) * step_deg
        if unknown.all():
            reason = "no valid range in the scan"
        else:
            _, _, a, b = maybe
            centre = math.degrees(float(angles[a] + angles[b - 1]) / 2)
            reason = (
                f"no information in the {-maybe[0]:.1f} deg sector at {centre:+.1f} deg "
                f"({unknown_deg:.1f} deg of the field invalid); "
                f"widest known free sector {widest:.1f} deg"
            )
        return {
            "action": "unknown",
            "reason": reason,
            "nearest_m": _num(nearest),
            "widest_sector_deg": widest,
            "unknown_deg": unknown_deg,
        }
    return {"action": "stop", "nearest_m": _num(nearest), "widest_sector_deg": widest}


def _widest(
    mask: np.ndarray, angles: np.ndarray, step_deg: float
) -> tuple[float, float, int, int] | None:
    """The widest run of ``mask`` as (-width deg, |centre| deg, start, stop),
    ties to the run nearer the axis; None without any."""
    best: tuple[float, float, int, int] | None = None
    for a, b in _runs(mask):
        centre = math.degrees(float(angles[a] + angles[b - 1]) / 2)
        key = (-(b - a) * step_deg, abs(centre), a, b)
        if best is None or key < best:
            best = key
    return best


def hint_for(
    scan: LaserScan, params: ObstacleParams, *, blind: str | None = None
) -> dict[str, Any]:
    """:func:`avoidance_hint` with the keywords of an ``obstacles:`` block;
    ``blind`` (a pipeline result's ``blind``) makes the hint ``unknown`` with
    that reason, whatever the scan holds."""
    if blind is not None:
        return {
            "action": "unknown",
            "reason": f"blind pair: {blind}",
            "nearest_m": None,
            "widest_sector_deg": 0.0,
            "unknown_deg": math.degrees(abs(scan.angle_increment)) * len(scan.ranges),
        }
    return avoidance_hint(
        scan,
        stop_distance_m=params.stop_distance_m,
        free_sector_min_deg=params.free_sector_min_deg,
        clear_range_m=params.clear_range_m,
    )


class UdpNotifier:
    """Sends each frame's obstacles as one JSON datagram, fire and forget.

    The datagram: ``{"rig", "stamp": {"sec", "nanosec"}, "nearest":
    {"range_m", "bearing_deg", "elevation_deg"} | null, "obstacles":
    [Obstacle.to_dict()...], "truncated": n}``, obstacles nearest first;
    ``nearest`` is the obstacle with the smallest ``range_m`` (its nearest
    point's distance, its centroid's direction). Over
    ``MAX_DATAGRAM_BYTES`` the farthest obstacles are left out; ``truncated``
    says how many (and the :attr:`truncated` attribute counts such sends).

    The socket is non-blocking and unconnected (ICMP "port unreachable" is
    then never reported back, so a datagram to a port nobody listens on is
    "sent"): ``send`` never waits and never raises. A full send buffer or
    any socket error counts in :attr:`dropped` and returns False, and
    :attr:`drop_reasons` counts each cause (the exception's class name, or
    ``"closed"``); the caller is a frame loop that must not stall for a
    listener that is slow or gone. The host name is resolved once, here.
    """

    def __init__(self, host: str, port: int) -> None:
        family, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self.address = addr
        self._sock: socket.socket | None = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.sent = 0
        self.dropped = 0
        self.truncated = 0
        self.drop_reasons: Counter[str] = Counter()

    def _payload(self, rig: str, stamp_ns: int, obstacles: list[Obstacle]) -> bytes:
        ordered = sorted(
            obstacles, key=lambda o: o.range_m if math.isfinite(o.range_m) else math.inf
        )
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        head: dict[str, Any] = {
            "rig": rig,
            "stamp": {"sec": sec, "nanosec": nsec},
            "nearest": None,
        }
        if ordered:
            n0 = ordered[0]
            head["nearest"] = {
                "range_m": _num(n0.range_m),
                "bearing_deg": _num(n0.bearing_deg),
                "elevation_deg": _num(n0.elevation_deg),
            }
        items = [o.to_dict() for o in ordered]
        sizes = [len(json.dumps(i, allow_nan=False).encode()) + 2 for i in items]  # ", "
        base = len(json.dumps({**head, "obstacles": [], "truncated": len(items)}).encode())
        room = MAX_DATAGRAM_BYTES - base
        keep = int(np.searchsorted(np.cumsum(sizes), room, side="right")) if items else 0
        while True:
            msg = {**head, "obstacles": items[:keep], "truncated": len(items) - keep}
            data = json.dumps(msg, allow_nan=False).encode()
            if len(data) <= MAX_DATAGRAM_BYTES or keep == 0:
                break
            keep -= 1
        if keep < len(items):
            self.truncated += 1
        return data

    def send(self, rig: str, stamp_ns: int, obstacles: list[Obstacle]) -> bool:
        """One datagram; True when the kernel took it. Never blocks or raises."""
        if self._sock is None:
            return self._drop("closed")
        try:
            data = self._payload(rig, stamp_ns, obstacles)
            self._sock.sendto(data, self.address)
        except (OSError, ValueError, TypeError, OverflowError) as exc:  # BlockingIOError: OSError
            return self._drop(type(exc).__name__)
        self.sent += 1
        return True

    def _drop(self, reason: str) -> bool:
        self.dropped += 1
        self.drop_reasons[reason] += 1
        return False

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None

    def __enter__(self) -> UdpNotifier:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
