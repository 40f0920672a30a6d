"""Request and response models of the HTTP API; they are the OpenAPI schema."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field
from rigsync.depth.scans import LaserScanMessage, Stamp


class LaserScan(LaserScanMessage):
    """sensor_msgs/LaserScan, as depth/scans.py defines its JSON form."""


class Provenance(BaseModel):
    """Which pair a result comes from, and whether it is still current."""

    seq: int = Field(description="trigger sequence number of the pair")
    stamp: Stamp = Field(description="wall-clock time of the trigger pulse")
    age_s: float = Field(description="seconds since the pair was published")
    stale: bool = Field(
        description="true when newer pairs should have replaced this one by now "
        "(the rig or its producing thread has stopped)"
    )


class Scans(Provenance):
    blind: str | None = Field(
        description="why the pair carries no information (a covered or blinded camera, "
        "a uniform scene); its ranges are then all null (NaN inside)"
    )
    horizontal: LaserScan
    vertical: LaserScan


class NearestObstacle(BaseModel):
    range_m: float | None
    bearing_deg: float | None
    elevation_deg: float | None


class Obstacle(BaseModel):
    id: int = Field(description="stable across pairs when tracked; -1 when not")
    centroid: list[float | None] = Field(description="x, y, z in the rectified left optical frame")
    range_m: float | None = Field(description="distance of the nearest point")
    centroid_range_m: float | None
    bearing_deg: float | None = Field(description="positive to the left")
    elevation_deg: float | None = Field(description="positive up")
    extent_m: list[float | None]
    points: int


class Avoidance(BaseModel):
    """The hint of depth.obstacles.avoidance_hint; the keys beside ``action``
    depend on it (``reason`` for ``unknown``)."""

    action: str = Field(description="steer | stop | reverse_and_turn | unknown")

    model_config = {"extra": "allow"}


class ObstaclesLatest(BaseModel):
    seq: int
    stamp: Stamp
    age_s: float
    stale: bool
    persisted: bool = Field(description="passed the persistence filter (the obstacle thread)")
    nearest: NearestObstacle | None
    obstacles: list[Obstacle]
    avoidance: Avoidance


class Index(BaseModel):
    service: str
    version: str
    links: dict[str, str]


class RigSummary(BaseModel):
    name: str
    kind: str
    state: str = Field(description="starting | running | degraded | stopped | failed")
    reason: str | None = Field(None, description="why the rig is degraded or failed")
    pairs: int
    fps: float | None = Field(description="processed pairs per second, recent")
    error: str | None = None


class Health(BaseModel):
    status: str = Field(description="ok when every rig runs, else degraded")
    version: str
    uptime_s: float
    rigs: dict[str, str]


class SinkStatus(BaseModel):
    """One sink's books (docs/plugins.md)."""

    name: str
    kind: str
    offered: int = Field(description="results handed to the sink")
    written: int = Field(description="results its write() took without raising")
    dropped: int = Field(description="results lost from its full queue (a slow sink)")
    queued: int = Field(description="items waiting on its queue")
    errors: int = Field(description="calls of write(), write_*() or close() that raised")
    last_error: str | None = Field(description="the method, exception class and message")
    last_error_at: float | None = Field(description="when (UNIX seconds)")
    closed: bool


class RigDetail(RigSummary):
    image_size: tuple[int, int]
    roi: tuple[int, int, int, int] | None
    calibration: dict[str, object]
    health: dict[str, object] | None
    latency_ms: dict[str, float | None]
    stage_ms: dict[str, float]
    last_seq: int | None
    last_age_s: float | None
    valid_fraction: float | None
    blind: str | None = Field(description="why the newest pair carries no information")
    rectification_error_px: float | None = Field(
        description="median |y_left - y_right| of feature matches after rectification, "
        "checked every few seconds; rising means the rig's mounts moved"
    )
    autorect: dict[str, object] | None = Field(
        description="automatic re-rectification: threshold, corrections applied, and the "
        "row error before and after the last one"
    )
    odometry: dict[str, object] = Field(
        description="visual odometry (the odometry: block): pairs offered, processed, skipped "
        'and thinned, resets, last ms per pair; {"enabled": false} where it is off'
    )
    sinks: list[SinkStatus] = Field(
        description="every output of the rig's results: the service's own (latest, websocket, "
        "http-waiters) and the config's sinks: block"
    )


