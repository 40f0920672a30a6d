"""Gain (and exposure) mirroring: the left camera runs auto gain, the right
one is set to the left's after each pair.

Why not a plain copy. A copy on every pair writes to the right camera 20 to
100 times a second, and every write is a USB control transfer that can delay
the next frame (the uEye's ``is_SetHardwareGain`` takes about a millisecond
and, on some models, restarts the exposure); auto gain dithers by a fraction
of a step around a steady value, so most of those writes change nothing one
could see. The mirror therefore writes only when the left's gain has moved by
at least ``step`` from what the right was last set to (hysteresis), and at
most once every ``min_interval_s`` (rate limit); a move that the rate limit
held back is written with the next pair after the interval, so the right
camera never falls more than one interval behind.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from rigsync.drivers.base import Camera


@dataclass(frozen=True)
class MirrorSettings:
    step: float = 0.5  # gain units: smaller moves are not written
    min_interval_s: float = 0.02  # at most one write this often
    exposure: bool = False  # mirror the exposure time too
    exposure_step_ms: float = 0.01


class GainMirror:
    """Mirrors the master's gain (and optionally exposure) onto ``slave``;
    :meth:`update` is called with each pair's master values from one thread
    (the pairing thread), :meth:`as_dict` may be read from any."""

    WINDOW_S = 5.0  # writes per second are counted over this window

    def __init__(
        self,
        slave: Camera,
        settings: MirrorSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.slave = slave
        self.settings = settings or MirrorSettings()
        self._clock = clock
        self._lock = threading.Lock()
        self._written_gain: float | None = None
        self._written_exposure: float | None = None
        self._last_write = -float("inf")
        self._write_times: deque[float] = deque()
        self.master_gain: float | None = None
        self.slave_gain: float | None = None
        self.writes = 0
        self.held_by_step = 0  # moves smaller than the step, not written
        self.held_by_rate = 0  # moves the rate limit put off to a later pair

    def reset(self) -> None:
        """Forget what the slave was last set to: read it again before the next write."""
        self._written_gain = self._written_exposure = None
        self._last_write = -float("inf")

    def update(
        self,
        master_gain: float,
        slave_gain: float | None = None,
        master_exposure_ms: float | None = None,
    ) -> bool:
        """One pair's master gain (and the gain the slave's frame was taken
        with, for the mismatch); returns whether the slave was written.
        Device errors propagate: the caller counts them."""
        s = self.settings
        now = self._clock()
        with self._lock:
            self.master_gain = master_gain
            if slave_gain is not None:
                self.slave_gain = slave_gain
        if self._written_gain is None:
            self._written_gain = self.slave.get_gain()
        gain_moved = abs(master_gain - self._written_gain) >= s.step
        exposure_moved = (
            s.exposure
            and master_exposure_ms is not None
            and (
                self._written_exposure is None
                or abs(master_exposure_ms - self._written_exposure) >= s.exposure_step_ms
            )
        )
        if not (gain_moved or exposure_moved):
            if master_gain != self._written_gain:
                with self._lock:
                    self.held_by_step += 1
            return False
        if now - self._last_write < s.min_interval_s:
            with self._lock:
                self.held_by_rate += 1
            return False
        if gain_moved:
            self.slave.set_gain(master_gain)
            self._written_gain = master_gain
        if exposure_moved and master_exposure_ms is not None:
            self.slave.set_exposure_ms(master_exposure_ms)
            self._written_exposure = master_exposure_ms
        with self._lock:
            self._last_write = now
            self.writes += 1
            self._write_times.append(now)
        return True

    def writes_per_s(self) -> float:
        now = self._clock()
        with self._lock:
            while self._write_times and now - self._write_times[0] > self.WINDOW_S:
                self._write_times.popleft()
            return len(self._write_times) / self.WINDOW_S

    def as_dict(self) -> dict[str, object]:
        with self._lock:
            master, slave = self.master_gain, self.slave_gain
            counts = (self.writes, self.held_by_step, self.held_by_rate)
        mismatch = None if master is None or slave is None else abs(master - slave)
        return {
            "master_gain": master,
            "slave_gain": slave,
            "mismatch": mismatch,
            "writes": counts[0],
            "held_by_step": counts[1],
            "held_by_rate": counts[2],
            "writes_per_s": self.writes_per_s(),
            "step": self.settings.step,
            "min_interval_s": self.settings.min_interval_s,
        }
