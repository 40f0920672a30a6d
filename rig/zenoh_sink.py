"""The ``zenoh`` sink: a rig's results, health and settings on Zenoh.

Keys are those of :mod:`rigsync.rig.zenoh_link`: the ROS 2 topics of the
shared mapping as CDR under ``rigsync/<rig>/<topic>`` (the message type is the
encoding's schema, ``application/cdr;sensor_msgs/msg/LaserScan``), and for a
service the whole result as one payload (:mod:`rigsync.rig.wire`) under
``rigsync/<rig>/rigsync/result``. Nothing is encoded for a key that no
subscriber matches (Zenoh tells a publisher whether one does), so a topic
nobody reads costs the rig nothing, on a radio link or not.

Per topic a rate limit (``rate_hz: {scan/horizontal: 10, rigsync/result: 5}``,
by trigger stamp, so the pairs kept are evenly spaced), and for the service's
payload the codec of its parts (``images: jpeg``, ``depth: zstd``, see
:class:`~rigsync.rig.wire.PartCodecs`).
"""

from __future__ import annotations

import json
import logging
import threading
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .ros2 import DEFAULT_TOPICS, RESULT_TOPICS, TOPIC_TYPES, Message, Ros2Mapping, serialize
from .wire import PartCodecs, encode_result
from .zenoh_link import open_session, rig_key

log = logging.getLogger(__name__)

RESULT_KEY = "rigsync/result"
HEALTH_KEY = "rigsync/health"
SETTINGS_KEY = "rigsync/settings"
#: what ``rate_hz`` may name beside the ROS topics: the service's payload
PAYLOAD_RATES = ("rigsync/result",)


class ZenohOptions(BaseModel):
    """A ``sinks: [{kind: zenoh, ...}]`` entry's options."""

    model_config = ConfigDict(extra="forbid")

    listen: list[str] = Field(default_factory=list, description="endpoints to listen on")
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to")
    zenoh_config: Path | None = Field(None, description="a Zenoh config file (JSON5)")
    topics: list[str] = Field(
        default_factory=lambda: sorted(DEFAULT_TOPICS),
        description="derived ROS 2 topics to publish beside the raw pair and camera infos",
    )
    images: Literal["raw", "png", "jpeg"] = "raw"
    depth: Literal["raw", "zstd", "off"] = "raw"
    disparity: Literal["raw", "zstd", "off"] = "raw"
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 90
    rate_hz: dict[str, Annotated[float, Field(gt=0, le=1000)]] = Field(default_factory=dict)

    def model_post_init(self, context: Any) -> None:
        unknown = set(self.topics) - set(RESULT_TOPICS)
        if unknown:
            raise ValueError(
                f"topics: unknown {', '.join(sorted(unknown))}; "
                f"expected some of {', '.join(RESULT_TOPICS)}"
            )
        names = {n for n in TOPIC_TYPES if not n.startswith("/")} | set(PAYLOAD_RATES)
        unknown = set(self.rate_hz) - names
        if unknown:
            raise ValueError(
                f"rate_hz: unknown {', '.join(sorted(unknown))}; expected a topic "
                f"({', '.join(sorted(names))})"
            )


