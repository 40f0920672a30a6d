"""A stand-in for a ROS 2 node on the rig's domain, run as its own process: a
plain DDS participant (cyclonedds) with the ROS 2 types written out here from
the message definitions, not rigsync's. Each sample's bytes are decoded twice,
by these types and by rosbags' type store, and must agree.

    python ros2_consumer.py watch NAMESPACE COUNT TIMEOUT_S
        prints one JSON line per message of scan/horizontal, left/image_raw,
        right/camera_info and depth/image_rect (COUNT of each), then "done"
    python ros2_consumer.py control NAMESPACE TIMEOUT_S REQUEST...
        publishes each JSON REQUEST on /NAMESPACE/set and prints the answer
        that comes on /NAMESPACE/set/status
    python ros2_consumer.py qos NAMESPACE TIMEOUT_S
        a reliable and a best-effort reader of left/image_raw: prints which of
        them the rig's writer serves (ROS 2's sensor-data QoS is best effort)

The domain is ``ROS_DOMAIN_ID``'s and the transport ``CYCLONEDDS_URI``'s, as
for any ROS 2 node.
"""

# no ``from __future__ import annotations``: cyclonedds reads the field types as objects
import json
import os
import sys
import threading
import time
from dataclasses import dataclass

import cyclonedds.idl.annotations as annotate
import numpy as np
from cyclonedds._clayer import ddspy_take
from cyclonedds.core import InstanceState, Listener, Policy, Qos, SampleState, ViewState
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from rosbags.typesys import Stores, get_typestore


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotate.final
class LaserScan(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header
    angle_min: float32
    angle_max: float32
    angle_increment: float32
    time_increment: float32
    scan_time: float32
    range_min: float32
    range_max: float32
    ranges: sequence[float32]
    intensities: sequence[float32]


@dataclass
@annotate.final
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
@annotate.final
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: uint32
    y_offset: uint32
    height: uint32
    width: uint32
    do_rectify: bool


@dataclass
@annotate.final
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


@dataclass
@annotate.final
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


STORE = get_typestore(Stores.ROS2_HUMBLE)
MASK = SampleState.Any | ViewState.Any | InstanceState.Any
RELIABLE = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10))
BEST_EFFORT = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
OUT = threading.Lock()


def emit(doc: dict) -> None:
    with OUT:
        print(json.dumps(doc), flush=True)


