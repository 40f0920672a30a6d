"""The rig manager: a rig whose devices cannot be opened is reported and the
service stays up; the watcher threads yield to the workers; the workers
split the cores."""

from __future__ import annotations

import os
import threading
import time

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rigsync.calibration.io import save_calibration
from rigsync.calibration.model import StereoCalibration
from rigsync.drivers.clock import SimClock
from rigsync.drivers.sim import SimCamera, SimConfig, stereo_geometry
from rigsync.rig import managed as managed_module
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.rig.managed import ManagedRig, detect_in
from rigsync.server.app import create_app

from tests.depth.test_matcher import CountingShare
from tests.waiting import wait_until

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

SimRig = rig_model("sim")
WATCHER_S = 180.0  # a lowest-priority watcher's result on a loaded machine
# a quarter of the sim trigger's 20 Hz: each pair costs a depth pipeline, and
# what these tests assert needs pairs, not many of them
SLOW = {"port": "sim://", "rate_hz": 5.0}


@pytest.fixture
def watchers_at_normal_priority(monkeypatch: pytest.MonkeyPatch) -> None:
    """The watchers (row checks, autorect) at normal priority. At the lowest
    (test_watchers_run_at_the_lowest_priority_and_workers_do_not proves they
    are) they take only idle time, and parallel test workers leave none: a
    test of what the watchers find would wait on the other workers."""
    monkeypatch.setattr(managed_module, "lower_priority", lambda: None)


ZedRig = rig_model("zed")


def test_a_rig_that_cannot_be_built_fails_alone() -> None:
    config = ConfigFile(
        rigs=[ZedRig(name="uav", kind="zed"), SimRig(name="sim2", kind="sim", trigger=SLOW)]
    )
    with TestClient(create_app(config)) as client:
        rigs = {r["name"]: r for r in client.get("/rigs").json()}
        assert rigs["uav"]["state"] == "failed"
        # a zed rig with neither a calibration file nor a serial to find its factory file
        assert "calibration: a zed rig needs a calibration file" in rigs["uav"]["error"]
        sim2 = client.app.state.manager.get("sim2")
        wait_until(lambda: sim2.state == "running", 60, "the other rig running")
        health = client.get("/health").json()
        assert health["status"] == "degraded" and health["rigs"]["uav"] == "failed"
        resp = client.get("/rigs/uav/scans/latest")
        assert resp.status_code == 503
        assert resp.json()["detail"] == "rig 'uav' has no processed pair yet (state: failed)"


def test_a_bug_in_a_rig_family_fails_that_rig_not_the_service(monkeypatch) -> None:
    """An exception no family should raise (a driver's TypeError, say) at start,
    at the service's start or through POST /rigs, leaves the rig failed with the
    error named, and everything else running."""
    from rigsync.rig import managed as manager_module

    real = manager_module.build_rig

    def build(config, clock=None):
        if config.name == "buggy":
            raise TypeError("_factory() got an unexpected keyword argument 'polarity'")
        return real(config, clock)

    monkeypatch.setattr(manager_module, "build_rig", build)
    config = ConfigFile(
        rigs=[
            SimRig(name="buggy", kind="sim", trigger=SLOW),
            SimRig(name="sim2", kind="sim", trigger=SLOW),
        ]
    )
    with TestClient(create_app(config)) as client:
        rig = client.get("/rigs/buggy").json()
        assert rig["state"] == "failed"
        assert "TypeError: _factory() got an unexpected keyword argument" in rig["error"]
        sim2 = client.app.state.manager.get("sim2")
        wait_until(lambda: sim2.state == "running", 60, "the other rig running")
        # started again (an operator's retry): the same answer, no 500
        client.headers["Authorization"] = f"Bearer {client.app.state.token}"
        again = client.post("/rigs/buggy/start")
        assert again.status_code < 500, again.text
        assert client.get("/rigs/buggy").json()["state"] == "failed"


