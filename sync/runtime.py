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

Failure: no loop dies of an exception. Whatever a loop did not expect (a bug
in a driver, in ``compute`` or in ``publish``) is logged with the rig and the
stage, counted per stage and kept as the last error (:class:`ThreadErrors`,
``snapshot()["errors"]``), and the loop carries on, backing off while the same
error repeats. An exception from a device call is also treated as that
device failing (closed, reopened, ``degraded`` with the error). Pairs that
keep failing (``PROCESS_FAIL_PAIRS`` in a row, or two or more for
``PROCESS_FAIL_S``) make the rig ``degraded`` with the error as
:attr:`RigRuntime.reason`, until a pair succeeds again. ``stop()`` returns
(and logs) every thread that did not end in time, its own and its devices'.

Pairing: the rig's ``pairing`` kind picks a :class:`PairMatcher` strategy
(:func:`make_pairer`): ``trigger`` assigns frames to the trigger's reported
pulses; ``frame_counter`` pairs by the cameras' own frame numbers (a trigger,
if the rig has one, is still run since it fires the cameras, but its pulses
are only counted); ``free_run`` pairs nearest host stamps and needs no
trigger; ``side_by_side`` has one ``stereo`` camera whose frames hold both
views, pushed as side ``"both"``. While no frame arrives the pairing thread
lets the strategy ``expire`` what waiting can no longer change.

Counters: ``RuntimeCounters`` is a :class:`CounterGroup` (one lock; capture
threads of both sides and all workers write it). The pairer's stats are
written by the pairing thread only and read under their lock. Each
:class:`DeviceHealth` is written only by the thread of its device (and by
``stop()`` once that thread has ended).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from rigsync.drivers.base import (
    Camera,
    CounterGroup,
    DeviceError,
    DeviceTimeout,
    Frame,
    Trigger,
    left_running,
    put_dropping_oldest,
)
from rigsync.drivers.clock import REAL, Clock

from .errors import ThreadErrors
from .gain import GainMirror, MirrorSettings
from .pairing import PairMatcher, StereoPair
from .strategies import BOTH, Kind, make_pairer
from .triggers import CameraTiming, TriggerBook

if TYPE_CHECKING:
    from rigsync.drivers.families import RigParts

log = logging.getLogger(__name__)


R = TypeVar("R")


@dataclass(frozen=True, slots=True)
class _Failed:
    """The result of a pair whose compute raised: nothing to publish."""

    error: str


class RigState(StrEnum):
    STARTING = "starting"
    RUNNING = "running"
    DEGRADED = "degraded"
    STOPPED = "stopped"


@dataclass
class DeviceHealth:
    """One device as the runtime sees it; written only by that device's thread."""

    name: str
    state: str = "closed"  # closed | ok | reconnecting
    last_error: str | None = None
    errors: int = 0
    reconnects: int = 0
    timeouts: int = 0


@dataclass
class RuntimeCounters(CounterGroup):
    """Written from several threads: always through ``add`` / ``set``."""

    queue_drops: int = 0  # frames dropped because the pairing thread fell behind
    queue_drops_left: int = 0  # ... of them, by side (a side-by-side frame counts on both)
    queue_drops_right: int = 0
    pipeline_drops: int = 0  # pairs dropped because processing fell behind
    processed: int = 0
    process_errors: int = 0  # pairs whose compute raised
    publish_errors: int = 0  # results whose publish raised
    gain_updates: int = 0
    last_gain_left: float | None = None
    last_gain_right: float | None = None


@dataclass
class _Run(Generic[R]):
    """What one ``start()`` .. ``stop()`` owns. A thread that outlives its
    ``stop()`` keeps its own run, so it can neither resume with the next
    ``start()`` nor take that run's frames, pairs or publishing slots."""

    frames: queue.Queue[tuple[str, Frame]]
    pairs: queue.Queue[tuple[int, StereoPair]]  # numbered in trigger order
    stop: threading.Event
    threads: list[threading.Thread] = field(default_factory=list)
    publish_lock: threading.Lock = field(default_factory=threading.Lock)
    dispatched: int = 0  # written by the pairing thread only
    published: int = 0
    done: dict[int, tuple[StereoPair, R | _Failed | None]] = field(default_factory=dict)


