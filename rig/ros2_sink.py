"""The ``ros2`` sink: a rig's results as ROS 2 topics over DDS, as a camera
driver node publishes them, with no ROS install (:mod:`rigsync.rig.dds`).

The topics and messages are the recorder's (:mod:`rigsync.rig.ros2`, one
mapping for both): ``/<ns>/left/image_raw`` ... ``/<ns>/scan/vertical``,
``/tf_static`` (latched), ``/diagnostics``, ``/<ns>/odom`` and ``/tf`` while
odometry runs, ``/<ns>/rigsync/settings``. ``<ns>`` is ``namespace``
(default: the rig's name as a ROS 2 namespace).

``topics`` remaps or leaves out: ``{scan/horizontal: /Hscan,
left/image_raw: false}``; a topic that is off by default (``points2``,
``left/image_raw/compressed``, ``right/image_raw/compressed``,
``image_combine``) is published once it is named (``true``: under its own
name). ``qos`` sets a topic's QoS, ``{scan/horizontal: {reliability:
best_effort, depth: 5}}``; ``sensor_data`` and ``reliable`` name the two
defaults for every topic of their kind.

``control: true`` lets ROS 2 run the rig: a JSON request in std_msgs/String
on ``/<ns>/set`` (start, stop, camera, trigger, matcher and scan settings,
each checked as ``PATCH`` checks it), answered on ``/<ns>/set/status``.
Plain DDS has no authentication: anyone on the domain may then change the
rig (see ``docs/ros2.md``).

The node outlives stops and starts of its rig (``spans_runs``): it stays on
the graph, says ``stopped`` on ``/diagnostics``, and takes a ``start``.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from .dds import LATCHED, RELIABLE, SENSOR_DATA, DdsNode, Qos, domain_from_env
from .ros2 import (
    COMPRESSED_IMAGE,
    DEFAULT_TOPICS,
    IMAGE,
    POINT_CLOUD,
    RESULT_TOPICS,
    STRING,
    TOPIC_TYPES,
    Message,
    Ros2Mapping,
)

log = logging.getLogger(__name__)

#: every topic the sink may publish, by its name under the namespace (or its
#: absolute name for the global ones)
ALWAYS = (
    "left/image_raw",
    "right/image_raw",
    "left/camera_info",
    "right/camera_info",
    "odom",
    "rigsync/settings",
    "/tf",
    "/tf_static",
    "/diagnostics",
)
TOPICS = (*ALWAYS, *RESULT_TOPICS)
SENSOR_TYPES = (IMAGE, COMPRESSED_IMAGE, POINT_CLOUD)  # sensor-data QoS by default
CONTROL_TOPIC, STATUS_TOPIC = "set", "set/status"


def _qos(name: str, value: Any) -> Qos:
    if not isinstance(value, Mapping):
        raise ValueError(f"qos.{name}: expected a mapping of reliability, durability, depth")
    unknown = set(value) - {"reliability", "durability", "depth"}
    if unknown:
        raise ValueError(
            f"qos.{name}: unknown {', '.join(sorted(unknown))}; "
            "expected reliability, durability, depth"
        )
    reliability = value.get("reliability", "reliable")
    durability = value.get("durability", "volatile")
    depth = value.get("depth", 10)
    if reliability not in ("reliable", "best_effort"):
        raise ValueError(
            f"qos.{name}.reliability: expected reliable or best_effort, got {reliability!r}"
        )
    if durability not in ("volatile", "transient_local"):
        raise ValueError(
            f"qos.{name}.durability: expected volatile or transient_local, got {durability!r}"
        )
    if not isinstance(depth, int) or isinstance(depth, bool) or not 1 <= depth <= 1000:
        raise ValueError(f"qos.{name}.depth: expected a whole number 1..1000, got {depth!r}")
    return Qos(reliability, durability, depth)


class Ros2Sink:
    """Publishes rig ``rig``'s results on DDS domain ``domain_id`` (default
    ``ROS_DOMAIN_ID``, else 0)."""

    spans_runs = True  # one node over the rig's stops and starts

    def __init__(
        self,
        rig: str,
        *,
        namespace: str | None = None,
        domain_id: int | None = None,
        topics: Mapping[str, str | bool] | None = None,
        qos: Mapping[str, Mapping[str, Any]] | None = None,
        control: bool = False,
        jpeg_quality: int = 90,
    ) -> None:
        remap = dict(topics or {})
        unknown = set(remap) - set(TOPICS)
        if unknown:
            raise ValueError(
                f"topics: unknown {', '.join(sorted(unknown))}; expected some of "
                + ", ".join(TOPICS)
            )
        for name, value in remap.items():
            if not isinstance(value, bool | str) or (isinstance(value, str) and not value):
                raise ValueError(
                    f"topics.{name}: expected a topic name, true or false, got {value!r}"
                )
        derived = {t for t in DEFAULT_TOPICS if remap.get(t, True) is not False}
        derived |= {t for t in RESULT_TOPICS if t in remap and remap[t] is not False}
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality: expected 1..100, got {jpeg_quality!r}")
        self.mapping = Ros2Mapping(rig, derived, namespace=namespace, jpeg_quality=jpeg_quality)
        self.rig = rig
        self.prefix = self.mapping.topic("")
        self._remap = remap
        given_qos = dict(qos or {})
        defaults = {
            "sensor_data": _qos("sensor_data", given_qos.pop("sensor_data"))
            if "sensor_data" in given_qos
            else SENSOR_DATA,
            "reliable": _qos("reliable", given_qos.pop("reliable"))
            if "reliable" in given_qos
            else RELIABLE,
        }
        unknown = set(given_qos) - set(TOPICS)
        if unknown:
            raise ValueError(
                f"qos: unknown {', '.join(sorted(unknown))}; expected sensor_data, reliable or "
                "a topic's name"
            )
        self._defaults = defaults
        self._qos = {name: _qos(name, value) for name, value in given_qos.items()}
        self.domain_id = domain_from_env() if domain_id is None else int(domain_id)
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id: expected 0..232, got {self.domain_id}")
        self.control_enabled = bool(control)
        self._control: Callable[[dict[str, Any]], dict[str, Any]] | None = None
        self._node = DdsNode(self.domain_id)
        self._baseline: float | object | None = _UNSENT
        self._lock = threading.Lock()
        self.published = 0
        for name in self._enabled():  # every writer now, so subscribers find them
            self._node.writer(self.ros_topic(name), TOPIC_TYPES[name], self.qos_of(name))
        if self.control_enabled:  # the answers' writer first: a client sees both at once
            self._node.writer(self.ros_topic(STATUS_TOPIC), STRING, RELIABLE)
            self._node.subscribe(self.ros_topic(CONTROL_TOPIC), STRING, RELIABLE, self._on_request)

    # -- names and QoS -----------------------------------------------------------------
    def _name(self, topic: str) -> str:
        """A mapping topic's name as the sink's keys know it."""
        return topic[len(self.prefix) :] if topic.startswith(self.prefix) else topic

    def ros_topic(self, name: str) -> str:
        """The ROS topic that ``name`` (``scan/horizontal``, ``/tf``) goes out on."""
        target = self._remap.get(name, True)
        if isinstance(target, str):
            return target if target.startswith("/") else self.mapping.topic(target)
        return name if name.startswith("/") else self.mapping.topic(name)

    def _enabled(self) -> list[str]:
        """The topics this sink publishes, by their names under the namespace."""
        optional = set(RESULT_TOPICS) - set(self.mapping.topics)
        return [n for n in TOPICS if n not in optional and self._remap.get(n, True) is not False]

    def qos_of(self, name: str) -> Qos:
        if name in self._qos:
            return self._qos[name]
        if name in ("/tf_static", "rigsync/settings"):
            return LATCHED  # a late subscriber still gets them
        sensor = TOPIC_TYPES[name] in SENSOR_TYPES
        return self._defaults["sensor_data" if sensor else "reliable"]

    def _wanted(self, name: str) -> bool:
        """Whether a result topic is enabled and someone takes it: one nobody
        subscribes to is not made (its JPEG not encoded, its image not copied)."""
        return self._remap.get(name, True) is not False and self._node.has_readers(
            self.ros_topic(name)
        )

    def _publish(self, message: Message) -> None:
        name = self._name(message.topic)
        if self._remap.get(name, True) is False:
            return
        self._node.publish(self.ros_topic(name), message.msgtype, message.msg, self.qos_of(name))
        self.published += 1

    # -- what the rig hands its sinks ----------------------------------------------------
    def write(self, result: Any) -> None:
        with self._lock:
            baseline = _baseline(result)
            if baseline != self._baseline:  # the frames, latched, again when they change
                self._baseline = baseline
                self._publish(self.mapping.tf_static(baseline, int(result.stamp_ns)))
            for message in self.mapping.result_messages(result, self._wanted):
                self._publish(message)

    def write_settings(self, settings: dict[str, Any]) -> None:
        with self._lock:
            at = settings.get("at_ns")
            stamp = at if isinstance(at, int) and not isinstance(at, bool) else time.time_ns()
            self._publish(self.mapping.settings_message(settings, stamp))

    def write_health(self, health: dict[str, Any]) -> None:
        with self._lock:
            books = {"published": self.published}
            stamp = time.time_ns()
            self._publish(self.mapping.diagnostics(health, stamp, books, "publisher"))

    def write_odometry(self, pose: Any) -> None:
        with self._lock:
            self._publish(self.mapping.odometry(pose))
            self._publish(self.mapping.odometry_tf(pose))

    def attach_control(self, control: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
        """The rig's own handler of a change asked for (the rig gives it)."""
        self._control = control

    def close(self) -> None:
        self._node.close()

    # -- control -------------------------------------------------------------------------
    def _on_request(self, msg: Any, _sent_ns: int = 0) -> None:
        """A request on ``/<ns>/set``: applied by the rig's handler, answered on
        ``/<ns>/set/status`` (JSON: ``ok``, ``error``, ``problems`` naming each
        field, and what the request's ``id`` was)."""
        try:
            request = json.loads(msg.data)
        except ValueError as exc:
            answer: dict[str, Any] = {"ok": False, "error": f"not JSON: {exc}", "problems": []}
        else:
            if not isinstance(request, dict):
                answer = {"ok": False, "error": "expected a JSON object", "problems": []}
            elif self._control is None:
                answer = {"ok": False, "error": "the rig takes no requests yet", "problems": []}
            else:
                answer = self._control(request)
            if isinstance(request, dict) and "id" in request:
                answer = {"id": request["id"], **answer}
        text = json.dumps(answer, default=str, sort_keys=True)
        self._node.publish(
            self.ros_topic(STATUS_TOPIC),
            STRING,
            self.mapping.string(text),
            RELIABLE,
        )


