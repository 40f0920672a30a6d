"""The driver contract: what every camera and trigger in rigsync looks like.

A driver implements only how to grab a frame and how to set a parameter; the
shared behaviour (state checks, timeouts, frame statistics, close-on-exit)
lives in :class:`CameraBase` and :class:`TriggerBase`, as python-can's
``BusABC`` does for buses. The rig runtime talks to the :class:`Camera` and
:class:`Trigger` protocols only.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import queue
import threading
import time
import weakref
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import Field, dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np


class DeviceError(Exception):
    """A device problem. Every error names the device and what failed."""

    def __init__(self, device: str, message: str, *, code: int | None = None) -> None:
        self.device = device
        self.message = message
        self.code = code
        suffix = f" (code {code})" if code is not None else ""
        super().__init__(f"{device}: {message}{suffix}")


class DeviceNotFound(DeviceError):
    """The device is not there (not plugged in, wrong id, no permission)."""


class DeviceTimeout(DeviceError):
    """The device did not deliver within the time asked for."""


class DeviceDisconnected(DeviceError):
    """The device went away while in use; reopening it may succeed later."""


class DeviceConfigError(DeviceError):
    """The device refused a setting, or the setting is out of its range."""


class NoDriverError(DeviceError, LookupError):
    """No driver is registered for the kind (or port scheme) a config names.

    Not :class:`DeviceNotFound`: no device was even looked for, so plugging
    something in will not help; the config or the installation is wrong.
    ``kind`` is what was asked for, ``available`` what is registered.
    """

    def __init__(self, device: str, message: str, *, kind: str, available: list[str]) -> None:
        self.kind = kind
        self.available = list(available)
        super().__init__(device, message)


class DeviceStateError(RuntimeError):
    """A call the device's state does not allow (``read()`` before ``start()``,
    ``start()`` before ``open()`` or after ``close()``).

    A bug in the caller, not a device problem: it is deliberately not a
    :class:`DeviceError`, so the rig runtime does not close and retry the
    device over it. ``state`` is the state the device was in, ``needed`` the
    one the call requires.
    """

    def __init__(self, device: str, call: str, state: str, needed: str) -> None:
        self.device = device
        self.call = call
        self.state = state
        self.needed = needed
        super().__init__(f"{device}: {call}() needs the device {needed}, but it is {state}")


log = logging.getLogger(__name__)


class CounterGroup:
    """Mixin for a dataclass of counters that several threads update.

    ``x.n += 1`` is a read, an add and a write; a thread switch between them
    loses the other thread's update. :meth:`add` and :meth:`set` do it under
    one lock per group; reading a single field needs no lock, and
    :meth:`as_dict` gives a consistent copy of all of them.
    """

    if TYPE_CHECKING:  # what the dataclass a group is gives it (for fields())
        __dataclass_fields__: ClassVar[dict[str, Field[Any]]]

    def __post_init__(self) -> None:
        self._counter_lock = threading.Lock()

    def add(self, name: str, n: int = 1) -> None:
        with self._counter_lock:
            setattr(self, name, getattr(self, name) + n)

    def set(self, **values: object) -> None:
        with self._counter_lock:
            for name, value in values.items():
                setattr(self, name, value)

    def as_dict(self) -> dict[str, Any]:
        with self._counter_lock:
            return {f.name: getattr(self, f.name) for f in fields(self)}


#: how long the interpreter's exit waits, in all, for threads a stop gave up on
EXIT_JOIN_S = 30.0
_left_running: weakref.WeakSet[threading.Thread] = weakref.WeakSet()


def left_running(thread: threading.Thread) -> None:
    """Remember a (daemon) thread that a stop gave up joining, to be joined
    again when the interpreter exits.

    A daemon thread still inside a C extension when Python finalises is
    killed as it takes the GIL back; killed inside OpenCV's C++ (a feature
    detection on a low-priority watcher thread of a loaded machine), the
    forced unwind aborts the whole process ("FATAL: exception not rethrown"),
    so that a run whose every step succeeded exits with SIGABRT."""
    _left_running.add(thread)


def restore_priority(thread: threading.Thread) -> None:
    """Give ``thread`` (a watcher at the lowest priority) the caller's priority
    back, so that a stop or the exit waiting for it is not left waiting on a
    thread a busy machine never schedules: nice 19 beside a busy core gets
    about 1.5 % of it, and a 0.6 s feature detection then takes 40 s. Lowering
    a nice value needs CAP_SYS_NICE (root has it); without it the thread
    keeps its priority, and the wait is as long as it is."""
    tid = thread.native_id
    if tid is None or not thread.is_alive():
        return
    with contextlib.suppress(AttributeError, OSError):  # not Linux, not permitted, or ended
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, 0))


@atexit.register
def _join_left_running() -> None:
    deadline = time.monotonic() + EXIT_JOIN_S
    for thread in list(_left_running):
        if thread is not threading.current_thread():
            restore_priority(thread)
            thread.join(timeout=max(0.0, deadline - time.monotonic()))


def join_thread(thread: threading.Thread, timeout: float, owner: str) -> bool:
    """Join ``thread`` for up to ``timeout`` seconds; True if it ended.

    A thread still alive after the timeout is logged by name (a blocked
    driver call, a callback that never returns), so that a stop that
    "worked" cannot hide one, and is joined again at exit
    (:func:`left_running`)."""
    thread.join(timeout=max(0.0, timeout))
    if thread.is_alive():
        log.warning("%s: thread %s did not end within %.1fs", owner, thread.name, timeout)
        left_running(thread)
        return False
    return True


@dataclass(frozen=True, slots=True)
class Frame:
    """One image as it left a device.

    ``host_ts_ns`` is ``time.monotonic_ns()`` when the image reached the host;
    ``device_ts_ns`` and ``frame_no`` are the device's own clock and counter
    where it has them. ``trigger_seq`` is filled only by a driver that truly
    knows which trigger pulse exposed the image; for hardware-triggered cameras
    it is ``None`` and the sync layer works it out. ``gain`` is in the device's
    own units (uEye master gain 0..100 for uEye and sim cameras).
    """

    image: np.ndarray
    host_ts_ns: int
    camera: str
    device_ts_ns: int | None = None
    frame_no: int | None = None
    trigger_seq: int | None = None
    gain: float | None = None
    exposure_ms: float | None = None


@dataclass(frozen=True, slots=True)
class TriggerPulse:
    """One trigger pulse as the trigger reported it: its sequence number, when
    the host learnt of it, and the trigger's own timestamp if it has a clock."""

    seq: int
    host_ts_ns: int
    device_ts_ns: int | None = None


