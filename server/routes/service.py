"""The service itself: where to look, whether everything runs, and whether it
is ready for traffic; and the dashboard, the page a browser gets at ``/``.

``/`` answers by content negotiation: a client that prefers ``text/html`` (a
browser) gets the dashboard, every other client (curl, httpx, the Python
client, ``Accept: application/json``) the JSON :class:`Index` it always got.
The answer says ``Vary: Accept`` so a cache in front keeps the two apart.

The dashboard's files (``/static/...``) come from the installed package, with
no build step and nothing fetched from the network: a rig in a field has no
internet. They are revalidated on every load (``no-cache`` with an ``ETag``), so
a service upgraded in place never serves a stale script next to a new page.

Links in ``/`` are paths, not URLs built from the request's ``Host`` header: a
forged ``Host`` must not put another site's address into the service's answers
(a cache in front would keep it for everyone)."""

from __future__ import annotations

import hashlib
import time
from importlib.resources import files

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, Field
from rigsync.rig import version
from starlette.requests import HTTPConnection

from ..api_models import Health, Index
from ..auth import READ_COOKIE, RequireToken, public_read, read_key
from .deps import ManagerDep

router = APIRouter(tags=["service"])


class RigReadiness(BaseModel):
    state: str = Field(description="starting | running | degraded | stopped | failed")
    reason: str | None = Field(None, description="why the rig is not running, where known")


class Ready(BaseModel):
    ready: bool = Field(description="true when every configured rig is running")
    rigs: dict[str, RigReadiness]
    reasons: list[str] = Field(description="one line per rig that is not running")


#: the dashboard's files and their types; nothing else is served from the folder
STATIC_TYPES = {
    "index.html": "text/html; charset=utf-8",
    "dashboard.js": "text/javascript; charset=utf-8",
    "dashboard.css": "text/css; charset=utf-8",
}
#: Foxglove's app, opening a WebSocket data source: the dashboard appends the
#: live view's URL (encoded) as the page reaches it
FOXGLOVE_APP_URL = "https://app.foxglove.dev/~/view?ds=foxglove-websocket&ds.url="
STATIC_CACHE = "no-cache"  # keep a copy, but ask (If-None-Match) before using it


def _load(name: str) -> tuple[bytes, str]:
    data = (files("rigsync.server") / "static" / name).read_bytes()
    return data, '"' + hashlib.sha256(data).hexdigest()[:20] + '"'


#: read together when the service starts, so that an upgrade installed under a
#: running service cannot hand a browser the page of one version and the script of another
_STATIC = {name: _load(name) for name in STATIC_TYPES}


def static_file(name: str) -> tuple[bytes, str]:
    """The bytes of one of the dashboard's files and their ETag."""
    return _STATIC[name]


def media_quality(accept: str, wanted: str) -> float:
    """The quality ``accept`` gives ``wanted`` (``type/subtype``): its own entry,
    else ``type/*``, else ``*/*``, else 0 (RFC 9110, section 12.5.1)."""
    major = wanted.split("/", 1)[0]
    best: dict[str, float] = {}
    for item in accept.split(","):
        media, *params = (part.strip() for part in item.split(";"))
        q = 1.0
        for param in params:
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        best[media.lower()] = max(q, best.get(media.lower(), 0.0))
    for key in (wanted, f"{major}/*", "*/*"):
        if key in best:
            return best[key]
    return 0.0


def wants_html(request: HTTPConnection) -> bool:
    """True when the client names ``text/html`` and prefers it to JSON (a
    browser's navigation); ``*/*`` alone keeps the JSON answer."""
    accept = request.headers.get("accept", "")
    if "text/html" not in accept.lower():
        return False
    return media_quality(accept, "text/html") > media_quality(accept, "application/json")


