"""ROS 2 on the wire without a ROS install: DDS through cyclonedds, the Python
binding of the Cyclone DDS that ROS 2 ships as rmw_cyclonedds.

What a ROS 2 node puts on DDS, and so what this module does (ROS 2's DDS
mapping, as rmw_cyclonedds and rmw_fastrtps implement it):

- ROS topic ``/sim/scan/horizontal`` is DDS topic ``rt/sim/scan/horizontal``;
- type ``sensor_msgs/msg/LaserScan`` is DDS type
  ``sensor_msgs::msg::dds_::LaserScan_``, a final struct in plain CDR (XCDR1,
  little endian, the encapsulation header ``00 01 00 00``).

The DDS types are made from rosbags' type store (the ROS 2 message
definitions, :func:`rigsync.rig.ros2.typestore`), field by field, so that
endpoints match ROS 2's by name and shape. Samples are serialised by rosbags
(the bytes a ROS 2 node sends, and the recorder writes) and handed to the
writer as they are: one serialisation for MCAP, DDS and Foxglove.

QoS follows ROS 2's profiles: :data:`SENSOR_DATA` (best effort, keep last 5)
for images and clouds, :data:`RELIABLE` (reliable, keep last 10) for scans,
camera infos, diagnostics and the rest, :data:`LATCHED` (reliable, transient
local, keep last 1) for ``/tf_static`` and what a late subscriber must still
get. A best-effort writer serves only best-effort readers; a reliable one
serves both.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

from .ros2 import serialize, typestore

Reliability = Literal["reliable", "best_effort"]
Durability = Literal["volatile", "transient_local"]


@dataclass(frozen=True)
class Qos:
    """A topic's QoS, as ROS 2 names its policies."""

    reliability: Reliability = "reliable"
    durability: Durability = "volatile"
    depth: int = 10  # history: keep last ``depth``

    def policies(self) -> Any:
        from cyclonedds.core import Policy
        from cyclonedds.core import Qos as DdsQos
        from cyclonedds.util import duration

        return DdsQos(
            Policy.Reliability.Reliable(duration(seconds=1))
            if self.reliability == "reliable"
            else Policy.Reliability.BestEffort,
            Policy.Durability.TransientLocal
            if self.durability == "transient_local"
            else Policy.Durability.Volatile,
            Policy.History.KeepLast(self.depth),
        )


SENSOR_DATA = Qos("best_effort", "volatile", 5)  # rclcpp's SensorDataQoS
RELIABLE = Qos("reliable", "volatile", 10)  # ROS 2's default
LATCHED = Qos("reliable", "transient_local", 1)  # /tf_static's


def dds_topic(ros_topic: str) -> str:
    """``/sim/scan/horizontal`` -> ``rt/sim/scan/horizontal``."""
    return "rt/" + ros_topic.lstrip("/")


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/LaserScan`` -> ``sensor_msgs::msg::dds_::LaserScan_``."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


_BASE = {  # ROS 2 primitive -> cyclonedds' IDL annotation name (ROS 2's IDL mapping)
    "bool": "bool",
    "byte": "byte",  # octet
    "char": "uint8",
    "int8": "int8",
    "uint8": "uint8",
    "int16": "int16",
    "uint16": "uint16",
    "int32": "int32",
    "uint32": "uint32",
    "int64": "int64",
    "uint64": "uint64",
    "float32": "float32",
    "float64": "float64",
}


@cache
def idl_type(msgtype: str) -> type:
    """The cyclonedds struct of a ROS 2 message type (and, by the way, those
    of the types it holds): final, named as ROS 2 names it on DDS."""
    import cyclonedds.idl.annotations as annotate
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl import types as t

    array: Any = t.array  # cyclonedds' generics, to a type checker plain classes
    sequence: Any = t.sequence
    bounded_str: Any = t.bounded_str

    def field_type(node: tuple[Any, Any]) -> Any:
        kind, detail = node
        kind = int(kind)
        if kind == 1:  # BASE: (name, string bound)
            name, bound = detail
            if name in ("string", "wstring"):
                return bounded_str[bound] if bound else str
            if name == "bool":
                return bool
            return getattr(t, _BASE[name])
        if kind == 2:  # NAME: a nested message
            return idl_type(str(detail))
        if kind == 3:  # ARRAY: (element, length)
            element, length = detail
            return array[field_type(element), int(length)]
        if kind == 4:  # SEQUENCE: (element, bound)
            element, bound = detail
            inner = field_type(element)
            return sequence[inner, int(bound)] if bound else sequence[inner]
        raise ValueError(f"{msgtype}: field kind {kind} has no DDS type")

    _consts, fields = typestore().fielddefs[msgtype]
    if not fields:  # an empty ROS message is a struct with one octet on the wire
        fields = [("structure_needs_at_least_one_member", (1, ("uint8", 0)))]
    name = dds_type_name(msgtype)
    made = make_idl_struct(
        name.replace("::", "_"), name, {field: field_type(node) for field, node in fields}
    )
    return annotate.final(made)


def participant_config() -> str | None:
    """``CYCLONEDDS_URI`` as the process has it (Cyclone reads it itself)."""
    return os.environ.get("CYCLONEDDS_URI")


