"""Foxglove's live view of a real service (``rigsync serve --foxglove-port``,
two sim rigs), read by a client that is not foxglove-sdk: plain websockets
speaking the protocol (subprotocol ``foxglove.sdk.v1``), decoding every
message from the schema its channel advertised (``foxglove_client.py``)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from rigsync.rig.foxglove import FoxgloveBridge

from tests.server.foxglove_client import FoxgloveClient
from tests.serving import TOKEN, Service, free_port, serve

pytestmark = pytest.mark.slow  # a service and a second protocol

CONFIG = """\
rigs:
  - {kind: sim, name: sim, trigger: {port: "sim://", rate_hz: 5.0}}
  - kind: sim
    name: two
    trigger: {port: "sim://", rate_hz: 2.0}
    cameras: {width: 376, height: 240}
    sim: {supersample: 1}
"""
EVERY = [
    "left/image_raw",
    "right/image_raw",
    "left/calibration",
    "right/calibration",
    "depth",
    "scan/horizontal",
    "scan/vertical",
    "points",
    "obstacles",
    "odometry",
    "health",
]


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Service, str]]:
    """The service with its Foxglove server; (service, ws URL)."""
    folder = tmp_path_factory.mktemp("foxglove")
    (folder / "rigs.yaml").write_text(CONFIG)
    port = free_port()
    with serve(folder / "rigs.yaml", timeout_s=60.0, args=["--foxglove-port", str(port)]) as s:
        yield s, f"ws://127.0.0.1:{port}"


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_every_rigs_channels_are_advertised_in_foxgloves_schemas(
    service: tuple[Service, str],
) -> None:
    _, url = service

    async def look() -> FoxgloveClient:
        c = await FoxgloveClient.connect(url)
        wanted = {f"/{rig}/{name}" for rig in ("sim", "two") for name in EVERY} | {"/tf"}
        await c.until(lambda c: wanted <= c.topics(), 60)
        await c.close()
        return c

    c = run(look())
    assert c.server_info is not None and c.server_info["name"] == "rigsync"
    schemas = {ch.topic: (ch.encoding, ch.schema_name) for ch in c.channels.values()}
    assert schemas["/sim/scan/horizontal"] == ("protobuf", "foxglove.LaserScan")
    assert schemas["/sim/left/image_raw"] == ("protobuf", "foxglove.CompressedImage")
    assert schemas["/sim/left/calibration"] == ("protobuf", "foxglove.CameraCalibration")
    assert schemas["/sim/depth"] == ("protobuf", "foxglove.RawImage")
    assert schemas["/sim/points"] == ("protobuf", "foxglove.PointCloud")
    assert schemas["/sim/obstacles"] == ("protobuf", "foxglove.SceneUpdate")
    assert schemas["/sim/odometry"] == ("protobuf", "foxglove.PoseInFrame")
    assert schemas["/tf"] == ("protobuf", "foxglove.FrameTransforms")
    assert schemas["/sim/health"] == ("json", "rigsync.Health")


def test_scans_images_depth_and_frames_are_the_rigs(service: tuple[Service, str]) -> None:
    svc, url = service
    topics = [
        "/sim/scan/horizontal",
        "/sim/left/image_raw",
        "/sim/left/calibration",
        "/sim/depth",
        "/two/scan/horizontal",
        "/tf",
        "/sim/health",
    ]
    served: set[int] = set()

    async def watch() -> FoxgloveClient:
        c = await FoxgloveClient.connect(url)
        await c.until(lambda c: set(topics) <= c.topics(), 60)
        await c.subscribe(*topics)

        def enough(c: FoxgloveClient) -> bool:
            scan = svc.client.get("/rigs/sim/scans/latest")
            if scan.status_code == 200:
                served.add(int(scan.headers["X-Rigsync-Stamp-Ns"]))
            links = {t.child_frame_id for m in c.of("/tf") for t in m.transforms}
            both = {"sim_left_optical_frame", "two_left_optical_frame"} <= links  # each rig's
            return all(c.of(t) for t in topics) and len(c.of("/sim/scan/horizontal")) >= 3 and both

        await c.until(enough, 90)
        await c.close()
        return c

    c = run(watch())
    scan = c.of("/sim/scan/horizontal")[-1]
    ranges = np.array(scan.ranges)
    assert scan.frame_id == "sim_scan_horizontal"
    assert np.nanmin(ranges[np.isfinite(ranges)]) == pytest.approx(4.0, rel=0.03)  # the box
    # each message's log time is its pair's stamp, the one HTTP serves
    stamps = {t for topic, t, _ in c.messages if topic == "/sim/scan/horizontal"}
    assert stamps & served
    for topic, log_time, msg in c.messages:
        if topic == "/sim/scan/horizontal":
            assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == log_time
    image = c.of("/sim/left/image_raw")[-1]
    pixels = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.format == "jpeg" and pixels.shape == (480, 752)
    assert image.frame_id == "sim_left_optical_frame"
    calib = yaml.safe_load(svc.client.get("/rigs/sim/calibration").text)
    cal = c.of("/sim/left/calibration")[-1]
    assert (cal.width, cal.height, cal.frame_id) == (752, 480, "sim_left_optical_frame")
    np.testing.assert_allclose(np.reshape(cal.K, (3, 3)), calib["K1"], rtol=1e-9)
    depth = c.of("/sim/depth")[-1]
    assert (depth.width, depth.height, depth.encoding) == (752, 480, "32FC1")
    d = np.frombuffer(depth.data, np.float32).reshape(480, 752)
    assert np.nanmedian(d[230:250, 366:386]) == pytest.approx(4.0, rel=0.03)
    two = c.of("/two/scan/horizontal")[-1]
    assert two.frame_id == "two_scan_horizontal" and len(two.ranges) > 50
    links = {(t.parent_frame_id, t.child_frame_id) for m in c.of("/tf") for t in m.transforms}
    assert ("sim_base_link", "sim_left_optical_frame") in links
    assert ("two_base_link", "two_left_optical_frame") in links
    health = c.of("/sim/health")[-1]
    assert health["rig"] == "sim" and health["state"] in ("running", "degraded")
    # the index gives the dashboard the live view's URL
    assert svc.client.get("/").json()["links"]["foxglove"] == url


def test_a_rig_added_is_advertised_and_a_rig_removed_unadvertised(
    service: tuple[Service, str],
) -> None:
    svc, url = service
    body = {
        "kind": "sim",
        "name": "late",
        "trigger": {"port": "sim://", "rate_hz": 2.0},
        "cameras": {"width": 376, "height": 240},
        "sim": {"supersample": 1},
    }
    headers = {"Authorization": f"Bearer {TOKEN}"}

    async def follow() -> tuple[FoxgloveClient, list[int]]:
        c = await FoxgloveClient.connect(url)
        await c.until(lambda c: "/sim/scan/horizontal" in c.topics(), 60)
        resp = svc.client.post("/rigs", json=body, headers=headers)
        assert resp.status_code == 201, resp.text
        late = {f"/late/{name}" for name in EVERY}
        await c.until(lambda c: late <= c.topics(), 60)
        ids = [ch.id for ch in c.channels.values() if ch.topic.startswith("/late/")]
        assert svc.client.delete("/rigs/late", headers=headers).status_code == 200
        await c.until(lambda c: not any(t.startswith("/late/") for t in c.topics()), 60)
        await c.close()
        return c, ids

    c, ids = run(follow())
    assert len(ids) == len(EVERY) and set(ids) <= set(c.unadvertised)
    assert "/sim/scan/horizontal" in c.topics()  # the others stay


def test_a_stalled_client_costs_another_nothing(service: tuple[Service, str]) -> None:
    """A client subscribed to the big channels that never reads loses its oldest
    messages; a second client keeps getting every new scan, in order."""
    svc, url = service

    async def both() -> tuple[FoxgloveClient, int]:
        stalled = await FoxgloveClient.connect(url)
        await stalled.until(lambda c: "/sim/points" in c.topics(), 60)
        await stalled.subscribe("/sim/points", "/sim/depth", "/sim/left/image_raw")
        reader = await FoxgloveClient.connect(url)
        await reader.until(lambda c: "/sim/scan/horizontal" in c.topics(), 60)
        await reader.subscribe("/sim/scan/horizontal")
        first = svc.client.get("/rigs/sim").json()["health"]["runtime"]["processed"]
        await reader.until(lambda c: len(c.of("/sim/scan/horizontal")) >= 15, 120)
        await reader.close()
        await stalled.ws.close()
        return reader, first

    reader, first = run(both())
    stamps = [t for topic, t, _ in reader.messages if topic == "/sim/scan/horizontal"]
    assert stamps == sorted(set(stamps))
    # the rig went on processing meanwhile (15 scans came, and as many pairs at least)
    processed = svc.client.get("/rigs/sim").json()["health"]["runtime"]["processed"]
    assert processed - first >= 14
    rig = svc.client.get("/rigs/sim").json()
    assert rig["state"] == "running", rig["reason"]


def test_a_closed_service_keeps_the_live_view_on_loopback() -> None:
    refused = r"^service\.foxglove\.host: '0\.0\.0\.0' is not a loopback"
    with pytest.raises(ValueError, match=refused):
        FoxgloveBridge(host="0.0.0.0", port=0, read_open=False)
    bridge = FoxgloveBridge(host="127.0.0.1", port=0, read_open=False)  # loopback: allowed
    try:
        assert bridge.port > 0 and bridge.url == f"ws://127.0.0.1:{bridge.port}"
    finally:
        bridge.close()


def test_serve_names_a_foxglove_port_it_cannot_listen_on(tmp_path: Path) -> None:
    import socket
    import subprocess
    import sys

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "rigsync.cli.main", "serve", "--foxglove-port", str(port)],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert proc.returncode == 2
    assert f"--host 127.0.0.1 --foxglove-port {port}: cannot listen" in proc.stderr


def test_a_config_file_sets_the_live_view() -> None:
    from rigsync.rig.config import validate_document

    doc = yaml.safe_load(CONFIG)
    doc["service"] = {"foxglove": {"port": 9000, "images": "raw", "depth": "colour"}}
    config, issues = validate_document(doc)
    assert not issues and config is not None
    assert config.service.foxglove is not None and config.service.foxglove.images == "raw"
    doc["service"] = {"foxglove": {"port": 9000, "images": "png"}}
    _, issues = validate_document(doc)
    assert [i.path for i in issues] == ["service.foxglove.images"]
    assert json.dumps(doc)  # the document itself is plain data


def test_the_layout_shows_channels_the_service_has(service: tuple[Service, str]) -> None:
    """docs/foxglove/rigsync-layout.json names only channels the sim rig has,
    and its plots' paths are fields of the health messages."""
    _, url = service
    layout = json.loads(
        (Path(__file__).parents[2] / "docs/foxglove/rigsync-layout.json").read_text()
    )
    named: set[str] = set()
    paths: list[str] = []
    for panel in layout["configById"].values():
        mode = panel.get("imageMode", {})
        named |= {mode[k] for k in ("imageTopic", "calibrationTopic") if k in mode}
        named |= set(panel.get("topics", {}))
        paths += [p["value"] for p in panel.get("paths", [])]
    named |= {p.split(".", 1)[0] for p in paths}

    async def look() -> FoxgloveClient:
        c = await FoxgloveClient.connect(url)
        await c.until(lambda c: "/sim/health" in c.topics(), 60)
        await c.subscribe("/sim/health")
        await c.until(lambda c: c.of("/sim/health"), 60)
        await c.close()
        return c

    c = run(look())
    assert named <= c.topics(), named - c.topics()
    health = c.of("/sim/health")[-1]
    for path in paths:
        value: Any = health
        for key in path.split(".", 1)[1].split("."):
            assert isinstance(value, dict) and key in value, path
            value = value[key]
        assert value is None or isinstance(value, int | float), path