class RigRuntime(Generic[R]):
    """Runs one stereo rig: triggers, pairs, mirrors gain, hands pairs on."""

    STALL_S = 2.0  # no pair for this long while running -> degraded
    STARTUP_S = 10.0  # no first pair for this long -> degraded
    PROCESS_FAIL_PAIRS = 5  # this many failed pairs in a row -> degraded
    PROCESS_FAIL_S = 1.0  # or failed pairs in a row (two or more) for this long
    PROCESS_STALL_S = 10.0  # pairs come, but none has finished processing for this long

    def __init__(
        self,
        name: str,
        left: Camera | None,
        right: Camera | None,
        trigger: Trigger | None,
        compute: Callable[[StereoPair], R],
        publish: Callable[[StereoPair, R], None],
        *,
        stereo: Camera | None = None,
        pairing: Kind = "trigger",
        pairing_params: dict[str, Any] | None = None,
        expire_slack_ms: float = 100.0,
        workers: int = 1,
        gain_mirroring: bool = True,
        read_timeout_s: float = 1.0,
        retry_s: float = 0.5,
        nominal_latency_ms: dict[str, float] | None = None,
        queue_size: int = 16,
        join_timeout_s: float = 5.0,
        mirror: MirrorSettings | None = None,
        clock: Clock = REAL,
    ) -> None:
        self.name = name
        self.clock = clock  # the time of the stall limits, waits, backoff and the stamps' clock
        self.cameras: dict[str, Camera] = _sources(name, left, right, stereo, pairing)
        if pairing == "trigger" and trigger is None:
            raise ValueError(f"rig {name!r}: trigger pairing needs a trigger, got none")
        self.pairing = pairing
        self.trigger = trigger
        self.expire_slack_ns = int(expire_slack_ms * 1e6)
        self.compute = compute
        self.publish = publish
        self.workers = workers
        self.gain_mirroring = gain_mirroring
        self.read_timeout_s = read_timeout_s
        self.retry_s = retry_s
        self.queue_size = queue_size
        self.join_timeout_s = join_timeout_s
        # pulses are counted (health, metrics) whatever the pairing; only trigger pairing uses them
        self.book = TriggerBook(trigger.rate_hz if trigger is not None else 20.0)
        nominal = nominal_latency_ms or {}
        params = dict(pairing_params or {})
        if pairing == "trigger":
            params.setdefault("book", self.book)
            params.setdefault(
                "nominal_latency_ns",
                {s: int(nominal[s] * 1e6) if s in nominal else None for s in self.cameras},
            )
        self.pairer: PairMatcher = make_pairer(pairing, **params)
        # per camera, how its frames are assigned to pulses (trigger pairing only)
        self.timing: dict[str, CameraTiming] = getattr(self.pairer, "timing", {})
        self.health = {side: DeviceHealth(cam.name) for side, cam in self.cameras.items()}
        if trigger is not None:
            self.health["trigger"] = DeviceHealth(trigger.name)
        self.counters = RuntimeCounters()
        self.errors = ThreadErrors(name, clock=clock)
        self.started_at: float | None = None
        self.last_pair_at: float | None = None
        self.last_pulse_at: float | None = None  # monotonic time of the last trigger pulse
        self._running = threading.Event()
        self._run: _Run[R] | None = None
        self._stuck: list[threading.Thread] = []
        self._lock = threading.Lock()
        # failed pairs in a row, in publishing order (written under the run's publish lock)
        self._failing_pairs = 0
        self._failing_since: float | None = None
        self._failing_error: str | None = None
        self._finished_at: float | None = None  # a pair's processing last ended (either way)
        self._first_pair_at: float | None = None  # of this run
        self._gain_retry_at = 0.0
        right_cam = self.cameras.get("right")
        self.mirror = (
            GainMirror(right_cam, mirror, clock=clock.monotonic)
            if gain_mirroring and right_cam is not None
            else None
        )

    @classmethod
    def from_parts(
        cls,
        parts: RigParts,
        compute: Callable[[StereoPair], R],
        publish: Callable[[StereoPair, R], None],
        **kwargs: Any,
    ) -> RigRuntime[R]:
        """The runtime of what a device family built: its sources, trigger
        (or none), pairing kind and parameters and nominal latencies.
        ``kwargs`` go to the constructor (``name`` overrides the parts')."""
        name = kwargs.pop("name", parts.name)
        return cls(
            name,
            parts.left,
            parts.right,
            parts.trigger,
            compute,
            publish,
            stereo=parts.stereo,
            pairing=parts.pairing,
            pairing_params=dict(parts.pairing_params),
            nominal_latency_ms=parts.nominal_latency_ms,
            **{"clock": parts.clock, **kwargs},
        )

    @property
    def devices(self) -> list[Camera | Trigger]:
        """Every device of the rig: the trigger (if any), then the cameras."""
        trigger: list[Camera | Trigger] = [self.trigger] if self.trigger is not None else []
        return [*trigger, *self.cameras.values()]

    # -- lifecycle ---------------------------------------------------------------
    def start(self) -> None:
        if self._running.is_set():
            return
        if self.mirror is not None:
            self.mirror.reset()  # a reopened camera starts from its configured gain
        clock = self.clock
        run: _Run[R] = _Run(
            frames=clock.queue(self.queue_size),
            # two pairs per worker absorb a hiccup (a GC pause, a slow frame) without a drop
            pairs=clock.queue(2 * max(1, self.workers)),
            stop=clock.event(),
        )
        self._run = run
        self._failing_pairs, self._failing_since, self._failing_error = 0, None, None
        self._finished_at = self._first_pair_at = None
        self._running.set()
        self.started_at = clock.monotonic()
        targets: list[tuple[str, str, Callable[[_Run[R]], None]]] = [
            *(
                (f"{self.name}-process-{i}", "process", self._process_step)
                for i in range(self.workers)
            ),
            (f"{self.name}-pair", "pair", self._pair_step),
            *(
                (f"{self.name}-cap-{key}", f"capture-{key}", self._capture_for(key))
                for key in self.cameras
            ),
        ]
        with clock.held():  # simulated time stands still until all have started
            for thread_name, stage, step in targets:
                self._spawn(run, thread_name, stage, step)
            if self.trigger is not None:
                # the trigger starts once the cameras listen, so no first pulse is wasted
                self._wait_cameras_open(timeout=5.0)
                self._spawn(run, f"{self.name}-trigger", "trigger", self._trigger_step)
        log.info("rig %s: started", self.name)

    def _capture_for(self, key: str) -> Callable[[_Run[R]], None]:
        return lambda r: self._capture_step(r, key)

    def _spawn(
        self, run: _Run[R], thread_name: str, stage: str, step: Callable[[_Run[R]], None]
    ) -> None:
        t = self.clock.thread(self._loop, args=(run, stage, step), name=thread_name)
        t.start()
        run.threads.append(t)

    def queued_frames(self) -> dict[str, int]:
        """Frames read from the cameras and waiting for the pairing thread, by
        side (a side-by-side frame on both): the last term of the books,
        ``frames read = reached the pairer + dropped from the queue + queued``."""
        out = {"left": 0, "right": 0}
        run = self._run
        if run is None:
            return out
        with run.frames.mutex:  # a snapshot; the queue's own lock, held for a copy
            items = list(run.frames.queue)
        for side, _ in items:
            for s in ("left", "right") if side == BOTH else (side,):
                out[s] += 1
        return out

    def stop(self, join_timeout_s: float | None = None) -> list[str]:
        """Stop the threads, close the devices; returns the names of the
        threads (the runtime's and its devices') that did not end within
        ``join_timeout_s`` (default: the constructor's), each also logged."""
        run = self._run
        if not self._running.is_set() or run is None:
            return self.stuck_threads
        timeout = self.join_timeout_s if join_timeout_s is None else join_timeout_s
        self._running.clear()
        run.stop.set()
        deadline = time.monotonic() + timeout
        for t in run.threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        alive = [t for t in run.threads if t.is_alive()]
        for t in alive:
            log.warning("rig %s: thread %s did not end within %.1fs", self.name, t.name, timeout)
            left_running(t)
        self._stuck += alive
        for dev in self.devices:
            try:
                dev.close()
            except Exception as exc:  # one device's close must not keep the others open
                if isinstance(exc, DeviceError):
                    log.warning("rig %s: closing %s: %s", self.name, dev.name, exc)
                else:
                    self.errors.record("stop", exc)
        for h in self.health.values():
            h.state = "closed"
        stuck = self.stuck_threads
        log.info("rig %s: stopped%s", self.name, f" ({len(stuck)} threads left)" if stuck else "")
        return stuck

    @property
    def stuck_threads(self) -> list[str]:
        """Threads that did not end when the rig (or one of its devices) was
        stopped and are still alive: the runtime's, then the devices'."""
        self._stuck = [t for t in self._stuck if t.is_alive()]
        names = [t.name for t in self._stuck]
        for dev in self.devices:
            dev_stuck = getattr(dev, "stuck_threads", None)
            if isinstance(dev_stuck, list):
                names += [n for n in dev_stuck if isinstance(n, str)]
        return names

    @property
    def threads(self) -> list[str]:
        """Names of the current run's threads that are alive."""
        run = self._run
        return [t.name for t in run.threads if t.is_alive()] if run is not None else []

    def _wait_cameras_open(self, timeout: float) -> None:
        """Opening takes real time (and no simulated time: the clock is held)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self._running.is_set():
            if all(self.health[s].state != "closed" for s in self.cameras):
                return
            time.sleep(0.01)

    def _loop(self, run: _Run[R], stage: str, step: Callable[[_Run[R]], None]) -> None:
        """Run ``step`` until stopped; nothing it raises ends the thread."""
        while not run.stop.is_set():
            try:
                step(run)
            except Exception as exc:
                delay = self.errors.record(stage, exc)
                if delay > 0.0:
                    self.clock.wait(run.stop, delay)
            else:
                self.errors.ok(stage)

    # -- state ---------------------------------------------------------------------
    @property
    def state(self) -> RigState:
        return self._assess()[0]

    @property
    def reason(self) -> str | None:
        """Why the rig is not running (degraded or starting); None while it
        runs and once it is stopped."""
        return self._assess()[1]

    def _assess(self) -> tuple[RigState, str | None]:
        if not self._running.is_set():
            return RigState.STOPPED, None
        now = self.clock.monotonic()
        assert self.started_at is not None
        since_start = now - self.started_at
        bad = [(key, h) for key, h in self.health.items() if h.state != "ok"]
        if bad:
            reason = "; ".join(
                f"{key} {h.last_error}"  # the error names its device already
                if h.state == "reconnecting"
                else f"{key} {h.name}: not open yet"
                for key, h in bad
            )
            failed = any(h.state == "reconnecting" for _, h in bad)
            if not failed and self.last_pair_at is None and since_start < self.STARTUP_S:
                return RigState.STARTING, reason  # not opened yet: still starting
            return RigState.DEGRADED, reason
        failing = self._processing_failure(now) or self._processing_stall(now)
        if failing is not None:
            return RigState.DEGRADED, failing
        if self.last_pair_at is None:
            if since_start < self.STARTUP_S:
                return RigState.STARTING, "waiting for the first stereo pair"
            return RigState.DEGRADED, self._with_last_error(
                f"no stereo pair in {since_start:.1f}s since start", since_start
            )
        idle = now - self.last_pair_at
        if idle > self.STALL_S:
            reason = f"no stereo pair for {idle:.1f}s"
            silent = self._trigger_silence(now)
            if silent is not None:
                reason += f"; {silent}"
            return RigState.DEGRADED, self._with_last_error(reason, idle + self.STALL_S)
        return RigState.RUNNING, None

    def _trigger_silence(self, now: float) -> str | None:
        """The trigger, when it is what went quiet: no pulse for the stall time."""
        if self.trigger is None or self.pairing != "trigger" or self.last_pulse_at is None:
            return None
        quiet = now - self.last_pulse_at
        if quiet <= self.STALL_S:
            return None
        return f"trigger {self.trigger.name}: no pulse for {quiet:.1f}s"

    def _processing_failure(self, now: float) -> str | None:
        n, since, error = self._failing_pairs, self._failing_since, self._failing_error
        if n == 0 or since is None:
            return None
        if n >= self.PROCESS_FAIL_PAIRS or (n >= 2 and now - since >= self.PROCESS_FAIL_S):
            return f"processing failed for the last {n} pairs ({now - since:.1f}s): {error}"
        return None

    def _processing_stall(self, now: float) -> str | None:
        """Pairs are made, but none has come out of processing for a while: a
        pair that takes too long to match (a huge disparity range), a stuck
        worker. The pairs queue up and are dropped, and no result is new."""
        first, last = self._first_pair_at, self.last_pair_at
        if first is None or last is None or now - last > self.STALL_S:
            return None  # no pairs coming: the pair checks say why
        since = self._finished_at or first
        if now - since <= self.PROCESS_STALL_S:
            return None
        what = "no pair" if self._finished_at is None else "no further pair"
        return (
            f"processing stalled: {what} finished in {now - since:.1f}s while pairs keep "
            f"coming ({self.counters.as_dict()['pipeline_drops']} dropped, queue full)"
        )

    def _with_last_error(self, reason: str, within_s: float) -> str:
        last = self.errors.last
        if last is not None and self.clock.monotonic() - last.at_monotonic <= within_s:
            return f"{reason}; last error in {last.stage}: {last.type}: {last.error}"
        return reason

    def snapshot(self) -> dict[str, object]:
        """Health and counters, as ``GET /rigs/{rig}`` shows them."""
        state, reason = self._assess()
        last_pair = self.last_pair_at
        return {
            "state": state.value,
            "reason": reason,
            "devices": {k: asdict(v) for k, v in self.health.items()},
            "pairing": self.pairer.stats.as_dict(),
            "runtime": self.counters.as_dict(),
            "gain": self.mirror.as_dict() if self.mirror is not None else None,
            "errors": self.errors.as_dict(),
            "threads": {"alive": self.threads, "not_ended": self.stuck_threads},
            "last_pair_age_s": (
                round(self.clock.monotonic() - last_pair, 3) if last_pair is not None else None
            ),
            "triggers": {"pulses": self.book.pulses_seen, "last_seq": self.book.last_seq},
            "camera_latency_ms": {
                side: (t.latency.latency_ns / 1e6 if t.latency.latency_ns is not None else None)
                for side, t in self.timing.items()
            },
            "clock_rejections": {side: t.clock.rejected for side, t in self.timing.items()},
        }

    # -- device handling -----------------------------------------------------------
    def _ensure(self, run: _Run[R], key: str, device: Camera | Trigger) -> bool:
        """Open and start ``device`` if it is not; False (and degraded) on failure."""
        health = self.health[key]
        if health.state == "ok":
            return True
        if run.stop.is_set():  # stopping: a device closed by stop() must not be reopened
            return False
        try:
            device.open()
            device.start()
        except Exception as exc:
            self._failed(run, key, device, exc)
            return False
        if health.state == "reconnecting":
            health.reconnects += 1
            log.info("rig %s: %s back", self.name, device.name)
            if key in ("left", "right"):  # a reopened camera restarts its clock and counter
                self.pairer.reopened(key)
        health.state = "ok"
        return True

    def _failed(self, run: _Run[R], key: str, device: Camera | Trigger, exc: Exception) -> None:
        """A device call failed: close the device, retry in ``retry_s``. An
        exception that is not a :class:`DeviceError` (a driver bug) is also
        logged with its traceback and counted as an error of the stage."""
        health = self.health[key]
        if isinstance(exc, DeviceError):
            message = str(exc) if exc.device == device.name else f"{device.name}: {exc}"
            if health.state != "reconnecting":
                log.warning(
                    "rig %s: %s failed: %s; retrying every %.1fs",
                    self.name,
                    device.name,
                    exc,
                    self.retry_s,
                )
        else:
            message = f"{device.name}: {type(exc).__name__}: {exc}"
            self.errors.record("trigger" if key == "trigger" else f"capture-{key}", exc)
        health.state = "reconnecting"
        health.last_error = message
        health.errors += 1
        with contextlib.suppress(Exception):
            device.close()
        self.clock.wait(run.stop, self.retry_s)

    def _capture_step(self, run: _Run[R], side: str) -> None:
        camera = self.cameras[side]
        if not self._ensure(run, side, camera):
            return
        try:
            frame = camera.read(self.read_timeout_s)
        except DeviceTimeout:
            self.health[side].timeouts += 1
            return
        except Exception as exc:
            self._failed(run, side, camera, exc)
            return
        put_dropping_oldest(run.frames, (BOTH if side == "stereo" else side, frame), self._dropped)

    def _dropped(self, item: tuple[str, Frame]) -> None:
        """The pairing thread fell behind and the oldest frame went: counted on
        its own side, so that every frame that reached the host is accounted for."""
        self.counters.add("queue_drops")
        for side in ("left", "right") if item[0] == BOTH else (item[0],):
            self.counters.add(f"queue_drops_{side}")

    def _trigger_step(self, run: _Run[R]) -> None:
        assert self.trigger is not None
        if not self._ensure(run, "trigger", self.trigger):
            return
        try:
            pulse = self.trigger.read_pulse(self.read_timeout_s)
        except DeviceTimeout:
            self.health["trigger"].timeouts += 1
            return
        except Exception as exc:
            self._failed(run, "trigger", self.trigger, exc)
            return
        self.book.add(pulse)
        self.last_pulse_at = self.clock.monotonic()

    # -- pairing and processing ------------------------------------------------------
    def _pair_step(self, run: _Run[R]) -> None:
        try:
            side, frame = self.clock.get(run.frames, 0.05)
        except queue.Empty:
            # nothing is arriving: release what no frame still on its way could change
            pairs = self.pairer.expire(self.clock.monotonic_ns() - self.expire_slack_ns)
        else:
            pairs = self.pairer.push(side, frame)
        for pair in pairs:
            self._emit(run, pair)

    def _emit(self, run: _Run[R], pair: StereoPair) -> None:
        self.last_pair_at = self.clock.monotonic()
        if self._first_pair_at is None:
            self._first_pair_at = self.last_pair_at
        self._mirror_gain(pair)
        k = run.dispatched
        run.dispatched += 1

        def dropped(old: tuple[int, StereoPair]) -> None:
            self.counters.add("pipeline_drops")
            self._finish(run, old[0], old[1], None)  # its slot, so later results go out

        put_dropping_oldest(run.pairs, (k, pair), dropped)

    def _mirror_gain(self, pair: StereoPair) -> None:
        """The left camera runs auto gain; the right one is set to the left's.
        A failure is counted (stage ``gain``) and never costs the pair; while
        it repeats, mirroring is retried after the error log's backoff."""
        self.counters.set(last_gain_left=pair.left.gain, last_gain_right=pair.right.gain)
        if self.mirror is None or pair.left.gain is None:
            return
        now = self.clock.monotonic()
        if now < self._gain_retry_at:
            return
        try:
            if self.mirror.update(pair.left.gain, pair.right.gain, pair.left.exposure_ms):
                self.counters.add("gain_updates")
        except Exception as exc:
            self._gain_retry_at = now + self.errors.record("gain", exc)
        else:
            self.errors.ok("gain")

    def _process_step(self, run: _Run[R]) -> None:
        try:
            k, pair = self.clock.get(run.pairs, 0.2)
        except queue.Empty:
            return
        result: R | _Failed = _Failed("compute did not return")
        try:
            result = self.compute(pair)
        except Exception as exc:
            # no backoff: the pair queue paces this loop, and the next pair may succeed
            result = _Failed(f"{type(exc).__name__}: {exc}")
            self.counters.add("process_errors")
            self.errors.record("compute", exc)
        finally:  # slot k is always filled, or publishing would wait for it forever
            self._finish(run, k, pair, result)

    def _finish(self, run: _Run[R], k: int, pair: StereoPair, result: R | _Failed | None) -> None:
        """Publish every result that is next in dispatch (= trigger) order;
        ``None``: the pair was dropped before processing (already counted)."""
        with run.publish_lock:
            run.done[k] = (pair, result)
            while run.published in run.done:
                done_pair, done = run.done.pop(run.published)
                run.published += 1
                if done is None:
                    continue
                if isinstance(done, _Failed):
                    self._pair_outcome(ok=False, error=done.error)
                    continue
                try:
                    self.publish(done_pair, done)
                except Exception as exc:
                    self.counters.add("publish_errors")
                    self.errors.record("publish", exc)
                    self._pair_outcome(ok=False, error=f"publish: {type(exc).__name__}: {exc}")
                else:
                    self.counters.add("processed")
                    self.errors.ok("publish")
                    self._pair_outcome(ok=True)

    def _pair_outcome(self, *, ok: bool, error: str | None = None) -> None:
        """Track failed pairs in a row (under the publish lock)."""
        self._finished_at = self.clock.monotonic()
        if ok:
            if self._failing_pairs:
                log.info("rig %s: pairs are processed again", self.name)
            self._failing_pairs, self._failing_since, self._failing_error = 0, None, None
            return
        if self._failing_pairs == 0:
            self._failing_since = self.clock.monotonic()
        self._failing_pairs += 1
        self._failing_error = error


def _sources(
    name: str,
    left: Camera | None,
    right: Camera | None,
    stereo: Camera | None,
    pairing: str,
) -> dict[str, Camera]:
    """The frame sources by role: ``left`` and ``right``, or one ``stereo``."""
    if stereo is not None:
        if left is not None or right is not None:
            raise ValueError(f"rig {name!r}: either left and right cameras or one stereo source")
        if pairing != "side_by_side":
            raise ValueError(
                f"rig {name!r}: pairing {pairing!r} with one stereo source, expected side_by_side"
            )
        return {"stereo": stereo}
    if left is None or right is None:
        raise ValueError(f"rig {name!r}: {pairing} pairing needs left and right cameras")
    if pairing == "side_by_side":
        raise ValueError(f"rig {name!r}: side_by_side pairing needs one stereo source")
    return {"left": left, "right": right}