class RigStateSince(BaseModel):
    state: str = Field(description="starting | running | degraded | stopped | failed")
    reason: str | None = Field(description="why the rig is not simply running")
    since: str = Field(description="when the rig entered this state (ISO 8601, UTC)")
    for_s: float = Field(description="seconds in this state")


class Rates(BaseModel):
    """Events per second over the last few seconds (null before two readings)."""

    window_s: float | None = Field(description="the span the rates were taken over")
    trigger_pulses: float | None
    frames_left: float | None
    frames_right: float | None
    pairs: float | None
    processed_pairs: float | None


class FrameDrop(BaseModel):
    """Frames thrown away before pairing, counted on the side they came from."""

    side: str = Field(description="left | right | unknown (the count does not record it)")
    cause: str = Field(description="orphan | unassigned | late | duplicate | stale | queue_full")
    frames: int


class Skew(BaseModel):
    """Absolute arrival-time difference of a pair's frames, in seconds."""

    pairs: int = Field(description="recent published pairs the percentiles are taken over")
    p50_s: float | None
    p99_s: float | None
    max_s: float | None = Field(description="largest of those recent pairs")
    max_ever_s: float | None = Field(description="largest of every pair the rig has made")


class Gain(BaseModel):
    master: float | None = Field(description="the left (auto gain) camera's, newest pair")
    slave: float | None = Field(description="the right camera's, newest pair")
    mismatch: float | None = Field(description="|master - slave|")
    mirroring: bool
    writes: int = Field(description="gain writes that mirrored the master")
    writes_per_s: float | None = Field(
        default=None, description="mirror writes per second, over the last seconds"
    )


class DeviceFormat(BaseModel):
    """A camera's format as asked and as read back after opening (a device may
    give another size, rate or pixel format than the config asked for)."""

    requested: dict[str, Any] = Field(description="the keys the config set")
    actual: dict[str, Any] = Field(description="what the device (or the file) gives")
    mismatch: list[str] = Field(description="the requested keys the device did not give")


class DeviceStatus(BaseModel):
    name: str
    state: str = Field(description="closed | ok | reconnecting")
    errors: int
    reconnects: int
    timeouts: int
    frames: int | None = Field(description="frames the driver delivered (cameras that count)")
    counters: dict[str, int] = Field(
        default_factory=dict,
        description="the driver's own status counters (e.g. a trigger board's bad lines)",
    )
    format: DeviceFormat | None = Field(
        default=None,
        description="what the camera was asked for and what it read back after open; "
        "null where the driver does not say",
    )
    last_error: str | None


class TriggerClock(BaseModel):
    """The trigger board's own clock against the host's, fitted from its pulse
    stamps: what maps each pulse's device time to when it happened on the host."""

    samples: int = Field(description="pulse stamps in the fit")
    offset_s: float | None = Field(
        description="host monotonic time at which the board's clock read zero (its boot)"
    )
    drift_ppm: float | None = Field(description="the board's clock rate error against the host's")
    residual_s: float | None = Field(
        description="median report latency above the fastest (how much USB delays a stamp)"
    )
    resets: int = Field(description="times the fit restarted (board reboot, reconnect)")
    latency_floor_s: float = Field(
        description="the smallest report latency, taken off every pulse's host time "
        "(trigger.latency_floor_us; 0: not known)"
    )


class LastError(BaseModel):
    """The newest error: an exception in a thread of the rig (``stage`` names
    it), or a device failure (``stage`` ``device-<left|right|trigger>``)."""

    stage: str
    error: str
    type: str
    at: str = Field(description="ISO 8601, UTC")
    age_s: float


class RigHealth(BaseModel):
    """One rig's health: what ``/metrics`` exports, as figures a person reads."""

    name: str
    state: RigStateSince
    rates: Rates
    pairs: int
    processed_pairs: int
    frame_drops: list[FrameDrop]
    missing_frames: dict[str, int] = Field(
        description="per side, triggers whose frame of that side never came (the other did)"
    )
    pair_drops: dict[str, int] = Field(
        description="pairs made but not published: queue_full, compute_error, publish_error"
    )
    skew: Skew
    gain: Gain
    clock_offset_s: dict[str, float | None] = Field(
        description="per camera, device clock minus trigger clock where the camera stamps "
        "its frames (null where it does not, or before the offset is locked)"
    )
    trigger_clock: TriggerClock | None = Field(
        description="where the trigger stamps its pulses with its own clock (null otherwise)"
    )
    devices: dict[str, DeviceStatus]
    thread_errors: dict[str, int]
    last_error: LastError | None
    error: str | None = Field(description="why the rig could not start")
