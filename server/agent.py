"""``rigsync agent``: a config's rigs on Zenoh, with no HTTP port.

The agent runs the service's own app in-process (its lifespan starts and
stops the rigs), so a change asked for over Zenoh is validated and answered
exactly as the HTTP API would answer it: the ``http`` queryable of each rig
hands a request to the app over ASGI, in memory. Beside it, per rig
(``rigsync/<rig>/rigsync/...``, see :mod:`rigsync.rig.zenoh_link`):

- a ``zenoh`` sink (:mod:`rigsync.rig.zenoh_sink`) publishes every result:
  the ROS 2 topics, and the whole result for a service's ``kind: remote`` rig;
  a rig's own ``sinks: [{kind: zenoh, ...}]`` entry gives its options;
- health once a second and at every state change, whatever the rig's state
  (a stopped rig's agent is still heard);
- queryables ``state``, ``settings``, ``calibration`` (a payload replaces it,
  as ``PUT /rigs/{rig}/calibration``) and ``set`` (a JSON change, as the ROS 2
  ``/<ns>/set`` request: ``{"camera": {"gain": 4}}``, ``{"action": "stop"}``);
- a liveliness token, gone the moment the agent's session closes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
from rigsync.calibration.io import calibration_text
from rigsync.rig.config import ConfigFile
from rigsync.rig.managed import ManagedRig
from rigsync.rig.remote import AGENT_TOKEN
from rigsync.rig.zenoh_link import DEFAULT_LISTEN, open_session, rig_key
from rigsync.rig.zenoh_sink import ZenohOptions, ZenohSink, parse_options

from .app import create_app
from .routes.health import rig_health

log = logging.getLogger(__name__)

HEALTH_S = 1.0
WATCH_S = 0.1
QUERY_TIMEOUT_S = 30.0


def split_zenoh_sinks(config: ConfigFile) -> dict[str, ZenohOptions]:
    """Each rig's ``zenoh`` sink options (defaults where it lists none); the
    entries are taken out of the rigs' ``sinks``, since the agent's own sink,
    on the agent's session, is that sink."""
    options: dict[str, ZenohOptions] = {}
    for i, rig in enumerate(config.rigs):
        entries = [e for e in rig.sinks if e.kind == "zenoh"]
        if len(entries) > 1:
            raise ValueError(f"rigs.{i}.sinks: one zenoh sink per rig, got {len(entries)}")
        given = entries[0].options() if entries else {}
        for key in ("listen", "connect", "zenoh_config"):
            if key in given:
                raise ValueError(
                    f"rigs.{i}.sinks: {key}: an agent's zenoh sink uses the agent's session "
                    "(rigsync agent --listen / --connect / --zenoh-config)"
                )
        options[rig.name] = parse_options(given)
        config.rigs[i] = rig.model_copy(
            update={"sinks": [e for e in rig.sinks if e.kind != "zenoh"]}
        )
    return options


