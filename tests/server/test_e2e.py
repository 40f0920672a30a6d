"""End to end: the real service (uvicorn in its own process) on the built-in
simulated rig, read over real HTTP as a user's program would."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator

import cv2
import httpx
import numpy as np
import pytest
from prometheus_client import CONTENT_TYPE_LATEST
from rigsync.calibration.autorect import match_features
from rigsync.drivers.sim import code

from tests.serving import serve
from tests.waiting import wait_until

BOX_M = 4.0
WALL_M = 12.0
RATE_HZ = 10.0  # the sim rig's trigger
STARTED = time.monotonic()  # before the service of this module starts


@pytest.fixture(scope="module")
def service() -> Iterator[httpx.Client]:
    with serve(timeout_s=5.0, rate_hz=RATE_HZ) as running:
        client = running.client
        # the steady state: pairs flowing
        wait_until(
            lambda: client.get("/rigs/sim").json()["health"]["pairing"]["pairs"] > 10,
            60,
            "ten pairs",
        )
        yield client


WATCHER_S = 240.0  # a lowest-priority watcher's first result on a loaded machine


def ranges(scan: dict) -> tuple[np.ndarray, np.ndarray]:
    r = np.array([np.nan if v is None else v for v in scan["ranges"]], dtype=float)
    a = scan["angle_min"] + scan["angle_increment"] * np.arange(len(r))
    return np.degrees(a), r


def test_health_and_rigs(service: httpx.Client) -> None:
    health = service.get("/health").json()
    assert health["status"] == "ok" and health["rigs"] == {"sim": "running"}
    rigs = service.get("/rigs").json()
    assert [(r["name"], r["kind"], r["state"]) for r in rigs] == [("sim", "sim", "running")]
    assert rigs[0]["pairs"] > 0


def test_rig_detail(service: httpx.Client) -> None:
    d = service.get("/rigs/sim").json()
    assert d["state"] == "running" and d["image_size"] == [752, 480]
    assert d["roi"] == [0, 120, 752, 240]
    assert d["calibration"]["baseline_m"] == pytest.approx(0.2155)
    pairing = d["health"]["pairing"]
    assert pairing["pairs"] > 10 and pairing["late"] == 0
    assert d["health"]["devices"]["left"]["state"] == "ok"
    assert set(d["stage_ms"]) >= {"rectify", "match", "depth", "scans", "total"}
    assert d["latency_ms"]["p50"] is not None


def test_horizontal_scan_sees_the_box_and_the_wall(service: httpx.Client) -> None:
    scans = service.get("/rigs/sim/scans/latest").json()
    assert set(scans) == {"seq", "stamp", "age_s", "stale", "blind", "horizontal", "vertical"}
    assert scans["blind"] is None
    h = scans["horizontal"]
    assert h["header"]["frame_id"] == "sim_scan_horizontal"
    assert abs(h["header"]["stamp"]["sec"] - time.time()) < 60
    assert (h["range_min"], h["range_max"]) == (1.5, 30.0)
    ang, r = ranges(h)
    assert ang[0] == pytest.approx(-42.0, abs=0.2) and ang[-1] == pytest.approx(42.0, abs=0.2)
    near = np.nanmin(r[np.abs(ang) < 5.0])
    assert near == pytest.approx(BOX_M, rel=0.03)
    wide = np.abs(ang) > 25.0
    on_wall = r[wide] / (WALL_M / np.cos(np.radians(ang[wide])))
    seen = np.isfinite(on_wall)
    assert seen.mean() > 0.8
    # depth error grows as z²/(f·B): at the wall (12 m deep, f·B = 90 px·m) a
    # 0.4 px disparity error is 5 %; 1 scan in 60 has one such bin at the edge
    error = np.abs(on_wall[seen] - 1.0)
    assert np.percentile(error, 95) < 0.05 and error.max() < 0.08
    # the box spans x in [-0.9, 0.5] m at 4 m: 12.7 deg to the left, 7.1 to the right
    box = (ang > -6.0) & (ang < 11.5)
    assert np.nanmedian(r[box] * np.cos(np.radians(ang[box]))) == pytest.approx(BOX_M, rel=0.02)


def test_vertical_scan_sees_the_box(service: httpx.Client) -> None:
    v = service.get("/rigs/sim/scans/latest").json()["vertical"]
    ang, r = ranges(v)
    assert ang[-1] == pytest.approx(16.0, abs=0.2)  # ver_angle_deg 32, positive up
    assert np.nanmin(r[np.abs(ang) < 5.0]) == pytest.approx(BOX_M, rel=0.03)


def test_depth_png(service: httpx.Client) -> None:
    resp = service.get("/rigs/sim/depth/latest")
    assert resp.status_code == 200 and resp.headers["content-type"] == "image/png"
    depth = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (480, 752)
    box = depth[200:280, 320:400]
    assert np.median(box[box > 0]) == pytest.approx(BOX_M * 1000, rel=0.02)
    assert (depth[:120] == 0).all() and (depth[360:] == 0).all()  # outside the ROI: no data


def test_depth_npy_is_float32_metres_matching_the_png(service: httpx.Client) -> None:
    """``?format=npy`` is depth.npy of ``rigsync depth``: float32 metres, no
    data as a non-finite value; the PNG of the same pair is its millimetres."""

    def same_pair() -> tuple[httpx.Response, httpx.Response] | None:
        # the same pair in both answers: the rig runs on meanwhile, and a loaded machine
        # may publish between the two answers many times in a row
        arr = service.get("/rigs/sim/depth/latest", params={"format": "npy"})
        png = service.get("/rigs/sim/depth/latest")
        same = arr.headers["X-Rigsync-Seq"] == png.headers["X-Rigsync-Seq"]
        return (arr, png) if same else None

    arr, png = wait_until(same_pair, 60, "a depth array and PNG of one pair")
    assert arr.status_code == 200 and arr.headers["content-type"] == "application/x-npy"
    assert arr.headers["X-Rigsync-Seq"] == png.headers["X-Rigsync-Seq"]
    depth = np.load(io.BytesIO(arr.content), allow_pickle=False)
    assert depth.dtype == np.float32 and depth.shape == (480, 752)
    mm = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_UNCHANGED)
    valid = np.isfinite(depth) & (depth > 0)
    assert valid.sum() > 10_000
    assert (mm[~valid] == 0).all()
    assert np.abs(mm[valid].astype(np.float64) - depth[valid] * 1000.0).max() <= 1.0
    box = depth[200:280, 320:400]
    assert np.nanmedian(box[np.isfinite(box)]) == pytest.approx(BOX_M, rel=0.02)
    bad = service.get("/rigs/sim/depth/latest", params={"format": "tiff"})
    assert bad.status_code == 422 and "format" in bad.text


def test_every_result_names_its_pair_in_trigger_order(service: httpx.Client) -> None:
    before = service.get("/rigs/sim/scans/latest").json()
    depth = service.get("/rigs/sim/depth/latest")
    after = service.get("/rigs/sim").json()
    seq = int(depth.headers["X-Rigsync-Seq"])
    assert before["seq"] <= seq <= after["last_seq"]
    # the stamp is the trigger pulse's wall-clock time, in step with the seq
    stamp_s = int(depth.headers["X-Rigsync-Stamp-Ns"]) / 1e9
    scan_stamp_s = before["stamp"]["sec"] + before["stamp"]["nanosec"] / 1e9
    assert stamp_s - scan_stamp_s == pytest.approx((seq - before["seq"]) / RATE_HZ, abs=0.01)
    assert before["stale"] is False and depth.headers["X-Rigsync-Stale"] == "false"
    assert 0.0 <= before["age_s"] < 2.0


def test_raw_image_carries_its_trigger(service: httpx.Client) -> None:
    resp = service.get("/rigs/sim/images/left/latest")
    img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 752)
    assert code.decode(img) == int(resp.headers["X-Rigsync-Seq"])


def test_rectified_views_share_their_rows(service: httpx.Client) -> None:
    """Feature matches sit on the same row in the rectified pair, and not in
    the raw one (the sim's lenses distort and its right camera is turned)."""

    def row_offsets(rectified: bool) -> np.ndarray:
        resp = service.get("/rigs/sim/images/pair/latest", params={"rectified": rectified})
        img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
        m = match_features(img[:, :752], img[:, 752:], detector="orb")
        assert len(m.left) > 50
        return np.abs(m.left[:, 1] - m.right[:, 1])

    rectified, raw = row_offsets(True), row_offsets(False)
    assert np.median(rectified) < 0.3
    assert np.percentile(raw, 90) > 1.0


def test_unknown_rig_is_404_naming_the_rigs(service: httpx.Client) -> None:
    resp = service.get("/rigs/nope/scans/latest")
    assert resp.status_code == 404
    assert resp.json()["detail"] == "no rig named 'nope' (rigs: sim)"
    assert service.get("/rigs/sim/images/middle/latest").status_code == 422


def test_rectification_error_is_watched(service: httpx.Client) -> None:
    # the row check runs at the lowest priority: it takes only time the rig leaves
    # idle, which parallel test workers leave little of (about a minute here)
    wait_until(
        lambda: service.get("/rigs/sim").json()["rectification_error_px"] is not None,
        WATCHER_S,
        "a first row check",
    )
    value = service.get("/rigs/sim").json()["rectification_error_px"]
    assert value < 0.3  # exact calibration: rows agree


def test_pair_image_is_both_views_of_one_trigger(service: httpx.Client) -> None:
    resp = service.get("/rigs/sim/images/pair/latest")
    img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 2 * 752)
    seq = int(resp.headers["X-Rigsync-Seq"])
    assert code.decode(img[:, :752]) == seq == code.decode(img[:, 752:])


