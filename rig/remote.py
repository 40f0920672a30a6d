"""A ``kind: remote`` rig: one that ``rigsync agent`` runs on another computer.

The service holds it as it holds a local rig, so every route, stream, sink
and recording reads it the same way: each result the agent publishes
(:mod:`rigsync.rig.wire`) is decoded once, on arrival, into a
:class:`~rigsync.rig.result.RigResult` and handed to the rig's outputs as a
local rig hands its own. What the agent owns (devices, settings, the
calibration, the pipeline) stays the agent's: reads of it and every change go
to the agent (:meth:`RemoteRig.ask`, which the service's routes use), and
the answer is the agent's.

The link is watched: no message for ``silent_after_s`` (three of the agent's
1 s health periods), or the agent's liveliness token gone, makes the rig
``degraded`` with the endpoint and how long it has been silent. Zenoh keeps
trying the endpoints, so when the agent is back the rig runs again by itself,
and its settings and calibration are read from the agent anew: the agent's
config and persisted changes win.
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from rigsync.calibration.io import load_any
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.rectify import Rectifier
from rigsync.depth.obstacles import Obstacle
from rigsync.depth.pipeline import Result
from rigsync.depth.scans import LaserScan
from rigsync.drivers.remote import RemoteFields
from rigsync.sync.errors import ThreadErrors

from .managed import ManagedRig, ObstacleReport
from .result import RigResult
from .wire import decode_payload
from .zenoh_link import open_session, rig_key
from .zenoh_sink import HEALTH_KEY, RESULT_KEY, SETTINGS_KEY

log = logging.getLogger(__name__)

AGENT_TOKEN = "rigsync/agent"


@dataclass(frozen=True)
class RemotePair:
    """What a published pair's observers (the metrics) read of it: the
    trigger's stamp on this machine's monotonic clock, and the skew."""

    seq: int
    stamp_ns: int
    skew_ns: int


class AgentError(Exception):
    """The agent did not answer (``status`` 503) or answered with an error."""

    def __init__(self, message: str, status: int = 503) -> None:
        super().__init__(message)
        self.status = status


class RemoteRig(ManagedRig):
    """A rig of an agent reached over Zenoh; see the module docstring."""

    WATCH_S = 0.2

    def __init__(self, config: Any, wall_offset_ns: int, **kwargs: Any) -> None:
        super().__init__(config, wall_offset_ns, **kwargs)
        self.remote = config.remote_name
        self.session: Any = None
        self._subscribers: list[Any] = []
        self._heard: float | None = None  # monotonic time of the agent's last message
        self._since = time.monotonic()  # since when the agent is waited for
        self._alive = False  # the agent's liveliness token is there
        self._silent = True
        self._refresh = threading.Event()  # read settings and calibration anew
        self._agent_health: dict[str, Any] | None = None
        self._agent_settings: dict[str, Any] | None = None
        self._rectifiers: dict[tuple[int, int], Rectifier] = {}
        self._watcher: threading.Thread | None = None
        self._reader: threading.Thread | None = None  # reading settings and calibration
        self._errors = ThreadErrors(self.name)  # of this side's threads (a recording's health)

    # -- lifecycle ----------------------------------------------------------------------
    def _start(self) -> None:
        cfg = self.link
        self.session = open_session(connect=cfg.connect, config_file=cfg.zenoh_config)
        key = self._key
        self._subscribers = [
            self.session.declare_subscriber(key(RESULT_KEY), self._on_result),
            self.session.declare_subscriber(key(HEALTH_KEY), self._on_health),
            self.session.declare_subscriber(key(SETTINGS_KEY), self._on_settings),
            self.session.liveliness().declare_subscriber(
                key(AGENT_TOKEN), self._on_liveliness, history=True
            ),
        ]
        self._stop.clear()
        self._since = time.monotonic()
        self._heard = None
        self._silent = True
        self._refresh.set()
        self._open_sinks()
        self._started = True
        self._watcher = threading.Thread(target=self._watch, name=f"{self.name}-agent", daemon=True)
        self._watcher.start()

    def _stop_threads(self) -> list[str]:
        self._stop.set()
        watcher, self._watcher = self._watcher, None
        reader, self._reader = self._reader, None
        own = [t for t in (watcher, reader) if t is not None]
        with self._threads_lock:
            threads = [*self._threads.values(), *own]
            self._threads.clear()
            self._thread_ends.clear()
        # the session first: a query under way to a silent agent ends with it
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception as exc:  # the session went first: nothing to undo
                log.debug("rig %s: %s", self.name, exc)
        self._subscribers = []
        session, self.session = self.session, None
        if session is not None:
            session.close()
        deadline = time.monotonic() + self.JOIN_S
        for thread in threads:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        stuck = self._close_sinks() + [t.name for t in threads if t.is_alive()]
        self.stuck_threads = stuck
        return stuck

    @property
    def link(self) -> RemoteFields:
        """The rig's config as a remote rig's: where its agent is."""
        return cast(RemoteFields, self.config)

    def _thread_errors(self) -> ThreadErrors:
        return self._errors

    def _key(self, name: str) -> str:
        return rig_key(self.remote, name)

    # -- what the agent sends --------------------------------------------------------
    def _heard_now(self) -> None:
        self._heard = time.monotonic()
        if self._silent:
            self._silent = False
            self._refresh.set()  # back: its settings and calibration may have changed
            log.info("rig %s: agent %s heard", self.name, self.endpoint)

    def _on_health(self, sample: Any) -> None:
        try:
            health = json.loads(sample.payload.to_bytes())
        except ValueError:
            log.warning("rig %s: a health message that is not JSON", self.name)
            return
        self._agent_health = health
        self._heard_now()

    def _on_settings(self, sample: Any) -> None:
        try:
            self._agent_settings = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        self._heard_now()
        self._refresh.set()  # a new calibration comes with new settings

    def _on_liveliness(self, sample: Any) -> None:
        import zenoh

        self._alive = sample.kind == zenoh.SampleKind.PUT
        if self._alive:
            self._heard_now()
        elif not self._silent:  # its session closed: degraded now, not in three periods
            self._silent = True
            log.warning("rig %s: agent %s closed its session", self.name, self.endpoint)

    def _on_result(self, sample: Any) -> None:
        self._heard_now()
        try:
            latest, pair = self._decode(sample.payload.to_bytes())
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("rig %s: a result that cannot be read: %s", self.name, exc)
            return
        self._count((time.time_ns() - latest.stamp_ns) / 1e6, latest.timings_ms)
        self.obstacles = latest.obstacle_report
        for runner in (*self._attached, *self.sinks):
            runner.offer("write", latest)
        for observe in self.on_publish:
            observe(self, pair, latest.result)  # type: ignore[arg-type]  # what they read of it

    def _decode(self, payload: bytes) -> tuple[RigResult, RemotePair]:
        decoded = decode_payload(payload)
        h, arrays = decoded.header, decoded.arrays
        size = (int(h["image_size"][0]), int(h["image_size"][1]))
        self.link._image_size = size
        scans = {
            which: LaserScan(
                **{**h["scans"][which], "frame_id": self._frame(h["scans"][which]["frame_id"])},
                ranges=arrays[f"{which}.ranges"],
                intensities=arrays[f"{which}.intensities"],
            )
            for which in ("horizontal", "vertical")
        }
        views = (
            (arrays["view.left"], arrays["view.right"])
            if "view.left" in arrays and "view.right" in arrays
            else None
        )
        calibration = self.calibration
        rectifier = self._rectifier(calibration, size)
        result = Result(
            stamp_ns=int(h["stamp_ns"]),
            disparity_roi=arrays["disparity"],
            depth_roi=arrays["depth"],
            roi=tuple(int(v) for v in h["roi"]),  # type: ignore[arg-type]  # four values
            image_size=size,
            horizontal=scans["horizontal"],
            vertical=scans["vertical"],
            timings_ms=dict(h["timings_ms"]),
            num_disparities=int(h["num_disparities"]),
            blind=h["blind"],
            contrast=tuple(h["contrast"]) if h["contrast"] is not None else None,
            raw=views,
            _rectifier=rectifier,
        )
        stamp = int(h["stamp_ns"])
        latest = RigResult(
            int(h["seq"]),
            stamp,
            result,
            rig=self.name,
            calibration=calibration if rectifier is not None else None,
            obstacle_report=_report(h.get("obstacles")),
        )
        pair = RemotePair(int(h["seq"]), stamp - self._wall_offset_ns, int(h.get("skew_ns", 0)))
        return latest, pair

    def _frame(self, frame_id: str) -> str:
        """The agent's frame (``sim_scan_horizontal``) as this rig's frames are
        named (``front_scan_horizontal``), so they fit the frames it publishes."""
        prefix = f"{self.remote}_"
        if self.remote != self.name and frame_id.startswith(prefix):
            return f"{self.name}_{frame_id.removeprefix(prefix)}"
        return frame_id

    def _rectifier(self, calibration: StereoCalibration | None, size: tuple[int, int]) -> Any:
        if calibration is None or tuple(calibration.image_size) != size:
            return None
        rectifier = self._rectifiers.get(size)
        if rectifier is None or rectifier.calibration is not calibration:
            rectifier = self._rectifiers[size] = Rectifier(calibration)
        return rectifier

    # -- the watcher: silence, and what to read anew -----------------------------------
    def _watch(self) -> None:
        while not self._stop.wait(self.WATCH_S):
            heard = self._heard
            silent_for = time.monotonic() - (heard if heard is not None else self._since)
            if not self._silent and silent_for > self.link.silent_after_s:
                self._silent = True
                log.warning(
                    "rig %s: agent %s silent for %.1f s", self.name, self.endpoint, silent_for
                )
            reading = self._reader is not None and self._reader.is_alive()
            if self._refresh.is_set() and not self._silent and not reading:
                # on a thread of its own: an agent that stops answering mid-query
                # must not keep this watcher from seeing it fall silent
                self._refresh.clear()
                self._reader = threading.Thread(
                    target=self._refresh_from_agent, name=f"{self.name}-agent-read", daemon=True
                )
                self._reader.start()

    def _refresh_from_agent(self) -> None:
        try:
            self._read_agent()
        except Exception as exc:  # no answer, or a session closed by a stop under it
            if not self._stop.is_set():
                log.warning("rig %s: %s", self.name, exc)
                self._refresh.set()

    def _read_agent(self) -> None:
        """The agent's settings and calibration, as they are now."""
        settings = json.loads(self.query("settings"))
        self._agent_settings = settings
        text = self.query("calibration")
        calibration = None if not text.strip() else _calibration_of(text)
        with self._threads_lock:
            self.calibration = calibration
            self._calibration_gen += 1

    @property
    def endpoint(self) -> str:
        return ", ".join(self.link.connect)

    # -- asking the agent ----------------------------------------------------------
    def query(self, name: str, payload: bytes | None = None) -> str:
        """The agent's answer to queryable ``rigsync/<rig>/rigsync/<name>``, as
        text; :class:`AgentError` when it does not answer in time."""
        session = self.session
        if session is None:
            raise AgentError(f"rig {self.name!r} is stopped: its agent is not connected", 409)
        replies = session.get(
            self._key(f"rigsync/{name}"),
            payload=payload,
            timeout=self.link.query_timeout_s,
        )
        for reply in replies:
            if reply.ok is not None:
                return str(reply.ok.payload.to_string())
            raise AgentError(f"agent {self.endpoint}: {reply.err.payload.to_string()}", 502)
        raise AgentError(
            f"agent {self.endpoint} of rig {self.name!r} did not answer within "
            f"{self.link.query_timeout_s:g} s",
        )

    def ask(
        self, method: str, path: str, query: str = "", body: bytes = b"", content_type: str = ""
    ) -> tuple[int, dict[str, str], bytes]:
        """An HTTP request for the agent's own routes of this rig (``path``
        under ``/rigs/<rig>``), answered as the agent's service answers it."""
        request = {
            "method": method,
            "path": path,
            "query": query,
            "content_type": content_type,
            "body": body.decode("latin-1"),
        }
        answer = json.loads(self.query("http", json.dumps(request).encode()))
        return int(answer["status"]), dict(answer["headers"]), answer["body"].encode("latin-1")

    # -- what the service reads ------------------------------------------------------
    def silent_for_s(self) -> float | None:
        """Seconds since the agent was last heard while it is counted silent, else None."""
        if not self._silent:
            return None
        heard = self._heard
        return time.monotonic() - (heard if heard is not None else self._since)

    def agent_snapshot(self) -> dict[str, Any] | None:
        """The agent's runtime books (``GET /rigs/{rig}``'s ``health``) as it
        last sent them, or None while it is silent or has none (a stopped rig)."""
        if self._silent:
            return None
        snapshot = (self._agent_health or {}).get("runtime")
        return snapshot if isinstance(snapshot, dict) else None

    def route_health(self) -> dict[str, Any] | None:
        """``GET /rigs/{rig}/health`` as the agent last sent it (under this
        rig's name), or None while it is silent: then this side's own says why."""
        route = (self._agent_health or {}).get("route")
        if self._silent or not isinstance(route, dict):
            return None
        return {**route, "name": self.name}

    @property
    def reason(self) -> str | None:
        if self.error is not None:
            return self.error
        if not self._started:
            return None
        silent = self.silent_for_s()
        if silent is not None:
            never = " (never heard)" if self._heard is None else ""
            gone = "" if self._alive or self._heard is None else ", its session closed"
            return f"agent {self.endpoint} silent for {silent:.1f} s{never}{gone}"
        reasons = [f"sink {n}: {e}" for n, e in self._failed_sinks()]
        health = self._agent_health or {}
        if health.get("reason"):
            reasons.insert(0, str(health["reason"]))
        return "; ".join(reasons) or None

    @property
    def state(self) -> str:
        if self.error is not None:
            return "failed"
        if not self._started:
            return "stopped"
        if self._silent:
            return "degraded"
        state = str((self._agent_health or {}).get("state") or "starting")
        if state == "running" and self._failed_sinks():
            return "degraded"
        return state

    def health(self) -> dict[str, Any]:
        return {
            **super().health(),
            "agent": {"endpoint": self.endpoint, "rig": self.remote, "health": self._agent_health},
        }

    def settings(self) -> dict[str, Any]:
        """The agent's settings in force (its last message of them), under this rig's name."""
        settings = dict(self._agent_settings or {})
        settings.update(rig=self.name, kind="remote", remote=self.remote, at_ns=time.time_ns())
        return settings

    def camera_settings(self) -> dict[str, dict[str, Any]]:
        return dict((self._agent_settings or {}).get("cameras") or {})

    def trigger_settings(self) -> dict[str, Any]:
        return dict((self._agent_settings or {}).get("trigger") or {})

    def devices(self) -> dict[str, dict[str, Any]]:
        return dict((self._agent_settings or {}).get("devices") or {})

    def calibration_source(self) -> str | None:
        return (self._agent_settings or {}).get("calibration")

    def obstacle_report(self, timeout_s: float) -> ObstacleReport | None:
        """The newest report the agent sent (it clusters; this side never does)."""
        return self.obstacles

    def set_calibration(self, calibration: StereoCalibration, uploaded: bool = False) -> None:
        raise AgentError("a remote rig's calibration is its agent's: PUT it to the agent", 409)


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


def _report(doc: dict[str, Any] | None) -> ObstacleReport | None:
    if doc is None:
        return None
    obstacles = [
        Obstacle(
            id=int(o["id"]),
            centroid=tuple(_num(v) for v in o["centroid"]),  # type: ignore[arg-type]
            range_m=_num(o["range_m"]),
            centroid_range_m=_num(o["centroid_range_m"]),
            bearing_deg=_num(o["bearing_deg"]),
            elevation_deg=_num(o["elevation_deg"]),
            extent_m=tuple(_num(v) for v in o["extent_m"]),  # type: ignore[arg-type]
            points=int(o["points"]),
        )
        for o in doc["obstacles"]
    ]
    return ObstacleReport(
        seq=int(doc["seq"]),
        stamp_ns=int(doc["stamp_ns"]),
        obstacles=obstacles,
        avoidance=dict(doc["avoidance"]),
        persisted=bool(doc["persisted"]),
        published=time.monotonic() - float(doc["age_s"]),
    )


def _calibration_of(text: str) -> StereoCalibration:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "calibration.yaml"
        path.write_text(text, encoding="utf-8")
        return load_any(path)
