"""Streams of a rig's results, pushed as they are published:

- ``GET /rigs/{rig}/stream/{view}.mjpg``: MJPEG (``multipart/x-mixed-replace``)
  of the left, right, pair, rectified (both views) or disparity (colour-mapped)
  image, at most ``?fps=`` parts a second (default: every pair) at JPEG
  ``?quality=``;
- ``/rigs/{rig}/ws``: a WebSocket of JSON messages
  ``{"topic", "seq", "stamp", "dropped", "data"}`` for the topics ``scans``
  and ``obstacles`` (once per pair), ``odometry`` (once per tracked pair, the
  pose in the config's ``odometry.frame``) and ``health`` (once a second); a first
  message ``{"topics": [...], "decimation": n}`` chooses the topics and keeps
  every n-th pair;
- ``GET /rigs/{rig}/events``: Server-Sent Events, ``event: health`` once a second.

Every message's ``data`` is the body of the matching ``GET`` route
(``/scans/latest``, ``/obstacles/latest``, ``/odometry/latest``, ``/health``), so a client reads a
streamed result exactly as a polled one. Each client has its own small queue
(:mod:`rigsync.server.streams`): one that falls behind loses the oldest
pairs, counted in ``dropped``, and never slows the rig or anyone else.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Request, WebSocket
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, Field
from rigsync.rig.managed import ManagedRig, RigResult
from rigsync.rig.manager import RigManager
from rigsync.rig.odometry import OdometryPose
from rigsync.rig.remote import RemoteRig
from starlette.websockets import WebSocketDisconnect, WebSocketState

from ..api_models import RigHealth
from ..encoding import EncodeCache
from ..metrics import RigMetrics
from ..shutdown import Shutdown
from ..streams import RigStream, StreamHub, Subscriber, hub_of
from .data import obstacles as obstacles_route
from .data import odometry_body
from .data import scans as scans_route
from .deps import BINARY, TEXT, RigDep, errors, get_encoder
from .health import rig_health

log = logging.getLogger(__name__)

router = APIRouter(prefix="/rigs/{rig}", tags=["streams"])

View = Literal["left", "right", "pair", "rectified", "disparity"]
TOPICS = ("scans", "health", "obstacles", "odometry")
DEFAULT_TOPICS = ("scans", "health")  # obstacles cost a clustering thread: on request
BOUNDARY = "rigsync-frame"
HEALTH_PERIOD_S = 1.0
FIRST_MESSAGE_S = 0.5  # how long a new WebSocket waits for its subscription
RIG_CHECK_S = 1.0  # how often an idle stream checks that its rig is still there
ODOMETRY_CHECK_S = 0.05  # how often a stream of odometry looks for a new pose between pairs
MAX_DECIMATION = 10_000

# WebSocket close codes
POLICY = 1008  # a bad subscription message
GOING_AWAY = 1001  # the rig was removed
INTERNAL = 1011  # a fault of the service (logged)
RESTARTING = 1012  # the service is stopping (as uvicorn closes at shutdown)
NOT_FOUND = 4404  # no such rig (where the server cannot answer 404 before the upgrade)


def hub(request: Request) -> StreamHub:
    return hub_of(request.app)


def stamp_dict(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


# -- images -----------------------------------------------------------------------------
async def jpeg(
    cache: EncodeCache, rig: ManagedRig, latest: RigResult, view: str, quality: int
) -> bytes:
    """The JPEG of ``view``, made by the app's encode-once cache under the same
    key as ``GET /images/{view}/latest?format=jpeg`` (or ``/disparity/latest``):
    a polling client and any number of stream viewers share one encoding."""
    lo = rig.config.matcher.min_disparity
    return await cache.view(rig.name, latest, view, "jpeg", quality, min_disparity=lo)


class Pacer:
    """At most ``fps`` accepted results a second (None: all of them). A result
    within a fifth of a period of its due time is taken, so a 20 Hz rig paced
    to 10 fps keeps every other pair despite jitter."""

    def __init__(self, fps: float | None) -> None:
        self.period = 1.0 / fps if fps else 0.0
        self.due = 0.0

    def take(self, now: float) -> bool:
        if not self.period:
            return True
        if now + 0.2 * self.period < self.due:
            return False
        # on cadence, the next is a period after this one was due; after a
        # gap (no results for a while) the cadence starts again from now
        self.due = max(self.due, now - 0.2 * self.period) + self.period
        return True


def still_there(manager: RigManager, rig: ManagedRig) -> bool:
    return manager.get(rig.name) is rig


async def next_result(
    stream: RigStream, sub: Subscriber, manager: RigManager, timeout_s: float = RIG_CHECK_S
) -> RigResult | None:
    """The client's next result; None when none came within ``timeout_s``;
    raises :class:`LookupError` once the rig has been removed."""
    try:
        return await asyncio.wait_for(stream.get(sub), timeout_s)
    except TimeoutError:
        if not still_there(manager, stream.rig):
            raise LookupError(stream.rig.name) from None
        return None


@router.get(
    "/stream/{view}.mjpg",
    summary="MJPEG stream of a camera view, the rectified pair or the disparity",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {f"multipart/x-mixed-replace; boundary={BOUNDARY}": {"schema": BINARY}},
            "description": "one JPEG part per pair (at most fps a second); each part's "
            "headers carry X-Rigsync-Seq, X-Rigsync-Stamp-Ns and X-Rigsync-Dropped "
            "(pairs this client lost by falling behind)",
        },
        **errors(404, 422, e422="unknown view, fps or quality out of range"),
    },
)
async def mjpeg(
    request: Request,
    rig: RigDep,
    view: Annotated[View, Path(description="left, right, pair, rectified or disparity")],
    fps: Annotated[
        float | None,
        Query(gt=0, le=200, description="most parts a second (default: every pair)"),
    ] = None,
    quality: Annotated[int, Query(ge=1, le=100, description="JPEG quality")] = 80,
) -> StreamingResponse:
    stream = hub(request).stream(rig)
    manager: RigManager = request.app.state.manager
    cache = await get_encoder(request)

    async def parts() -> AsyncIterator[bytes]:
        sub = stream.subscribe("mjpeg", size=2)
        pacer = Pacer(fps)
        try:
            while True:
                try:
                    latest = await next_result(stream, sub, manager)
                except LookupError:
                    return  # the rig was removed, or the service stops: the stream ends
                if latest is None or not pacer.take(time.monotonic()):
                    continue
                body = await jpeg(cache, rig, latest, view, quality)
                head = (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(body)}\r\nX-Rigsync-Seq: {latest.seq}\r\n"
                    f"X-Rigsync-Stamp-Ns: {latest.stamp_ns}\r\n"
                    f"X-Rigsync-Dropped: {sub.dropped}\r\n\r\n"
                )
                yield head.encode() + body + b"\r\n"
        finally:
            stream.unsubscribe(sub)

    return StreamingResponse(
        parts(),
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )


# -- JSON documents, once per result (or per half second for health) ----------------------
async def scans_json(cache: EncodeCache, rig: ManagedRig, latest: RigResult) -> str:
    """The body of ``GET /rigs/{rig}/scans/latest`` for ``latest``: its scans
    encoded once per pair by the app's cache, the provenance per message."""
    return bytes((await scans_route(rig, latest, cache)).body).decode()


