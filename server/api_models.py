"""Request and response models of the HTTP API; they are the OpenAPI schema."""

from __future__ import annotations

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
