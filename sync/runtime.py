"""The rig runtime: devices in, trigger-matched stereo pairs out, for as long as
the service runs.

Threads: one capture thread per camera, one for the trigger, one pairing
thread and ``workers`` processing threads, so that processing pair n overlaps
capture and pairing of pair n+1. OpenCV releases the GIL, so with two workers
two pairs are matched on two cores at once (on a 2-core machine that beats
OpenCV's own threading inside one SGBM call); results are published strictly
in trigger order all the same. Queues between them are bounded; when one is full the
oldest item is dropped and counted. A device that fails is closed and reopened
every ``retry_s`` while the rig reports ``degraded``; nothing a device does
stops the rig or the service around it.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import StrEnum
from typing import Generic, TypeVar

from rigsync.drivers.base import (
    Camera,
    DeviceError,
    DeviceTimeout,
    Frame,
    Trigger,
    put_dropping_oldest,
)

from .pairing import Pairer, StereoPair
from .triggers import TriggerBook

log = logging.getLogger(__name__)


R = TypeVar("R")


class RigState(StrEnum):
    STARTING = "starting"
    RUNNING = "running"
    DEGRADED = "degraded"
    STOPPED = "stopped"


@dataclass
class DeviceHealth:
    name: str
    state: str = "closed"  # closed | ok | reconnecting
    last_error: str | None = None
    errors: int = 0
    reconnects: int = 0
    timeouts: int = 0


@dataclass
class RuntimeCounters:
    queue_drops: int = 0  # frames dropped because the pairing thread fell behind
    pipeline_drops: int = 0  # pairs dropped because processing fell behind
    processed: int = 0
    process_errors: int = 0
    gain_updates: int = 0
    last_gain_left: float | None = None
    last_gain_right: float | None = None


class RigRuntime(Generic[R]):
    """Runs one stereo rig: triggers, pairs, mirrors gain, hands pairs on."""

    STALL_S = 2.0  # no pair for this long while running -> degraded

    def __init__(
        self,
        name: str,
        left: Camera,
        right: Camera,
        trigger: Trigger,
        compute: Callable[[StereoPair], R],
        publish: Callable[[StereoPair, R], None],
        *,
        workers: int = 1,
        gain_mirroring: bool = True,
        read_timeout_s: float = 1.0,
        retry_s: float = 0.5,
        nominal_latency_ms: dict[str, float] | None = None,
        queue_size: int = 16,
    ) -> None:
        self.name = name
        self.cameras = {"left": left, "right": right}
        self.trigger = trigger
        self.compute = compute
        self.publish = publish
        self.workers = workers
        self.gain_mirroring = gain_mirroring
        self.read_timeout_s = read_timeout_s
        self.retry_s = retry_s
        self.book = TriggerBook(trigger.rate_hz)
        self.pairer = Pairer()
        nominal = nominal_latency_ms or {}
        self.timing = {
            side: self.book.timing(int(nominal[side] * 1e6) if side in nominal else None)
            for side in self.cameras
        }
        self.health = {side: DeviceHealth(cam.name) for side, cam in self.cameras.items()}
        self.health["trigger"] = DeviceHealth(trigger.name)
        self.counters = RuntimeCounters()
        self.started_at: float | None = None
        self.last_pair_at: float | None = None
        self._frames: queue.Queue[tuple[str, Frame]] = queue.Queue(maxsize=queue_size)
        # two pairs per worker absorb a hiccup (a GC pause, a slow frame) without a drop
        self._pairs: queue.Queue[StereoPair] = queue.Queue(maxsize=2 * max(1, workers))
        self._dispatch_lock = threading.Lock()
        self._publish_lock = threading.Lock()
        self._dispatched = 0
        self._published = 0
        self._done: dict[int, tuple[StereoPair, R | None]] = {}
        self._running = threading.Event()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    # -- lifecycle ---------------------------------------------------------------
    def start(self) -> None:
        if self._running.is_set():
            return
        self._running.set()
        self._stopping.clear()
        self.started_at = time.monotonic()
        targets: list[tuple[str, Callable[[], None]]] = [
            *((f"{self.name}-process-{i}", self._process_loop) for i in range(self.workers)),
            (f"{self.name}-pair", self._pair_loop),
            (f"{self.name}-cap-left", lambda: self._capture_loop("left")),
            (f"{self.name}-cap-right", lambda: self._capture_loop("right")),
        ]
        for thread_name, target in targets:
            t = threading.Thread(target=target, name=thread_name, daemon=True)
            t.start()
            self._threads.append(t)
        # the trigger starts once the cameras listen, so no first pulse is wasted
        self._wait_cameras_open(timeout=5.0)
        t = threading.Thread(target=self._trigger_loop, name=f"{self.name}-trigger", daemon=True)
        t.start()
        self._threads.append(t)
        log.info("rig %s: started", self.name)

    def stop(self) -> None:
        if not self._running.is_set():
            return
        self._running.clear()
        self._stopping.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self._threads.clear()
        for dev in (self.trigger, *self.cameras.values()):
            try:
                dev.close()
            except DeviceError as exc:
                log.warning("rig %s: closing %s: %s", self.name, dev.name, exc)
        for h in self.health.values():
            h.state = "closed"
        log.info("rig %s: stopped", self.name)

    def _wait_cameras_open(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self._running.is_set():
            if all(self.health[s].state != "closed" for s in self.cameras):
                return
            time.sleep(0.01)

    # -- state ---------------------------------------------------------------------
    @property
    def state(self) -> RigState:
        if not self._running.is_set():
            return RigState.STOPPED
        if any(h.state != "ok" for h in self.health.values()):
            return RigState.DEGRADED if self.last_pair_at is not None else RigState.STARTING
        now = time.monotonic()
        if self.last_pair_at is None:
            assert self.started_at is not None
            return RigState.STARTING if now - self.started_at < 10.0 else RigState.DEGRADED
        if now - self.last_pair_at > self.STALL_S:
            return RigState.DEGRADED
        return RigState.RUNNING

    def snapshot(self) -> dict[str, object]:
        """Health and counters, as ``GET /rigs/{rig}`` shows them."""
        return {
            "state": self.state.value,
            "devices": {k: asdict(v) for k, v in self.health.items()},
            "pairing": self.pairer.stats.as_dict(),
            "runtime": asdict(self.counters),
            "triggers": {"pulses": self.book.pulses_seen, "last_seq": self.book.last_seq},
            "camera_latency_ms": {
                side: (t.latency.latency_ns / 1e6 if t.latency.latency_ns is not None else None)
                for side, t in self.timing.items()
            },
            "clock_rejections": {side: t.clock.rejected for side, t in self.timing.items()},
        }

    # -- device handling -----------------------------------------------------------
    def _ensure(self, key: str, device: Camera | Trigger) -> bool:
        """Open and start ``device`` if it is not; False (and degraded) on failure."""
        health = self.health[key]
        if health.state == "ok":
            return True
        try:
            device.open()
            device.start()
        except DeviceError as exc:
            self._failed(key, device, exc)
            return False
        if health.state == "reconnecting":
            health.reconnects += 1
            log.info("rig %s: %s back", self.name, device.name)
            if key in self.timing:  # a reopened camera restarts its clock
                old = self.timing[key].latency.latency_ns
                self.timing[key] = self.book.timing(None if old is None else int(old))
        health.state = "ok"
        return True

    def _failed(self, key: str, device: Camera | Trigger, exc: DeviceError) -> None:
        health = self.health[key]
        if health.state != "reconnecting":
            log.warning(
                "rig %s: %s failed: %s; retrying every %.1fs",
                self.name,
                device.name,
                exc,
                self.retry_s,
            )
        health.state = "reconnecting"
        health.last_error = str(exc)
        health.errors += 1
        with contextlib.suppress(DeviceError):
            device.close()
        self._stopping.wait(self.retry_s)

    def _capture_loop(self, side: str) -> None:
        camera = self.cameras[side]
        while self._running.is_set():
            if not self._ensure(side, camera):
                continue
            try:
                frame = camera.read(self.read_timeout_s)
            except DeviceTimeout:
                self.health[side].timeouts += 1
                continue
            except DeviceError as exc:
                self._failed(side, camera, exc)
                continue
            if put_dropping_oldest(self._frames, (side, frame)):
                self.counters.queue_drops += 1

    def _trigger_loop(self) -> None:
        while self._running.is_set():
            if not self._ensure("trigger", self.trigger):
                continue
            try:
                pulse = self.trigger.read_pulse(self.read_timeout_s)
            except DeviceTimeout:
                self.health["trigger"].timeouts += 1
                continue
            except DeviceError as exc:
                self._failed("trigger", self.trigger, exc)
                continue
            self.book.add(pulse)

    # -- pairing and processing ------------------------------------------------------
    def _pair_loop(self) -> None:
        while self._running.is_set():
            try:
                side, frame = self._frames.get(timeout=0.2)
            except queue.Empty:
                continue
            assignment = self.book.assign(frame, self.timing[side])
            if assignment is None:
                self.pairer.unassigned(side)
                continue
            pair = self.pairer.add(
                side, frame, assignment.seq, assignment.pulse, assignment.residual_ns
            )
            if pair is None:
                continue
            self.last_pair_at = time.monotonic()
            self._mirror_gain(pair)
            if put_dropping_oldest(self._pairs, pair):
                self.counters.pipeline_drops += 1

    def _mirror_gain(self, pair: StereoPair) -> None:
        """The left camera runs auto gain; the right one is set to the left's."""
        c = self.counters
        c.last_gain_left, c.last_gain_right = pair.left.gain, pair.right.gain
        if not self.gain_mirroring or pair.left.gain is None:
            return
        right = self.cameras["right"]
        try:
            if abs(right.get_gain() - pair.left.gain) > 1e-6:
                right.set_gain(pair.left.gain)
                c.gain_updates += 1
        except DeviceError as exc:
            log.warning("rig %s: mirroring gain to %s: %s", self.name, right.name, exc)

    def _process_loop(self) -> None:
        while self._running.is_set():
            with self._dispatch_lock:
                try:
                    pair = self._pairs.get(timeout=0.2)
                except queue.Empty:
                    continue
                k = self._dispatched
                self._dispatched += 1
            result: R | None = None
            try:
                result = self.compute(pair)
            except Exception:
                self.counters.process_errors += 1
                log.exception("rig %s: processing pair %d failed", self.name, pair.seq)
            with self._publish_lock:
                self._done[k] = (pair, result)
                while self._published in self._done:  # in dispatch (= trigger) order
                    done_pair, done = self._done.pop(self._published)
                    self._published += 1
                    if done is not None:
                        self.publish(done_pair, done)
                        self.counters.processed += 1
