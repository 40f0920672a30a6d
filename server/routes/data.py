"""A rig's newest results: scans, obstacles, depth, disparity, point cloud,
camera images and the odometry's pose. Every response says which pair it comes from (trigger
sequence and stamp, in headers and in JSON bodies), how old it is, and
whether it is stale (the rig stopped producing newer ones); ``?wait=true``
answers the next new result instead of the same one twice.

Handlers are ``async`` and only look things up: every body is made by the
app's :class:`~rigsync.server.encoding.EncodeCache`, once per result however
many clients ask, in its own small pool, never in the rig's threads nor on
the event loop."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query
from fastapi.responses import Response
from pydantic import BaseModel, Field
from rigsync.depth.panoramic import PanoramicPipeline
from rigsync.rig.managed import ManagedRig, ObstacleReport, RigResult
from rigsync.rig.odometry import OdometryPose, OdometryWorker

from ..api_models import ObstaclesLatest, Scans
from ..encoding import (
    EncodeCache,
    cloud_points,
    depth_npy,
    depth_png16,
    npy_bytes,
    ply_bytes,
)
from ..shutdown import Shutdown
from .deps import (
    BINARY,
    ERRORS,
    AfterQuery,
    ChosenLatestDep,
    EncoderDep,
    RigDep,
    ShutdownDep,
    TimeoutQuery,
    WaitQuery,
    errors,
    ok_body,
    pair_headers,
    stopping,
)

router = APIRouter(prefix="/rigs/{rig}", tags=["data"])

NPY_TYPE = "application/x-npy"
PLY_TYPE = "application/x-ply"
JSON_TYPE = "application/json"
IMAGE_TYPES = {"png": "image/png", "jpeg": "image/jpeg"}
IMAGE_BODY = {media: BINARY for media in IMAGE_TYPES.values()}
OBSTACLE_FIRST_S = 5.0  # a first obstacles request waits this long for on-request clustering
OBSTACLE_POLL_S = 0.02

Quality = Annotated[int, Query(ge=1, le=100, description="JPEG quality (format=jpeg)")]
ImageFormat = Annotated[Literal["png", "jpeg"], Query(description="png (lossless) or jpeg")]


def stamp(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def provenance(latest: RigResult, rig: ManagedRig) -> dict[str, object]:
    return {
        "seq": latest.seq,
        "stamp": stamp(latest.stamp_ns),
        "age_s": latest.age_s(),
        "stale": rig.is_stale(latest),
    }


async def encoded(
    cache: EncodeCache,
    rig: ManagedRig,
    latest: RigResult,
    what: str,
    params: tuple[object, ...],
    encode: object,
    media_type: str,
    extra: dict[str, str] | None = None,
) -> Response:
    body = await cache.get(rig.name, latest, what, params, encode)  # type: ignore[arg-type]
    headers = pair_headers(latest, rig)
    if extra:
        headers.update(extra)
    return Response(body, media_type=media_type, headers=headers)


@router.get(
    "/scans/latest",
    summary="Newest horizontal and vertical laser scans",
    response_class=Response,
    responses={200: {"model": Scans, "content": {JSON_TYPE: {}}}, **ERRORS},
)
async def scans(rig: RigDep, latest: ChosenLatestDep, cache: EncoderDep) -> Response:
    """The scans' JSON is encoded once per pair; only the provenance (age,
    staleness) is written per request."""
    result = latest.result

    def encode() -> bytes:
        body = {
            "blind": result.blind,
            "horizontal": result.horizontal.to_dict(),
            "vertical": result.vertical.to_dict(),
        }
        return json.dumps(body, allow_nan=False, separators=(",", ":")).encode()

    tail = await cache.get(rig.name, latest, "scans", (), encode)
    head = json.dumps(provenance(latest, rig), separators=(",", ":")).encode()
    return Response(
        head[:-1] + b"," + tail[1:], media_type=JSON_TYPE, headers=pair_headers(latest, rig)
    )


def report_headers(report: ObstacleReport) -> dict[str, str]:
    return {
        "X-Rigsync-Seq": str(report.seq),
        "X-Rigsync-Stamp-Ns": str(report.stamp_ns),
        "X-Rigsync-Age-Ms": f"{report.age_s() * 1e3:.1f}",
        "Cache-Control": "no-store",
    }


async def obstacle_report(
    rig: ManagedRig,
    wait: bool,
    after: int | None,
    timeout_s: float,
    shutdown: Shutdown | None = None,
) -> ObstacleReport:
    """The newest obstacle report (a first request waits for on-request
    clustering to give one), or with ``wait`` the next new one. Polls on the
    event loop: a report is made by the rig's obstacle thread a pair or a
    few behind, with nothing to wake a waiter."""
    if isinstance(rig.pipeline, PanoramicPipeline):
        raise HTTPException(
            409, f"rig {rig.name!r} has no obstacles: a {rig.config.kind} rig has no intrinsics"
        )
    first = rig.obstacle_report(timeout_s=0.0)  # marks the demand; never blocks here
    if wait:
        if rig.state in ("failed", "stopped"):
            raise HTTPException(503, f"rig {rig.name!r} is {rig.state}: no new report will come")
        floor = after if after is not None else (first.seq if first is not None else -1)
    else:
        floor, timeout_s = -1, OBSTACLE_FIRST_S
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        report = rig.obstacle_report(timeout_s=0.0)
        if report is not None and report.seq > floor:
            return report
        if loop.time() >= deadline:
            break
        if shutdown is None:
            await asyncio.sleep(OBSTACLE_POLL_S)
        elif await shutdown.wait(OBSTACLE_POLL_S):
            raise stopping()
    if wait:
        raise HTTPException(
            504,
            f"no obstacle report of rig {rig.name!r} newer than seq {floor} within "
            f"timeout_s={timeout_s:g} (state: {rig.state})",
        )
    raise HTTPException(
        503,
        f"rig {rig.name!r} has no obstacle report yet (state: {rig.state})",
        headers={"Retry-After": "1"},
    )


@router.get(
    "/obstacles/latest",
    summary="Obstacles and the avoidance hint",
    response_class=Response,
    responses={
        200: {"model": ObstaclesLatest, "content": {JSON_TYPE: {}}},
        **errors(409, e409="the rig has no intrinsics (a panoramic pair)"),
        **ERRORS,
    },
)
async def obstacles(
    rig: RigDep,
    shutdown: ShutdownDep,
    wait: WaitQuery = False,
    after: AfterQuery = None,
    timeout_s: TimeoutQuery = 5.0,
) -> Response:
    """With ``obstacles: {enabled: true}`` the rig's obstacle thread result
    (obstacles that persisted ``persist_frames`` pairs, stable ids); otherwise
    the rig clusters its newest pair in a thread of its own while clients ask,
    at most half a core and at most once per pair whatever the number
    of clients, unfiltered. Sequence numbers here are the report's pair's."""
    report = await obstacle_report(rig, wait, after, timeout_s, shutdown)
    latest = rig.latest
    nearest = report.obstacles[0] if report.obstacles else None
    age = report.age_s()
    body = {
        "seq": report.seq,
        "stamp": stamp(report.stamp_ns),
        "age_s": age,
        "stale": latest is not None and report.seq < latest.seq and age > rig.stale_after_s(),
        "persisted": report.persisted,
        "nearest": None
        if nearest is None
        else {
            "range_m": nearest.range_m,
            "bearing_deg": nearest.bearing_deg,
            "elevation_deg": nearest.elevation_deg,
        },
        "obstacles": [o.to_dict() for o in report.obstacles],
        "avoidance": report.avoidance,
    }
    return Response(
        json.dumps(body, separators=(",", ":")).encode(),
        media_type=JSON_TYPE,
        headers=report_headers(report),
    )


@router.get(
    "/depth/latest",
    summary="Newest depth image: 16-bit PNG in millimetres (0 = no data), or float32 metres",
    response_class=Response,
    responses={
        **ok_body(
            "format=png16: 16-bit PNG, millimetres; format=npy: float32 metres (NumPy .npy)",
            {"image/png": BINARY, NPY_TYPE: BINARY},
        ),
        **ERRORS,
    },
)
async def depth(
    rig: RigDep,
    latest: ChosenLatestDep,
    cache: EncoderDep,
    format: Annotated[
        Literal["png16", "png", "npy"],
        Query(
            description="png16 (png is the same): 16-bit millimetres, 0 = no data; npy: "
            "float32 metres, NaN/inf where there is no depth (as depth.npy of rigsync depth)"
        ),
    ] = "png16",
) -> Response:
    result = latest.result
    if format == "npy":
        return await encoded(
            cache, rig, latest, "depth", ("npy",), lambda: depth_npy(result), NPY_TYPE
        )
    return await encoded(
        cache, rig, latest, "depth", ("png16",), lambda: depth_png16(result), "image/png"
    )


@router.get(
    "/disparity/latest",
    summary="Newest disparity, colour-mapped (JET over the searched range, black = no match)",
    response_class=Response,
    responses={**ok_body("the colour-mapped disparity", IMAGE_BODY), **ERRORS},
)
async def disparity(
    rig: RigDep,
    latest: ChosenLatestDep,
    cache: EncoderDep,
    format: ImageFormat = "png",
    quality: Quality = 90,
) -> Response:
    lo = rig.config.matcher.min_disparity
    body = await cache.view(rig.name, latest, "disparity", format, quality, min_disparity=lo)
    headers = pair_headers(latest, rig)
    headers["X-Rigsync-Disparity-Range"] = f"{lo},{lo + latest.result.num_disparities}"
    return Response(body, media_type=IMAGE_TYPES[format], headers=headers)


@router.get(
    "/images/{view}/latest",
    summary="Newest camera image: 8-bit PNG (or JPEG)",
    response_class=Response,
    responses={**ok_body("the view, as format asks", IMAGE_BODY), **ERRORS},
)
async def image(
    rig: RigDep,
    latest: ChosenLatestDep,
    cache: EncoderDep,
    view: Annotated[
        Literal["left", "right", "pair", "rectified"],
        Path(
            description="left, right, pair (both views of one trigger side by side), or "
            "rectified (both rectified views side by side)"
        ),
    ],
    rectified: Annotated[bool, Query(description="rectified instead of raw")] = False,
    format: ImageFormat = "png",
    quality: Quality = 90,
) -> Response:
    body = await cache.view(rig.name, latest, view, format, quality, rectified)
    return Response(body, media_type=IMAGE_TYPES[format], headers=pair_headers(latest, rig))


@router.get(
    "/cloud/latest",
    summary="Newest point cloud: the valid points of the ROI in the rectified left optical "
    "frame (x right, y down, z forward, metres)",
    response_class=Response,
    responses={
        **ok_body(
            "format=ply: binary little-endian PLY; format=npy: (N, 3) float32 (NumPy .npy)",
            {PLY_TYPE: BINARY, NPY_TYPE: BINARY},
        ),
        **errors(409, e409="the rig has no intrinsics (a panoramic pair)"),
        **ERRORS,
    },
)
async def cloud(
    rig: RigDep,
    latest: ChosenLatestDep,
    cache: EncoderDep,
    format: Annotated[
        Literal["ply", "npy"],
        Query(description="ply: binary little-endian float x y z; npy: (N, 3) float32"),
    ] = "ply",
) -> Response:
    result = latest.result
    if result._rectifier is None:  # only the rectifier says a result has intrinsics
        raise HTTPException(
            409,
            f"rig {rig.name!r} has no point cloud: a {rig.config.kind} rig has no intrinsics",
        )
    frame = f"{rig.name} rectified left optical frame, metres, seq {latest.seq}"
    encode = {
        "ply": lambda: ply_bytes(cloud_points(result), frame),
        "npy": lambda: npy_bytes(cloud_points(result)),
    }[format]
    return await encoded(
        cache, rig, latest, "cloud", (format,), encode, PLY_TYPE if format == "ply" else NPY_TYPE
    )


# -- odometry ------------------------------------------------------------------------------
ODOMETRY_POLL_S = 0.02


class Stamp(BaseModel):
    sec: int
    nanosec: int


class OdometryLatest(BaseModel):
    """The left camera's pose relative to its first pose (the pair the rig's
    odometry started or was reset on), after the pair ``seq``."""

    seq: int = Field(description="the rig's pair (trigger sequence) this pose is of")
    stamp: Stamp
    age_s: float
    stale: bool = Field(description="older than the rig's stall limit")
    frame: Literal["optical", "body"] = Field(
        description="optical: the first left camera's (x right, y down, z forward); "
        "body: REP 103 (x forward, y left, z up)"
    )
    position: list[float] = Field(description="[x, y, z], metres")
    quaternion: list[float] = Field(description="[x, y, z, w], unit")
    features: dict[str, int] = Field(
        description="features at each stage: left, right, stereo, temporal, tracked, inliers"
    )
    reprojection_px: float | None = Field(description="median reprojection error of the inliers")
    ok: bool = Field(description="false where tracking was lost (the pose holds its last value)")
    keyframe: bool
    resets: int = Field(description="times tracking was lost since the rig's odometry started")
    origin_seq: int = Field(
        description="the pair whose pose is the origin: the first tracked since the odometry "
        "started, its calibration changed or it was reset"
    )
    estimator: str
    elapsed_ms: float = Field(description="the estimator's time for this pair")


class OdometryStatus(BaseModel):
    """What the rig's odometry has done; every figure null where it is off."""

    enabled: bool
    estimator: str | None = None
    features: str | None = None
    frame: str | None = None
    every_n_pairs: int | None = None
    offered: int | None = Field(None, description="pairs the rig published to it")
    processed: int | None = Field(None, description="pairs tracked")
    skipped: int | None = Field(
        None, description="pairs replaced by a newer one before the odometry was free"
    )
    thinned: int | None = Field(None, description="pairs left out by every_n_pairs")
    waiting_rotation: int | None = Field(
        None, description="ome3: pairs left out before a first rotation came"
    )
    resets: int | None = Field(None, description="times tracking was lost")
    manual_resets: int | None = Field(None, description="POST /rigs/{rig}/odometry/reset")
    rotations: int | None = Field(None, description="rotation inputs received")
    last_ms: float | None = Field(None, description="rectification and tracking of the last pair")
    last_seq: int | None = Field(None, description="the pair of the newest pose")
    ok: bool | None = Field(None, description="whether the newest pose kept tracking")
    waiting_for: str | None = Field(None, description="what keeps poses from coming")


