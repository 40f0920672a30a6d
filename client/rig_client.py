"""A Python client of the rigsync service, for programs that use a rig's
results: polled (``scans``, ``depth``, ``image``) over HTTP with httpx, or
pushed (``stream_scans``, ``stream``) over the service's WebSocket.

Every failed request raises :class:`RigClientError` with the HTTP status and
the service's own ``detail`` (which names the field and the problem), so a
caller sees what the service said rather than a bare status line.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar
from urllib.parse import quote, urlsplit, urlunsplit

import cv2
import httpx
import numpy as np

TOPICS = ("scans", "health", "obstacles")
NORMAL_CLOSE = (1000, 1001, 1012)  # 1012: the service is stopping

T = TypeVar("T")


class RigClientError(Exception):
    """The service refused or failed a request: ``status`` is the HTTP status
    (or the WebSocket close code), ``detail`` the service's explanation."""

    def __init__(self, status: int, detail: object, what: str) -> None:
        self.status = status
        self.detail = detail
        self.what = what
        super().__init__(f"{what}: {status}: {_detail_text(detail)}")


def _detail_text(detail: object) -> str:
    if isinstance(detail, list):  # a 422: one entry per field
        parts = []
        for item in detail:
            if isinstance(item, dict) and "field" in item:
                parts.append(f"{item['field']}: {item.get('message', item.get('msg', ''))}")
            else:
                parts.append(str(item))
        return "; ".join(parts)
    return str(detail)


@dataclass(frozen=True)
class StreamMessage:
    """One message of ``/rigs/{rig}/ws``: ``data`` is the body of the matching
    ``GET`` route (``/scans/latest``, ``/obstacles/latest``, ``/health``);
    ``stamp`` is the pair's trigger time (wall clock, UNIX seconds), or the
    sampling time for health; ``dropped`` counts the pairs this client lost by
    reading too slowly."""

    topic: str
    seq: int | None
    stamp: float
    dropped: int
    data: dict[str, Any]

    @classmethod
    def parse(cls, text: str | bytes) -> StreamMessage:
        doc = json.loads(text)
        stamp = doc.get("stamp") or {"sec": 0, "nanosec": 0}
        return cls(
            topic=doc["topic"],
            seq=doc.get("seq"),
            stamp=stamp["sec"] + stamp["nanosec"] / 1e9,
            dropped=int(doc.get("dropped", 0)),
            data=doc.get("data") or {},
        )


class RigClient:
    """The service at ``url`` (e.g. ``http://127.0.0.1:8000``); ``token`` is
    sent as ``Authorization: Bearer`` (needed to change a rig, and to read
    where the service closed read access)."""

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> RigClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- HTTP ---------------------------------------------------------------------------
    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        what = f"{method} {path}"
        try:
            resp = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise RigClientError(0, f"{type(exc).__name__}: {exc}", what) from exc
        if resp.status_code >= 400:
            try:
                detail = resp.json().get("detail", resp.text)
            except (ValueError, AttributeError):
                detail = resp.text[:500] or resp.reason_phrase
            raise RigClientError(resp.status_code, detail, what)
        return resp

    def _json(self, path: str, **params: Any) -> Any:
        return self._request("GET", path, params=params or None).json()

    @staticmethod
    def _rig(rig: str) -> str:
        return f"/rigs/{quote(rig, safe='')}"

    def rigs(self) -> list[dict[str, Any]]:
        """Every rig: name, kind, state, pairs and output rate."""
        return self._json("/rigs")

    def health(self, rig: str) -> dict[str, Any]:
        """The rig's health: state, rates, drops, skew, gain, devices."""
        return self._json(f"{self._rig(rig)}/health")

    def scans(self, rig: str, wait: bool = False) -> dict[str, Any]:
        """The newest horizontal and vertical scans (sensor_msgs/LaserScan
        fields, null ranges where there is no return); ``wait`` for the next
        new pair instead of the newest."""
        return self._json(f"{self._rig(rig)}/scans/latest", **({"wait": "true"} if wait else {}))

    def depth(self, rig: str) -> np.ndarray:
        """The newest depth image: float32 metres, NaN/inf where there is none."""
        resp = self._request("GET", f"{self._rig(rig)}/depth/latest", params={"format": "npy"})
        return np.load(io.BytesIO(resp.content), allow_pickle=False)

    def image(self, rig: str, view: str = "left") -> np.ndarray:
        """The newest ``left``, ``right``, ``pair`` or ``rectified`` image,
        decoded from the service's lossless PNG."""
        resp = self._request("GET", f"{self._rig(rig)}/images/{quote(view, safe='')}/latest")
        img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise RigClientError(resp.status_code, "the image did not decode as PNG", view)
        return img

    def set_camera(self, rig: str, **settings: Any) -> dict[str, Any]:
        """Change camera settings live (``exposure_ms``, ``gain``, ``auto_gain``,
        ``fps``, and which camera, as ``PATCH /rigs/{rig}/camera`` takes them);
        needs the token. Returns the service's answer."""
        return self._request("PATCH", f"{self._rig(rig)}/camera", json=settings).json()

    # -- WebSocket ---------------------------------------------------------------------------
    def _ws_url(self, rig: str) -> str:
        parts = urlsplit(self.url)
        scheme = {"http": "ws", "https": "wss"}.get(parts.scheme, parts.scheme)
        path = parts.path.rstrip("/") + f"{self._rig(rig)}/ws"
        return urlunsplit((scheme, parts.netloc, path, "", ""))

    def stream(
        self, rig: str, topics: Iterable[str] = ("scans",), decimation: int = 1
    ) -> MessageStream[StreamMessage]:
        """Messages of ``topics`` (scans, health, obstacles) as the rig
        publishes them, every ``decimation``-th pair; ends when the service
        closes the stream normally (the rig removed, the service stopping),
        raises :class:`RigClientError` otherwise. ``async for`` it, or
        ``async with`` it to close the connection at a ``break``."""
        return self._subscribe(rig, list(topics), decimation, lambda msg: msg)

    def stream_scans(self, rig: str, decimation: int = 1) -> MessageStream[dict[str, Any]]:
        """Each new pair's scans, as :meth:`scans` returns them (see :meth:`stream`)."""
        return self._subscribe(rig, ["scans"], decimation, lambda msg: msg.data)

    def _subscribe(
        self, rig: str, topics: list[str], decimation: int, convert: Callable[[StreamMessage], T]
    ) -> MessageStream[T]:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        return MessageStream(
            self._ws_url(rig),
            headers,
            topics,
            decimation,
            self.timeout_s,
            f"WebSocket {self._rig(rig)}/ws",
            convert,
        )


