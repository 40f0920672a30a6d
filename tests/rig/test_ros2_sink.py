"""The ``ros2`` sink as a ROS 2 node sees it: a plain DDS participant in another
process (``ros2_consumer.py``, with the ROS 2 types written from the message
definitions and every sample also decoded by rosbags), on loopback with
multicast off, in a domain of the test's own given as ``ROS_DOMAIN_ID``."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rigsync.rig import dds
from rigsync.rig.config import load_config
from rigsync.rig.managed import ManagedRig
from rigsync.rig.ros2 import Ros2Mapping, serialize, typestore
from rigsync.rig.ros2_sink import Ros2Sink, ros2_sink

pytestmark = pytest.mark.slow  # a rig and a second DDS process

CONSUMER = Path(__file__).with_name("ros2_consumer.py")
LOOPBACK = (
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><Peers>"
    "<Peer address='127.0.0.1'/></Peers><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>"
)
W, H = 376, 240
SMALL = f"""\
rigs:
  - kind: sim
    name: sim
    cameras: {{width: {W}, height: {H}}}
    trigger: {{port: "sim://", rate_hz: 10.0}}
    sim: {{supersample: 1}}
"""
_domains = iter(range(3, 230))


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> int:
    """A DDS domain no other test of this run uses (the xdist worker's band)."""
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
    number = 3 + (worker * 37 + next(_domains)) % 225
    monkeypatch.setenv("ROS_DOMAIN_ID", str(number))
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    return number


class Consumer:
    """``ros2_consumer.py`` running: its JSON lines as they come."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(CONSUMER), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[dict[str, Any]] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))
        self.lines.put({"exited": self.proc.wait()})

    def next(self, timeout_s: float = 120.0) -> dict[str, Any]:
        try:
            doc = self.lines.get(timeout=timeout_s)
        except queue.Empty:
            pytest.fail(f"the consumer said nothing in {timeout_s:g} s")
        if "exited" in doc:
            err = self.proc.stderr.read() if self.proc.stderr else ""
            pytest.fail(f"the consumer exited ({doc['exited']}): {err}")
        return doc

    def until(self, key: str) -> list[dict[str, Any]]:
        """Every line up to the first one holding ``key`` (included)."""
        out = [self.next()]
        while key not in out[-1]:
            out.append(self.next())
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


@pytest.fixture
def consumers() -> Iterator[list[Consumer]]:
    made: list[Consumer] = []
    yield made
    for c in made:
        c.close()


class Keep:
    def __init__(self) -> None:
        self.stamps: set[int] = set()

    def write(self, result: Any) -> None:
        self.stamps.add(int(result.stamp_ns))

    def close(self) -> None:
        pass


def rig_with(tmp_path: Path, sinks: str) -> tuple[ManagedRig, Keep]:
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(SMALL + f"    sinks: {sinks}\n")
    rig = ManagedRig(load_config(cfg).rigs[0], 0)
    keep = Keep()
    rig.attach("keep", keep)
    rig.start()
    return rig, keep


def test_a_ros2_node_gets_scans_images_camera_info_and_depth(
    tmp_path: Path, domain: int, consumers: list[Consumer]
) -> None:
    watcher = Consumer("watch", "sim", "3", "120")
    consumers.append(watcher)
    assert watcher.next() == {"ready": True}
    rig, keep = rig_with(tmp_path, "[{kind: ros2}]")  # the domain from ROS_DOMAIN_ID
    try:
        lines = watcher.until("done")
        calib = rig.calibration
    finally:
        rig.stop()
        rig.close()
    assert lines[-1]["done"] is True, lines[-1]
    messages = lines[:-1]
    assert not [m for m in messages if "error" in m], messages
    by_topic: dict[str, list[dict[str, Any]]] = {}
    for m in messages:
        by_topic.setdefault(m["topic"], []).append(m)
    # every stamp is one the rig served for a pair (HTTP's X-Rigsync-Stamp-Ns)
    assert {m["stamp_ns"] for m in messages} <= keep.stamps
    for scan in by_topic["scan/horizontal"]:
        assert scan["frame_id"] == "sim_scan_horizontal"
        assert scan["min_range_m"] == pytest.approx(4.0, rel=0.08)  # the box 4 m ahead
    for image in by_topic["left/image_raw"]:
        assert (image["width"], image["height"], image["encoding"]) == (W, H, "mono8")
    for depth in by_topic["depth/image_rect"]:
        assert depth["encoding"] == "32FC1" and depth["middle_depth_m"] == pytest.approx(
            4.0, rel=0.05
        )
    assert calib is not None
    for info in by_topic["right/camera_info"]:
        p = np.reshape(info["p"], (3, 4))
        assert p[0, 3] == pytest.approx(-p[0, 0] * calib.baseline_m, rel=1e-6)  # -fx B
        assert np.reshape(info["k"], (3, 3)) == pytest.approx(calib.K2)


def test_images_go_best_effort_as_ros2_sensor_data(
    tmp_path: Path, domain: int, consumers: list[Consumer]
) -> None:
    checker = Consumer("qos", "sim", "120")
    consumers.append(checker)
    rig, _ = rig_with(tmp_path, "[{kind: ros2}]")
    try:
        (doc,) = checker.until("both")
    finally:
        rig.close()
    # a best-effort reader is served; a reliable one is refused as incompatible
    assert doc["best_effort_reader_gets_images"] and doc["reliable_reader_refused_as_incompatible"]
    assert (doc["best_effort_reader_matched"], doc["reliable_reader_matched"]) == (1, 0)


def test_control_from_ros2_is_checked_as_patch_is(
    tmp_path: Path, domain: int, consumers: list[Consumer]
) -> None:
    rig, _ = rig_with(tmp_path, "[{kind: ros2, namespace: /uav, control: true}]")
    requests = [
        {"id": 1, "matcher": {"block_size": 4}},
        {"id": 2, "matcher": {"block_size": 7}},
        {"id": 3, "camera": {"gain": "high"}},
        {"id": 4, "action": "stop"},
        {"id": 5, "action": "start"},
        {"id": 6, "warp": {}},
    ]
    asker = Consumer("control", "uav", "120", *map(json.dumps, requests))
    consumers.append(asker)
    try:
        answers = [asker.next() for _ in requests]
        state_after = rig.state
        block = rig.config.matcher.block_size
    finally:
        rig.close()
    assert not [a for a in answers if "error" in a], answers
    got = {a["request"]["id"]: a["answer"] for a in answers}
    assert got[1]["ok"] is False and got[1]["id"] == 1
    assert [p["field"] for p in got[1]["problems"]] == ["matcher.block_size"]
    assert got[2]["ok"] is True and got[2]["settings"]["matcher"]["block_size"] == 7
    assert block == 7  # applied to the rig
    assert got[3]["ok"] is False and got[3]["problems"][0]["field"] == "cameras.gain"
    assert got[4]["ok"] is True and got[4]["state"] == "stopped"
    assert got[5]["ok"] is True and state_after not in ("stopped", "failed")
    assert got[6]["ok"] is False and "expected one of action" in got[6]["error"]


def test_the_dds_types_are_the_ros2_definitions() -> None:
    """Each message the sink sends, read by its DDS type and written again,
    is the CDR rosbags wrote: the same fields, types and order as ROS 2's."""
    from rigsync.rig.ros2 import (
        CAMERA_INFO,
        COMPRESSED_IMAGE,
        DIAGNOSTICS,
        DISPARITY,
        IMAGE,
        LASER_SCAN,
        ODOMETRY,
        POINT_CLOUD,
        STRING,
        TF,
    )

    store = typestore()
    for msgtype in (
        CAMERA_INFO,
        COMPRESSED_IMAGE,
        DIAGNOSTICS,
        DISPARITY,
        IMAGE,
        LASER_SCAN,
        ODOMETRY,
        POINT_CLOUD,
        STRING,
        TF,
    ):
        kind = dds.idl_type(msgtype)
        assert kind.__idl_typename__ == dds.dds_type_name(msgtype)
        sample = _filled(store, msgtype)
        cdr = serialize(sample, msgtype)
        again = kind.deserialize(cdr).serialize()
        assert padded(again) == padded(cdr), msgtype  # the same bytes, up to the final padding
    assert dds.dds_type_name("sensor_msgs/msg/LaserScan") == "sensor_msgs::msg::dds_::LaserScan_"
    assert dds.dds_topic("/sim/scan/horizontal") == "rt/sim/scan/horizontal"


def padded(cdr: bytes) -> bytes:
    return cdr.ljust((len(cdr) + 3) & ~3, b"\0")


def _filled(store: Any, msgtype: str, depth: int = 0) -> Any:
    """A message of ``msgtype`` with every field set to something not zero."""
    _, fields = store.fielddefs[msgtype]
    values = {}
    for i, (name, (kind, detail)) in enumerate(fields):
        values[name] = _value(store, int(kind), detail, i + 1, depth)
    return store.types[msgtype](**values)


_NUMPY = {
    "float32": np.float32,
    "float64": np.float64,
    "uint8": np.uint8,
    "int8": np.int8,
    "uint16": np.uint16,
    "int16": np.int16,
    "uint32": np.uint32,
    "int32": np.int32,
    "uint64": np.uint64,
    "int64": np.int64,
}


def _value(store: Any, kind: int, detail: Any, n: int, depth: int) -> Any:
    if kind == 1:
        name, _ = detail
        if name == "string":
            return f"v{n}"
        if name == "bool":
            return True
        return float(n) + 0.5 if name.startswith("float") else n
    if kind == 2:
        return _filled(store, detail, depth + 1)
    (element_kind, element), length = detail
    count = length if kind == 3 else 3
    if int(element_kind) == 1 and element[0] in _NUMPY:
        return np.arange(1, count + 1).astype(_NUMPY[element[0]])
    return [_value(store, int(element_kind), element, n + i, depth) for i in range(count)]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"namespace": "/2uav"}, "namespace: '/2uav' is no ROS 2 namespace"),
        ({"topics": {"scan/sideways": "/x"}}, "topics: unknown scan/sideways"),
        ({"topics": {"scan/horizontal": 3}}, "topics.scan/horizontal: expected a topic name"),
        ({"qos": {"scan/horizontal": {"reliability": "sure"}}}, "qos.scan/horizontal.reliability"),
        ({"qos": {"reliable": {"depth": 0}}}, "qos.reliable.depth: expected a whole number"),
        ({"domain_id": 300}, "domain_id: expected 0..232, got 300"),
        ({"control": "yes"}, "control: expected true or false"),
        ({"nodes": 2}, "a ros2 sink takes"),
    ],
)
def test_bad_options_are_named(options: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(").replace(".", r"\.")):
        ros2_sink("sim", options)


def test_remapped_topics_reproduce_the_uav_systems_graph(monkeypatch: pytest.MonkeyPatch) -> None:
    """The UAV system's names by remapping; a topic set to false is not made."""
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    sink = Ros2Sink(
        "uav",
        namespace="/camera",
        domain_id=231,
        topics={
            "image_combine": "/camera/image_combine",
            "depth/image_rect": "/stereo/depth",
            "scan/horizontal": "/Hscan",
            "scan/vertical": "/Vscan",
            "left/image_raw": False,
        },
    )
    try:
        assert sink.ros_topic("scan/horizontal") == "/Hscan"
        assert sink.ros_topic("depth/image_rect") == "/stereo/depth"
        assert sink.ros_topic("image_combine") == "/camera/image_combine"
        assert sink.ros_topic("right/image_raw") == "/camera/right/image_raw"
        assert sink.ros_topic("/tf_static") == "/tf_static"
        assert "image_combine" in sink.mapping.topics and "points2" not in sink.mapping.topics
        assert sink.qos_of("left/image_raw") == dds.SENSOR_DATA
        assert sink.qos_of("scan/horizontal") == dds.RELIABLE
        assert sink.qos_of("/tf_static") == dds.LATCHED
    finally:
        sink.close()
    assert Ros2Mapping("uav", namespace="/").topic("odom") == "/odom"


def test_the_service_publishes_what_http_serves(
    tmp_path: Path, domain: int, consumers: list[Consumer]
) -> None:
    """``rigsync serve`` with ``sinks: [{kind: ros2}]``: a ROS 2 node on the
    domain gets the pairs that HTTP serves, with the same stamps."""
    from tests.serving import serve

    config = tmp_path / "rigs.yaml"
    config.write_text(SMALL + "    sinks: [{kind: ros2}]\n")
    watcher = Consumer("watch", "sim", "20", "120")
    consumers.append(watcher)
    assert watcher.next() == {"ready": True}
    served: set[int] = set()
    with serve(config, timeout_s=60.0) as running:
        lines = [watcher.next()]
        while "done" not in lines[-1]:
            scan = running.client.get("/rigs/sim/scans/latest")
            if scan.status_code == 200:
                served.add(int(scan.headers["X-Rigsync-Stamp-Ns"]))
            lines.append(watcher.next())
    assert lines[-1]["done"] is True, lines[-1]
    scans = [m for m in lines if m.get("topic") == "scan/horizontal"]
    assert len(scans) == 20 and not [m for m in lines if "error" in m]
    # the pairs HTTP answered with are among those the node got, stamp for stamp
    assert served & {m["stamp_ns"] for m in scans}


def test_the_rviz_config_subscribes_as_the_sink_publishes(monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/rviz/rigsync.rviz: the sim rig's topics, each with a QoS its writer serves."""
    import yaml

    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    doc = yaml.safe_load((Path(__file__).parents[2] / "docs/rviz/rigsync.rviz").read_text())
    manager = doc["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "sim_base_link"
    topics = {d["Topic"]["Value"]: d["Topic"] for d in manager["Displays"] if "Topic" in d}
    sink = Ros2Sink("sim", domain_id=230)
    try:
        shown = ("scan/horizontal", "scan/vertical", "depth/image_rect")
        names = {sink.ros_topic(n): n for n in shown}
        assert set(topics) == set(names)
        for topic, qos in topics.items():
            writer = sink.qos_of(names[topic])
            asked = qos["Reliability Policy"].lower().replace(" ", "_")
            # a best-effort writer serves only best-effort readers
            assert writer.reliability == "reliable" or asked == "best_effort", topic
    finally:
        sink.close()