def test_obstacle_thread_sends_persisted_obstacles_over_udp() -> None:
    import json
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(60.0)  # the obstacle thread runs at the lowest priority: load starves it
        port = sock.getsockname()[1]
        rig = SimRig(
            name="udp",
            kind="sim",
            trigger=SLOW,
            obstacles={"enabled": True, "udp": f"127.0.0.1:{port}"},
        )
        managed = ManagedRig(rig, time.time_ns() - time.monotonic_ns())
        managed.start()
        try:
            docs = [json.loads(sock.recv(65536))]
            while docs[-1]["nearest"] is None and len(docs) < 20:
                docs.append(json.loads(sock.recv(65536)))
        finally:
            managed.stop()
    first, doc = docs[0], docs[-1]
    assert first["obstacles"] == []  # one pair is not enough to report anything
    assert doc["rig"] == "udp"
    assert doc["nearest"]["range_m"] == pytest.approx(4.0, rel=0.03)
    assert doc["obstacles"][0]["id"] >= 1  # tracked: it persisted two pairs
    assert set(doc["stamp"]) == {"sec", "nanosec"}


def test_watchers_run_at_the_lowest_priority_and_workers_do_not() -> None:
    """The rectification check (0.6 s of SIFT) dropped pairs at normal
    priority; the watchers must yield to the processing workers."""
    import threading

    managed = ManagedRig(
        SimRig(name="nice", kind="sim", trigger=SLOW, obstacles={"enabled": True}),
        time.time_ns() - time.monotonic_ns(),
    )
    managed.start()
    try:

        def running() -> bool:
            nonlocal watchers, workers
            threads = {t.name: t.native_id for t in threading.enumerate()}
            watchers = [threads.get("nice-rectification"), threads.get("nice-obstacles")]
            workers = [tid for name, tid in threads.items() if name.startswith("nice-process")]
            return all(watchers) and bool(workers) and managed.latest is not None

        watchers: list[int | None] = []
        workers: list[int | None] = []
        wait_until(running, 60, "the watchers and workers running")
        base = os.getpriority(os.PRIO_PROCESS, 0)
        assert [os.getpriority(os.PRIO_PROCESS, tid) for tid in watchers] == [19, 19]
        assert {os.getpriority(os.PRIO_PROCESS, tid) for tid in workers} == {base}
    finally:
        managed.stop()