async def obstacles_json(stream: RigStream) -> tuple[int, int, str] | None:
    """The newest obstacle report as (seq, stamp_ns, the body of ``GET
    /obstacles/latest``), or None while there is none; asking keeps the rig's
    on-request clustering going."""
    rig = stream.rig
    report = rig.obstacle_report(timeout_s=0.0)  # never blocks: marks the demand
    if report is None:
        return None

    async def make() -> str:
        # wait=False: the route answers at once, and never watches the stopping
        resp = await obstacles_route(rig, Shutdown(), wait=False, after=None, timeout_s=5.0)
        return bytes(resp.body).decode()

    text = await stream.encoded(("obstacles", report.seq, report.stamp_ns), make)
    return report.seq, report.stamp_ns, text


async def odometry_json(stream: RigStream, pose: OdometryPose, frame: str) -> str:
    """The body of ``GET /odometry/latest?frame=`` for ``pose``, encoded
    once per pose for every client."""

    async def make() -> str:
        return json.dumps(odometry_body(stream.rig, pose, frame), separators=(",", ":"))

    return await stream.encoded(("odometry", pose.seq, pose.published, frame), make)


async def health_json(stream: RigStream, metrics: RigMetrics) -> str:
    """The rig's ``GET /rigs/{rig}/health`` body, computed at most twice a
    second however many clients stream it."""

    def make() -> str:
        rig = stream.rig
        agents = rig.route_health() if isinstance(rig, RemoteRig) else None
        doc = agents if agents is not None else rig_health(rig, metrics)
        return RigHealth.model_validate(doc).model_dump_json()

    bucket = int(time.monotonic() * 2)
    return await stream.encoded(("health", bucket), lambda: asyncio.to_thread(make))