FrameQuery = Annotated[
    Literal["optical", "body"] | None,
    Query(description="optical or body (REP 103); default: the config's odometry.frame"),
]


def odometry_of(rig: ManagedRig) -> OdometryWorker:
    """The rig's odometry, or 409 naming how to turn it on."""
    worker = rig.odometry
    if not rig.config.odometry.enabled or worker is None:
        how = (
            "start the rig"
            if rig.config.odometry.enabled
            else f'turn it on with PATCH /rigs/{rig.name}/odometry {{"enabled": true}}, or '
            "odometry: {enabled: true} in its config"
        )
        raise HTTPException(
            409,
            f"rig {rig.name!r} runs no odometry (odometry.enabled: "
            f"{str(rig.config.odometry.enabled).lower()}, state: {rig.state}); {how}",
        )
    if worker.unavailable is not None:
        raise HTTPException(409, f"rig {rig.name!r} has no odometry: {worker.unavailable}")
    return worker


def odometry_body(rig: ManagedRig, pose: OdometryPose, frame: str) -> dict[str, Any]:
    body = pose.to_json(frame)
    age = pose.age_s()
    body.update(age_s=age, stale=age > rig.stale_after_s())
    return body


def pose_headers(rig: ManagedRig, pose: OdometryPose) -> dict[str, str]:
    return {
        "X-Rigsync-Seq": str(pose.seq),
        "X-Rigsync-Stamp-Ns": str(pose.stamp_ns),
        "X-Rigsync-Age-Ms": f"{pose.age_s() * 1e3:.1f}",
        "X-Rigsync-Stale": "true" if pose.age_s() > rig.stale_after_s() else "false",
        "Cache-Control": "no-store",
    }