def stamp_ns(header: object) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def summary(name: str, ours: object, theirs: object) -> dict:
    """What the test asserts of one message, from the rosbags decoding, after
    checking that this script's own types read the same."""
    assert stamp_ns(ours.header) == stamp_ns(theirs.header)
    assert ours.header.frame_id == theirs.header.frame_id
    doc = {"topic": name, "stamp_ns": stamp_ns(theirs.header), "frame_id": theirs.header.frame_id}
    if isinstance(ours, LaserScan):
        ranges = np.asarray(theirs.ranges, np.float32)
        assert np.array_equal(ranges, np.asarray(ours.ranges, np.float32), equal_nan=True)
        finite = ranges[np.isfinite(ranges)]
        doc["min_range_m"] = float(finite.min()) if finite.size else None
        doc["count"] = int(ranges.size)
    elif isinstance(ours, Image):
        data = np.asarray(theirs.data, np.uint8)
        assert bytes(ours.data) == data.tobytes()
        doc.update(width=int(theirs.width), height=int(theirs.height), encoding=theirs.encoding)
        if theirs.encoding == "32FC1":
            depth = data.view(np.float32).reshape(theirs.height, theirs.width)
            h, w = depth.shape
            middle = depth[h // 2 - 8 : h // 2 + 8, w // 2 - 8 : w // 2 + 8]
            doc["middle_depth_m"] = float(np.nanmedian(middle))
    elif isinstance(ours, CameraInfo):
        assert list(ours.p) == list(theirs.p)
        doc["p"] = [float(v) for v in theirs.p]
        doc["k"] = [float(v) for v in theirs.k]
    return doc


def reader(
    participant: DomainParticipant, topic: str, kind: type, qos: Qos, on_sample
) -> DataReader:
    msgtype = kind.__idl_typename__.replace("::dds_::", "/").replace("::", "/").rstrip("_")

    def arrived(r: DataReader) -> None:
        taken = ddspy_take(r._ref, MASK, 32)
        if isinstance(taken, int):
            return
        for data, info in taken:
            if info.valid_data:
                on_sample(kind.deserialize(data), STORE.deserialize_cdr(data, msgtype))

    return DataReader(
        participant, Topic(participant, topic, kind), qos, Listener(on_data_available=arrived)
    )


def watch(ns: str, count: int, timeout_s: float) -> None:
    participant = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    wanted = {
        "scan/horizontal": (LaserScan, RELIABLE),
        "left/image_raw": (Image, BEST_EFFORT),
        "right/camera_info": (CameraInfo, RELIABLE),
        "depth/image_rect": (Image, BEST_EFFORT),
    }
    seen = dict.fromkeys(wanted, 0)
    done = threading.Event()
    readers = []
    for name, (kind, qos) in wanted.items():

        def on_sample(ours, theirs, name=name) -> None:
            if seen[name] >= count:
                return
            seen[name] += 1
            try:
                emit(summary(name, ours, theirs))
            except AssertionError as exc:  # the two decodings disagree
                emit({"topic": name, "error": f"decodings differ: {exc!r}"})
            if all(n >= count for n in seen.values()):
                done.set()

        readers.append(reader(participant, f"rt/{ns}/{name}", kind, qos, on_sample))
    emit({"ready": True})
    done.wait(timeout_s)
    emit({"done": done.is_set(), "seen": seen})


def control(ns: str, timeout_s: float, requests: list[str]) -> None:
    participant = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    answers: list[dict] = []
    came = threading.Condition()

    def on_answer(_ours, theirs) -> None:
        with came:
            answers.append(json.loads(theirs.data))
            came.notify_all()

    status = reader(participant, f"rt/{ns}/set/status", String, RELIABLE, on_answer)
    writer = DataWriter(participant, Topic(participant, f"rt/{ns}/set", String), RELIABLE)
    deadline = time.monotonic() + timeout_s
    while not writer.get_matched_subscriptions() or not status.get_matched_publications():
        if time.monotonic() > deadline:  # the rig's node never showed: say so
            emit({"error": "no rig on the domain"})
            return
        time.sleep(0.05)
    for text in requests:
        with came:
            before = len(answers)
            writer.write(String(data=text))
            left = max(0.0, deadline - time.monotonic())
            if not came.wait_for(lambda n=before: len(answers) > n, left):
                emit({"error": f"no answer to {text}"})
                return
            emit({"request": json.loads(text), "answer": answers[-1]})


def qos(ns: str, timeout_s: float) -> None:
    participant = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    incompatible = threading.Event()
    topic = Topic(participant, f"rt/{ns}/left/image_raw", Image)
    got = threading.Event()
    best = DataReader(
        participant, topic, BEST_EFFORT, Listener(on_data_available=lambda r: got.set())
    )
    strict = DataReader(
        participant,
        topic,
        RELIABLE,
        Listener(on_requested_incompatible_qos=lambda r, status: incompatible.set()),
    )
    served = got.wait(timeout_s) and incompatible.wait(timeout_s)
    emit(
        {
            "best_effort_reader_gets_images": got.is_set(),
            "reliable_reader_refused_as_incompatible": incompatible.is_set(),
            "reliable_reader_matched": len(strict.get_matched_publications()),
            "best_effort_reader_matched": len(best.get_matched_publications()),
            "both": served,
        }
    )


if __name__ == "__main__":
    mode, ns = sys.argv[1], sys.argv[2]
    if mode == "watch":
        watch(ns, int(sys.argv[3]), float(sys.argv[4]))
    elif mode == "control":
        control(ns, float(sys.argv[3]), sys.argv[4:])
    elif mode == "qos":
        qos(ns, float(sys.argv[3]))
    else:
        raise SystemExit(f"unknown mode {mode!r}")