class Agent:
    """The rigs of ``config`` on a Zenoh session of their own."""

    def __init__(
        self,
        config: ConfigFile,
        config_path: Path | None = None,
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        zenoh_config: Path | None = None,
    ) -> None:
        self.options = split_zenoh_sinks(config)
        self.app = create_app(config, config_path)
        if config_path is not None:
            self.app.state.config_path = config_path
        self.manager = self.app.state.manager
        if not listen and zenoh_config is None:
            listen = (DEFAULT_LISTEN,)
        self.session = open_session(listen=listen, connect=connect, config_file=zenoh_config)
        self.sinks: dict[str, ZenohSink] = {}
        self._entities: list[Any] = []
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="agent-query")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._client: httpx.AsyncClient | None = None
        self._stopped = threading.Event()

    @property
    def rigs(self) -> dict[str, ManagedRig]:
        return dict(self.manager.rigs)

    def run(self) -> None:
        """Until SIGINT or SIGTERM (or :meth:`stop`)."""
        asyncio.run(self._main())

    def stop(self) -> None:
        self._stopped.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError, RuntimeError):  # not the main thread
                self._loop.add_signal_handler(sig, self._stopped.set)
        transport = httpx.ASGITransport(app=self.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://agent") as client:
            self._client = client
            for name, rig in self.rigs.items():  # before the rigs start: the first result too
                sink = self.sinks[name] = ZenohSink(name, self.options[name], self.session)
                rig.attach("zenoh", _NoHealth(sink), inline=False)
            async with self.app.router.lifespan_context(self.app):
                self._declare()
                log.info("agent: serving %s", ", ".join(self.rigs))
                await self._watch()
            self._undeclare()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self.session.close()

    # -- health ----------------------------------------------------------------------
    async def _watch(self) -> None:
        """Health once a second and whenever a rig's state or reason changes."""
        seen: dict[str, tuple[str, str | None]] = {}
        due = 0.0
        loop = asyncio.get_running_loop()
        while not self._stopped.is_set():
            now = loop.time()
            for name, rig in self.rigs.items():
                now_state = (rig.state, rig.reason)
                if now >= due or seen.get(name) != now_state:
                    seen[name] = now_state
                    # with the route's own body, which a service streams for the rig
                    route = rig_health(rig, self.app.state.metrics)
                    self.sinks[name].write_health({**rig.health(), "route": route})
            if now >= due:
                due = now + HEALTH_S
            await asyncio.sleep(WATCH_S)

    # -- queryables ---------------------------------------------------------------------
    def _declare(self) -> None:
        for name in self.rigs:
            for what, handler in (
                ("state", self._state),
                ("settings", self._settings),
                ("calibration", self._calibration),
                ("set", self._set),
                ("http", self._http),
            ):
                key = rig_key(name, f"rigsync/{what}")
                self._entities.append(
                    self.session.declare_queryable(key, self._answer(name, handler))
                )
            self._entities.append(
                self.session.liveliness().declare_token(rig_key(name, AGENT_TOKEN))
            )

    def _undeclare(self) -> None:
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._entities = []
        for sink in self.sinks.values():
            sink.close()

    def _answer(self, name: str, handler: Any) -> Any:
        """A queryable's callback: the answer is made on a worker thread (a
        change may take seconds), never on Zenoh's own."""

        def on_query(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else None

            def reply() -> None:
                try:
                    text = handler(name, payload)
                except Exception as exc:  # the asker gets why; the agent keeps serving
                    log.exception("agent: rig %s: a query failed", name)
                    query.reply_err(f"{type(exc).__name__}: {exc}".encode())
                else:
                    query.reply(query.key_expr, text.encode())
                finally:
                    query.drop()

            self._pool.submit(reply)

        return on_query

    def _rig(self, name: str) -> ManagedRig:
        rig = self.manager.get(name)
        if rig is None:
            raise LookupError(f"no rig {name!r} here")
        return rig

    def _state(self, name: str, _: bytes | None) -> str:
        rig = self._rig(name)
        return json.dumps(rig.health(), default=str)

    def _settings(self, name: str, _: bytes | None) -> str:
        return json.dumps(self._rig(name).settings(), default=str)

    def _calibration(self, name: str, payload: bytes | None) -> str:
        if payload:
            answer = json.loads(self._http(name, _request("PUT", "/calibration", payload)))
            if answer["status"] >= 400:
                raise ValueError(answer["body"])
        calib = self._rig(name).calibration
        return calibration_text(calib) if calib is not None else ""

    def _set(self, name: str, payload: bytes | None) -> str:
        try:
            request = json.loads(payload or b"")
        except ValueError as exc:
            return json.dumps({"ok": False, "error": f"not JSON: {exc}", "problems": []})
        if not isinstance(request, dict):
            return json.dumps({"ok": False, "error": "expected a JSON object", "problems": []})
        return json.dumps(self._rig(name).control(request), default=str)

    def _http(self, name: str, payload: bytes | None) -> str:
        """``{"method", "path", "query", "content_type", "body"}`` for rig
        ``name``'s routes, answered as ``{"status", "headers", "body"}``
        (bodies as latin-1 text: bytes, losslessly)."""
        request = json.loads(payload or b"{}")
        assert self._loop is not None and self._client is not None
        future = asyncio.run_coroutine_threadsafe(self._call(name, request), self._loop)
        return future.result(timeout=QUERY_TIMEOUT_S)

    async def _call(self, name: str, request: dict[str, Any]) -> str:
        assert self._client is not None
        path = str(request.get("path", ""))
        if not path.startswith("/") and path:
            path = "/" + path
        headers = {"Authorization": f"Bearer {self.app.state.token}"}
        if request.get("content_type"):
            headers["Content-Type"] = str(request["content_type"])
        response = await self._client.request(
            str(request.get("method", "GET")),
            f"/rigs/{name}{path}",
            params=httpx.QueryParams(str(request.get("query", ""))),
            content=str(request.get("body", "")).encode("latin-1"),
            headers=headers,
        )
        kept = {
            k: v
            for k, v in response.headers.items()
            if k.lower() in ("content-type", "retry-after") or k.lower().startswith("x-rigsync")
        }
        return json.dumps(
            {
                "status": response.status_code,
                "headers": kept,
                "body": response.content.decode("latin-1"),
            }
        )


def _request(method: str, path: str, body: bytes = b"") -> bytes:
    return json.dumps({"method": method, "path": path, "body": body.decode("latin-1")}).encode()


class _NoHealth:
    """The agent's sink as the rig's runner sees it: results and settings
    only, since the agent publishes health itself, also while a rig is stopped."""

    def __init__(self, sink: ZenohSink) -> None:
        self._sink = sink
        self.write = sink.write
        self.write_settings = sink.write_settings
        self.write_odometry = sink.write_odometry

    def close(self) -> None:
        """The agent closes the sink, after the rigs."""