@dataclass(slots=True)
class CameraInfo:
    """What a camera says about itself (shown by ``GET /rigs/{rig}``)."""

    name: str
    driver: str
    model: str
    serial: str | None
    width: int
    height: int
    fps: float
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(slots=True)
class FrameStats:
    """Counters every camera keeps; the base class updates them, under the
    camera's stats lock, since ``read()`` may be called from several threads."""

    frames: int = 0
    timeouts: int = 0
    errors: int = 0
    last_host_ts_ns: int | None = None


@runtime_checkable
class Camera(Protocol):
    name: str

    def open(self) -> None: ...
    def close(self) -> None: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def read(self, timeout: float) -> Frame: ...
    def get_gain(self) -> float: ...
    def set_gain(self, value: float) -> None: ...
    def get_exposure_ms(self) -> float: ...
    def set_exposure_ms(self, value: float) -> None: ...
    def get_auto_gain(self) -> bool: ...
    def set_auto_gain(self, on: bool) -> None: ...
    def info(self) -> CameraInfo: ...


@runtime_checkable
class Trigger(Protocol):
    name: str

    def open(self) -> None: ...
    def close(self) -> None: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def read_pulse(self, timeout: float) -> TriggerPulse: ...
    @property
    def rate_hz(self) -> float: ...


