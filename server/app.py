"""The HTTP service: rigs, their health, and their newest depth and scans.

The routes live in :mod:`rigsync.server.routes`, one router per area; this
module ties them to a rig manager whose rigs start and stop with the app, and
puts around them what every route shares: the token (:mod:`.auth`), CORS only
where the config names origins, error bodies that name the field and never a
traceback, ``HEAD`` wherever ``GET`` works, and documentation pages whose
scripts come from the installed package (a rig in a field has no internet).
"""

from __future__ import annotations

import logging
import re
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.resources import files
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from rigsync.depth.params import error_message
from rigsync.rig import version
from rigsync.rig.config import ConfigFile, default_config, rig_kinds
from rigsync.rig.manager import RigManager
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from . import remote, routes
from .auth import load_token, read_access
from .encoding import EncodeCache, tune_malloc
from .limits import BodyLimits
from .metrics import RigMetrics
from .streams import StreamHub

log = logging.getLogger(__name__)

# How long a thread may hold the GIL while another waits for it (Python's
# default: 5 ms). The rig's threads spend their time in numpy and OpenCV
# calls, each of which gives the GIL up and must take it back; while the
# event loop runs Python for many clients, each taking back waited up to the
# whole interval, so a clustering of 10 ms took 17-36 ms (p50-p99) beside a
# loop 40 % busy, and the rig's p99 rose from 68 to 91 ms; at 1 ms, 15-30 ms
# and 76 ms. Without the loop busy it changed nothing measurable (68 -> 63 ms).
SWITCH_INTERVAL_S = 0.001
DOCS_ASSETS = "/docs-assets"  # where the vendored Swagger UI and ReDoc files are served


def create_app(config: ConfigFile | None = None, config_path: Path | None = None) -> FastAPI:
    """The app for ``config`` (default: the built-in simulated rig); rigs start
    with the app and stop with it. ``config_path`` is the file ``config`` came
    from, where ``?persist=true`` writes changes. Its token is ``app.state.token``."""
    config = config or default_config()
    service = config.service
    token = load_token(service.token)
    tune_malloc()  # before the rigs' threads: bounded arenas, big buffers given back
    manager = RigManager(config, config_path)
    metrics = RigMetrics(manager)
    encoder = EncodeCache()
    streams = StreamHub(manager)
    metrics.streams = streams

    foxglove = open_foxglove(service, manager)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)  # while the service runs: see its comment
        manager.start()
        metrics.start()
        try:
            yield
        finally:
            metrics.stop()
            manager.stop()
            encoder.close()
            if foxglove is not None:
                foxglove.close()
            sys.setswitchinterval(interval)

    app = FastAPI(
        title="rigsync",
        version=version(),
        summary="Stereo rigs in the loop: sync, depth and laser scans over HTTP.",
        description=(
            "Changing a rig needs `Authorization: Bearer <token>` (`rigsync serve` prints a "
            "generated token once; `RIGSYNC_TOKEN` or the config's `service.token` set one). "
            "Reading is open unless the config sets `service.read_only_open: false`."
        ),
        lifespan=lifespan,
        docs_url=None,  # served below, from the package's own files
        redoc_url=None,
        # closed read access covers every route, including those that forget ReadAccess
        dependencies=[Depends(read_access)],
    )
    app.state.manager = manager
    app.state.config_path = config_path
    app.state.metrics = metrics
    app.state.token = token.value
    app.state.token_info = token
    app.state.read_only_open = service.read_only_open
    app.state.max_upload_bytes = service.max_upload_bytes
    app.state.encoder = encoder
    app.state.streams = streams
    app.state.foxglove = foxglove
    for router in (
        routes.service,
        routes.rigs,
        routes.health,
        routes.data,
        routes.metrics,
        routes.manage,
        routes.recording,
        routes.streams,
    ):
        app.include_router(router)
    _add_error_handlers(app)
    _add_docs(app)
    _document_401(app)
    # inside CORS, so that its refusals carry the CORS headers too
    remote.install(app)
    app.add_middleware(
        BodyLimits,
        max_body_bytes=service.max_body_bytes,
        max_upload_bytes=service.max_upload_bytes,
        body_timeout_s=service.body_timeout_s,
    )
    if service.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=service.cors_origins,
            allow_methods=["GET", "HEAD", "POST", "PUT", "PATCH", "DELETE"],
            allow_headers=["Authorization", "Content-Type"],
            expose_headers=[
                "X-Rigsync-Seq",
                "X-Rigsync-Stamp-Ns",
                "X-Rigsync-Age-Ms",
                "X-Rigsync-Stale",
            ],
        )
    app.add_middleware(HeadAsGet)
    return app


