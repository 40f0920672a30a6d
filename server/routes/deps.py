"""What the routes share: finding the rig named in the path, its newest result
(or, with ``?wait=true``, the next one), the shared encoder, and the headers
that say which pair a response comes from.

The dependencies are ``async``: they only look things up, and a plain ``def``
dependency costs a hop through the thread pool on every request. A client
waiting for a new result waits on the event loop (woken by the rig's publish
hook), not in a thread of its own: a thread per waiting client is what a
burst of clients turned into hundreds of megabytes of malloc arenas."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Annotated, Any

import cv2
import numpy as np
from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel, Field
from rigsync.rig.managed import ManagedRig, RigResult
from rigsync.rig.manager import RigManager
from rigsync.rig.remote import RemoteRig
from starlette.requests import HTTPConnection

from ..auth import shown
from ..encoding import EncodeCache, tune_malloc
from ..remote import forward
from ..shutdown import ServiceStopping, Shutdown
from ..streams import hub_of

log = logging.getLogger(__name__)

WAIT_DEFAULT_S = 5.0
WAIT_MAX_S = 30.0


class FieldError(BaseModel):
    """One refused value: the field (dotted, inside the rig's config for
    settings) and what was expected and got; a refused request's query or
    body also carries FastAPI's ``loc``, ``msg`` and ``type``."""

    field: str = Field(description="the field, e.g. cameras.exposure_ms or timeout_s")
    message: str = Field(description="what was expected and what was given")
    loc: list[str | int] | None = None
    msg: str | None = None
    type: str | None = None


class Problem(BaseModel):
    """Why a request was not answered: a sentence, or (422, and 409 on a
    setting) one entry per refused field."""

    detail: list[FieldError] | str


WHY: dict[int, str] = {
    400: "a header the service cannot read (Content-Length)",
    401: "no token, or a wrong one (`Authorization: Bearer <token>`)",
    404: "no rig of that name (the answer lists those there are)",
    409: "the rig cannot do it now (stopped, no trigger, no calibration), or persist=true "
    "with no config file to write",
    413: "the upload is larger than service.max_upload_bytes",
    422: "a value refused, each entry naming its field (as the config file would be refused)",
    503: "no result yet, or the rig does not run, or a device failed to take the setting",
    504: "wait=true: no new result within timeout_s",
}


def errors(*codes: int, **why: str) -> dict[int | str, dict[str, Any]]:
    """The documented error answers of a route, each with the JSON error
    body (:class:`Problem`); ``why`` overrides a description, keyed
    ``e409="..."``. A 422 given here replaces FastAPI's own model, which
    lacks the ``field`` and ``message`` every 422 of the service has."""
    out: dict[int | str, dict[str, Any]] = {}
    for code in codes:
        entry: dict[str, Any] = {"model": Problem, "description": why.get(f"e{code}", WHY[code])}
        if code == 401:
            entry["headers"] = {
                "WWW-Authenticate": {"schema": {"type": "string"}, "description": "Bearer"}
            }
        if code in (503,):
            entry["headers"] = {
                "Retry-After": {"schema": {"type": "integer"}, "description": "seconds"}
            }
        out[code] = entry
    return out


BINARY = {"type": "string", "format": "binary"}
TEXT = {"type": "string"}


def ok_body(description: str, media: dict[str, dict[str, Any]]) -> dict[int | str, Any]:
    """A 200 whose body is not a JSON model: each media type with its schema
    (:data:`BINARY` for images and arrays, :data:`TEXT` for text formats),
    so a client generator knows to keep the bytes."""
    return {
        200: {"description": description, "content": {m: {"schema": s} for m, s in media.items()}}
    }


async def get_manager(request: Request) -> RigManager:
    return request.app.state.manager


ManagerDep = Annotated[RigManager, Depends(get_manager)]


async def get_rig(
    manager: ManagerDep, rig: Annotated[str, Path(description="rig name")], conn: HTTPConnection
) -> ManagedRig:
    """The rig named in the path, or 404 naming the rigs there are. A remote
    rig's agent answers the routes that are its own (:mod:`..remote`)."""
    found = manager.get(rig)
    if found is None:
        names = ", ".join(manager.rigs) or "none"
        raise HTTPException(404, f"no rig named {shown(rig)} (rigs: {names})")
    if isinstance(found, RemoteRig):
        await forward(found, conn)
    return found


RigDep = Annotated[ManagedRig, Depends(get_rig)]


async def need_latest(rig: RigDep) -> RigResult:
    """The rig's newest result, or 503 (retry shortly) while it has none."""
    latest = rig.latest
    if latest is None:
        raise HTTPException(
            503,
            f"rig {rig.name!r} has no processed pair yet (state: {rig.state})",
            headers={"Retry-After": "1"},
        )
    return latest


LatestDep = Annotated[RigResult, Depends(need_latest)]


def pair_headers(latest: RigResult, rig: ManagedRig) -> dict[str, str]:
    """The trigger sequence and stamp of the pair, and how old it is."""
    return {
        "X-Rigsync-Seq": str(latest.seq),
        "X-Rigsync-Stamp-Ns": str(latest.stamp_ns),
        "X-Rigsync-Age-Ms": f"{latest.age_s() * 1e3:.1f}",
        "X-Rigsync-Stale": "true" if rig.is_stale(latest) else "false",
        "Cache-Control": "no-store",
    }


def png(image: np.ndarray, latest: RigResult, rig: ManagedRig) -> Response:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise HTTPException(500, "PNG encoding failed")
    return Response(buf.tobytes(), media_type="image/png", headers=pair_headers(latest, rig))


