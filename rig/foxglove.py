"""Every rig in Foxglove's app, live: a Foxglove WebSocket server (foxglove-sdk,
the maintained implementation; subprotocol ``foxglove.sdk.v1``) carrying each
rig's channels, in Foxglove's own schemas so that its panels show them with
their geometry (scans and cloud in 3D, over the camera image).

Channels of a rig ``<rig>`` (its ROS 2 name, as the recordings': ``uav-front``
is ``/uav_front/...``), frames as in :mod:`rigsync.rig.ros2`:

=================================  ==========================================
``/<rig>/left/image_raw``, right   foxglove.CompressedImage (JPEG) or RawImage
``/<rig>/left/calibration``, right foxglove.CameraCalibration (K, D, R, P)
``/<rig>/depth``                   foxglove.RawImage, 32FC1 metres (or colour)
``/<rig>/scan/horizontal``, vert.  foxglove.LaserScan
``/<rig>/points``                  foxglove.PointCloud (x, y, z float32)
``/<rig>/obstacles``               foxglove.SceneUpdate, a box per obstacle
``/<rig>/odometry``                foxglove.PoseInFrame, in ``<rig>_odom``
``/tf``                            foxglove.FrameTransforms: every rig's frames
``/<rig>/health``                  JSON (schema ``rigsync.Health``), once a second
=================================  ==========================================

Each message's log time is the pair's stamp (the trigger's wall-clock time,
HTTP's ``X-Rigsync-Stamp-Ns``). A channel no client subscribes to costs
nothing: its message is not made. Each rig feeds its channels from a sink of
its own (a thread and a bounded queue: a slow encoder loses the oldest
results, counted in ``GET /rigs/{rig}``), and the server keeps a bounded
backlog per client, dropping a slow client's oldest messages: no client
slows the rig or another client. Rigs added while the service runs are
advertised, removed ones unadvertised.

Foxglove's protocol has no authentication: where the service closes reading
(``service.read_only_open: false``) the server binds only to a loopback
address (reach it through an SSH tunnel), and refuses any other.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import threading
from collections import Counter
from typing import Any

import numpy as np

from .ros2 import Ros2Mapping, ros_namespace

log = logging.getLogger(__name__)

HEALTH_SCHEMA = {
    "title": "rigsync.Health",
    "description": "A rig's health snapshot, as GET /rigs/{rig}/health gives it",
    "type": "object",
    "properties": {
        "rig": {"type": "string"},
        "at_ns": {"type": "integer"},
        "state": {"type": "string"},
        "reason": {"type": ["string", "null"]},
        "fps": {"type": ["number", "null"], "description": "results per second"},
        "latency_ms": {"type": "object"},
        "runtime": {"type": ["object", "null"]},
    },
}


def loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _timestamp(ns: int) -> Any:
    from foxglove.messages import Timestamp

    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Timestamp(sec, nsec)


class RigChannels:
    """One rig's channels, fed as a sink of the rig (``write``, ``write_health``,
    ``write_obstacles``, ``write_odometry``), on the sink's own thread."""

    def __init__(self, bridge: FoxgloveBridge, rig: Any) -> None:
        from foxglove import Channel, Schema
        from foxglove import channels as ch

        self.bridge = bridge
        self._managed = rig  # asked for obstacles while a client watches them
        self.rig = rig = rig.name
        self.mapping = Ros2Mapping(rig)
        ctx = bridge.context
        ns = ros_namespace(rig)
        image = ch.CompressedImageChannel if bridge.images == "jpeg" else ch.RawImageChannel
        self.images = {
            side: image(f"/{ns}/{side}/image_raw", context=ctx) for side in ("left", "right")
        }
        self.calibrations = {
            side: ch.CameraCalibrationChannel(f"/{ns}/{side}/calibration", context=ctx)
            for side in ("left", "right")
        }
        self.depth = ch.RawImageChannel(f"/{ns}/depth", context=ctx)
        self.scans = {
            which: ch.LaserScanChannel(f"/{ns}/scan/{which}", context=ctx)
            for which in ("horizontal", "vertical")
        }
        self.points = ch.PointCloudChannel(f"/{ns}/points", context=ctx)
        self.obstacles = ch.SceneUpdateChannel(f"/{ns}/obstacles", context=ctx)
        self.odometry = ch.PoseInFrameChannel(f"/{ns}/odometry", context=ctx)
        self.health = Channel(
            f"/{ns}/health",
            message_encoding="json",
            schema=Schema(
                name="rigsync.Health",
                encoding="jsonschema",
                data=json.dumps(HEALTH_SCHEMA).encode(),
            ),
            context=ctx,
        )
        self._all = [
            *self.images.values(),
            *self.calibrations.values(),
            self.depth,
            *self.scans.values(),
            self.points,
            self.obstacles,
            self.odometry,
            self.health,
        ]
        self._frames: list[Any] = []  # the rig's fixed transforms, for /tf
        self._baseline: float | None = None

    # -- results ---------------------------------------------------------------------
    def write(self, result: Any) -> None:
        stamp = int(result.stamp_ns)
        calib = result.calibration
        baseline = float(calib.baseline_m) if calib is not None else None
        if baseline != self._baseline or not self._frames:
            self._baseline = baseline
            self._frames = self._fixed_frames(baseline, stamp)
            self.bridge.log_frames(self._frames, stamp)
        frames = self.mapping.frames
        for side, raw in zip(("left", "right"), result.raw, strict=True):
            image = self.images[side]
            if image.has_sinks():
                image.log(self._image(raw, stamp, frames[side]), log_time=stamp)
            if self.calibrations[side].has_sinks():
                info = self.mapping.camera_info(result, side)
                self.calibrations[side].log(self._calibration(info, stamp), log_time=stamp)
        if self.depth.has_sinks():
            self.depth.log(self._depth(result.depth, stamp, frames["left"]), log_time=stamp)
        for which, scans in self.scans.items():
            if scans.has_sinks():
                scan = self.mapping.laser_scan(getattr(result, which), stamp)
                scans.log(self._scan(scan, stamp), log_time=stamp)
        if self.points.has_sinks():
            cloud = self.mapping.point_cloud(result)
            if cloud is not None:
                self.points.log(self._cloud(cloud, stamp), log_time=stamp)
        if self.obstacles.has_sinks():  # clustering runs while someone watches (write_obstacles)
            self._managed.obstacle_report(0.0)

    def write_health(self, health: dict[str, Any]) -> None:
        stamp = int(health.get("at_ns") or 0)
        if self.health.has_sinks():
            self.health.log(json.dumps(health, default=str).encode(), log_time=stamp)
        if self._frames:  # fixed frames again now and then: a client that came late has them
            self.bridge.log_frames(self._frames, stamp)

    def write_obstacles(self, report: Any) -> None:
        if self.obstacles.has_sinks():
            self.obstacles.log(self._scene(report), log_time=int(report.stamp_ns))

    def write_odometry(self, pose: Any) -> None:
        from foxglove.messages import FrameTransform, Pose, PoseInFrame, Quaternion, Vector3

        body = pose.result.to_json("body")
        x, y, z = (float(v) for v in body["position"])
        qx, qy, qz, qw = (float(v) for v in body["quaternion"])
        stamp = int(pose.stamp_ns)
        odom, base = f"{self.rig}_odom", self.mapping.frames["base"]
        if self.odometry.has_sinks():
            at = Pose(
                position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)
            )
            self.odometry.log(
                PoseInFrame(timestamp=_timestamp(stamp), frame_id=odom, pose=at), log_time=stamp
            )
        moved = FrameTransform(
            timestamp=_timestamp(stamp),
            parent_frame_id=odom,
            child_frame_id=base,
            translation=Vector3(x=x, y=y, z=z),
            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
        )
        self.bridge.log_frames([moved], stamp)

    def close(self) -> None:
        """The rig is gone: its channels are unadvertised."""
        for channel in self._all:
            channel.close()

    # -- messages ----------------------------------------------------------------------
    def _image(self, raw: np.ndarray, stamp: int, frame_id: str) -> Any:
        from foxglove.messages import CompressedImage, RawImage

        if self.bridge.images == "jpeg":
            import cv2

            ok, jpeg = cv2.imencode(
                ".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, self.bridge.jpeg_quality]
            )
            if not ok:
                raise ValueError(f"image {raw.shape} {raw.dtype}: not encoded as JPEG")
            return CompressedImage(
                timestamp=_timestamp(stamp), frame_id=frame_id, data=jpeg.tobytes(), format="jpeg"
            )
        a = np.ascontiguousarray(raw)
        encoding = "mono8" if a.ndim == 2 else "bgr8"
        return RawImage(
            timestamp=_timestamp(stamp),
            frame_id=frame_id,
            width=a.shape[1],
            height=a.shape[0],
            encoding=encoding,
            step=a.strides[0],
            data=a.tobytes(),
        )

    def _depth(self, depth: np.ndarray, stamp: int, frame_id: str) -> Any:
        from foxglove.messages import RawImage

        if self.bridge.depth == "colour":
            import cv2

            finite = np.isfinite(depth)
            scaled = np.zeros(depth.shape, np.uint8)
            scaled[finite] = np.clip(255.0 * (1.0 - depth[finite] / 20.0), 0, 255)  # near: bright
            colour = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
            colour[~finite] = 0
            a, encoding = colour, "bgr8"
        else:
            a, encoding = np.ascontiguousarray(depth, np.float32), "32FC1"
        return RawImage(
            timestamp=_timestamp(stamp),
            frame_id=frame_id,
            width=a.shape[1],
            height=a.shape[0],
            encoding=encoding,
            step=a.strides[0],
            data=a.tobytes(),
        )

    @staticmethod
    def _calibration(info: Any, stamp: int) -> Any:
        from foxglove.messages import CameraCalibration

        return CameraCalibration(
            timestamp=_timestamp(stamp),
            frame_id=info.header.frame_id,
            width=int(info.width),
            height=int(info.height),
            distortion_model=info.distortion_model,
            D=[float(v) for v in info.d],
            K=[float(v) for v in info.k],
            R=[float(v) for v in info.r],
            P=[float(v) for v in info.p],
        )

    @staticmethod
    def _scan(scan: Any, stamp: int) -> Any:
        from foxglove.messages import LaserScan, Pose, Quaternion, Vector3

        return LaserScan(
            timestamp=_timestamp(stamp),
            frame_id=scan.header.frame_id,
            pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
            start_angle=float(scan.angle_min),
            end_angle=float(scan.angle_max),
            ranges=[float(r) for r in scan.ranges],
            intensities=[],
        )

    @staticmethod
    def _cloud(cloud: Any, stamp: int) -> Any:
        from foxglove.messages import (
            PackedElementField,
            PackedElementFieldNumericType,
            PointCloud,
            Pose,
            Quaternion,
            Vector3,
        )

        f32 = PackedElementFieldNumericType.Float32
        return PointCloud(
            timestamp=_timestamp(stamp),
            frame_id=cloud.header.frame_id,
            pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
            point_stride=int(cloud.point_step),
            fields=[
                PackedElementField(name=name, offset=4 * i, type=f32)
                for i, name in enumerate(("x", "y", "z"))
            ],
            data=bytes(np.asarray(cloud.data, np.uint8)),
        )

    def _scene(self, report: Any) -> Any:
        from foxglove.messages import (
            Color,
            CubePrimitive,
            Duration,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        stamp = _timestamp(int(report.stamp_ns))
        frame = self.mapping.frames["left"]
        entities = []
        for i, ob in enumerate(report.obstacles):
            cx, cy, cz = (float(v) for v in ob.centroid)
            sx, sy, sz = (max(float(v), 0.01) for v in ob.extent_m)
            cube = CubePrimitive(
                pose=Pose(position=Vector3(x=cx, y=cy, z=cz), orientation=Quaternion(w=1.0)),
                size=Vector3(x=sx, y=sy, z=sz),
                color=Color(r=1.0, g=0.35, b=0.1, a=0.6),
            )
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=frame,
                    id=f"{self.rig}-{ob.id if ob.id >= 0 else f'n{i}'}",
                    lifetime=Duration(sec=1, nsec=0),
                    cubes=[cube],
                    metadata=None,
                )
            )
        return SceneUpdate(entities=entities)

    def _fixed_frames(self, baseline: float | None, stamp: int) -> list[Any]:
        """The rig's fixed frames, from the ROS 2 mapping's /tf_static."""
        from foxglove.messages import FrameTransform, Quaternion, Vector3

        out = []
        for t in self.mapping.tf_static(baseline, stamp).msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            out.append(
                FrameTransform(
                    timestamp=_timestamp(stamp),
                    parent_frame_id=t.header.frame_id,
                    child_frame_id=t.child_frame_id,
                    translation=Vector3(x=tr.x, y=tr.y, z=tr.z),
                    rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w),
                )
            )
        return out


