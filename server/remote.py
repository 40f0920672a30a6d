"""The service's routes for a ``kind: remote`` rig (:mod:`rigsync.rig.remote`).

Data routes, streams and recording read the rig's results as they arrive from
its agent, decoded once, as they read a local rig's. Every other route of
``/rigs/{rig}`` is the agent's to answer: what the rig is, its settings, its
calibration, and every change. Those requests are handed to the agent (over
Zenoh, after this service checked the token) and the agent's answer goes back
as it is, so a refused PATCH names the field exactly as the agent's own HTTP
API would. While the agent is silent, ``GET /rigs/{rig}`` and its health are
answered here, ``degraded`` with the reason; other agent routes answer 503.
"""

from __future__ import annotations

import json

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response
from rigsync.rig.remote import AgentError, RemoteRig
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection

PREFIX = "/rigs/{rig}"

#: routes of a remote rig answered from its results here, by path template
LOCAL = frozenset(
    PREFIX + p
    for p in (
        "/depth/latest",
        "/disparity/latest",
        "/scans/latest",
        "/cloud/latest",
        "/obstacles/latest",
        "/images/{view}/latest",
        "/stream/{view}.mjpg",
        "/streams",
        "/ws",
        "/events",
        "/recording",
    )
)
#: routes answered here, degraded, while the agent is silent
OWN_WHEN_SILENT = frozenset({PREFIX, PREFIX + "/health"})


class AgentAnswer(Exception):
    """The agent's answer to a request, to be sent as it is."""

    def __init__(self, status: int, headers: dict[str, str], body: bytes) -> None:
        self.status = status
        self.headers = headers
        self.body = body


def _forwarded(conn: HTTPConnection) -> str | None:
    """The route template of a request that the agent answers, or None."""
    if conn.scope["type"] != "http":
        return None
    template = str(getattr(conn.scope.get("route"), "path", ""))
    if not template.startswith(PREFIX) or template in LOCAL:
        return None
    if template == PREFIX and conn.scope["method"] == "DELETE":
        return None  # removing the rig from this service
    return template


async def forward(rig: RemoteRig, conn: HTTPConnection) -> None:
    """Raise :class:`AgentAnswer` with the agent's answer when the agent
    answers this request (else return: the route runs here)."""
    template = _forwarded(conn)
    if template is None:
        return
    if template in OWN_WHEN_SILENT and rig.silent_for_s() is not None:
        return
    body = await conn.body() if isinstance(conn, Request) else b""
    rest = conn.url.path.removeprefix(f"/rigs/{rig.name}")
    try:
        status, headers, answer = await run_in_threadpool(
            rig.ask,
            conn.scope["method"],
            rest,
            conn.url.query,
            body,
            conn.headers.get("content-type", ""),
        )
    except AgentError as exc:
        if template in OWN_WHEN_SILENT:
            return
        raise AgentAnswer(
            exc.status, {"content-type": "application/json"}, _detail(str(exc))
        ) from None
    if rig.remote != rig.name and headers.get("content-type") == "application/json":
        answer = _renamed(answer, rig.remote, rig.name)
    raise AgentAnswer(status, headers, answer)


def _renamed(body: bytes, remote: str, name: str) -> bytes:
    """The agent's JSON answer with its name for the rig (``name``, ``rig``
    at the top) as this service names it."""
    try:
        doc = json.loads(body)
    except ValueError:
        return body
    if isinstance(doc, dict):
        for key in ("name", "rig"):
            if doc.get(key) == remote:
                doc[key] = name
    return json.dumps(doc).encode()


def _detail(text: str) -> bytes:
    return bytes(JSONResponse({"detail": text}).body)


def install(app: FastAPI) -> None:
    """Send each :class:`AgentAnswer` as it came."""

    async def answer(_: Request, exc: Exception) -> Response:
        assert isinstance(exc, AgentAnswer)
        return Response(exc.body, status_code=exc.status, headers=exc.headers)

    app.add_exception_handler(AgentAnswer, answer)