def test_obstacles_on_request(service: httpx.Client) -> None:
    # a first request waits 5 s for the on-request clustering, which takes the time the
    # rig leaves it: on a loaded machine it may answer 503 (Retry-After) first
    def report() -> httpx.Response | None:
        resp = service.get("/rigs/sim/obstacles/latest", timeout=30.0)
        return resp if resp.status_code == 200 else None

    doc = wait_until(report, 60, "a first obstacle report", poll=1.0).json()
    assert doc["persisted"] is False  # obstacle thread off: clustered on request
    assert doc["nearest"]["range_m"] == pytest.approx(BOX_M, rel=0.03)
    assert doc["obstacles"][0]["bearing_deg"] > 0
    # the box (4 m) is past the stop distance; the wall at 12 m is nearer than the
    # clear range (half of range_max 30 m) up to acos(12/15) = 36.9 deg off the
    # axis, so the only free sectors are the few degrees at each edge of the
    # 84 deg field (5.1 deg by geometry; where the edge falls moves with the
    # depth error at 15 m): too narrow to steer into (free_sector_min_deg 10)
    hint = doc["avoidance"]
    assert hint["action"] == "stop"
    assert hint["nearest_m"] == pytest.approx(BOX_M, rel=0.03)
    assert 0.0 < hint["widest_sector_deg"] < 10.0


def test_openapi_documents_every_route(service: httpx.Client) -> None:
    """Every route has a model (JSON) or a media type (images, arrays, streams)
    for its answer; the core routes name theirs."""
    paths = service.get("/openapi.json").json()["paths"]
    models = {
        "/": "Index",
        "/health": "Health",
        "/rigs/{rig}": "RigDetail",
        "/rigs/{rig}/health": "RigHealth",
        "/rigs/{rig}/scans/latest": "Scans",
        "/rigs/{rig}/obstacles/latest": "ObstaclesLatest",
    }
    assert set(models) | {"/rigs", "/metrics", "/rigs/{rig}/depth/latest"} <= set(paths)
    for path, ops in paths.items():
        for method, op in ops.items():
            ok = next(op["responses"][c] for c in ("200", "201", "204") if c in op["responses"])
            content = ok.get("content", {})
            assert content or "204" in op["responses"], (method, path)
            schema = content.get("application/json", {}).get("schema")
            if schema is not None:
                assert schema and schema != {}, (method, path, "JSON with no model")
    metrics = paths["/metrics"]["get"]["responses"]["200"]["content"]
    assert set(metrics) == {CONTENT_TYPE_LATEST}
    for path, model in models.items():
        schema = paths[path]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
        assert schema == {"$ref": f"#/components/schemas/{model}"}, path
    rigs = paths["/rigs"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert rigs["items"] == {"$ref": "#/components/schemas/RigSummary"}
    depth = paths["/rigs/{rig}/depth/latest"]["get"]["responses"]["200"]["content"]
    assert {"image/png", "application/x-npy"} <= set(depth)


def test_uptime_counts_up(service: httpx.Client) -> None:
    first = service.get("/health").json()["uptime_s"]
    time.sleep(0.2)
    second = service.get("/health").json()["uptime_s"]
    assert second - first >= 0.2
    assert 0.0 < first < time.monotonic() - STARTED
