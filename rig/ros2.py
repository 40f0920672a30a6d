"""A rig's results as ROS 2 messages: the one topic and message mapping that
the MCAP recorder writes (and a DDS publisher or a Foxglove channel carries).

Messages are built with rosbags' type store, an implementation of the ROS 2
message definitions independent of ours: it gives each type's ``ros2msg``
schema text and serialises to CDR exactly as a ROS 2 node does, so
``ros2 bag``, Foxglove and rosbags read what rigsync writes.

Topics of a rig ``<rig>`` (its name as a ROS 2 namespace, :func:`ros_namespace`:
``uav-front`` is ``/uav_front/...``; every stamp is the trigger's wall-clock
time, the one served as ``X-Rigsync-Stamp-Ns``; both images of a pair carry
it):

==============================  =======================================
``/<rig>/left/image_raw``       sensor_msgs/Image, mono8 or bgr8 (raw, lossless)
``/<rig>/right/image_raw``      sensor_msgs/Image
``/<rig>/left/camera_info``     sensor_msgs/CameraInfo (K, D, R, P in force)
``/<rig>/right/camera_info``    sensor_msgs/CameraInfo (``P[3]`` = -fx B)
``/<rig>/depth/image_rect``     sensor_msgs/Image, 32FC1 metres, NaN no data
``/<rig>/disparity``            stereo_msgs/DisparityImage
``/<rig>/scan/horizontal``      sensor_msgs/LaserScan
``/<rig>/scan/vertical``        sensor_msgs/LaserScan
``/<rig>/points2``              sensor_msgs/PointCloud2 (only when asked for)
``/<rig>/odom``                 nav_msgs/Odometry, while odometry runs
``/<rig>/rigsync/settings``     std_msgs/String, the settings in force (JSON)
``/diagnostics``                diagnostic_msgs/DiagnosticArray, once a second
``/tf_static``                  tf2_msgs/TFMessage, the rig's frames
``/tf``                         tf2_msgs/TFMessage, ``<rig>_odom`` -> base, with odom
==============================  =======================================

Frames (REP 103/105): ``<rig>_base_link`` (x forward, y left, z up) at the
left camera; ``<rig>_left_optical_frame`` and ``<rig>_right_optical_frame``
(x right, y down, z forward: the rectified views, the right one ``B`` along
x); the scans' frames ``<rig>_scan_horizontal`` (the base's orientation) and
``<rig>_scan_vertical`` (turned 90 degrees about x: its angles sweep from
low to high, as the vertical scan's rays do).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

#: the derived topics a recording or publisher may leave out (``--topics``),
#: by their name under ``/<rig>/``; the raw pairs and camera infos always go
RESULT_TOPICS: tuple[str, ...] = (
    "depth/image_rect",
    "disparity",
    "scan/horizontal",
    "scan/vertical",
    "points2",
    "left/image_raw/compressed",
    "right/image_raw/compressed",
    "image_combine",
)
#: what is written unless topics are named: the depth, disparity and scans
DEFAULT_TOPICS: frozenset[str] = frozenset(
    {"depth/image_rect", "disparity", "scan/horizontal", "scan/vertical"}
)

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
DISPARITY = "stereo_msgs/msg/DisparityImage"
POINT_CLOUD = "sensor_msgs/msg/PointCloud2"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
STRING = "std_msgs/msg/String"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
TF = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"

#: the message type of each topic, by its name under the rig's namespace (or
#: its absolute name for the global ones)
TOPIC_TYPES: dict[str, str] = {
    "left/image_raw": IMAGE,
    "right/image_raw": IMAGE,
    "left/camera_info": CAMERA_INFO,
    "right/camera_info": CAMERA_INFO,
    "left/image_raw/compressed": COMPRESSED_IMAGE,
    "right/image_raw/compressed": COMPRESSED_IMAGE,
    "image_combine": IMAGE,
    "depth/image_rect": IMAGE,
    "disparity": DISPARITY,
    "scan/horizontal": LASER_SCAN,
    "scan/vertical": LASER_SCAN,
    "points2": POINT_CLOUD,
    "odom": ODOMETRY,
    "rigsync/settings": STRING,
    "/tf": TF,
    "/tf_static": TF,
    "/diagnostics": DIAGNOSTICS,
}

#: ROS's DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@cache
def typestore() -> Any:
    """rosbags' store of the ROS 2 Humble message types (Jazzy's are the same
    for every type used here)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@cache