class _Lifecycle(ABC):
    """The state machine every device shares: closed -> open -> running and back.

    ``open``, ``close``, ``start`` and ``stop`` are idempotent (asking for the
    state the device is in does nothing); a call that needs a state the device
    is not in raises :class:`DeviceStateError` (``start`` before ``open`` or
    after ``close``): a usage error, not a device error. A failed ``open`` or
    ``start`` leaves the state as it was; ``close`` always ends closed, even
    when stopping fails, so a failed device can be reopened. Written once, so
    that cameras and triggers cannot drift apart. ``RUNNING`` is the name of
    the running state as the device's users say it.
    """

    RUNNING = "running"

    def __init__(self, name: str) -> None:
        self.name = name
        self._is_open = False
        self._running = False
        self._lock = threading.Lock()
        self._stuck: list[threading.Thread] = []

    # -- lifecycle ---------------------------------------------------------
    def open(self) -> None:
        with self._lock:
            if self._is_open:
                return
            self._open()
            self._is_open = True

    def close(self) -> None:
        with self._lock:
            if not self._is_open:
                return
            try:
                if self._running:
                    self._running = False
                    self._stop()
            finally:
                self._is_open = False
                self._close()

    def start(self) -> None:
        with self._lock:
            if not self._is_open:
                raise DeviceStateError(self.name, "start", self.state, "open")
            if not self._running:
                self._start()
                self._running = True

    def stop(self) -> None:
        with self._lock:
            if self._running:
                self._running = False
                self._stop()

    @property
    def is_open(self) -> bool:
        return self._is_open

    @property
    def state(self) -> str:
        """``closed``, ``open`` or :attr:`RUNNING`."""
        if self._running:
            return self.RUNNING
        return "open" if self._is_open else "closed"

    def _require_running(self, call: str) -> None:
        if not self._running:
            raise DeviceStateError(self.name, call, self.state, self.RUNNING)

    @property
    def stuck_threads(self) -> list[str]:
        """Names of the driver's threads that did not end when the device
        stopped, and are still running."""
        self._stuck = [t for t in self._stuck if t.is_alive()]
        return [t.name for t in self._stuck]

    def _join(self, thread: threading.Thread, timeout: float) -> bool:
        """Join one of the driver's own threads; one that does not end is
        logged and listed in :attr:`stuck_threads` while it lives."""
        if join_thread(thread, timeout, self.name):
            return True
        self._stuck.append(thread)
        return False

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what a driver implements ------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _start(self) -> None: ...

    @abstractmethod
    def _stop(self) -> None: ...


class CameraBase(_Lifecycle):
    """Shared camera behaviour; subclasses implement the ``_``-prefixed hooks.

    The lifecycle is :class:`_Lifecycle`'s, its running state ``streaming``:
    ``read`` on a camera that is not streaming raises :class:`DeviceStateError`
    at once. ``read`` keeps :attr:`stats`, under the camera's stats lock,
    since it may be called from several threads.
    """

    driver = "base"
    RUNNING = "streaming"

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.stats = FrameStats()
        self._stats_lock = threading.Lock()

    @property
    def streaming(self) -> bool:
        return self._running

    def read(self, timeout: float) -> Frame:
        """The next frame, or :class:`DeviceTimeout` after ``timeout`` seconds."""
        self._require_running("read")
        try:
            frame = self._read(timeout)
        except DeviceTimeout:
            with self._stats_lock:
                self.stats.timeouts += 1
            raise
        except DeviceError:
            with self._stats_lock:
                self.stats.errors += 1
            raise
        with self._stats_lock:
            self.stats.frames += 1
            self.stats.last_host_ts_ns = frame.host_ts_ns
        return frame

    # -- what a driver implements ------------------------------------------
    @abstractmethod
    def _read(self, timeout: float) -> Frame: ...

    @abstractmethod
    def get_gain(self) -> float: ...

    @abstractmethod
    def set_gain(self, value: float) -> None: ...

    @abstractmethod
    def get_exposure_ms(self) -> float: ...

    @abstractmethod
    def set_exposure_ms(self, value: float) -> None: ...

    @abstractmethod
    def get_auto_gain(self) -> bool: ...

    @abstractmethod
    def set_auto_gain(self, on: bool) -> None: ...

    @abstractmethod
    def info(self) -> CameraInfo: ...


