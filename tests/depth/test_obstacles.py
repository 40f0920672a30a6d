"""Obstacles, the persistence filter, the avoidance hint and the UDP notifier."""

from __future__ import annotations

import json
import math
import socket
from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError
from rigsync.depth.cloud import flat_cloud
from rigsync.depth.obstacles import (
    MAX_DATAGRAM_BYTES,
    Obstacle,
    ObstacleParams,
    ObstacleTracker,
    UdpNotifier,
    avoidance_hint,
    find_obstacles,
    obstacles_from_depth,
)
from rigsync.depth.scans import LaserScan

from tests.depth.test_cloud import (  # one synthetic camera and its scenes
    CX,
    CY,
    F,
    H,
    W,
    add_patch,
    two_near_one_far,
)

# A plate up and to the left at 3 m, one down and to the right at 6 m.
UP_LEFT = ((-1.2, -0.8), (-0.6, -0.2), 3.0)
DOWN_RIGHT = ((0.5, 1.3), (0.2, 0.6), 6.0)


def scene() -> np.ndarray:
    depth = np.full((H, W), np.nan, dtype=np.float32)
    for x, y, z in (DOWN_RIGHT, UP_LEFT):
        add_patch(depth, x, y, z)
    return depth


def blob(centre: tuple[float, float, float], n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.asarray(centre) + rng.uniform(-0.1, 0.1, (n, 3))


def obstacle(x: float, y: float, z: float, **kw) -> Obstacle:
    r = math.sqrt(x * x + y * y + z * z)
    fields = {
        "id": -1,
        "centroid": (x, y, z),
        "range_m": r - 0.1,
        "centroid_range_m": r,
        "bearing_deg": math.degrees(math.atan2(-x, z)),
        "elevation_deg": math.degrees(math.atan2(-y, math.hypot(x, z))),
        "extent_m": (0.2, 0.2, 0.2),
        "points": 100,
    }
    fields.update(kw)
    return Obstacle(**fields)


# --- params ------------------------------------------------------------------


def test_params_defaults_and_messages() -> None:
    p = ObstacleParams()
    assert (p.downsample_fraction, p.outlier_k, p.outlier_std_ratio) == (0.1, 16, 2.0)
    assert (p.eps0_m, p.eps_per_m, p.min_samples, p.min_points) == (0.05, 0.02, 8, 30)
    assert (p.persist_frames, p.match_radius_m, p.stop_distance_m) == (2, 0.5, 0.5)
    assert p.free_sector_min_deg == 10.0
    cases = {
        "downsample_fraction": (0.0, r"must be in \(0, 1\], got 0"),
        "eps0_m": (-0.1, "must be > 0, got -0.1"),
        "free_sector_min_deg": (400.0, r"must be in \(0, 360\), got 400"),
        "persist_frames": (0, "greater than or equal to 1"),
    }
    for field, (value, message) in cases.items():
        with pytest.raises(ValidationError, match=message):
            ObstacleParams(**{field: value})
    with pytest.raises(ValidationError, match=r"greater than range_min_m \(2\), got 1"):
        ObstacleParams(range_min_m=2.0, range_max_m=1.0)
    with pytest.raises(ValidationError, match="Extra inputs"):
        ObstacleParams(persist=3)


# --- find_obstacles ----------------------------------------------------------


@pytest.mark.parametrize("clustering", ["grid", "cloud"])
def test_find_obstacles_geometry_signs_and_order(clustering: str) -> None:
    found = obstacles_from_depth(scene(), F, F, CX, CY, ObstacleParams(clustering=clustering))
    assert len(found) == 2
    near, far = found
    assert near.range_m < far.range_m  # nearest first
    (x0, x1), (y0, y1), z = UP_LEFT
    assert near.centroid == pytest.approx(((x0 + x1) / 2, (y0 + y1) / 2, z), abs=0.02)
    # the plate's nearest point is its corner nearest the axis
    assert near.range_m == pytest.approx(math.sqrt(x1**2 + y1**2 + z**2), abs=0.02)
    assert near.centroid_range_m == pytest.approx(math.sqrt(1.0**2 + 0.4**2 + 9.0), abs=0.02)
    assert near.range_m < near.centroid_range_m
    assert near.bearing_deg > 0  # to the left
    assert near.elevation_deg > 0  # above
    assert near.bearing_deg == pytest.approx(math.degrees(math.atan2(1.0, 3.0)), abs=0.5)
    assert near.elevation_deg == pytest.approx(
        math.degrees(math.atan2(0.4, math.hypot(1.0, 3.0))), abs=0.5
    )
    assert near.extent_m[:2] == pytest.approx((0.4, 0.4), abs=0.03)
    assert near.extent_m[2] < 0.05
    pixels = (0.4 * F / 3.0) ** 2
    share = 0.1 if clustering == "cloud" else 1 / 9  # every 3rd row and column
    assert near.points == pytest.approx(share * pixels, rel=0.1)
    assert far.bearing_deg < 0 and far.elevation_deg < 0
    assert far.centroid == pytest.approx((0.9, 0.4, 6.0), abs=0.03)
    assert far.extent_m[:2] == pytest.approx((0.8, 0.4), abs=0.05)
    assert near.id == far.id == -1


def test_grid_extent_and_centroid_are_the_pixels_own() -> None:
    """A plate whose edges fall on the 3-pixel blocks: its samples' blocks
    cover exactly its pixels, so the extent is the pixels' centre-to-centre
    span and the centroid their centre, to float rounding."""
    z, (u0, u1), (v0, v1) = 3.0, (300, 360), (90, 150)  # multiples of 3
    depth = np.full((H, W), np.nan, dtype=np.float32)
    depth[v0:v1, u0:u1] = z
    (plate,) = obstacles_from_depth(depth, F, F, CX, CY, ObstacleParams())
    assert plate.extent_m[:2] == pytest.approx(((u1 - 1 - u0) * z / F, (v1 - 1 - v0) * z / F))
    centre = (((u0 + u1 - 1) / 2 - CX) * z / F, ((v0 + v1 - 1) / 2 - CY) * z / F, z)
    assert plate.centroid == pytest.approx(centre, abs=1e-5)
    assert plate.points == (u1 - u0) * (v1 - v0) // 9


def test_grid_and_cloud_agree_on_a_noisy_frame_and_keep_the_range_limits() -> None:
    """Two plates 0.2 m apart at 2 m and a far wall, with depth noise growing
    with z² and sprinkled mismatches: both methods find the same three
    obstacles; the range limits drop whole ones."""
    depth, boxes = two_near_one_far()
    rng = np.random.default_rng(5)
    odd = rng.uniform(size=depth.shape) < 0.002
    depth[odd] = rng.uniform(0.5, 20.0, int(odd.sum())).astype(np.float32)
    grid = obstacles_from_depth(depth, F, F, CX, CY, ObstacleParams())
    cloud = obstacles_from_depth(depth, F, F, CX, CY, ObstacleParams(clustering="cloud"))
    assert len(grid) == len(cloud) == 3

    def by_place(found: list[Obstacle]) -> list[Obstacle]:  # the near two tie on range
        return sorted(found, key=lambda o: (round(o.centroid[2]), o.centroid[0]))

    for g, c in zip(by_place(grid), by_place(cloud), strict=True):
        assert g.centroid == pytest.approx(c.centroid, abs=0.02 * c.centroid[2])
        assert g.extent_m[:2] == pytest.approx(c.extent_m[:2], abs=0.03 * c.centroid[2])
        assert g.range_m == pytest.approx(c.range_m, abs=0.02 * c.range_m)
    (x0, x1), _, _ = boxes["left"]
    assert sorted(o.centroid[0] for o in grid[:2]) == pytest.approx(
        sorted([(x0 + x1) / 2, sum(boxes["right"][0]) / 2]), abs=0.03
    )
    near = obstacles_from_depth(depth, F, F, CX, CY, ObstacleParams(range_max_m=10.0))
    assert [round(o.centroid[2]) for o in near] == [2, 2]
    far = obstacles_from_depth(depth, F, F, CX, CY, ObstacleParams(range_min_m=10.0))
    assert [round(o.centroid[2]) for o in far] == [15]
    with pytest.raises(ValidationError, match="greater than or equal to 1"):
        ObstacleParams(grid_reach=0)
    with pytest.raises(ValidationError, match="'grid' or 'cloud'"):
        ObstacleParams(clustering="kdtree")


def test_small_clusters_and_range_limits() -> None:
    pts = np.vstack([blob((0, 0, 2), 200), blob((2, 0, 5), 20, seed=1)])
    assert len(find_obstacles(pts, ObstacleParams(eps_per_m=0.05))) == 1
    both = find_obstacles(pts, ObstacleParams(eps_per_m=0.05, min_points=10))
    assert [round(o.centroid[2]) for o in both] == [2, 5]
    assert find_obstacles(pts, ObstacleParams(range_max_m=1.5)) == []
    assert find_obstacles(np.empty((0, 3))) == []
    with_nan = np.vstack([blob((0, 0, 2)), [[np.nan, 0, 1]]])
    assert len(find_obstacles(with_nan, ObstacleParams(eps_per_m=0.05))) == 1


def test_obstacle_to_dict_is_json_with_null_for_non_finite() -> None:
    o = obstacle(1.0, 0.0, 2.0, bearing_deg=math.nan, extent_m=(0.1, math.inf, 0.2))
    d = o.to_dict()
    assert d["bearing_deg"] is None and d["extent_m"] == [0.1, None, 0.2]
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert set(d) == {
        "id",
        "centroid",
        "range_m",
        "centroid_range_m",
        "bearing_deg",
        "elevation_deg",
        "extent_m",
        "points",
    }


# --- tracker -----------------------------------------------------------------


def test_tracker_needs_consecutive_frames_and_keeps_ids() -> None:
    tracker = ObstacleTracker(ObstacleParams(persist_frames=2))
    rock = obstacle(0.0, 0.0, 4.0)
    fish = obstacle(-1.0, 0.0, 2.0)
    assert tracker.update([rock, fish]) == []  # nothing is reported on first sight
    out = tracker.update([replace(rock, centroid=(0.05, 0.0, 3.95))])
    assert len(out) == 1 and out[0].centroid == (0.05, 0.0, 3.95)
    rock_id = out[0].id
    assert rock_id >= 1
    for step in range(2, 6):  # it drifts a little: same id
        moved = replace(rock, centroid=(0.05 * step, 0.0, 4.0 - 0.05 * step))
        out = tracker.update([moved])
        assert [o.id for o in out] == [rock_id]
    assert tracker.update([]) == []  # gone
    assert tracker.update([rock]) == []  # back: a new track, unconfirmed again
    again = tracker.update([rock])
    assert len(again) == 1 and again[0].id != rock_id


def test_tracker_blips_never_report_and_matching_is_nearest() -> None:
    tracker = ObstacleTracker(ObstacleParams(persist_frames=3, match_radius_m=0.5))
    rng = np.random.default_rng(0)
    a, b = obstacle(-1.0, 0.0, 5.0), obstacle(1.0, 0.0, 5.0)
    reported: list[list[Obstacle]] = []
    for _ in range(5):
        x, y = rng.uniform(-3, 3, 2)
        blip = obstacle(float(x), float(y), float(rng.uniform(2, 9)))  # a new place each frame
        reported.append(tracker.update([blip, b, a]))
    assert reported[0] == reported[1] == []
    for frame in reported[2:]:
        assert sorted(o.centroid for o in frame) == sorted([a.centroid, b.centroid])
    ids = {o.centroid: o.id for o in reported[-1]}
    assert len(set(ids.values())) == 2
    # two tracks swap nothing when both move a little
    moved = [replace(a, centroid=(-0.9, 0.0, 5.0)), replace(b, centroid=(0.9, 0.0, 5.0))]
    out = {o.centroid[0]: o.id for o in tracker.update(moved)}
    assert out == {-0.9: ids[a.centroid], 0.9: ids[b.centroid]}
    # a jump beyond the gate (0.5 + 0.05·5 m) is a new object
    assert tracker.update([replace(a, centroid=(-0.9, 0.0, 6.0))]) == []


def test_tracker_gate_grows_with_range() -> None:
    params = ObstacleParams(persist_frames=2, match_radius_m=0.5, match_radius_per_m=0.05)
    far = obstacle(0.0, 0.0, 20.0)
    jumped = replace(far, centroid=(0.0, 0.0, 21.2))  # 1.2 m: inside 0.5 + 0.05·21.2
    tracker = ObstacleTracker(params)
    tracker.update([far])
    assert len(tracker.update([jumped])) == 1
    fixed = ObstacleTracker(params.model_copy(update={"match_radius_per_m": 0.0}))
    fixed.update([far])
    assert fixed.update([jumped]) == []


def test_persist_one_reports_at_once() -> None:
    tracker = ObstacleTracker(ObstacleParams(persist_frames=1))
    assert [o.id for o in tracker.update([obstacle(0, 0, 3)])] == [1]


# --- avoidance ---------------------------------------------------------------

STEP = math.radians(1.0)


def scan(ranges: list[float] | np.ndarray, range_max: float = 30.0) -> LaserScan:
    """A scan from -42 deg to +42 deg, one bin per degree."""
    r = np.asarray(ranges, dtype=np.float32)
    a_min = -math.radians(42)
    return LaserScan(0, "h", a_min, a_min + STEP * (len(r) - 1), STEP, 0.0, 0.05, 1.5, range_max, r)


def deg_index(deg: float) -> int:
    return round(deg + 42)


def test_too_close_reverses() -> None:
    r = np.full(85, 10.0)
    r[deg_index(-20)] = 0.3
    hint = avoidance_hint(scan(r))
    assert hint["action"] == "reverse_and_turn"
    assert hint["nearest_m"] == pytest.approx(0.3)
    assert hint["nearest_bearing_deg"] == pytest.approx(-20.0)
    assert hint["turn"] == "left"  # away from the return on the right
    r = np.full(85, np.inf)
    r[deg_index(5)] = -np.inf  # REP 117: too close to measure
    r[:10] = np.nan
    hint = avoidance_hint(scan(r))
    assert hint["action"] == "reverse_and_turn" and hint["nearest_m"] == 0.0
    assert hint["turn"] == "right"
    # NaN is not a return, and a stop distance below the nearest does not trigger
    r = np.full(85, 8.0)
    r[0] = 0.6
    assert avoidance_hint(scan(r))["action"] == "stop"
    assert avoidance_hint(scan(r), stop_distance_m=0.7)["action"] == "reverse_and_turn"
    r[1:] = np.nan  # the rest unknown: not blocked, not free
    assert avoidance_hint(scan(r))["action"] == "unknown"
    assert avoidance_hint(scan(r), stop_distance_m=0.7)["action"] == "reverse_and_turn"


def test_open_sector_on_the_left_steers_left() -> None:
    r = np.full(85, 8.0)  # blocked: the default clear range is 15 m
    r[deg_index(20) : deg_index(40) + 1] = np.inf  # 21 bins, 20..40 deg
    r[deg_index(30)] = 22.0  # beyond the clear range: still free
    hint = avoidance_hint(scan(r))
    assert hint["action"] == "steer"
    assert hint["bearing_deg"] == pytest.approx(30.0)
    assert hint["sector_deg"] == pytest.approx(21.0)
    assert hint["free_distance_m"] == pytest.approx(22.0)
    assert hint["nearest_m"] == pytest.approx(8.0)
    # all +inf: free distance is the sensor's limit
    r[deg_index(30)] = np.inf
    assert avoidance_hint(scan(r))["free_distance_m"] == 30.0


def test_widest_sector_wins_and_nan_is_not_free() -> None:
    r = np.full(85, 5.0)
    r[deg_index(-40) : deg_index(-25)] = np.inf  # 15 deg on the right
    r[deg_index(10) : deg_index(22)] = np.inf  # 12 deg on the left
    hint = avoidance_hint(scan(r))
    assert hint["action"] == "steer" and hint["bearing_deg"] < 0
    assert hint["sector_deg"] == pytest.approx(15.0)
    r[deg_index(-33)] = np.nan  # unknown splits the right sector
    hint = avoidance_hint(scan(r))
    assert hint["bearing_deg"] == pytest.approx(15.5) and hint["sector_deg"] == 12.0


def test_blocked_stops_and_clear_range_is_settable() -> None:
    r = np.full(85, 8.0)
    r[deg_index(0) : deg_index(5)] = np.inf  # 5 deg gap: too narrow
    hint = avoidance_hint(scan(r))
    assert hint == {"action": "stop", "nearest_m": 8.0, "widest_sector_deg": pytest.approx(5.0)}
    assert avoidance_hint(scan(r), free_sector_min_deg=4.0)["action"] == "steer"
    open_ = avoidance_hint(scan(r), clear_range_m=6.0)  # 8 m is clear now: the whole field
    assert open_["action"] == "steer" and open_["sector_deg"] == pytest.approx(85.0)
    assert open_["bearing_deg"] == pytest.approx(0.0, abs=1e-9)
    assert open_["free_distance_m"] == pytest.approx(8.0)
    assert avoidance_hint(scan(np.full(85, np.nan)))["nearest_m"] is None


# --- UDP ---------------------------------------------------------------------


@pytest.fixture
def receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    yield sock
    sock.close()


def test_udp_datagram_fields(receiver: socket.socket) -> None:
    far = obstacle(1.0, 0.5, 6.0, id=4, elevation_deg=math.nan)
    near = obstacle(-0.5, -0.2, 2.0, id=7)
    with UdpNotifier("127.0.0.1", receiver.getsockname()[1]) as notifier:
        # never waits on the network: the socket cannot block (a full buffer is
        # a drop, tested below)
        assert notifier._sock is not None and notifier._sock.getblocking() is False
        assert notifier.send("rig_a", 1_700_000_000_123_456_789, [far, near]) is True
        msg = json.loads(receiver.recv(65536))
        assert notifier.sent == 1 and notifier.dropped == 0
    assert msg["rig"] == "rig_a"
    assert msg["stamp"] == {"sec": 1_700_000_000, "nanosec": 123_456_789}
    assert msg["nearest"] == {
        "range_m": pytest.approx(near.range_m),
        "bearing_deg": pytest.approx(near.bearing_deg),
        "elevation_deg": pytest.approx(near.elevation_deg),
    }
    assert [o["id"] for o in msg["obstacles"]] == [7, 4]  # nearest first
    assert msg["obstacles"][1]["elevation_deg"] is None
    assert msg["obstacles"][0] == json.loads(json.dumps(near.to_dict()))
    assert msg["truncated"] == 0


def test_udp_empty_frame_has_null_nearest(receiver: socket.socket) -> None:
    with UdpNotifier("127.0.0.1", receiver.getsockname()[1]) as notifier:
        assert notifier.send("r", 5, [])
    msg = json.loads(receiver.recv(65536))
    assert msg["nearest"] is None and msg["obstacles"] == []
    assert msg["stamp"] == {"sec": 0, "nanosec": 5}


def test_udp_truncates_the_farthest(receiver: socket.socket) -> None:
    many = [obstacle(0.0, 0.0, 1.0 + 0.01 * i, id=i) for i in range(2000)][::-1]
    with UdpNotifier("127.0.0.1", receiver.getsockname()[1]) as notifier:
        assert notifier.send("r", 0, many)
        assert notifier.truncated == 1
    data = receiver.recv(65536)
    assert len(data) <= MAX_DATAGRAM_BYTES
    msg = json.loads(data)
    kept = [o["id"] for o in msg["obstacles"]]
    assert 100 < len(kept) < 2000 and msg["truncated"] == 2000 - len(kept)
    assert kept == list(range(len(kept)))  # the nearest ones, in order


def received(sock: socket.socket) -> list[dict]:
    """Every datagram waiting on ``sock`` (loopback delivers during ``sendto``)."""
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(json.loads(sock.recv(65536)))
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(2.0)
    return out


def test_udp_every_send_arrives_once_in_order(receiver: socket.socket) -> None:
    with UdpNotifier("127.0.0.1", receiver.getsockname()[1]) as notifier:
        for k in range(3):
            assert notifier.send("r", k, [obstacle(0, 0, 2 + k, id=k + 1)]) is True
        assert (notifier.sent, notifier.dropped, dict(notifier.drop_reasons)) == (3, 0, {})
    msgs = received(receiver)
    assert [m["stamp"]["nanosec"] for m in msgs] == [0, 1, 2]
    assert [m["obstacles"][0]["id"] for m in msgs] == [1, 2, 3]


def test_udp_nobody_listening_is_sent_not_raised() -> None:
    """Unconnected UDP: the kernel takes the datagram and no error comes back."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed once the block ends
    with UdpNotifier("127.0.0.1", port) as notifier:
        for _ in range(3):
            assert notifier.send("r", 0, [obstacle(0, 0, 2)]) is True
        assert (notifier.sent, notifier.dropped) == (3, 0)


def test_udp_drops_are_counted_with_their_reason(receiver: socket.socket) -> None:
    class Full:
        def __init__(self) -> None:
            self.tried: list[bytes] = []

        def sendto(self, data: bytes, addr: object) -> int:
            self.tried.append(data)
            raise BlockingIOError("send buffer full")

        def close(self) -> None:
            pass

    notifier = UdpNotifier("127.0.0.1", receiver.getsockname()[1])
    assert notifier.send("r", 1, []) is True
    full = Full()
    real, notifier._sock = notifier._sock, full  # type: ignore[assignment]
    assert notifier.send("r", 2, [obstacle(0, 0, 2)]) is False  # never raised
    assert len(full.tried) == 1 and json.loads(full.tried[0])["stamp"]["nanosec"] == 2
    notifier._sock = real
    notifier.close()
    assert notifier.send("r", 3, []) is False  # closed: counted, not raised
    notifier.close()  # twice is fine
    assert (notifier.sent, notifier.dropped) == (1, 2)
    assert notifier.drop_reasons == {"BlockingIOError": 1, "closed": 1}
    assert [m["stamp"]["nanosec"] for m in received(receiver)] == [1]  # only the one sent


def test_flat_cloud_feeds_find_obstacles_deterministically() -> None:
    depth = scene()
    a = find_obstacles(flat_cloud(depth, F, F, CX, CY, seed=2))
    b = find_obstacles(flat_cloud(depth, F, F, CX, CY, seed=2))
    assert a == b and len(a) == 2