def test_a_pair_matched_alone_takes_every_core(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two workers, pairs far apart (5 Hz): each match finds the other worker
    idle and takes the whole machine share, not half of it."""
    share = CountingShare(3)
    monkeypatch.setattr(managed_module, "MACHINE", share)
    managed = ManagedRig(
        SimRig(name="cores", kind="sim", trigger=SLOW), time.time_ns() - time.monotonic_ns()
    )
    managed.start()
    try:
        assert managed.workers == 2
        wait_until(lambda: len(share.taken) >= 5, 60, "five matches")
        assert share.taken[:5] == [3] * 5
    finally:
        managed.stop()
    assert share.free == 3


def offset_ns() -> int:
    return time.time_ns() - time.monotonic_ns()


def box_depth(managed: ManagedRig) -> float:
    """Median depth of the box's middle in the newest result (it spans rows
    about 110..370 and columns 290..470 of the rectified 752x480 view)."""
    latest = managed.latest
    assert latest is not None
    patch = latest.result.depth[200:280, 330:420]
    return float(np.nanmedian(patch[np.isfinite(patch) & (patch > 0)]))


@pytest.mark.usefixtures("watchers_at_normal_priority")
def test_autorect_turns_the_maps_back_in_a_running_rig(tmp_path) -> None:
    """The right camera turned 0.3 deg about x after calibration: rows 2 px
    apart. With autorect the rig fits the turn back from its own pairs and
    swaps the maps without stopping."""
    truth = SimConfig()
    calib = tmp_path / "calib.yaml"
    save_calibration(
        calib, StereoCalibration.of_geometry(stereo_geometry(truth, 752, 480), source="before")
    )
    rx, ry, rz = truth.right_rotation_deg
    rig = SimRig(
        name="knock",
        kind="sim",
        trigger=SLOW,
        calibration=calib,
        sim={"right_rotation_deg": (rx + 0.3, ry, rz)},
        autorect={"apply_above_px": 0.5, "check_s": 1.0},
    )
    managed = ManagedRig(rig, offset_ns())
    managed.start()
    try:
        # the row checks and the fit run at the lowest priority: a loaded machine starves
        # them (the correction took over 60 s here with three busy processes on two cores)
        first = wait_until(lambda: managed.rectification, WATCHER_S, "a first row check")
        assert first.error_px > 1.0  # 0.3 deg at f = 418 px: 2.2 px
        wait_until(lambda: managed.autorect_applied, WATCHER_S, "a correction")
        applied_at = managed.autorect_at
        assert managed.autorect_last["before"]["error_px"] > 1.0
        assert managed.autorect_last["after"]["error_px"] < 0.1
        wait_until(
            lambda: managed.rectification_at > applied_at,
            WATCHER_S,
            "a row check after the correction",
        )
        assert managed.rectification.error_px < 0.1
        assert managed.state == "running" and managed.runtime.state.value == "running"
        seq = managed.latest.seq
        wait_until(lambda: managed.latest.seq > seq + 2, 60, "pairs on the new maps")
        assert box_depth(managed) == pytest.approx(4.0, rel=0.01)
        assert managed.autorect_applied == 1  # once corrected, it stays below the threshold
    finally:
        managed.stop()


@pytest.mark.usefixtures("watchers_at_normal_priority")
def test_without_autorect_a_turned_camera_is_only_measured(tmp_path) -> None:
    truth = SimConfig()
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, StereoCalibration.of_geometry(stereo_geometry(truth, 752, 480)))
    rx, ry, rz = truth.right_rotation_deg
    rig = SimRig(
        name="knock2",
        kind="sim",
        trigger=SLOW,
        calibration=calib,
        sim={"right_rotation_deg": (rx + 0.3, ry, rz)},
    )
    managed = ManagedRig(rig, offset_ns())
    managed.RECTIFICATION_CHECK_S = 1.0
    managed.start()
    try:
        found = wait_until(lambda: managed.rectification, 60, "a row check")
        assert found.error_px > 1.0
        assert managed.autorect_status() is None and managed.autorect_applied == 0
    finally:
        managed.stop()


def test_a_failing_watcher_is_counted_shown_and_carries_on(monkeypatch) -> None:
    """An exception in the obstacle thread is logged, counted and shown with
    its time in /rigs/{rig}; the thread goes on and reports again."""
    from rigsync.rig import managed as manager_module

    real = manager_module.detect_in
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] <= 2:
            raise RuntimeError("injected clustering failure")
        return real(*args, **kwargs)

    monkeypatch.setattr(manager_module, "detect_in", flaky)
    config = ConfigFile(
        rigs=[SimRig(name="flaky", kind="sim", trigger=SLOW, obstacles={"enabled": True})]
    )
    with TestClient(create_app(config)) as client:
        managed = client.app.state.manager.get("flaky")
        wait_until(lambda: managed.obstacles is not None, 60, "a report after the failures")
        detail = client.get("/rigs/flaky").json()
        threads = detail["health"]["errors"]
        assert threads["counts"] == {"obstacles": 2}
        assert threads["last"]["stage"] == "obstacles"
        assert threads["last"]["error"] == "injected clustering failure"
        assert threads["last"]["type"] == "RuntimeError"
        assert threads["last"]["age_s"] >= 0.0
        assert detail["state"] == "running"  # the thread lives on


def test_obstacles_are_clustered_once_per_pair_for_any_number_of_clients(monkeypatch) -> None:
    from rigsync.rig import managed as manager_module

    real = manager_module.detect_in
    clustered: list[int] = []

    def counting(latest, *args, **kwargs):
        clustered.append(latest.seq)
        return real(latest, *args, **kwargs)

    monkeypatch.setattr(manager_module, "detect_in", counting)
    config = ConfigFile(rigs=[SimRig(name="many", kind="sim", trigger=SLOW)])
    with TestClient(create_app(config)) as client:
        wait_until(lambda: client.get("/rigs/many/scans/latest").status_code == 200, 60, "a pair")
        # a first request waits 5 s for on-request clustering, which takes the time the rig
        # leaves it: on a loaded machine the first answers may be 503 (Retry-After)
        wait_until(
            lambda: client.get("/rigs/many/obstacles/latest").status_code == 200,
            60,
            "a first obstacle report",
        )
        answers: list[dict] = []

        def poll() -> None:
            for _ in range(5):
                answers.append(client.get("/rigs/many/obstacles/latest").json())

        threads = [threading.Thread(target=poll) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert len(answers) == 40 and all(a["nearest"] is not None for a in answers)
    assert len(clustered) == len(set(clustered))  # no pair clustered twice
    assert len(clustered) < len(answers)
    assert {a["seq"] for a in answers} <= set(clustered)


def test_results_read_stale_once_the_rig_stops_producing() -> None:
    config = ConfigFile(rigs=[SimRig(name="stale", kind="sim", trigger=SLOW)])
    with TestClient(create_app(config)) as client:
        wait_until(lambda: client.get("/rigs/stale/scans/latest").status_code == 200, 60, "a pair")
        fresh = client.get("/rigs/stale/scans/latest").json()
        assert fresh["stale"] is False
        managed = client.app.state.manager.get("stale")
        managed.runtime.stop()  # the service keeps serving the last result
        doc = wait_until(
            lambda: (d := client.get("/rigs/stale/scans/latest").json())["stale"] and d,
            30,
            "the last scan to read stale",
        )
        assert doc["age_s"] > managed.stale_after_s()
        depth = client.get("/rigs/stale/depth/latest")
        assert depth.headers["X-Rigsync-Stale"] == "true"
        assert float(depth.headers["X-Rigsync-Age-Ms"]) > 1e3 * managed.stale_after_s()


def test_stop_names_the_threads_that_did_not_end(monkeypatch) -> None:
    from rigsync.rig import managed as manager_module

    release, entered = threading.Event(), threading.Event()

    def stuck(*args, **kwargs):
        entered.set()
        release.wait(30)
        raise RuntimeError("released")

    monkeypatch.setattr(manager_module, "detect_in", stuck)
    monkeypatch.setattr(ManagedRig, "JOIN_S", 0.5)
    managed = ManagedRig(
        SimRig(name="stuck", kind="sim", trigger=SLOW, obstacles={"enabled": True}), offset_ns()
    )
    managed.start()
    try:
        wait_until(entered.is_set, 60, "the obstacle thread clustering")
    finally:
        not_ended = managed.stop()
        release.set()
    assert not_ended == ["stuck-obstacles"]
    assert managed.stuck_threads == ["stuck-obstacles"]


def test_a_covered_camera_degrades_the_rig_and_reads_as_unknown() -> None:
    """The left lens covered for 2 s: while it is, the rig is degraded with the
    reason, its scans hold no ranges and the hint says unknown, never free
    space; uncovered, the rig runs and sees the box again."""
    rig = SimRig(
        name="cover", kind="sim", trigger=SLOW, sim={"cover_at_s": 3.0, "cover_for_s": 2.0}
    )
    config = ConfigFile(rigs=[rig])
    with TestClient(create_app(config)) as client:
        managed = client.app.state.manager.get("cover")
        wait_until(lambda: managed.state == "running", 60, "the rig running")
        blind = wait_until(
            lambda: (latest := managed.latest) is not None and latest.result.blind and latest,
            60,
            "a blind pair",
        )
        assert blind.result.blind.startswith("left view uniform")
        assert np.isnan(blind.result.horizontal.ranges).all()
        assert np.isnan(blind.result.vertical.ranges).all()
        report = detect_in(blind, managed.pipeline, rig.obstacles, None)
        assert report.obstacles == [] and report.avoidance["action"] == "unknown"
        detail = wait_until(
            lambda: (d := client.get("/rigs/cover").json())["blind"] and d,
            10,
            "/rigs/cover showing a blind pair",
        )
        assert detail["state"] == "degraded"
        assert f"no information in the newest pair: {detail['blind']}" in detail["reason"]
        wait_until(lambda: managed.state == "running", 30, "the rig running again")
        scans = client.get("/rigs/cover/scans/latest").json()
        assert scans["blind"] is None
        near = [r for r in scans["horizontal"]["ranges"] if r is not None]
        assert min(near) == pytest.approx(4.0, rel=0.03)


@pytest.mark.parametrize("mode", ["trigger", "frame_counter", "free_run", "side_by_side"])
def test_every_sync_mode_is_served_end_to_end(mode: str) -> None:
    """Each way the cameras can be synchronised, through the service: a
    served pair shows one exposure number in both halves, and depth sees the
    box."""
    from rigsync.drivers.sim import code

    rig = SimRig(name=f"m-{mode.replace('_', '-')}", kind="sim", sim={"sync": mode})
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        base = f"/rigs/{rig.name}"
        wait_until(lambda: client.get(f"{base}/scans/latest").status_code == 200, 60, "a pair")
        for _ in range(3):
            resp = client.get(f"{base}/images/pair/latest")
            img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
            assert code.decode(img[:, :752]) == code.decode(img[:, 752:])
        wait_until(
            lambda: (
                (d := client.get(base).json())["state"] == "running"
                and d["health"]["pairing"]["pairs"] > 5
            ),
            30,
            f"the {mode} rig running with pairs",
        )
        scans = client.get(f"{base}/scans/latest").json()
        ranges = [r for r in scans["horizontal"]["ranges"] if r is not None]
        assert min(ranges) == pytest.approx(4.0, rel=0.03)
        # each side's frame rate, also where one device holds both views
        rates = wait_until(
            lambda: (r := client.get(f"{base}/health").json()["rates"])["frames_left"] > 0 and r,
            30,
            "a left frame rate",
        )
        assert rates["frames_right"] > 0, rates


def test_a_managed_rig_runs_on_simulated_time() -> None:
    """The whole managed rig (the family's devices, the runtime, the pipeline and
    the health windows) on a simulated clock. A sim camera delivers exposure +
    read-out + transfer after its trigger and the pipeline's work takes no
    simulated time, so every result's latency is exactly that, and results
    come at the trigger's 20 Hz, however slowly this machine matches."""
    clock = SimClock()
    config = SimRig(name="simtime", kind="sim", cameras={"width": 320, "height": 240})
    rig = ManagedRig(config, 0, workers=1, clock=clock)
    rig.start()
    try:
        first = wait_until(lambda: rig.latest, 120, "a first result")
        wait_until(lambda: rig.latest.seq >= first.seq + 70, 120, "70 more results")
        fps, latency = rig.output_fps(), rig.latency_summary()
        assert rig.health()["state"] == "running"
    finally:
        clock.resume()
        rig.stop()
    expected_ms = config.cameras.exposure_ms + SimCamera.READOUT_MS + SimCamera.TRANSFER_MS
    assert latency["p50"] == pytest.approx(expected_ms, abs=1e-6)
    assert latency["max"] == pytest.approx(expected_ms, abs=1e-6)
    assert fps == pytest.approx(20.0, rel=1e-6)
    # the stamps are the simulated clock's wall time (it starts at 1.8e9 s)
    assert 1.8e9 <= first.stamp_ns / 1e9 < 1.8e9 + 60
