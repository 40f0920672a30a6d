"""A rig's odometry, served: the ``odometry:`` config block, the routes
(``/odometry/latest`` with its headers and ``?wait=true``, reset, the rotation
input), the WebSocket topic and the counters, on sim rigs in-process.

The rigs: ``moving`` is carried 0.1 m/s straight ahead (along its optical z)
through the sim's textured room, so its pose must grow along z and nowhere
else; ``still`` is the static sim scene, so its pose must stay at zero with
tracking never lost; ``imu`` is static too, with the ome3 estimator, which
needs the rotation input; ``off`` does not ask for odometry."""

from __future__ import annotations

import copy
import math
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from rigsync.rig import odometry as odometry_module
from rigsync.rig.config import validate_document
from rigsync.rig.managed import ManagedRig
from rigsync.rig.manager import RigManager
from rigsync.server.app import create_app

from tests.waiting import wait_until

SMALL = {"width": 376, "height": 240}  # a quarter of the pixels: four rigs on two cores
MOVING = {
    "kind": "sim",
    "name": "moving",
    "cameras": SMALL,
    "trigger": {"port": "sim://", "rate_hz": 5.0},
    "sim": {
        "supersample": 1,
        "motion": {
            "path": "straight",
            "speed_mps": 0.1,
            "roll_deg": 0.0,
            "pitch_deg": 0.0,
            "bob_m": 0.0,
            "loop": False,
            "length_m": 100.0,  # 1000 s ahead: the module ends long before the path
        },
    },
    "odometry": {"enabled": True},
}
STILL = {
    "kind": "sim",
    "name": "still",
    "cameras": SMALL,
    "trigger": {"port": "sim://", "rate_hz": 5.0},
    "sim": {"supersample": 1},
    "odometry": {"enabled": True, "frame": "body"},
}
IMU = {**STILL, "name": "imu", "odometry": {"enabled": True, "estimator": "ome3"}}
OFF = {**STILL, "name": "off", "odometry": {"enabled": False}}
LIVE_S = 60.0  # poses come from a lowest-priority thread: generous on a loaded machine
KEYS = {
    "seq",
    "stamp",
    "age_s",
    "stale",
    "frame",
    "position",
    "quaternion",
    "features",
    "reprojection_px",
    "ok",
    "keyframe",
    "resets",
    "origin_seq",
    "estimator",
    "elapsed_ms",
}
OPTICAL_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def config(*rigs: dict[str, Any]) -> Any:
    found, issues = validate_document({"rigs": list(rigs)})
    assert not issues, [i.format("test") for i in issues]
    return found


@pytest.fixture(scope="module")
def app() -> Iterator[FastAPI]:
    application = create_app(config(MOVING, STILL, IMU, OFF))
    with TestClient(application):
        yield application


@pytest.fixture(scope="module")
def client(app: FastAPI) -> Iterator[TestClient]:
    c = TestClient(app)
    c.headers["Authorization"] = f"Bearer {app.state.token}"
    yield c


def pose(client: TestClient, rig: str, **query: Any) -> Any:
    """The newest pose, waiting (with a deadline) for a first one."""
    return wait_until(
        lambda: (
            (r := client.get(f"/rigs/{rig}/odometry/latest", params=query)).status_code == 200 and r
        ),
        LIVE_S,
        f"a pose of rig {rig}",
    )


def next_pose(client: TestClient, rig: str, after: int) -> dict[str, Any]:
    r = client.get(
        f"/rigs/{rig}/odometry/latest", params={"wait": "true", "after": after, "timeout_s": 30}
    )
    assert r.status_code == 200, r.text
    return r.json()


def status(client: TestClient, rig: str) -> dict[str, Any]:
    r = client.get(f"/rigs/{rig}/odometry")
    assert r.status_code == 200, r.text
    return r.json()


# -- config -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("block", "field", "words"),
    [
        ({"estimator": "slam"}, "odometry.estimator", "'pnp', 'ome6' or 'ome3'"),
        ({"features": "surf"}, "odometry.features", "'orb' or 'sift'"),
        ({"frame": "world"}, "odometry.frame", "'optical' or 'body'"),
        ({"every_n_pairs": 0}, "odometry.every_n_pairs", "greater than or equal to 1"),
        ({"enabled": "yes"}, "odometry.enabled", "true or false"),
        ({"rate": 5}, "odometry.rate", "every_n_pairs"),  # the keys there are
    ],
)
def test_bad_odometry_block_is_refused_naming_the_field(
    block: dict[str, Any], field: str, words: str
) -> None:
    _, issues = validate_document({"rigs": [{**OFF, "odometry": block}]})
    assert [i.path for i in issues] == [f"rigs[0].{field}"]
    assert words in issues[0].message