def domain_from_env() -> int:
    """``ROS_DOMAIN_ID`` as ROS 2 takes it (0 when unset)."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID: expected 0..232, got {text!r}") from None
    if not 0 <= value <= 232:
        raise ValueError(f"ROS_DOMAIN_ID: expected 0..232, got {value}")
    return value


class DdsNode:
    """One DDS participant: writers and readers of ROS 2 topics by their ROS
    names. ``publish`` takes rosbags messages (or CDR bytes) and writes them
    as they are serialised, never re-encoding them."""

    def __init__(self, domain_id: int) -> None:
        from cyclonedds.domain import DomainParticipant

        self.domain_id = domain_id
        self._participant = DomainParticipant(domain_id)
        self._topics: dict[str, Any] = {}
        self._writers: dict[str, tuple[Any, str]] = {}
        self._readers_of: dict[str, int] = {}  # matched readers by topic, as Cyclone says
        self._readers: list[Any] = []
        self._lock = threading.Lock()
        self.closed = False

    def _topic(self, ros_topic: str, msgtype: str) -> Any:
        from cyclonedds.topic import Topic

        topic = self._topics.get(ros_topic)
        if topic is None:
            topic = self._topics[ros_topic] = Topic(
                self._participant, dds_topic(ros_topic), idl_type(msgtype)
            )
        return topic

    def writer(self, ros_topic: str, msgtype: str, qos: Qos) -> Any:
        """The writer of ``ros_topic`` (made on first use with ``qos``)."""
        from cyclonedds.core import Listener
        from cyclonedds.pub import DataWriter

        with self._lock:
            known = self._writers.get(ros_topic)
            if known is not None:
                if known[1] != msgtype:
                    raise ValueError(
                        f"topic {ros_topic}: published as {known[1]}, now asked for {msgtype}"
                    )
                return known[0]
            listener = Listener(on_publication_matched=self._matched_by(ros_topic))
            writer = DataWriter(
                self._participant, self._topic(ros_topic, msgtype), qos.policies(), listener
            )
            self._writers[ros_topic] = (writer, msgtype)
            return writer

    def _matched_by(self, ros_topic: str) -> Callable[[Any, Any], None]:
        def matched(_writer: Any, status: Any) -> None:
            self._readers_of[ros_topic] = int(status.current_count)

        return matched

    def has_readers(self, ros_topic: str) -> bool:
        """Whether a reader (of a QoS the writer serves) takes ``ros_topic`` now:
        a topic nobody subscribes to need not be made at all."""
        return self._readers_of.get(ros_topic, 0) > 0

    def publish(
        self, ros_topic: str, msgtype: str, msg: Any, qos: Qos, stamp_ns: int | None = None
    ) -> None:
        """Write ``msg`` (a rosbags message, or its CDR bytes) on ``ros_topic``;
        its DDS source timestamp is the time of writing, as a ROS 2 publisher's
        is, unless ``stamp_ns`` is given."""
        from cyclonedds._clayer import ddspy_write, ddspy_write_ts

        writer = self.writer(ros_topic, msgtype, qos)
        data = msg if isinstance(msg, bytes | bytearray) else serialize(msg, msgtype)
        data = bytes(data).ljust((len(data) + 3) & ~3, b"\0")  # as cyclonedds pads its own
        ret = (
            ddspy_write(writer._ref, data)
            if stamp_ns is None
            else ddspy_write_ts(writer._ref, data, int(stamp_ns))
        )
        if ret < 0:
            from cyclonedds.core import DDSException

            raise DDSException(ret, f"writing {ros_topic}")

    def subscribe(
        self,
        ros_topic: str,
        msgtype: str,
        qos: Qos,
        on_message: Callable[[Any, int], None],
        *,
        raw: bool = False,
    ) -> None:
        """Call ``on_message(message, sent_ns)`` with each ``ros_topic``
        message (a rosbags message decoded from the bytes that came, or with
        ``raw`` the CDR bytes themselves) and its DDS source timestamp, on a
        thread of Cyclone's."""
        from cyclonedds._clayer import ddspy_take
        from cyclonedds.core import InstanceState, Listener, SampleState, ViewState
        from cyclonedds.sub import DataReader

        store = typestore()
        mask = SampleState.Any | ViewState.Any | InstanceState.Any

        def arrived(reader: Any) -> None:
            taken = ddspy_take(reader._ref, mask, 16)
            if isinstance(taken, int):  # an error code
                return
            for data, info in taken:
                if info.valid_data:  # not a writer that left
                    msg = data if raw else store.deserialize_cdr(data, msgtype)
                    on_message(msg, info.source_timestamp)

        listener = Listener(on_data_available=arrived)
        with self._lock:
            reader = DataReader(
                self._participant, self._topic(ros_topic, msgtype), qos.policies(), listener
            )
            self._readers.append(reader)

    def close(self) -> None:
        """Leave the domain: the participant and everything it made go."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            entities = [
                *self._readers,
                *(w for w, _ in self._writers.values()),
                *self._topics.values(),
                self._participant,
            ]
            self._writers.clear()
            self._readers.clear()
            self._topics.clear()
        for entity in entities:  # children first; each deleted once (cyclonedds' own book)
            entity.__del__()