def message(topic: str, seq: int | None, stamp_ns: int, dropped: int, body: str) -> str:
    """The envelope of every WebSocket message (``body`` is JSON already)."""
    stamp = json.dumps(stamp_dict(stamp_ns), separators=(",", ":"))
    seq_text = "null" if seq is None else str(seq)
    return (
        f'{{"topic":"{topic}","seq":{seq_text},"stamp":{stamp},"dropped":{dropped},"data":{body}}}'
    )


# -- WebSocket ------------------------------------------------------------------------------
class SubscriptionError(ValueError):
    pass


def parse_subscription(text: str) -> tuple[tuple[str, ...], int]:
    """``{"topics": [...], "decimation": n}`` -> (topics, n); both keys optional."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SubscriptionError(f"subscription: not JSON ({exc.msg} at {exc.pos})") from None
    if not isinstance(doc, dict):
        raise SubscriptionError(
            f'subscription: expected an object {{"topics": [...], "decimation": n}}, '
            f"got {type(doc).__name__}"
        )
    unknown = sorted(set(doc) - {"topics", "decimation"})
    if unknown:
        raise SubscriptionError(
            f"subscription: unknown keys {unknown}; expected 'topics' and 'decimation'"
        )
    topics = doc.get("topics", list(DEFAULT_TOPICS))
    if not isinstance(topics, list) or not topics or not all(isinstance(t, str) for t in topics):
        raise SubscriptionError(
            f"topics: expected a non-empty list of names from {list(TOPICS)}, got {topics!r:.80}"
        )
    bad = [t for t in topics if t not in TOPICS]
    if bad:
        raise SubscriptionError(f"topics: unknown {bad!r:.80}; expected some of {list(TOPICS)}")
    n = doc.get("decimation", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_DECIMATION:
        raise SubscriptionError(
            f"decimation: expected an integer from 1 to {MAX_DECIMATION} "
            f"(keep every n-th pair), got {n!r:.40}"
        )
    return tuple(dict.fromkeys(topics)), n


async def refuse(websocket: WebSocket, detail: str) -> None:
    """An error message, then close with the policy-violation code."""
    with contextlib.suppress(Exception):
        await websocket.send_text(
            message("error", None, time.time_ns(), 0, json.dumps({"detail": detail}))
        )
        await websocket.close(POLICY, reason=detail[:120])


@router.websocket("/ws", name="rig_ws")
async def rig_ws(websocket: WebSocket, rig: str) -> None:
    """Pushes a rig's scans, obstacles and health (see the module's docstring)."""
    manager: RigManager = websocket.app.state.manager
    found = manager.get(rig)
    if found is None:
        names = ", ".join(manager.rigs) or "none"
        detail = f"no rig named {rig[:64]!r} (rigs: {names})"
        try:
            await websocket.send_denial_response(JSONResponse({"detail": detail}, 404))
        except RuntimeError:  # the server has no denial responses: close before accepting
            await websocket.close(NOT_FOUND, reason=detail[:120])
        return
    await websocket.accept()
    stream = hub_of(websocket.app).stream(found)
    try:
        first = await asyncio.wait_for(websocket.receive_text(), FIRST_MESSAGE_S)
    except TimeoutError:
        topics: tuple[str, ...] = DEFAULT_TOPICS
        every = 1
    except WebSocketDisconnect:
        return
    else:
        try:
            topics, every = parse_subscription(first)
        except SubscriptionError as exc:
            await refuse(websocket, str(exc))
            return
    cache = await get_encoder(websocket)  # type: ignore[arg-type]  # it reads only .app
    await Session(websocket, stream, manager, topics, every, cache).run()


class Session:
    """One WebSocket client: a reader of its further subscription messages and
    a sender of what its queue and the health clock give it."""

    def __init__(
        self,
        websocket: WebSocket,
        stream: RigStream,
        manager: RigManager,
        topics: tuple[str, ...],
        every: int,
        cache: EncodeCache,
    ) -> None:
        self.ws = websocket
        self.stream = stream
        self.manager = manager
        self.topics = topics
        self.every = every
        self.sub = stream.subscribe("ws", every=every)
        self.metrics = websocket.app.state.metrics
        self.cache = cache
        self.next_health = time.monotonic()
        self.health_seq = 0
        self.obstacle_seq: int | None = None
        self.odometry_sent: object = None  # the pose last sent (a reset may repeat a seq)

    async def run(self) -> None:
        reader = asyncio.create_task(self.read())
        try:
            await self.send_subscribed()
            await self.send_loop(reader)
        except (WebSocketDisconnect, OSError):
            pass  # the client went away mid-send
        except Exception:
            log.exception("rig %s: WebSocket client %d failed", self.stream.name, self.sub.id)
            with contextlib.suppress(Exception):
                await self.ws.close(INTERNAL, reason="internal error (logged by the service)")
        finally:
            reader.cancel()
            self.stream.unsubscribe(self.sub)
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await reader

    async def send_subscribed(self) -> None:
        body = json.dumps({"topics": list(self.topics), "decimation": self.every})
        await self.ws.send_text(message("subscribed", None, time.time_ns(), 0, body))

    async def read(self) -> str | None:
        """Further subscriptions replace the first; returns why to close (or
        None when the client left)."""
        while True:
            try:
                text = await self.ws.receive_text()
            except (WebSocketDisconnect, RuntimeError):
                return None
            except KeyError:  # a binary message: receive_text finds no "text"
                return "subscription: expected a text message holding JSON, got binary"
            try:
                self.topics, self.every = parse_subscription(text)
            except SubscriptionError as exc:
                return str(exc)
            self.stream.set_every(self.sub, self.every)
            await self.send_subscribed()

    async def send_loop(self, reader: asyncio.Task[str | None]) -> None:
        while True:
            if reader.done():
                reason = reader.result()
                if reason is not None:
                    await refuse(self.ws, reason)
                return
            now = time.monotonic()
            if "health" in self.topics and now >= self.next_health:
                await self.send_health()
                self.next_health = max(self.next_health + HEALTH_PERIOD_S, now)
            per_pair = any(t in self.topics for t in ("scans", "obstacles", "odometry"))
            self.stream.pause(self.sub, not per_pair)
            wait = RIG_CHECK_S
            if "health" in self.topics:
                wait = min(wait, max(0.0, self.next_health - time.monotonic()))
            if "odometry" in self.topics:
                # a pose comes from the odometry's thread after its pair was
                # published: looked for between pairs too, not only with the next
                wait = min(wait, ODOMETRY_CHECK_S)
                await self.send_odometry()
            if not per_pair:
                await asyncio.wait({reader}, timeout=wait)
                if self.stream.ended or not still_there(self.manager, self.stream.rig):
                    return await self.going_away()
                continue
            try:
                latest = await next_result(self.stream, self.sub, self.manager, max(wait, 0.01))
            except LookupError:
                return await self.going_away()
            if latest is not None:
                await self.send_pair(latest)

    async def send_pair(self, latest: RigResult) -> None:
        """A pair's messages, each made once for every client that has lost as
        many pairs (the envelope's ``dropped``: all of them, while none is
        behind) and sent as that one string."""
        dropped = self.sub.dropped
        if "scans" in self.topics:

            async def scans() -> str:
                return await scans_json(self.cache, self.stream.rig, latest)

            await self.send_shared("scans", latest.seq, latest.stamp_ns, dropped, scans)
        if "obstacles" in self.topics:
            found = await obstacles_json(self.stream)
            if found is not None and found[0] != self.obstacle_seq:
                self.obstacle_seq = found[0]
                seq, stamp_ns, body = found

                async def obstacles() -> str:
                    return body

                await self.send_shared("obstacles", seq, stamp_ns, dropped, obstacles)

    async def send_shared(
        self,
        topic: str,
        seq: int,
        stamp_ns: int,
        dropped: int,
        body: Callable[[], Awaitable[str]],
    ) -> None:
        """``topic``'s message for pair ``seq``, the one string made by the
        first client with this ``dropped`` to send it."""

        async def make() -> str:
            return message(topic, seq, stamp_ns, dropped, await body())

        key = ("message", topic, seq, stamp_ns, dropped)
        await self.ws.send_text(await self.stream.encoded(key, make))

    async def send_odometry(self) -> None:
        """The newest pose, once (nothing while the rig runs no odometry)."""
        worker = self.stream.rig.odometry
        pose = worker.latest if worker is not None else None
        if worker is None or pose is None or pose is self.odometry_sent:
            return
        self.odometry_sent = pose
        body = await odometry_json(self.stream, pose, worker.config.frame)
        await self.ws.send_text(
            message("odometry", pose.seq, pose.stamp_ns, self.sub.dropped, body)
        )

    async def send_health(self) -> None:
        body = await health_json(self.stream, self.metrics)
        latest = self.stream.rig.latest
        seq = latest.seq if latest is not None else None
        await self.ws.send_text(message("health", seq, time.time_ns(), self.sub.dropped, body))

    async def going_away(self) -> None:
        if self.ws.client_state == WebSocketState.CONNECTED:
            code, reason = GOING_AWAY, f"rig {self.stream.rig.name!r} was removed"
            if self.stream.ended:
                code, reason = RESTARTING, "the service is stopping"
            with contextlib.suppress(Exception):
                await self.ws.close(code, reason=reason)


# -- the clients -----------------------------------------------------------------------------
class StreamClient(BaseModel):
    id: int
    kind: str = Field(description="ws or mjpeg")
    every: int = Field(description="decimation: keeps every n-th published pair")
    queued: int = Field(description="pairs put on the client's queue")
    dropped: int = Field(description="queued pairs lost because the client was behind")
    delivered: int = Field(description="pairs the client's task took to send")
    pending: int = Field(description="pairs waiting on the queue now")
    since: float = Field(description="when the client connected (UNIX seconds)")


class StreamClients(BaseModel):
    rig: str
    dropped_total: int = Field(description="pairs lost by every client since the service started")
    delivered_total: int
    clients: list[StreamClient]


@router.get(
    "/streams",
    response_model=StreamClients,
    summary="The rig's streaming clients, and the pairs each lost by falling behind",
    responses=errors(404, 422),
)
async def stream_clients(request: Request, rig: RigDep) -> dict[str, object]:
    streams = hub(request)
    streams.stream(rig)
    return {
        "rig": rig.name,
        "dropped_total": streams.dropped_total(rig.name),
        "delivered_total": streams.delivered_total(rig.name),
        "clients": streams.clients(rig.name),
    }


# -- Server-Sent Events -----------------------------------------------------------------------
@router.get(
    "/events",
    summary="Server-Sent Events: the rig's health once a second",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {"schema": TEXT}},
            "description": "`event: health` with `data:` the body of GET /rigs/{rig}/health",
        },
        **errors(404, 422),
    },
)
async def events(request: Request, rig: RigDep) -> StreamingResponse:
    stream = hub(request).stream(rig)
    manager: RigManager = request.app.state.manager
    metrics = request.app.state.metrics
    shutdown = hub(request).shutdown

    async def lines() -> AsyncIterator[bytes]:
        n = 0
        due = time.monotonic()
        yield b"retry: 2000\n\n"
        while still_there(manager, rig):
            body = await health_json(stream, metrics)
            n += 1
            yield f"id: {n}\nevent: health\ndata: {body}\n\n".encode()
            due = max(due + HEALTH_PERIOD_S, time.monotonic())
            if await shutdown.wait(due - time.monotonic()):
                return  # the service is stopping: the stream ends, cleanly

    return StreamingResponse(
        lines(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )
