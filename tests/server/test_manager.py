"""The rig manager: a rig whose devices cannot be opened is reported and the
service stays up; the watcher threads yield to the workers; the workers
split the cores."""

from __future__ import annotations

import os
import time

import pytest
from fastapi.testclient import TestClient
from rigsync.server.app import create_app
from rigsync.server.config import ConfigFile, SimRig, UEyePairRig
from rigsync.server.manager import ManagedRig, worker_cores


def test_rig_without_drivers_fails_alone() -> None:
    config = ConfigFile(
        rigs=[UEyePairRig(name="uav", kind="ueye_pair"), SimRig(name="sim2", kind="sim")]
    )
    with TestClient(create_app(config)) as client:
        rigs = {r["name"]: r for r in client.get("/rigs").json()}
        assert rigs["uav"]["state"] == "failed"
        assert "ueye_pair" in rigs["uav"]["error"]
        assert rigs["sim2"]["state"] in ("starting", "running")
        health = client.get("/health").json()
        assert health["status"] == "degraded" and health["rigs"]["uav"] == "failed"
        resp = client.get("/rigs/uav/scans/latest")
        assert resp.status_code == 503
        assert resp.json()["detail"] == "rig 'uav' has no processed pair yet (state: failed)"


def test_obstacle_thread_sends_persisted_obstacles_over_udp() -> None:
    import json
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(20.0)
        port = sock.getsockname()[1]
        rig = SimRig(
            name="udp", kind="sim", obstacles={"enabled": True, "udp": f"127.0.0.1:{port}"}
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
        SimRig(name="nice", kind="sim", obstacles={"enabled": True}),
        time.time_ns() - time.monotonic_ns(),
    )
    managed.start()
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            threads = {t.name: t.native_id for t in threading.enumerate()}
            watchers = [threads.get("nice-rectification"), threads.get("nice-obstacles")]
            workers = [tid for name, tid in threads.items() if name.startswith("nice-process")]
            if all(watchers) and workers and managed.latest is not None:
                break
            time.sleep(0.05)
        base = os.getpriority(os.PRIO_PROCESS, 0)
        assert [os.getpriority(os.PRIO_PROCESS, tid) for tid in watchers] == [19, 19]
        assert {os.getpriority(os.PRIO_PROCESS, tid) for tid in workers} == {base}
    finally:
        managed.stop()


def test_rig_workers_split_the_cores_between_them(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    assert [worker_cores(n) for n in (1, 2, 3, 4, 8)] == [4, 2, 1, 1, 1]
    managed = ManagedRig(SimRig(name="cores", kind="sim"), time.time_ns() - time.monotonic_ns())
    managed.start()
    try:
        assert managed.workers == 2
        assert managed.pipeline is not None and managed.pipeline.matcher.strips == 2
    finally:
        managed.stop()