@dataclass
class PulseStats(CounterGroup):
    """Counters every trigger keeps: pulses read, reads that timed out, reads
    that failed, and the host time of the last pulse."""

    pulses: int = 0
    timeouts: int = 0
    errors: int = 0
    last_host_ts_ns: int | None = None


class TriggerBase(_Lifecycle):
    """Shared trigger behaviour; a driver implements ``_open``, ``_close``,
    ``_start``, ``_stop``, ``_read_pulse`` and, if the hardware can change its
    rate while running, ``_set_rate``.

    The lifecycle is :class:`_Lifecycle`'s, its running state ``started``:
    ``read_pulse`` on a trigger that is not started raises
    :class:`DeviceStateError` at once, not after the timeout. The rate and the
    pulse width are checked here, once for every driver: a pulse must end
    before the next one begins (``width_us`` shorter than the period), and the
    rate must lie in (0, :attr:`MAX_RATE_HZ`].
    """

    driver = "base"
    RUNNING = "started"
    MAX_RATE_HZ = 1000.0

    def __init__(
        self, name: str, *, rate_hz: float, width_us: float, join_timeout_s: float = 2.0
    ) -> None:
        super().__init__(name)
        self._check_timing(rate_hz, width_us)
        self._rate_hz = float(rate_hz)
        self.width_us = float(width_us)
        self.join_timeout_s = join_timeout_s
        self.stats = PulseStats()

    def _check_timing(self, rate_hz: float, width_us: float) -> None:
        if not 0.0 < rate_hz <= self.MAX_RATE_HZ:
            raise DeviceConfigError(
                self.name, f"rate_hz must be in (0, {self.MAX_RATE_HZ:g}], got {rate_hz}"
            )
        if not width_us > 0.0:
            raise DeviceConfigError(self.name, f"width_us must be positive, got {width_us}")
        if width_us >= 1e6 / rate_hz:  # in microseconds: 50000 * 1e-6 < 0.05 in floats
            raise DeviceConfigError(
                self.name,
                f"width_us {width_us} does not fit a {rate_hz} Hz period ({1e6 / rate_hz:g} us)",
            )

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    def set_rate(self, rate_hz: float) -> None:
        """Change the pulse rate; a started trigger changes it at once
        (``_set_rate``), a stopped one starts at the new rate."""
        self._check_timing(rate_hz, self.width_us)
        with self._lock:
            if self._running:
                self._set_rate(float(rate_hz))
            self._rate_hz = float(rate_hz)

    def read_pulse(self, timeout: float) -> TriggerPulse:
        """The next pulse, or :class:`DeviceTimeout` after ``timeout`` seconds."""
        self._require_running("read_pulse")
        try:
            pulse = self._read_pulse(timeout)
        except DeviceTimeout:
            self.stats.add("timeouts")
            raise
        except DeviceError:
            self.stats.add("errors")
            raise
        self.stats.add("pulses")
        self.stats.set(last_host_ts_ns=pulse.host_ts_ns)
        return pulse

    # -- what a driver implements ------------------------------------------
    @abstractmethod
    def _read_pulse(self, timeout: float) -> TriggerPulse: ...

    def _set_rate(self, rate_hz: float) -> None:
        """Tell the running hardware the new rate; by default it cannot."""
        raise DeviceConfigError(
            self.name, f"cannot change the rate while started (asked for {rate_hz:g} Hz)"
        )


def put_dropping_oldest(
    q: queue.Queue, item: object, on_drop: Callable[[Any], None] | None = None
) -> bool:
    """Put ``item`` on a bounded queue; when it is full, drop the oldest item
    first (the newest data matters most), handing it to ``on_drop`` so the
    caller can count it by what it was. True if an item was dropped."""
    dropped = False
    while True:
        try:
            q.put_nowait(item)
            return dropped
        except queue.Full:
            try:
                old = q.get_nowait()
            except queue.Empty:
                continue
            dropped = True
            if on_drop is not None:
                on_drop(old)


def now_ns() -> int:
    """The host clock every driver stamps frames with."""
    return time.monotonic_ns()