def open_foxglove(service: Any, manager: RigManager) -> Any:
    """The Foxglove WebSocket server of ``service.foxglove``, carrying every
    rig, those added later too; None without one. ``ValueError`` where it
    may not bind (closed reading, an address beyond loopback) or cannot."""
    settings = service.foxglove
    if settings is None:
        return None
    from rigsync.rig.foxglove import FoxgloveBridge

    try:
        bridge = FoxgloveBridge(
            host=settings.host,
            port=settings.port,
            read_open=service.read_only_open,
            images=settings.images,
            jpeg_quality=settings.jpeg_quality,
            depth=settings.depth,
            backlog=settings.backlog,
        )
    except RuntimeError as exc:  # the SDK's: the port taken, the address not this machine's
        raise ValueError(
            f"service.foxglove: cannot listen on {settings.host}:{settings.port}: {exc}"
        ) from None
    for rig in manager.rigs.values():
        bridge.add(rig)
    manager.on_added.append(bridge.add)
    manager.on_removed.append(bridge.remove)
    return bridge


# -- errors --------------------------------------------------------------------------


def field_name(loc: tuple[Any, ...] | list[Any]) -> str:
    """``("body", "left", "exposure_ms")`` -> ``left.exposure_ms``; a query or
    path parameter is its name; list items are ``[i]``. The tags pydantic puts
    in a location (a rig's ``kind`` of a tagged union, ``function-after[...]``)
    are not fields and are left out."""
    parts = list(loc[1:]) if loc and loc[0] in ("body", "query", "path", "header", "cookie") else []
    if not parts:
        return ".".join(str(p) for p in loc) or "body"
    kinds = set(rig_kinds())
    parts = [
        p
        for i, p in enumerate(parts)
        if not (isinstance(p, str) and "[" in p)
        and not (p in kinds and (i == 0 or isinstance(parts[i - 1], int)))
    ]
    text = ""
    for part in parts:
        if isinstance(part, int):
            text += f"[{part}]"
        elif not _PLAIN_KEY.fullmatch(str(part)):  # "", "a.b", "x y": a key, quoted
            text += f"[{str(part)!r}]"
        else:
            text += f".{part}" if text else str(part)
    return text or "body"


_PLAIN_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


class _Cut:
    """A value as an error message quotes it: at most 64 characters of its repr."""

    LIMIT = 64

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text

    @classmethod
    def of(cls, value: Any) -> Any:
        text = repr(value)
        if len(text) <= cls.LIMIT:
            return value
        return cls(f"{text[: cls.LIMIT]}... ({len(text)} characters)")


def _validation_detail(exc: RequestValidationError) -> list[dict[str, Any]]:
    """FastAPI's list of errors (``loc``, ``msg``, ``type``) with the field as
    plain text and rigsync's wording (``must be greater than 0, got -1``).
    The input is left out: it may be a whole body, or a secret."""
    out = []
    for err in exc.errors():
        loc = tuple(err.get("loc", ()))
        if err.get("type") == "json_invalid":  # loc is ("body", position)
            where = f" at position {loc[1]}" if len(loc) > 1 else ""
            reason = (err.get("ctx") or {}).get("error", "")
            field, message = "body", f"expected JSON, invalid{where}: {reason}".rstrip(": ")
        else:
            field = field_name(loc)
            try:
                message = error_message({**err, "input": _Cut.of(err.get("input"))})
            except (KeyError, IndexError, TypeError):
                message = str(err.get("msg", "invalid"))
        out.append(
            {
                "field": field,
                "message": message,
                "loc": list(loc),
                "msg": str(err.get("msg", "")),
                "type": str(err.get("type", "")),
            }
        )
    return out


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(
            status_code=422, content=jsonable_encoder({"detail": _validation_detail(exc)})
        )

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        # the traceback goes to the log, never to the client
        log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return JSONResponse(status_code=500, content={"detail": "internal error"})


