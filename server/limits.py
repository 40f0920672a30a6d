"""Limits on request bodies, applied before any route reads one.

FastAPI reads and parses a body before it runs a route's dependencies, so
without this a 200 MB JSON body sent with no token was read whole (and the
server's memory grew by several times that) before the 401.  This middleware
works on the raw ASGI messages, in front of the routes:

* a mutation sent without the service's token is answered 401 before a byte
  of its body is read;
* a ``Content-Length`` over the route's cap is answered 413 at once; a chunked
  body is counted as it arrives and refused as soon as it passes the cap;
* a body that stops arriving (a ``Content-Length`` larger than what is sent)
  is answered 408 after ``body_timeout_s`` instead of holding a worker.

The caps are ``service.max_body_bytes`` (1 MiB: JSON bodies) and, for the
routes marked :func:`upload`, ``service.max_upload_bytes`` (16 MiB).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from fastapi import HTTPException
from fastapi.routing import APIRoute
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .auth import require_token, token_matches

F = TypeVar("F", bound=Callable[..., Any])

MAX_BODY_BYTES = 1 << 20
BODY_TIMEOUT_S = 10.0


def upload(endpoint: F) -> F:
    """Mark a route whose body is a file: it gets ``max_upload_bytes``."""
    endpoint.body_limit = "upload"  # type: ignore[attr-defined]
    return endpoint


class BodyRefused(HTTPException):
    """Raised from the body's ``receive`` inside a route; FastAPI passes an
    ``HTTPException`` from reading a body through unchanged."""


def _needs_token(dependant: Any) -> bool:
    return any(dep.call is require_token or _needs_token(dep) for dep in dependant.dependencies)


def _api_routes(
    routes: Iterable[Any], prefix: str, needs_token: bool
) -> Iterator[tuple[str, bool, APIRoute]]:
    """Every API route as (the prefix it was included under, whether its
    inclusion adds the token, the route). FastAPI up to 0.16x copied an
    included router's routes into the app's list; later versions keep the
    router whole (``original_router``, with the inclusion's own prefix and
    dependencies beside it)."""
    for route in routes:
        if isinstance(route, APIRoute):
            yield prefix, needs_token, route
            continue
        inner = getattr(route, "original_router", None)
        if inner is None:
            continue
        context = getattr(route, "include_context", None)
        added = getattr(context, "dependencies", None) or ()
        yield from _api_routes(
            inner.routes,
            prefix + (getattr(context, "prefix", "") or ""),
            needs_token or any(getattr(d, "dependency", None) is require_token for d in added),
        )


class BodyLimits:
    def __init__(
        self,
        app: ASGIApp,
        max_body_bytes: int = MAX_BODY_BYTES,
        max_upload_bytes: int = 16 << 20,
        body_timeout_s: float = BODY_TIMEOUT_S,
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.max_upload_bytes = max_upload_bytes
        self.body_timeout_s = body_timeout_s
        self._routes: dict[int, tuple[bool, int]] = {}

    def _route(self, scope: Scope) -> tuple[bool, int]:
        """(needs the token, body cap) of the route ``scope`` goes to."""
        router = getattr(scope.get("app"), "router", None)
        path = scope.get("path", "")
        for prefix, included_token, route in _api_routes(getattr(router, "routes", ()), "", False):
            if not path.startswith(prefix):
                continue
            match, _ = route.matches({**scope, "path": path[len(prefix) :]} if prefix else scope)
            if match is Match.FULL:
                known = self._routes.get(id(route))
                if known is None:
                    big = getattr(route.endpoint, "body_limit", None) == "upload"
                    limit = self.max_upload_bytes if big else self.max_body_bytes
                    needs = included_token or _needs_token(route.dependant)
                    known = self._routes[id(route)] = (needs, limit)
                return known
        return False, self.max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        needs_token, limit = self._route(scope)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        if needs_token:
            scheme, _, given = headers.get("authorization", "").partition(" ")
            token = getattr(getattr(scope.get("app"), "state", None), "token", None)
            if token is not None and not (
                scheme.lower() == "bearer" and token_matches(given.strip(), token)
            ):
                detail = (  # the words of auth.require_token, which answers after the body
                    "Authorization: the bearer token is wrong"
                    if scheme.lower() == "bearer" and given.strip()
                    else "Authorization: expected 'Bearer <token>', got none"
                )
                await _answer(send, 401, detail, {"www-authenticate": "Bearer"})
                return
        declared = headers.get("content-length")
        if declared is not None:
            if not declared.isdigit():
                await _answer(
                    send, 400, f"Content-Length: expected a whole number, got {declared!r}"
                )
                return
            if int(declared) > limit:
                await _answer(
                    send,
                    413,
                    f"body: expected at most {limit} bytes, got Content-Length {declared}",
                )
                return
        received = 0
        pending = True  # body still to come: waits on it are timed

        async def limited() -> Message:
            nonlocal received, pending
            if not pending:
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), self.body_timeout_s)
            except TimeoutError:
                raise BodyRefused(
                    408,
                    f"body: {received} bytes arrived, then none for {self.body_timeout_s:g} s "
                    "(a Content-Length larger than the body?)",
                    headers={"connection": "close"},
                ) from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyRefused(
                        413,
                        f"body: expected at most {limit} bytes, got more",
                        headers={"connection": "close"},
                    )
                pending = bool(message.get("more_body"))
            else:
                pending = False
            return message

        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited, tracked)
        except BodyRefused as exc:  # read outside a route (a middleware's own read)
            if started:
                raise
            await _answer(send, exc.status_code, str(exc.detail), dict(exc.headers or {}))


async def _answer(
    send: Send, status: int, detail: str, headers: dict[str, str] | None = None
) -> None:
    """A JSON ``{"detail": ...}`` answer, as the routes' own errors, closing the
    connection: the body that was not read must not be taken for the next request."""
    body = json.dumps({"detail": detail}).encode()
    raw = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
        *((k.encode("latin-1"), v.encode("latin-1")) for k, v in (headers or {}).items()),
    ]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})