async def odometry_pose(
    rig: ManagedRig,
    wait: bool,
    after: int | None,
    timeout_s: float,
    shutdown: Shutdown | None = None,
) -> OdometryPose:
    """The newest pose, or with ``wait`` the next new one (503 while there is
    none, 504 when none came in time). Polls on the event loop, as obstacle
    reports do: a pose comes from the odometry's own thread, a pair or more
    behind the rig."""
    worker = odometry_of(rig)
    first = worker.latest
    if not wait:
        if first is None:
            raise HTTPException(
                503,
                f"rig {rig.name!r} has no odometry pose yet (state: {rig.state}, "
                f"{worker.processed} pairs tracked)",
                headers={"Retry-After": "1"},
            )
        return first
    if rig.state in ("failed", "stopped"):
        raise HTTPException(
            503, f"rig {rig.name!r} is {rig.state}: no new pose will come", {"Retry-After": "1"}
        )
    floor = after if after is not None else (first.seq if first is not None else -1)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        pose = worker.latest
        if pose is not None and pose.seq > floor:
            return pose
        if loop.time() >= deadline:
            break
        if shutdown is None:
            await asyncio.sleep(ODOMETRY_POLL_S)
        elif await shutdown.wait(ODOMETRY_POLL_S):
            raise stopping()
    raise HTTPException(
        504,
        f"no odometry pose of rig {rig.name!r} newer than seq {floor} within "
        f"timeout_s={timeout_s:g} (state: {rig.state})",
    )