class FoxgloveBridge:
    """The Foxglove WebSocket server of a service, and each rig's channels.

    ``images``: ``jpeg`` (foxglove.CompressedImage, ``jpeg_quality``) or
    ``raw``; ``depth``: ``raw`` (32FC1 metres) or ``colour`` (a colour map,
    near bright). ``read_open``: whether the service lets anyone read; if
    not, only a loopback ``host`` is allowed."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        read_open: bool = True,
        images: str = "jpeg",
        jpeg_quality: int = 80,
        depth: str = "raw",
        backlog: int = 256,
        name: str = "rigsync",
    ) -> None:
        if not read_open and not loopback(host):
            raise ValueError(
                f"service.foxglove.host: {host!r} is not a loopback address, and reading "
                "rigs needs the token (service.read_only_open: false); Foxglove's protocol "
                "carries no token, so its server binds only to 127.0.0.1 (reach it through an "
                "SSH tunnel) unless reading is open"
            )
        import foxglove

        self.images, self.jpeg_quality, self.depth = images, jpeg_quality, depth
        # the SDK's own log into Python's (clients coming and going, and the outbox
        # notices counted in ``overflows``); only a process's first call counts
        foxglove.set_log_level("INFO")
        self.context = foxglove.Context()
        self.server = foxglove.start_server(
            name=name, host=host, port=port, context=self.context, message_backlog_size=backlog
        )
        self.host = host
        self.port = int(self.server.port)
        from foxglove import channels as ch

        self._tf = ch.FrameTransformsChannel("/tf", context=self.context)
        self._tf_lock = threading.Lock()
        self._rigs: dict[str, Any] = {}  # rig name: the sink runner feeding its channels
        #: "outbox full" notices of the SDK by client address: a client that fell
        #: behind and lost its oldest messages (the SDK does not count them singly)
        self.overflows: Counter[str] = Counter()
        self._notices = _OverflowNotices(self.overflows)
        notices = logging.getLogger(OVERFLOW_LOGGER)
        notices.setLevel(logging.INFO)  # whatever the service logs, these are counted
        notices.addHandler(self._notices)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def add(self, rig: Any) -> None:
        """Advertise ``rig``'s channels, fed by a sink of the rig's own."""
        channels = RigChannels(self, rig)
        self._rigs[rig.name] = rig.attach("foxglove", channels, inline=False)

    def remove(self, name: str) -> None:
        """Unadvertise a removed rig's channels."""
        runner = self._rigs.pop(name, None)
        if runner is not None:
            runner.close()

    def log_frames(self, transforms: list[Any], stamp_ns: int) -> None:
        from foxglove.messages import FrameTransforms

        if not self._tf.has_sinks():
            return
        with self._tf_lock:
            self._tf.log(FrameTransforms(transforms=transforms), log_time=stamp_ns)

    def close(self) -> None:
        for name in list(self._rigs):
            self.remove(name)
        self._tf.close()
        self.server.stop()
        logging.getLogger(OVERFLOW_LOGGER).removeHandler(self._notices)


OVERFLOW_LOGGER = "foxglove.websocket.connected_client.send_lossy"


class _OverflowNotices(logging.Handler):
    """Counts the SDK's "outbox for client ADDRESS full" records by address."""

    def __init__(self, counts: Counter[str]) -> None:
        super().__init__(logging.INFO)
        self.counts = counts

    def emit(self, record: logging.LogRecord) -> None:
        words = record.getMessage().split()
        if "full" in words and "client" in words:
            self.counts[words[words.index("client") + 1]] += 1