# -- documentation -------------------------------------------------------------------

_UNAUTHORIZED = {
    "description": "no token, or a wrong one (`Authorization: Bearer <token>`)",
    "headers": {"WWW-Authenticate": {"schema": {"type": "string"}, "description": "Bearer"}},
    "content": {
        "application/json": {
            "schema": {
                "type": "object",
                "properties": {"detail": {"type": "string"}},
                "required": ["detail"],
            }
        }
    },
}


def _document_401(app: FastAPI) -> None:
    """Every operation that needs the token (those with the bearer scheme, and
    all of them when reading is closed) documents its 401 in the schema."""
    plain = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = plain()
        closed = not app.state.read_only_open
        for ops in schema.get("paths", {}).values():
            for op in ops.values():
                if isinstance(op, dict) and "responses" in op and (closed or op.get("security")):
                    op["responses"].setdefault("401", _UNAUTHORIZED)
                    if closed:
                        op.setdefault("security", [{"bearer": []}])
        if closed:
            schema.setdefault("components", {}).setdefault("securitySchemes", {}).setdefault(
                "bearer", {"type": "http", "scheme": "bearer"}
            )
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def docs_assets_dir() -> str:
    """The folder of Swagger UI's and ReDoc's scripts, shipped by fastapi-offline."""
    return str(files("fastapi_offline") / "static")


def _add_docs(app: FastAPI) -> None:
    app.mount(DOCS_ASSETS, StaticFiles(directory=docs_assets_dir()), name="docs-assets")

    def root(request: Request) -> str:
        return request.scope.get("root_path", "").rstrip("/")

    async def swagger(request: Request) -> HTMLResponse:
        base = root(request)
        return get_swagger_ui_html(
            openapi_url=f"{base}{app.openapi_url}",
            title=f"{app.title} - API",
            swagger_js_url=f"{base}{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{base}{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{base}{DOCS_ASSETS}/favicon.png",
            # no badge fetched from a public validator
            swagger_ui_parameters={"validatorUrl": None, "persistAuthorization": True},
        )

    async def redoc(request: Request) -> HTMLResponse:
        base = root(request)
        return get_redoc_html(
            openapi_url=f"{base}{app.openapi_url}",
            title=f"{app.title} - API",
            redoc_js_url=f"{base}{DOCS_ASSETS}/redoc.standalone.js",
            redoc_favicon_url=f"{base}{DOCS_ASSETS}/favicon.png",
            with_google_fonts=False,
        )

    # plain routes: outside the schema and outside the read-access dependency
    # (the schema itself, /openapi.json, is open too)
    app.add_route("/docs", swagger, methods=["GET"], include_in_schema=False)
    app.add_route("/redoc", redoc, methods=["GET"], include_in_schema=False)


# -- HEAD ----------------------------------------------------------------------------


class _HeadSent(Exception):
    """Stops the app once a HEAD's headers are out (a stream may never end)."""


class HeadAsGet:
    """Answer ``HEAD`` wherever ``GET`` is answered: the request runs as a
    ``GET`` and only its status and headers go out (Content-Length included,
    as HTTP asks); the app is stopped after the headers, so a HEAD of an
    endless MJPEG stream returns at once."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def headers_only(message: Message) -> None:
            if message["type"] == "http.response.start":
                await send(message)
                await send({"type": "http.response.body", "body": b"", "more_body": False})
                raise _HeadSent

        try:
            await self.app({**scope, "method": "GET"}, receive, headers_only)
        except* _HeadSent:
            pass