@router.get(
    "/odometry/latest",
    summary="Newest visual odometry pose of the rig's left camera",
    response_model=OdometryLatest,
    responses={
        **errors(
            409, e409="the rig runs no odometry (odometry.enabled: false), or has no intrinsics"
        ),
        **ERRORS,
    },
)
async def odometry_latest(
    rig: RigDep,
    shutdown: ShutdownDep,
    frame: FrameQuery = None,
    wait: WaitQuery = False,
    after: AfterQuery = None,
    timeout_s: TimeoutQuery = 5.0,
) -> Response:
    """The pose after the newest tracked pair (``seq`` is the rig's pair, as
    in every data route), relative to the first tracked pair or the last
    reset. Poses come from the rig's odometry thread, which tracks the
    newest pair whenever it is free: on a busy machine fewer pairs than the
    rig publishes (``GET /rigs/{rig}/odometry`` counts those skipped)."""
    pose = await odometry_pose(rig, wait, after, timeout_s, shutdown)
    body = odometry_body(rig, pose, frame or rig.config.odometry.frame)
    return Response(
        json.dumps(body, separators=(",", ":")).encode(),
        media_type=JSON_TYPE,
        headers=pose_headers(rig, pose),
    )


@router.get(
    "/odometry",
    summary="The rig's odometry: pairs tracked and skipped, resets, time per pair",
    response_model=OdometryStatus,
    responses=errors(404, 422),
)
async def odometry_status(rig: RigDep) -> dict[str, Any]:
    return rig.odometry_status()