def schema_text(msgtype: str) -> str:
    """The ``ros2msg`` schema of ``msgtype``: its definition followed by those
    of the types it uses, as ``ros2 bag record`` writes it."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


def serialize(msg: Any, msgtype: str) -> bytes:
    """CDR bytes (little endian, with the encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


@dataclass(frozen=True)
class Message:
    """One message to write: its topic, type, the object and its stamp (ns)."""

    topic: str
    msgtype: str
    msg: Any
    stamp_ns: int


def ros_namespace(rig: str) -> str:
    """The rig's name as a ROS 2 topic namespace: ROS 2 names take letters,
    digits and underscores, not starting with a digit, so ``uav-front`` is
    ``uav_front`` and ``2cams`` is ``rig_2cams``."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", rig)
    return f"rig_{name}" if not name or name[0].isdigit() else name


_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def checked_namespace(namespace: str) -> str:
    """A ROS 2 namespace as given (``/uav``, ``uav/front``; ``/`` for none),
    without its slashes at the ends; ValueError naming what is wrong."""
    parts = [p for p in namespace.strip("/").split("/") if p] if namespace.strip("/") else []
    for part in parts:
        if not _NAME.fullmatch(part) or "__" in part:
            raise ValueError(
                f"namespace: {namespace!r} is no ROS 2 namespace; expected names of letters, "
                "digits and single underscores, each starting with a letter, joined by /"
            )
    return "/".join(parts)


def frames(rig: str) -> dict[str, str]:
    return {
        "base": f"{rig}_base_link",
        "left": f"{rig}_left_optical_frame",
        "right": f"{rig}_right_optical_frame",
        "scan_horizontal": f"{rig}_scan_horizontal",
        "scan_vertical": f"{rig}_scan_vertical",
    }


class Ros2Mapping:
    """Turns what a rig hands its sinks (results, settings, health) into ROS 2
    messages of rig ``rig``; ``topics`` are the derived topics to make (see
    :data:`RESULT_TOPICS`)."""

    def __init__(
        self,
        rig: str,
        topics: Iterable[str] = DEFAULT_TOPICS,
        *,
        namespace: str | None = None,
        jpeg_quality: int = 90,
    ) -> None:
        wanted = set(topics)
        unknown = wanted - set(RESULT_TOPICS)
        if unknown:
            raise ValueError(
                f"topics: unknown {', '.join(sorted(unknown))}; "
                f"expected some of {', '.join(RESULT_TOPICS)}"
            )
        self.rig = rig
        self.namespace = ros_namespace(rig) if namespace is None else checked_namespace(namespace)
        self.jpeg_quality = jpeg_quality
        self.topics = frozenset(wanted)
        self.frames = frames(rig)
        self._types = typestore().types
        self._tf_baseline: float | None = None

    def topic(self, name: str) -> str:
        return f"/{self.namespace}/{name}" if self.namespace else f"/{name}"

    # -- pieces ------------------------------------------------------------------------
    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        t = self._types
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
        )

    def image(self, array: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
        """sensor_msgs/Image of a mono8, bgr8 or 32FC1 array."""
        a = np.ascontiguousarray(array)
        if a.dtype == np.uint8 and a.ndim == 2:
            encoding, channels = "mono8", 1
        elif a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
            encoding, channels = "bgr8", 3
        elif a.dtype == np.float32 and a.ndim == 2:
            encoding, channels = "32FC1", 1
        else:
            raise ValueError(f"image: no ROS encoding for {a.dtype} {a.shape}")
        h, w = a.shape[:2]
        return self._types[IMAGE](
            header=self._header(stamp_ns, frame_id),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=w * channels * a.dtype.itemsize,
            data=a.view(np.uint8).reshape(-1),
        )

    def compressed(self, array: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
        """sensor_msgs/CompressedImage: JPEG, with the format string of ROS's
        image_transport (``mono8; jpeg compressed mono8``)."""
        import cv2

        encoding = "mono8" if array.ndim == 2 else "bgr8"
        ok, jpeg = cv2.imencode(".jpg", array, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"image: {array.dtype} {array.shape} does not encode as JPEG")
        return self._types[COMPRESSED_IMAGE](
            header=self._header(stamp_ns, frame_id),
            format=f"{encoding}; jpeg compressed {encoding}",
            data=np.asarray(jpeg, np.uint8).reshape(-1),
        )

    def camera_info(self, result: Any, side: str) -> Any:
        """The calibration in force for ``side``: K and D of the raw camera,
        R and P of the rectification the pipeline uses (zeros without one)."""
        t = self._types
        rect = _rectification(result)
        calib = result.calibration
        w, h = result.result.image_size
        if calib is None or rect is None:
            k = r = np.zeros(9)
            p = np.zeros(12)
            d = np.zeros(0)
            model = ""
        else:
            K, D = (calib.K1, calib.D1) if side == "left" else (calib.K2, calib.D2)
            R, P = (rect.R1, rect.P1) if side == "left" else (rect.R2, rect.P2)
            k, r, p = (np.asarray(m, np.float64).reshape(-1) for m in (K, R, P))
            d = np.asarray(D, np.float64).reshape(-1)
            model = "rational_polynomial" if len(d) == 8 else "plumb_bob"
        return t[CAMERA_INFO](
            header=self._header(result.stamp_ns, self.frames[side]),
            height=h,
            width=w,
            distortion_model=model,
            d=d,
            k=k,
            r=r,
            p=p,
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )

    def laser_scan(self, scan: Any, stamp_ns: int) -> Any:
        return self._types[LASER_SCAN](
            header=self._header(stamp_ns, scan.frame_id),
            angle_min=float(scan.angle_min),
            angle_max=float(scan.angle_max),
            angle_increment=float(scan.angle_increment),
            time_increment=float(scan.time_increment),
            scan_time=float(scan.scan_time),
            range_min=float(scan.range_min),
            range_max=float(scan.range_max),
            ranges=np.asarray(scan.ranges, np.float32),
            intensities=np.asarray(scan.intensities, np.float32),
        )

    def disparity(self, result: Any) -> Any:
        """stereo_msgs/DisparityImage: the full rectified-left frame (NaN: no
        match), focal length and baseline, the matched window and the search
        range (``delta_d``: the smallest step SGBM resolves, 1/16 px)."""
        t = self._types
        rect = _rectification(result)
        x, y, w, h = result.roi
        n = int(result.result.num_disparities)
        return t[DISPARITY](
            header=self._header(result.stamp_ns, self.frames["left"]),
            image=self.image(
                result.disparity.astype(np.float32, copy=False),
                result.stamp_ns,
                self.frames["left"],
            ),
            f=float(rect.fx) if rect is not None else 0.0,
            t=float(rect.baseline_m) if rect is not None else 0.0,
            valid_window=t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=x, y_offset=y, height=h, width=w, do_rectify=True
            ),
            min_disparity=0.0,
            max_disparity=float(n),
            delta_d=1.0 / 16.0,
        )

    def point_cloud(self, result: Any) -> Any | None:
        cloud = result.cloud
        if cloud is None:
            return None
        t = self._types
        pts = np.ascontiguousarray(cloud, dtype=np.float32)
        field = t["sensor_msgs/msg/PointField"]
        fields = [
            field(name=name, offset=4 * i, datatype=field.FLOAT32, count=1)
            for i, name in enumerate("xyz")
        ]
        return t[POINT_CLOUD](
            header=self._header(result.stamp_ns, self.frames["left"]),
            height=1,
            width=len(pts),
            fields=fields,
            is_bigendian=False,
            point_step=12,
            row_step=12 * len(pts),
            data=pts.view(np.uint8).reshape(-1),
            is_dense=True,
        )

    # -- what a sink is handed ---------------------------------------------------------
    def result_messages(
        self, result: Any, wanted: Callable[[str], bool] | None = None
    ) -> Iterator[Message]:
        """Every message of one processed pair, raw images first; ``wanted``
        (a topic's name under the namespace -> whether to make it) leaves out
        those nobody takes before any work is spent on them."""
        stamp = int(result.stamp_ns)
        left, right = result.raw
        views = {"left": left, "right": right}
        wants = self.topics

        def asked(name: str, optional: bool = True) -> bool:
            return (not optional or name in wants) and (wanted is None or wanted(name))

        for side in ("left", "right"):
            if asked(f"{side}/image_raw", optional=False):
                image = self.image(views[side], stamp, self.frames[side])
                yield Message(self.topic(f"{side}/image_raw"), IMAGE, image, stamp)
        for side in ("left", "right"):
            if asked(f"{side}/camera_info", optional=False):
                info = self.camera_info(result, side)
                yield Message(self.topic(f"{side}/camera_info"), CAMERA_INFO, info, stamp)
        for side in ("left", "right"):
            name = f"{side}/image_raw/compressed"
            if asked(name):
                jpeg = self.compressed(views[side], stamp, self.frames[side])
                yield Message(self.topic(name), COMPRESSED_IMAGE, jpeg, stamp)
        if asked("image_combine"):  # both views of the trigger side by side, one image
            both = self.image(np.hstack([left, right]), stamp, self.frames["left"])
            yield Message(self.topic("image_combine"), IMAGE, both, stamp)
        if asked("depth/image_rect"):
            depth = self.image(
                result.depth.astype(np.float32, copy=False), stamp, self.frames["left"]
            )
            yield Message(self.topic("depth/image_rect"), IMAGE, depth, stamp)
        if asked("disparity"):
            yield Message(self.topic("disparity"), DISPARITY, self.disparity(result), stamp)
        for which in ("horizontal", "vertical"):
            if asked(f"scan/{which}"):
                scan = self.laser_scan(getattr(result, which), stamp)
                yield Message(self.topic(f"scan/{which}"), LASER_SCAN, scan, stamp)
        if asked("points2"):
            cloud = self.point_cloud(result)
            if cloud is not None:
                yield Message(self.topic("points2"), POINT_CLOUD, cloud, stamp)

    def odometry(self, pose: Any) -> Message:
        """nav_msgs/Odometry of a tracked pose: the base (``<rig>_base_link``,
        x forward, y left, z up) in ``<rig>_odom``, the frame of the pose the
        odometry started (or last restarted) from; no twist or covariance
        (zeros: not estimated)."""
        t = self._types
        body = pose.result.to_json("body")
        x, y, z = (float(v) for v in body["position"])
        qx, qy, qz, qw = (float(v) for v in body["quaternion"])
        msg = t[ODOMETRY](
            header=self._header(pose.stamp_ns, f"{self.rig}_odom"),
            child_frame_id=self.frames["base"],
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
                covariance=np.zeros(36),
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](
                    linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                ),
                covariance=np.zeros(36),
            ),
        )
        return Message(self.topic("odom"), ODOMETRY, msg, int(pose.stamp_ns))

    def odometry_tf(self, pose: Any) -> Message:
        """The same pose on ``/tf`` (``<rig>_odom`` -> ``<rig>_base_link``), so
        a viewer places the rig's frames in the odometry's."""
        body = pose.result.to_json("body")
        x, y, z = (float(v) for v in body["position"])
        qx, qy, qz, qw = (float(v) for v in body["quaternion"])
        moved = self._transform(
            int(pose.stamp_ns), f"{self.rig}_odom", self.frames["base"], (x, y, z), (qx, qy, qz, qw)
        )
        return Message("/tf", TF, self._types[TF](transforms=[moved]), int(pose.stamp_ns))

    def string(self, text: str) -> Any:
        """std_msgs/String."""
        return self._types[STRING](data=text)

    def settings_message(self, settings: Mapping[str, Any], stamp_ns: int) -> Message:
        text = json.dumps(settings, default=str, sort_keys=True)
        msg = self._types[STRING](data=text)
        return Message(self.topic("rigsync/settings"), STRING, msg, stamp_ns)

    def tf_static(self, baseline_m: float | None, stamp_ns: int) -> Message:
        """The rig's fixed frames (see the module docstring)."""
        f = self.frames
        half = math.sqrt(0.5)
        transforms = [
            # optical (x right, y down, z forward) in the base (x forward, y left, z up)
            self._transform(stamp_ns, f["base"], f["left"], (0, 0, 0), (-0.5, 0.5, -0.5, 0.5)),
            self._transform(
                stamp_ns, f["left"], f["right"], (baseline_m or 0.0, 0, 0), (0, 0, 0, 1)
            ),
            self._transform(stamp_ns, f["base"], f["scan_horizontal"], (0, 0, 0), (0, 0, 0, 1)),
            self._transform(stamp_ns, f["base"], f["scan_vertical"], (0, 0, 0), (half, 0, 0, half)),
        ]
        return Message("/tf_static", TF, self._types[TF](transforms=transforms), stamp_ns)

    def _transform(
        self,
        stamp_ns: int,
        parent: str,
        child: str,
        xyz: tuple[float, float, float],
        xyzw: tuple[float, float, float, float],
    ) -> Any:
        t = self._types
        return t["geometry_msgs/msg/TransformStamped"](
            header=self._header(stamp_ns, parent),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](
                    x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])
                ),
                rotation=t["geometry_msgs/msg/Quaternion"](
                    x=float(xyzw[0]), y=float(xyzw[1]), z=float(xyzw[2]), w=float(xyzw[3])
                ),
            ),
        )

    def diagnostics(
        self,
        health: Mapping[str, Any],
        stamp_ns: int,
        extra: Mapping[str, Any] | None = None,
        extra_name: str = "recorder",
    ) -> Message:
        """diagnostic_msgs/DiagnosticArray of a health snapshot: the rig's state
        as the level, rates, latency, pairing drops by cause, skew and gain as
        key-values (``extra``: the writer's own books, e.g. its drops, as
        ``<extra_name>.<key>``)."""
        t = self._types
        state = str(health.get("state", ""))
        level = {"running": OK, "degraded": WARN, "failed": ERROR}.get(state, STALE)
        values: dict[str, Any] = {"state": state}
        if health.get("reason"):
            values["reason"] = health["reason"]
        values.update(_flatten("fps", health.get("fps")))
        values.update(_flatten("latency_ms", health.get("latency_ms")))
        values.update(_flatten("runtime", health.get("runtime")))
        values.update(_flatten(extra_name, extra))
        kv = t["diagnostic_msgs/msg/KeyValue"]
        status = t["diagnostic_msgs/msg/DiagnosticStatus"](
            level=level,
            name=f"rigsync: {self.rig}",
            message=str(health.get("reason") or state),
            hardware_id=self.rig,
            values=[kv(key=k, value=_text(v)) for k, v in values.items()],
        )
        msg = t[DIAGNOSTICS](header=self._header(stamp_ns, ""), status=[status])
        return Message("/diagnostics", DIAGNOSTICS, msg, stamp_ns)


def _rectification(result: Any) -> Any | None:
    rectifier = getattr(result.result, "_rectifier", None)
    return rectifier.rectification if rectifier is not None else None


def _flatten(prefix: str, value: Any) -> dict[str, Any]:
    """Nested dicts and lists as ``a.b.c`` keys (a DiagnosticStatus holds flat
    key-value strings)."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(f"{prefix}.{k}", v))
        return out
    if isinstance(value, list | tuple) and value and isinstance(value[0], Mapping):
        out = {}
        for i, v in enumerate(value):
            out.update(_flatten(f"{prefix}.{i}", v))
        return out
    return {} if value is None else {prefix: value}


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return json.dumps(value, default=str)
    return str(value)