def test_a_client_that_falls_behind_is_counted() -> None:
    """The server's outbox for a client that never reads fills; the SDK drops
    that client's oldest messages and says so, and the bridge counts it."""
    import websockets
    from foxglove.messages import RawImage

    bridge = FoxgloveBridge(port=0, backlog=8)
    try:
        from foxglove.channels import RawImageChannel

        big = RawImageChannel("/load/big", context=bridge.context)
        image = RawImage(
            width=2000, height=1000, encoding="mono8", step=2000, data=bytes(2_000_000)
        )

        async def stall() -> None:
            ws = await websockets.connect(
                bridge.url, subprotocols=["foxglove.sdk.v1"], max_size=None, max_queue=1
            )
            channel = None
            while channel is None:  # the bridge's /tf is advertised too, in either order
                doc = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if doc.get("op") == "advertise":
                    channel = next(
                        (c["id"] for c in doc["channels"] if c["topic"] == "/load/big"), None
                    )
            sub = {"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel}]}
            await ws.send(json.dumps(sub))
            deadline = asyncio.get_running_loop().time() + 60
            while not big.has_sinks():
                assert asyncio.get_running_loop().time() < deadline, "never subscribed"
                await asyncio.sleep(0.01)
            deadline = asyncio.get_running_loop().time() + 60
            while not bridge.overflows and asyncio.get_running_loop().time() < deadline:
                big.log(image)  # the client reads nothing meanwhile
                await asyncio.sleep(0.002)
            await ws.close()

        run(stall())
        (client, notices), *_ = bridge.overflows.items()
        assert client.startswith("127.0.0.1:") and notices >= 1
    finally:
        bridge.close()