# -- the shared encoder ----------------------------------------------------------------------


async def get_encoder(request: Request) -> EncodeCache:
    """The app's encode-once cache (made with the first request that needs it
    when the app did not make one, and glibc told to give big buffers back:
    see :func:`~rigsync.server.encoding.tune_malloc`; best called before the
    rigs start, this is the latest it can be)."""
    state = request.app.state
    cache = getattr(state, "encoder", None)
    if cache is None:
        tune_malloc()
        cache = state.encoder = EncodeCache()
    return cache


EncoderDep = Annotated[EncodeCache, Depends(get_encoder)]


# -- waiting for the next result ---------------------------------------------------------------


class NewResults:
    """Wakes event-loop waiters when a rig publishes a result.

    An inline sink of each rig it is asked about (attached once); its
    ``write`` only schedules wake-ups on the waiters' loops
    (``call_soon_threadsafe``), so the rig's publishing thread never waits
    for a client."""

    def __init__(self, shutdown: Shutdown | None = None) -> None:
        self._lock = threading.Lock()
        self._waiters: dict[int, list[tuple[asyncio.AbstractEventLoop, asyncio.Future[None]]]] = {}
        self._hooked: set[int] = set()
        self.shutdown = shutdown or Shutdown()

    def _published(self, rig: ManagedRig) -> None:
        with self._lock:
            waiters = self._waiters.pop(id(rig), [])
        for loop, fut in waiters:
            with contextlib.suppress(RuntimeError):  # a closed loop: nobody waits any more
                loop.call_soon_threadsafe(_wake, fut)

    async def wait(
        self, rig: ManagedRig, wanted: Callable[[RigResult | None], bool], timeout_s: float
    ) -> RigResult | None:
        """The rig's newest result once ``wanted`` says yes, or None after
        ``timeout_s``; :class:`ServiceStopping` once the service stops."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        with self._lock:
            if id(rig) not in self._hooked:
                self._hooked.add(id(rig))
                rig.attach("http-waiters", _Waker(self, rig))
        while True:
            fut: asyncio.Future[None] = loop.create_future()
            with self._lock:  # registered before looking, so no publish is missed
                self._waiters.setdefault(id(rig), []).append((loop, fut))
            latest = rig.latest
            if wanted(latest):
                return latest
            remaining = deadline - loop.time()
            if remaining <= 0:
                return None
            with contextlib.suppress(TimeoutError):
                await self.shutdown.until(fut, remaining)


class _Waker:
    """The sink through which a rig wakes the waiters of :class:`NewResults`."""

    def __init__(self, waiters: NewResults, rig: ManagedRig) -> None:
        self._waiters, self._rig = waiters, rig

    def write(self, result: RigResult) -> None:
        self._waiters._published(self._rig)

    def close(self) -> None:
        """Nothing to release."""


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


async def get_new_results(request: Request) -> NewResults:
    state = request.app.state
    found = getattr(state, "new_results", None)
    if found is None:
        found = state.new_results = NewResults(get_shutdown(request))
    return found


def get_shutdown(request: Request) -> Shutdown:
    """The service's stopping (the stream hub's), which every long poll watches."""
    return hub_of(request.app).shutdown


ShutdownDep = Annotated[Shutdown, Depends(get_shutdown)]


def stopping() -> HTTPException:
    """A long poll's answer when the service stops while it waits."""
    return HTTPException(
        503, "the service is stopping: no new result will come", {"Retry-After": "1"}
    )


NewResultsDep = Annotated[NewResults, Depends(get_new_results)]

WaitQuery = Annotated[
    bool,
    Query(
        description="block until a result newer than the one the client saw "
        "(``after``, else the newest at request time) instead of answering the same one twice"
    ),
]
AfterQuery = Annotated[
    int | None,
    Query(ge=-1, description="with wait=true: the sequence number of the result last seen"),
]
TimeoutQuery = Annotated[
    float,
    Query(gt=0.0, le=WAIT_MAX_S, description="with wait=true: seconds to wait at most"),
]


async def chosen_latest(
    rig: RigDep,
    results: NewResultsDep,
    wait: WaitQuery = False,
    after: AfterQuery = None,
    timeout_s: TimeoutQuery = WAIT_DEFAULT_S,
) -> RigResult:
    """The newest result, or with ``wait=true`` the next new one: 503 while
    there is none (or the rig does not run), 504 when none came in time."""
    if not wait:
        return await need_latest(rig)
    if rig.state in ("failed", "stopped"):
        raise HTTPException(
            503, f"rig {rig.name!r} is {rig.state}: no new result will come", {"Retry-After": "1"}
        )
    seen = rig.latest
    if after is not None:
        wanted: Callable[[RigResult | None], bool] = lambda x: x is not None and x.seq > after  # noqa: E731
    else:
        wanted = lambda x: x is not None and x is not seen  # noqa: E731
    try:
        latest = await results.wait(rig, wanted, timeout_s)
    except ServiceStopping:
        raise stopping() from None
    if latest is None:
        than = f"seq {after}" if after is not None else "the newest at request time"
        if seen is not None and after is None:
            than = f"seq {seen.seq}"
        raise HTTPException(
            504,
            f"no result of rig {rig.name!r} newer than {than} within timeout_s={timeout_s:g} "
            f"(state: {rig.state})",
        )
    return latest


ChosenLatestDep = Annotated[RigResult, Depends(chosen_latest)]

ERRORS = errors(404, 422, 503, 504)
"""What a route answering a rig's newest result may refuse with."""