@router.get(
    "/",
    response_model=Index,
    summary="Where to look (JSON), or the dashboard (to a browser)",
    description="The JSON index of links; a client that prefers `text/html` "
    "(a browser) gets the live dashboard page instead.",
    responses={200: {"content": {"text/html": {"schema": {"type": "string"}}}}},
)
@public_read(wants_html)
def index(request: Request, manager: ManagerDep) -> Index | Response:
    if wants_html(request):
        return static_response(request, "index.html", vary=True)
    base = request.scope.get("root_path", "").rstrip("/")
    links = {"health": f"{base}/health", "rigs": f"{base}/rigs", "docs": f"{base}/docs"}
    for name in manager.rigs:
        links[f"{name}.scans"] = f"{base}/rigs/{name}/scans/latest"
        links[f"{name}.depth"] = f"{base}/rigs/{name}/depth/latest"
    links["dashboard"] = f"{base}/"
    foxglove = getattr(request.app.state, "foxglove", None)
    if foxglove is not None:  # the live view's WebSocket, as the server binds it
        links["foxglove"] = foxglove.url
        links["foxglove_app"] = FOXGLOVE_APP_URL
    body = Index(service="rigsync", version=version(), links=links)
    return JSONResponse(body.model_dump(), headers={"Vary": "Accept"})


def static_response(request: Request, name: str, vary: bool = False) -> Response:
    """One of the dashboard's files, or 304 when the client's copy is current."""
    data, etag = static_file(name)
    headers = {"ETag": etag, "Cache-Control": STATIC_CACHE, "X-Content-Type-Options": "nosniff"}
    if vary:
        headers["Vary"] = "Accept"
    if etag in (t.strip() for t in request.headers.get("if-none-match", "").split(",")):
        return Response(status_code=304, headers=headers)
    if name == "index.html":
        return HTMLResponse(data, headers=headers)
    return Response(data, media_type=STATIC_TYPES[name], headers=headers)


@router.get("/static/{name}", include_in_schema=False)
@public_read(lambda conn: True)
def static(request: Request, name: str) -> Response:
    """The dashboard's script and style sheet."""
    assets = sorted(set(STATIC_TYPES) - {"index.html"})  # the page is at / (its links are relative)
    if name not in assets:
        raise HTTPException(404, f"no static file {name[:64]!r}; expected one of {assets}")
    return static_response(request, name)


@router.post(
    "/session",
    status_code=204,
    summary="A read cookie for this browser (a closed service's dashboard)",
    description=f"Sets `{READ_COOKIE}` (HttpOnly, SameSite=Strict, until the browser closes): "
    "with it a browser reads a service whose `read_only_open` is false, images and "
    "WebSocket included, which cannot carry a header. It never allows a change.",
)
def open_session(request: Request, _: RequireToken) -> Response:
    resp = Response(status_code=204)
    resp.set_cookie(
        READ_COOKIE,
        read_key(request.app.state.token),
        path=request.scope.get("root_path", "") or "/",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
    )
    return resp


@router.delete("/session", status_code=204, summary="Forget this browser's read cookie")
def close_session(request: Request) -> Response:
    resp = Response(status_code=204)
    resp.delete_cookie(READ_COOKIE, path=request.scope.get("root_path", "") or "/")
    return resp


@router.get("/health", response_model=Health, summary="Service and rig states")
def health(manager: ManagerDep) -> Health:
    states = {name: rig.state for name, rig in manager.rigs.items()}
    ok = all(s == "running" for s in states.values())
    return Health(
        status="ok" if ok else "degraded",
        version=version(),
        uptime_s=time.monotonic() - manager.started_at,
        rigs=states,
    )


@router.get(
    "/ready",
    response_model=Ready,
    summary="Ready for traffic: every configured rig running",
    description="200 when every configured rig is running; 503 with each other rig's "
    "state and reason (for orchestrators' readiness probes).",
    responses={503: {"model": Ready, "description": "some rig is not running"}},
)
def ready(manager: ManagerDep) -> Ready | JSONResponse:
    rigs = {}
    reasons = []
    for name, rig in manager.rigs.items():
        state = rig.state
        reason = rig.reason if state != "running" else None
        rigs[name] = RigReadiness(state=state, reason=reason)
        if state != "running":
            reasons.append(f"rig {name!r} is {state}" + (f": {reason}" if reason else ""))
    if not rigs:
        reasons.append("no rigs configured")
    body = Ready(ready=not reasons, rigs=rigs, reasons=reasons)
    if body.ready:
        return body
    return JSONResponse(body.model_dump(), status_code=503, headers={"Retry-After": "1"})