class MessageStream(Generic[T]):
    """One WebSocket subscription: an async iterator, and an async context
    manager that closes it.

    A class rather than an async generator on purpose: ``break`` out of
    ``async for`` over a generator left it (and websockets' own generators
    inside it) to asyncio's shutdown, which closed them all at once and
    logged "aclose(): asynchronous generator is already running". This holds
    no suspended frame; the connection is closed by :meth:`aclose` (or at the
    end of ``async with``), or when the service ends the stream."""

    def __init__(
        self,
        url: str,
        headers: dict[str, str] | None,
        topics: list[str],
        decimation: int,
        timeout_s: float,
        what: str,
        convert: Callable[[StreamMessage], T],
    ) -> None:
        self.url, self.headers, self.topics, self.what = url, headers, topics, what
        self._decimation, self._timeout_s, self._convert = decimation, timeout_s, convert
        self._conn: Any = None
        self._ended = False

    def __aiter__(self) -> MessageStream[T]:
        return self

    async def __aenter__(self) -> MessageStream[T]:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the connection (idempotent); the iteration then ends."""
        self._ended = True
        conn, self._conn = self._conn, None
        if conn is not None:
            await conn.close()

    def __del__(self) -> None:
        # dropped at a plain ``break``: close the socket (no closing handshake
        # can be awaited here), rather than leave it to the loop's end
        conn = self._conn
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.transport.close()

    async def __anext__(self) -> T:
        from websockets.exceptions import ConnectionClosed

        if self._ended:
            raise StopAsyncIteration
        if self._conn is None:
            self._conn = await self._open()
        try:
            while True:
                msg = StreamMessage.parse(await self._conn.recv())
                if msg.topic == "error":
                    raise RigClientError(1008, msg.data.get("detail", msg.data), self.what)
                if msg.topic in self.topics:
                    return self._convert(msg)
        except ConnectionClosed as exc:
            await self.aclose()
            code = exc.rcvd.code if exc.rcvd is not None else 1006
            if code in NORMAL_CLOSE:
                raise StopAsyncIteration from None
            reason = exc.rcvd.reason if exc.rcvd is not None else "connection lost"
            raise RigClientError(code, reason, self.what) from None
        except BaseException:
            await self.aclose()
            raise

    async def _open(self) -> Any:
        import websockets
        from websockets.exceptions import InvalidStatus

        try:
            conn = await websockets.connect(
                self.url, additional_headers=self.headers, open_timeout=self._timeout_s
            )
        except InvalidStatus as exc:
            body = exc.response.body or b""
            try:
                detail = json.loads(body).get("detail", body.decode(errors="replace"))
            except (ValueError, AttributeError):
                detail = body.decode(errors="replace") or exc.response.reason_phrase
            raise RigClientError(exc.response.status_code, detail, self.what) from None
        except (OSError, TimeoutError) as exc:
            raise RigClientError(0, f"{type(exc).__name__}: {exc}", self.what) from exc
        try:
            await conn.send(json.dumps({"topics": self.topics, "decimation": self._decimation}))
        except BaseException:
            await conn.close()
            raise
        return conn