def test_odometry_is_off_by_default_and_costs_no_thread() -> None:
    plain = {k: v for k, v in OFF.items() if k != "odometry"}
    cfg = config(plain)
    assert cfg.rigs[0].odometry.enabled is False
    rig = ManagedRig(cfg.rigs[0], 0)
    rig.start()
    try:
        wait_until(lambda: rig.latest is not None, LIVE_S, "a first pair")
        assert rig.odometry is None and "odometry" not in rig._threads
        assert rig.odometry_status() == {"enabled": False}
    finally:
        rig.stop()


# -- the routes ---------------------------------------------------------------------------------


def test_latest_pose_contract_and_headers(client: TestClient) -> None:
    r = pose(client, "moving")
    body = r.json()
    assert set(body) == KEYS
    assert r.headers["x-rigsync-seq"] == str(body["seq"])
    stamp = body["stamp"]
    assert r.headers["x-rigsync-stamp-ns"] == str(stamp["sec"] * 1_000_000_000 + stamp["nanosec"])
    assert r.headers["cache-control"] == "no-store" and r.headers["x-rigsync-stale"] == "false"
    assert body["frame"] == "optical" and body["estimator"] == "pnp"
    assert len(body["position"]) == 3 and len(body["quaternion"]) == 4
    assert math.isclose(float(np.linalg.norm(body["quaternion"])), 1.0, abs_tol=1e-6)
    assert {"left", "right", "stereo", "temporal", "inliers"} <= set(body["features"])
    # the rig's own pair: a pose's seq is one the rig published
    detail = client.get("/rigs/moving").json()
    assert body["seq"] <= detail["last_seq"]
    # and the rig's detail carries the odometry's counters, as /odometry does
    counters = detail["odometry"]
    assert counters["enabled"] is True and counters["processed"] >= 1
    assert {"skipped", "thinned", "resets", "last_ms"} <= set(counters)
    assert client.get("/rigs/off").json()["odometry"] == {"enabled": False}


def test_moving_rig_goes_forward_along_optical_z(client: TestClient) -> None:
    first = pose(client, "moving").json()
    later = first
    while later["position"][2] < first["position"][2] + 0.3:  # 3 s of scene time at 0.1 m/s
        later = next_pose(client, "moving", later["seq"])
        assert later["ok"], later
    x, y, z = later["position"]
    # straight ahead: z grows, x and y stay within a few per cent of it
    assert z > 0.3 and abs(x) < 0.05 * z + 0.01 and abs(y) < 0.05 * z + 0.01, later
    assert later["resets"] == 0


def test_body_frame_is_the_optical_pose_turned(client: TestClient) -> None:
    """The same pose (same seq) in both frames: body = (z, -x, -y)."""

    def both() -> tuple[dict[str, Any], dict[str, Any]] | None:
        opt = client.get("/rigs/moving/odometry/latest", params={"frame": "optical"}).json()
        body = client.get("/rigs/moving/odometry/latest", params={"frame": "body"}).json()
        return (opt, body) if opt.get("seq") == body.get("seq") else None

    pose(client, "moving")
    opt, body = wait_until(both, LIVE_S, "two answers of one pose")
    assert opt["frame"] == "optical" and body["frame"] == "body"
    assert np.allclose(body["position"], OPTICAL_TO_BODY @ np.array(opt["position"]), atol=1e-9)
    assert client.get("/rigs/moving/odometry/latest", params={"frame": "up"}).status_code == 422


def test_still_rig_stays_at_zero_with_tracking_kept(client: TestClient) -> None:
    first = pose(client, "still").json()
    assert first["frame"] == "body"  # the config's frame is the default
    seen = [first]
    while len(seen) < 4:
        seen.append(next_pose(client, "still", seen[-1]["seq"]))
    for p in seen:
        assert p["ok"] and p["resets"] == 0, p
        assert float(np.linalg.norm(p["position"])) < 0.01, p
        assert abs(p["quaternion"][3]) > math.cos(math.radians(0.5) / 2), p


def test_wait_answers_a_newer_pose_or_504(client: TestClient) -> None:
    seq = pose(client, "still").json()["seq"]
    newer = {"wait": "true", "after": seq, "timeout_s": 30}  # the most; a lowest-priority thread
    r = client.get("/rigs/still/odometry/latest", params=newer)
    assert r.status_code == 200 and r.json()["seq"] > seq
    late = client.get(
        "/rigs/still/odometry/latest",
        params={"wait": "true", "after": 10**12, "timeout_s": 0.3},
    )
    assert late.status_code == 504 and "10000000000" in late.json()["detail"]
    assert client.get("/rigs/still/odometry/latest", params={"timeout_s": 0}).status_code == 422


def test_unknown_rig_is_404(client: TestClient) -> None:
    for method, path in [
        ("GET", "/rigs/nope/odometry/latest"),
        ("GET", "/rigs/nope/odometry"),
        ("POST", "/rigs/nope/odometry/reset"),
    ]:
        r = client.request(method, path)
        assert r.status_code == 404 and "nope" in r.json()["detail"], path


def test_rig_without_odometry_refuses_with_409_and_can_turn_it_on(client: TestClient) -> None:
    r = client.get("/rigs/off/odometry/latest")
    assert r.status_code == 409
    assert "odometry.enabled: false" in r.json()["detail"]
    assert "PATCH /rigs/off/odometry" in r.json()["detail"]
    assert client.post("/rigs/off/odometry/reset").status_code == 409
    put = client.put("/rigs/off/odometry/rotation", json={"quaternion": [0, 0, 0, 1]})
    assert put.status_code == 409
    off = status(client, "off")
    assert off["enabled"] is False and off["processed"] is None
    # on, live: poses come; off again: refused again
    on = client.patch("/rigs/off/odometry", json={"enabled": True})
    assert on.status_code == 200 and on.json()["settings"]["enabled"] is True
    assert pose(client, "off").json()["ok"]
    assert client.patch("/rigs/off/odometry", json={"enabled": False}).status_code == 200
    assert client.get("/rigs/off/odometry/latest").status_code == 409
    bad = client.patch("/rigs/off/odometry", json={"estimator": "slam"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "odometry.estimator"


def test_changes_need_the_token(app: FastAPI) -> None:
    bare = TestClient(app)
    assert bare.post("/rigs/still/odometry/reset").status_code == 401
    put = bare.put("/rigs/imu/odometry/rotation", json={"quaternion": [0, 0, 0, 1]})
    assert put.status_code == 401
    assert bare.patch("/rigs/still/odometry", json={"enabled": False}).status_code == 401


def test_reset_starts_the_pose_again_at_zero(client: TestClient) -> None:
    before = pose(client, "moving").json()
    while before["position"][2] < 0.2:
        before = next_pose(client, "moving", before["seq"])
    resets = status(client, "moving")["manual_resets"]
    r = client.post("/rigs/moving/odometry/reset")
    assert r.status_code == 200 and r.json()["manual_resets"] == resets + 1
    after = next_pose(client, "moving", before["seq"])
    # the first pose after the reset is the new origin; the rig moves 2 cm a pair
    assert float(np.linalg.norm(after["position"])) < 0.1 < before["position"][2], (before, after)
    assert status(client, "moving")["manual_resets"] == resets + 1


def metric(text: str, name: str, **labels: str) -> float | None:
    """One sample of a Prometheus exposition (None: no such series)."""
    want = ",".join(f'{k}="{v}"' for k, v in sorted(labels.items()))
    for line in text.splitlines():
        series, _, value = line.rpartition(" ")
        if series.startswith(name + "{"):
            inside = series[len(name) + 1 : -1].split(",")
            if ",".join(sorted(inside)) == want:
                return float(value)
    return None


def test_prometheus_counts_the_odometry_of_each_rig_that_runs_it(client: TestClient) -> None:
    pose(client, "moving")
    before = status(client, "moving")
    text = client.get("/metrics").text
    after = status(client, "moving")
    for outcome, key in [("tracked", "processed"), ("skipped", "skipped"), ("thinned", "thinned")]:
        n = metric(text, "rigsync_odometry_pairs_total", rig="moving", outcome=outcome)
        assert n is not None and before[key] <= n <= after[key], (outcome, n, before, after)
    assert metric(text, "rigsync_odometry_pairs_total", rig="moving", outcome="tracked") > 0
    manual = metric(text, "rigsync_odometry_resets_total", rig="moving", cause="manual")
    assert manual is not None and before["manual_resets"] <= manual <= after["manual_resets"]
    seconds = metric(text, "rigsync_odometry_last_seconds", rig="moving")
    assert seconds is not None and 0 < seconds < 60
    # a rig with odometry off has no odometry series at all
    assert metric(text, "rigsync_odometry_pairs_total", rig="off", outcome="tracked") is None
    assert metric(text, "rigsync_rig_state", rig="off", state="running") is not None  # it is there


# -- the rotation input -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"quaternion": [0, 0, 0, 2]}, "quaternion", "unit quaternion"),
        ({"quaternion": [0, 0, 1]}, "quaternion", "four finite numbers"),
        ('{"quaternion": [0, 0, NaN, 1]}', "quaternion", "four finite numbers"),  # Python's JSON
        ({"matrix": [[1, 0, 0], [0, 2, 0], [0, 0, 1]]}, "matrix", "a rotation"),
        ({"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "matrix", "det +1"),
        ({"matrix": [[1, 0], [0, 1]]}, "matrix", "3 rows of 3"),
        ({"quaternion": [0, 0, 0, 1], "matrix": np.eye(3).tolist()}, "quaternion", "exactly one"),
        ({}, "quaternion", "exactly one"),
    ],
)
def test_rotation_input_is_validated_naming_the_field(
    client: TestClient, body: dict[str, Any] | str, field: str, words: str
) -> None:
    before = status(client, "imu")["rotations"]
    if isinstance(body, str):
        r = client.put(
            "/rigs/imu/odometry/rotation",
            content=body,
            headers={"Content-Type": "application/json"},
        )
    else:
        r = client.put("/rigs/imu/odometry/rotation", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail[0]["field"] == field and words in detail[0]["message"], detail
    assert status(client, "imu")["rotations"] == before  # nothing was taken


def test_ome3_waits_for_the_rotation_and_uses_it(client: TestClient) -> None:
    imu = status(client, "imu")
    assert imu["estimator"] == "ome3"
    if imu["rotations"] == 0:  # no rotation yet: no pose, and the status says what is missing
        wait_until(lambda: status(client, "imu")["waiting_rotation"] > 0, LIVE_S, "a pair")
        assert "rotation" in status(client, "imu")["waiting_for"]
        assert client.get("/rigs/imu/odometry/latest").status_code == 503
    # a matrix and a quaternion of the same turn are taken alike; a roll about the
    # optical axis, which no translation can stand in for (a small pan over a
    # scene at one depth looks like a sideways step, and could still be tracked)
    turn = math.radians(10.0)
    q = [0.0, 0.0, math.sin(turn / 2), math.cos(turn / 2)]
    R = [[math.cos(turn), -math.sin(turn), 0], [math.sin(turn), math.cos(turn), 0], [0, 0, 1]]
    taken = client.put("/rigs/imu/odometry/rotation", json={"matrix": R}).json()
    assert np.allclose(taken["quaternion"], q, atol=1e-9) and taken["used"] is True
    # the true rotation of a rig at rest: tracked, at zero
    ok = client.put("/rigs/imu/odometry/rotation", json={"quaternion": [0, 0, 0, 1]})
    assert ok.status_code == 200
    assert client.post("/rigs/imu/odometry/reset").status_code == 200
    at_rest = pose(client, "imu").json()
    at_rest = next_pose(client, "imu", at_rest["seq"])
    assert at_rest["ok"] and float(np.linalg.norm(at_rest["position"])) < 0.01, at_rest
    assert np.allclose(at_rest["quaternion"], [0, 0, 0, 1], atol=1e-6), at_rest
    lost = at_rest["resets"]
    # a rotation the images contradict (the rig has not turned): ome3 takes it as
    # given, so the points no longer reproject and tracking is lost
    client.put("/rigs/imu/odometry/rotation", json={"quaternion": q})
    newest = [next_pose(client, "imu", at_rest["seq"])]

    def lost_tracking() -> bool:
        if newest[-1]["ok"] and newest[-1]["resets"] == lost:
            newest.append(next_pose(client, "imu", newest[-1]["seq"]))
        return not newest[-1]["ok"] or newest[-1]["resets"] > lost

    # each look waits for a newer pose, which a busy core may hold off for a while
    wait_until(lost_tracking, 3 * LIVE_S, "tracking lost under a contradicting rotation")


def test_rotation_is_taken_but_unused_by_pnp(client: TestClient) -> None:
    taken = client.put("/rigs/still/odometry/rotation", json={"quaternion": [0, 0.2588, 0, 0.9659]})
    assert taken.status_code == 200 and taken.json()["used"] is False
    seq = pose(client, "still").json()["seq"]
    later = next_pose(client, "still", seq)
    later = next_pose(client, "still", later["seq"])
    assert later["ok"] and abs(later["quaternion"][3]) > 0.9999, later  # not turned by 30°


# -- the WebSocket topic ------------------------------------------------------------------------


def test_websocket_topic_odometry_carries_each_pose(client: TestClient) -> None:
    pose(client, "moving")
    with client.websocket_connect("/rigs/moving/ws") as ws:
        ws.send_text('{"topics": ["odometry"]}')
        assert ws.receive_json()["topic"] == "subscribed"
        got = [ws.receive_json() for _ in range(3)]
    for msg in got:
        assert set(msg) == {"topic", "seq", "stamp", "dropped", "data"}
        assert msg["topic"] == "odometry" and msg["seq"] == msg["data"]["seq"]
        assert msg["stamp"] == msg["data"]["stamp"] and set(msg["data"]) == KEYS
    seqs = [m["seq"] for m in got]
    assert seqs == sorted(set(seqs)), seqs  # each pose once, in order
    ws_unknown = client.websocket_connect("/rigs/moving/ws")
    with ws_unknown as ws:
        ws.send_text('{"topics": ["odometry", "slam"]}')
        msg = ws.receive_json()
        assert msg["topic"] == "error" and "slam" in msg["data"]["detail"]


# -- counters: the rig is never held up -------------------------------------------------------


class _Gated:
    """A stand-in estimator whose update waits on a gate: odometry slower than
    any machine, to see what the rig does meanwhile."""

    gate = threading.Event()
    started = threading.Event()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.resets = 0

    def update(self, *args: Any, **kwargs: Any) -> Any:
        self.started.set()
        assert self.gate.wait(LIVE_S), "the test never opened the gate"
        raise RuntimeError("gated estimator: no pose")


def test_slow_odometry_skips_pairs_and_never_slows_the_rig(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(odometry_module, "StereoOdometry", _Gated)
    _Gated.gate.clear()
    _Gated.started.clear()
    rig_config = {**STILL, "trigger": {"port": "sim://", "rate_hz": 10.0}}
    rig_config["odometry"] = {"enabled": True, "every_n_pairs": 2}
    manager = RigManager(config(rig_config))
    manager.start()
    rig = manager.get("still")
    try:
        assert _Gated.started.wait(LIVE_S), "the odometry never took a pair"
        processed = rig.runtime.counters.as_dict()["processed"]
        # while the odometry is stuck on one pair, the rig goes on publishing
        wait_until(
            lambda: rig.runtime.counters.as_dict()["processed"] >= processed + 20,
            LIVE_S,
            "20 more pairs while the odometry is busy",
        )
        s = rig.odometry_status()
        assert s["processed"] == 0 and s["offered"] >= 20
        # every second pair is due; of those, all but the one in hand and one
        # waiting in the mailbox were skipped
        assert s["thinned"] == s["offered"] // 2
        due = s["offered"] - s["thinned"]
        assert s["skipped"] == due - 2, s
    finally:
        _Gated.gate.set()
        manager.stop()


def test_a_new_calibration_keeps_the_pose_going(app: FastAPI, client: TestClient) -> None:
    """A calibration change (an upload, autorect) needs a new estimator, which
    starts from where the old one was: same origin, the path goes on."""
    before = pose(client, "moving").json()
    while before["position"][2] < 0.15:
        before = next_pose(client, "moving", before["seq"])
    rig = app.state.manager.get("moving")
    new = copy.deepcopy(rig.calibration)
    rig.set_calibration(new)
    worker = rig.odometry
    wait_until(lambda: worker._calibration is new, LIVE_S, "the odometry on the new calibration")
    later = next_pose(client, "moving", worker.latest.seq if worker.latest else before["seq"])
    assert later["origin_seq"] == before["origin_seq"], (before, later)
    assert later["ok"] and later["position"][2] >= before["position"][2] - 0.02, (before, later)