_UNSENT = object()


def _baseline(result: Any) -> float | None:
    calib = getattr(result, "calibration", None)
    return float(calib.baseline_m) if calib is not None else None


def ros2_sink(rig: str, options: dict[str, Any]) -> Ros2Sink:
    """The factory of ``sinks: [{kind: ros2, namespace: /uav, domain_id: 0,
    topics: {scan/horizontal: /Hscan}, qos: {...}, control: false}]``."""
    known = {"namespace", "domain_id", "topics", "qos", "control", "jpeg_quality"}
    unknown = set(options) - known
    if unknown:
        raise ValueError(
            f"a ros2 sink takes {', '.join(sorted(known))}; got {', '.join(sorted(unknown))}"
        )
    namespace = options.get("namespace")
    if namespace is not None and not isinstance(namespace, str):
        raise ValueError(f"namespace: expected a ROS 2 namespace such as /uav, got {namespace!r}")
    domain = options.get("domain_id")
    if domain is not None and (not isinstance(domain, int) or isinstance(domain, bool)):
        raise ValueError(f"domain_id: expected a whole number 0..232, got {domain!r}")
    topics = options.get("topics")
    if topics is not None and not isinstance(topics, Mapping):
        raise ValueError(
            f"topics: expected a mapping of topic: name, true or false, got {topics!r}"
        )
    qos = options.get("qos")
    if qos is not None and not isinstance(qos, Mapping):
        raise ValueError(f"qos: expected a mapping of topic: QoS, got {qos!r}")
    control = options.get("control", False)
    if not isinstance(control, bool):
        raise ValueError(f"control: expected true or false, got {control!r}")
    quality = options.get("jpeg_quality", 90)
    if not isinstance(quality, int) or isinstance(quality, bool):
        raise ValueError(f"jpeg_quality: expected a whole number 1..100, got {quality!r}")
    return Ros2Sink(
        rig,
        namespace=namespace,
        domain_id=domain,
        topics=topics,
        qos=qos,
        control=control,
        jpeg_quality=quality,
    )