class ZenohSink:
    """Publishes rig ``rig`` on ``session`` (one the sink opens from the
    options' endpoints when not given, closed with it)."""

    spans_runs = True  # its publishers and subscribers' matches outlive a stop

    def __init__(self, rig: str, options: ZenohOptions, session: Any = None) -> None:
        self.rig = rig
        self.options = options
        self._own = session is None
        self.session = session or open_session(
            listen=options.listen, connect=options.connect, config_file=options.zenoh_config
        )
        self.mapping = Ros2Mapping(rig, options.topics, jpeg_quality=options.jpeg_quality)
        self.codecs = PartCodecs(
            images=options.images,
            depth=options.depth,
            disparity=options.disparity,
            jpeg_quality=options.jpeg_quality,
        )
        self._publishers: dict[str, Any] = {}
        self._last_ns: dict[str, int] = {}
        self._lock = threading.Lock()
        self.published: dict[str, int] = {}
        self.sent_bytes: dict[str, int] = {}
        # declared now, so a subscriber that comes first is matched at once
        for name in (RESULT_KEY, HEALTH_KEY, SETTINGS_KEY, *self._topics()):
            self._publisher(name)

    def _topics(self) -> list[str]:
        raw = [f"{s}/{k}" for s in ("left", "right") for k in ("image_raw", "camera_info")]
        return [*raw, *sorted(self.mapping.topics), "tf_static", "odom", "tf"]

    # -- publishing ---------------------------------------------------------------------
    def _publisher(self, name: str) -> Any:
        pub = self._publishers.get(name)
        if pub is None:
            import zenoh

            kind = TOPIC_TYPES.get(name) or TOPIC_TYPES.get(f"/{name}")
            encoding = (
                zenoh.Encoding.APPLICATION_CDR.with_schema(kind)
                if kind is not None
                else zenoh.Encoding.APPLICATION_JSON
                if name in (HEALTH_KEY, SETTINGS_KEY)
                else zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("rigsync/result")
            )
            pub = self._publishers[name] = self.session.declare_publisher(
                rig_key(self.rig, name), encoding=encoding
            )
        return pub

    def wanted(self, name: str, stamp_ns: int | None = None) -> bool:
        """Whether anyone reads ``name`` and its rate limit lets pair
        ``stamp_ns`` through (which then counts as sent)."""
        if not self._publisher(name).matching_status.matching:
            return False
        hz = self.options.rate_hz.get(name)
        if hz is None or stamp_ns is None:
            return True
        last = self._last_ns.get(name)
        # a little slack, so 10 Hz of a 10 Hz trigger with jitter keeps every pair
        if last is not None and stamp_ns - last < 0.9e9 / hz:
            return False
        self._last_ns[name] = stamp_ns
        return True

    def _put(self, name: str, payload: bytes) -> None:
        self._publisher(name).put(payload)
        self.published[name] = self.published.get(name, 0) + 1
        self.sent_bytes[name] = self.sent_bytes.get(name, 0) + len(payload)

    def _publish(self, message: Message) -> None:
        name = message.topic.removeprefix(self.mapping.topic(""))
        self._put(name.lstrip("/"), serialize(message.msg, message.msgtype))

    # -- what the rig hands its sinks --------------------------------------------------
    def write(self, result: Any) -> None:
        stamp = int(result.stamp_ns)
        with self._lock:
            if self.wanted(RESULT_KEY, stamp):
                self._put(RESULT_KEY, encode_result(result, self.codecs))
            if self.wanted("tf_static"):
                calib = result.calibration
                baseline = float(calib.baseline_m) if calib is not None else None
                self._publish(self.mapping.tf_static(baseline, stamp))
            for message in self.mapping.result_messages(
                result, lambda name: self.wanted(name, stamp)
            ):
                self._publish(message)

    def write_health(self, health: dict[str, Any]) -> None:
        with self._lock:
            self._put(HEALTH_KEY, json.dumps(health, default=str).encode())

    def write_settings(self, settings: dict[str, Any]) -> None:
        with self._lock:
            self._put(SETTINGS_KEY, json.dumps(settings, default=str).encode())

    def write_odometry(self, pose: Any) -> None:
        with self._lock:
            if self.wanted("odom"):
                self._publish(self.mapping.odometry(pose))
            if self.wanted("tf"):
                self._publish(self.mapping.odometry_tf(pose))

    def books(self) -> dict[str, Any]:
        """Messages and bytes sent per key since the sink opened."""
        return {"published": dict(self.published), "bytes": dict(self.sent_bytes)}

    def close(self) -> None:
        with self._lock:
            for pub in self._publishers.values():
                try:
                    pub.undeclare()
                except Exception as exc:  # a session closed under it: nothing left to undo
                    log.debug("rig %s: zenoh publisher: %s", self.rig, exc)
            self._publishers = {}
            if self._own:
                self.session.close()


def parse_options(options: dict[str, Any]) -> ZenohOptions:
    """``options`` as :class:`ZenohOptions`, or ``ValueError`` naming each field."""
    try:
        return ZenohOptions.model_validate(options)
    except ValidationError as exc:
        raise ValueError(
            "; ".join(
                f"{'.'.join(map(str, e['loc'])) or 'options'}: "
                f"{e['msg'].removeprefix('Value error, ')}"
                for e in exc.errors()
            )
        ) from None


def zenoh_sink(rig: str, options: dict[str, Any]) -> ZenohSink:
    """The factory of ``sinks: [{kind: zenoh, listen: [tcp/127.0.0.1:7448]}]``
    in a service's config: the rig's results on Zenoh beside HTTP (``rigsync
    agent`` gives every rig one on its own session)."""
    return ZenohSink(rig, parse_options(options))
