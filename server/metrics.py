"""Prometheus metrics and the health figures of the rigs.

Counters and gauges are read from the rigs' own live counters at scrape time
(:class:`RigCollector`), so nothing is counted twice and a scrape can never
disagree with ``GET /rigs/{rig}``. What needs every pair's value — pipeline
stage times, trigger-to-result latency — goes into real histograms observed as
each pair is published (:meth:`RigMetrics.observe`, hooked into the manager).
The skew histogram is built from the pairer's own skew buckets, so it counts
every pair made (also those processing later dropped) and its ``_count`` is
``rigsync_pairs_total`` exactly.

Each app has its own :class:`~prometheus_client.CollectorRegistry`: two apps
in one process (tests, or several services) never share or clash over series.

:class:`HealthTracker` samples each rig a few times a second: when its state
last changed (the state is computed on read, so only sampling sees a
transition) and the counters the recent rates are taken from.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field, fields, is_dataclass
from typing import TYPE_CHECKING

import numpy as np
from prometheus_client import CollectorRegistry, Histogram
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    InfoMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector
from rigsync.depth.pipeline import Result
from rigsync.rig import now_ns, version
from rigsync.rig.books import camera_frames, frame_drops, missing_frames, pair_drops, pairing_books
from rigsync.rig.managed import ManagedRig
from rigsync.rig.manager import RigManager
from rigsync.rig.remote import RemoteRig
from rigsync.sync.errors import ThreadError
from rigsync.sync.pairing import SKEW_BUCKETS_MS, StereoPair

if TYPE_CHECKING:
    from .streams import StreamHub

log = logging.getLogger(__name__)

RIG_STATES = ("starting", "running", "degraded", "stopped", "failed")
SIDES = ("left", "right")
STAGE_BUCKETS_S = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)
LATENCY_BUCKETS_S = (0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.5, 5.0)


def gains(rig: ManagedRig) -> tuple[float | None, float | None]:
    """The master (left) and slave (right) gain of the newest pair."""
    if rig.runtime is None:
        return None, None
    c = rig.runtime.counters
    return c.last_gain_left, c.last_gain_right


def device_counters(device: object) -> dict[str, int]:
    """The whole-number status counters a driver keeps (``stats``, and a
    trigger board's link counters in ``device_stats``), by name."""
    out: dict[str, int] = {}
    stats = getattr(device, "stats", None)
    own = {f.name: getattr(stats, f.name) for f in fields(stats)} if is_dataclass(stats) else {}
    for source in (own, getattr(device, "device_stats", None) or {}):
        for key, value in source.items():
            if isinstance(value, int) and not isinstance(value, bool):
                out[key] = value
    return out


#: (outcome label, the driver's counter) of rigsync_camera_packets
PACKET_OUTCOMES = (
    ("received", "received_packets"),
    ("missing", "missing_packets"),
    ("resent", "resent_packets"),
    ("resend_requests", "resend_requests"),
)


def _stream_stats(camera: object) -> dict[str, int]:
    """A camera's stream counters (a GigE camera's), or none: a driver between
    reconnects must not fail the scrape."""
    try:
        stats = getattr(camera, "device_stats", None) or {}
    except Exception:
        return {}
    return {k: v for k, v in stats.items() if isinstance(v, int) and not isinstance(v, bool)}


def device_format(device: object) -> dict[str, object] | None:
    """What a camera was asked for and what it gave (width, height, fps, fourcc),
    where its driver records both in ``info().extra`` (UVC, and the ZED and
    panoramic captures built on it); None for other devices."""
    info = getattr(device, "info", None)
    if not callable(info):
        return None
    try:
        extra = info().extra
    except Exception:  # a camera between reconnects must not fail the health page
        return None
    requested, actual = extra.get("requested"), extra.get("actual")
    if not isinstance(requested, dict) or not isinstance(actual, dict):
        return None
    mismatch = extra.get("mismatch", [])
    return {
        "requested": dict(requested),
        "actual": dict(actual),
        "mismatch": list(mismatch) if isinstance(mismatch, list | tuple) else [],
    }


def trigger_clock(rig: ManagedRig) -> dict[str, float | int | None] | None:
    """The trigger's clock model (offset, drift, residual) where the trigger
    stamps its pulses with a clock of its own (the Arduino board), in seconds."""
    runtime = rig.runtime
    model = getattr(runtime.trigger, "clock", None) if runtime is not None else None
    as_dict = getattr(model, "as_dict", None)
    if as_dict is None:
        return None
    d = as_dict()

    def seconds(ns: float | int | None) -> float | None:
        return None if ns is None else ns / 1e9

    return {
        "samples": d["samples"],
        "offset_s": seconds(d["offset_ns"]),
        "drift_ppm": d["drift_ppm"],
        "residual_s": seconds(d["residual_ns"]),
        "resets": d["resets"],
        "latency_floor_s": seconds(d["latency_floor_ns"]),
    }


# -- the collector ---------------------------------------------------------------------
#: rigsync_odometry_pairs{outcome}: the odometry status key each outcome counts
ODOMETRY_OUTCOMES = (
    ("tracked", "processed"),
    ("skipped", "skipped"),
    ("thinned", "thinned"),
    ("waiting", "waiting_rotation"),
)


class RigCollector(Collector):
    """Counters and gauges of every rig, read live at each scrape."""

    def __init__(self, manager: RigManager, owner: RigMetrics | None = None) -> None:
        self.manager = manager
        self.owner = owner  # for the stream hub the app sets on it

    def describe(self) -> list[Metric]:
        return []  # no fixed set of series: the registry must not collect at register time

    def collect(self) -> Iterator[Metric]:
        info = InfoMetricFamily("rigsync", "The running rigsync service.")
        info.add_metric([], {"version": version()})
        yield info

        def counter(name: str, doc: str, labels: tuple[str, ...] = ()) -> CounterMetricFamily:
            return CounterMetricFamily(name, doc, labels=["rig", *labels])

        def gauge(name: str, doc: str, labels: tuple[str, ...] = ()) -> GaugeMetricFamily:
            return GaugeMetricFamily(name, doc, labels=["rig", *labels])

        state = gauge(
            "rigsync_rig_state", "1 for the rig's current state, 0 for the others.", ("state",)
        )
        pairs = counter("rigsync_pairs", "Stereo pairs made: both frames of one trigger.")
        processed = counter(
            "rigsync_processed_pairs", "Pairs processed (depth, scans) and published."
        )
        pairs_dropped = counter(
            "rigsync_pairs_dropped",
            "Pairs made but not published: processing fell behind (queue_full) or failed.",
            ("cause",),
        )
        frames = counter("rigsync_frames", "Frames the cameras delivered to the host.", ("side",))
        dropped = counter(
            "rigsync_frames_dropped",
            "Frames thrown away before pairing, on the side they came from, by cause "
            "(orphan, unassigned, late, duplicate, stale, queue_full).",
            ("side", "cause"),
        )
        missing = counter(
            "rigsync_frames_missing",
            "Triggers whose frame of this side never came while the other side's did.",
            ("side",),
        )
        pulses = counter("rigsync_trigger_pulses", "Trigger pulses reported to the host.")
        skew = HistogramMetricFamily(
            "rigsync_pair_skew_seconds",
            "Absolute arrival-time difference of a pair's two frames, every pair made.",
            labels=["rig"],
        )
        gain = gauge("rigsync_gain", "Gain of the newest pair's frame (left = master).", ("side",))
        mismatch = gauge("rigsync_gain_mismatch", "Absolute master minus slave gain, newest pair.")
        gain_writes = counter("rigsync_gain_writes", "Gain writes that mirrored the master.")
        rect = gauge(
            "rigsync_rectification_error_pixels",
            "Median row difference of feature matches after rectification (newest check).",
        )
        thread_errors = counter(
            "rigsync_thread_errors", "Unexpected exceptions in the rig's threads.", ("stage",)
        )
        drift = gauge(
            "rigsync_trigger_clock_drift_ppm",
            "How fast the trigger board's clock runs against the host's (fitted).",
        )
        residual = gauge(
            "rigsync_trigger_clock_residual_seconds",
            "Median pulse-report latency above the fastest one (the clock fit's residual).",
        )
        stream_dropped = counter(
            "rigsync_stream_dropped",
            "Stream messages (WebSocket, MJPEG, SSE) a slow client lost: its queue was full.",
        )
        stream_delivered = counter(
            "rigsync_stream_delivered", "Stream messages delivered to clients."
        )
        stream_clients = gauge("rigsync_stream_clients", "Stream clients connected now.")
        odo_pairs = counter(
            "rigsync_odometry_pairs",
            "Pairs offered to visual odometry, by outcome: tracked, skipped (a newer pair came "
            "before the tracker was free), thinned (every_n_pairs) or waiting (ome3, no rotation).",
            ("outcome",),
        )
        odo_resets = counter(
            "rigsync_odometry_resets", "Odometry restarts: tracking lost, or asked for.", ("cause",)
        )
        odo_seconds = gauge(
            "rigsync_odometry_last_seconds", "Time the odometry took on its newest pair."
        )
        hub = getattr(self.owner, "streams", None)
        dev_errors = counter("rigsync_device_errors", "Failed device calls.", ("device",))
        dev_reconnects = counter("rigsync_device_reconnects", "Devices reopened.", ("device",))
        dev_timeouts = counter(
            "rigsync_device_timeouts", "Reads that timed out on a device.", ("device",)
        )
        packets = counter(
            "rigsync_camera_packets",
            "GigE Vision stream packets of a camera by outcome: received, missing (never "
            "came, resends included), resent (came on a resend request), resend_requests.",
            ("device", "outcome"),
        )
        incomplete = counter(
            "rigsync_camera_incomplete_frames",
            "Frames a camera's driver dropped: packets were missing after the resends.",
            ("device",),
        )
        for name, rig in self.manager.rigs.items():
            current = rig.state
            for s in RIG_STATES:
                state.add_metric([name, s], 1.0 if s == current else 0.0)
            runtime = rig.runtime
            snapshot = rig.agent_snapshot() if isinstance(rig, RemoteRig) else None
            if snapshot is not None:  # a remote rig: its agent's books, as it last sent them
                book = snapshot["pairing"]
                counters = snapshot["runtime"]
                pairs.add_metric([name], book["pairs"])
                processed.add_metric([name], counters["processed"])
                pulses.add_metric([name], snapshot["triggers"]["pulses"])
                for side, n in book["frames_in"].items():
                    frames.add_metric([name, side], n)
                for side, causes in book["dropped"].items():
                    for cause, n in causes.items():
                        dropped.add_metric([name, side, cause], n)
                for side in SIDES:
                    value = counters[f"last_gain_{side}"]
                    if value is not None:
                        gain.add_metric([name, side], value)
                gain_writes.add_metric([name], counters["gain_updates"])
                for key, h in snapshot["devices"].items():
                    dev_errors.add_metric([name, key], h["errors"])
                    dev_reconnects.add_metric([name, key], h["reconnects"])
                    dev_timeouts.add_metric([name, key], h["timeouts"])
            if runtime is None:
                continue
            books = pairing_books(rig)
            n_pairs, counts, skew_sum_s = books.pairs, books.skew_counts, books.skew_sum_ms / 1e3
            pairs.add_metric([name], n_pairs)
            cumulative = np.cumsum(counts).tolist()
            bounds = zip(SKEW_BUCKETS_MS, cumulative[:-1], strict=True)
            buckets = [(f"{b / 1e3:g}", float(n)) for b, n in bounds]
            buckets.append(("+Inf", float(cumulative[-1])))
            skew.add_metric([name], buckets, skew_sum_s)
            c = runtime.counters.as_dict()
            processed.add_metric([name], c["processed"])
            for cause, n in pair_drops(rig).items():
                pairs_dropped.add_metric([name, cause], n)
            for side, n in camera_frames(rig).items():
                frames.add_metric([name, side], n)
            for d in frame_drops(rig):
                dropped.add_metric([name, d.side, d.cause], d.frames)
            for side, n in missing_frames(rig).items():
                missing.add_metric([name, side], n)
            pulses.add_metric([name], runtime.book.pulses_seen)
            master, slave = c["last_gain_left"], c["last_gain_right"]
            for side, value in zip(SIDES, (master, slave), strict=True):
                if value is not None:
                    gain.add_metric([name, side], value)
            if master is not None and slave is not None:
                mismatch.add_metric([name], abs(master - slave))
            gain_writes.add_metric([name], c["gain_updates"])
            if rig.rectification is not None:
                rect.add_metric([name], rig.rectification.error_px)
            for stage, n in sorted(runtime.errors.counts.items()):
                thread_errors.add_metric([name, stage], n)
            clock = trigger_clock(rig)
            if clock is not None and clock["drift_ppm"] is not None:
                drift.add_metric([name], clock["drift_ppm"])
            if clock is not None and clock["residual_s"] is not None:
                residual.add_metric([name], clock["residual_s"])
            if hub is not None:
                stream_dropped.add_metric([name], hub.dropped_total(name))
                stream_delivered.add_metric([name], hub.delivered_total(name))
                stream_clients.add_metric([name], len(hub.clients(name)))
            odometry = rig.odometry
            if odometry is not None:
                o = odometry.status()
                for outcome, key in ODOMETRY_OUTCOMES:
                    odo_pairs.add_metric([name, outcome], o[key])
                odo_resets.add_metric([name, "tracking_lost"], o["resets"])
                odo_resets.add_metric([name, "manual"], o["manual_resets"])
                if o["last_ms"] is not None:
                    odo_seconds.add_metric([name], o["last_ms"] / 1e3)
            for side, camera in runtime.cameras.items():
                stats = _stream_stats(camera)
                for outcome, key in PACKET_OUTCOMES:
                    if key in stats:
                        packets.add_metric([name, side, outcome], stats[key])
                if "incomplete_buffers" in stats:
                    incomplete.add_metric([name, side], stats["incomplete_buffers"])
            for key, h in runtime.health.items():
                dev_errors.add_metric([name, key], h.errors)
                dev_reconnects.add_metric([name, key], h.reconnects)
                dev_timeouts.add_metric([name, key], h.timeouts)
        yield from (state, pairs, processed, pairs_dropped, frames, dropped, missing, pulses)
        yield skew
        yield from (gain, mismatch, gain_writes, rect, thread_errors, drift, residual)
        yield from (dev_errors, dev_reconnects, dev_timeouts, packets, incomplete)
        yield from (stream_dropped, stream_delivered, stream_clients)
        yield from (odo_pairs, odo_resets, odo_seconds)


# -- health over time --------------------------------------------------------------------
RATE_KEYS = ("trigger_pulses", "frames_left", "frames_right", "pairs", "processed_pairs")


def rate_counts(rig: ManagedRig) -> dict[str, int] | None:
    """The counters the rates are taken from, now."""
    runtime = rig.runtime
    if runtime is None:
        return None
    frames = camera_frames(rig)
    both = frames.get("stereo", 0)  # one device's frames hold both views (a ZED)
    return {
        "trigger_pulses": runtime.book.pulses_seen,
        "frames_left": frames.get("left", both),
        "frames_right": frames.get("right", both),
        "pairs": pairing_books(rig).pairs,
        "processed_pairs": runtime.counters.processed,
    }


@dataclass
class _RigTrack:
    state: str
    since_wall: float
    since_monotonic: float
    samples: deque[tuple[float, dict[str, int]]]
    skews_s: deque[float]
    device_errors: dict[str, int] = field(default_factory=dict)  # errors seen, per device
    last_device_error: ThreadError | None = None


class HealthTracker:
    """When each rig's state last changed, its counters over the last
    seconds, and the skews of its last published pairs."""

    SAMPLE_S = 0.2
    WINDOW_S = 5.0
    SKEW_WINDOW = 512

    def __init__(self, manager: RigManager) -> None:
        self.manager = manager
        self._tracks: dict[str, _RigTrack] = {}
        self._lock = threading.Lock()
        with self._lock:
            for name in manager.rigs:
                self._track(name)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _track(self, name: str) -> _RigTrack:
        """The rig's track (the caller holds the lock), begun on first use: a rig
        added over HTTP while the service runs is tracked from then on."""
        track = self._tracks.get(name)
        if track is None:
            rig = self.manager.rigs.get(name)
            keep = int(2 * self.WINDOW_S / self.SAMPLE_S) + 2
            track = self._tracks[name] = _RigTrack(
                rig.state if rig is not None else "stopped",
                time.time(),
                time.monotonic(),
                deque(maxlen=keep),
                deque(maxlen=self.SKEW_WINDOW),
            )
        return track

    def forget(self, name: str) -> None:
        """A removed rig's track goes with it (a rig added again later under
        the name starts afresh)."""
        with self._lock:
            self._tracks.pop(name, None)

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="rigsync-health", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self.SAMPLE_S):
            try:
                self.sample()
            except Exception:  # a bad reading must not end the sampling
                log.exception("health sampling failed")

    def sample(self) -> None:
        """Note each rig's state (and when it changed), its counters, and a
        device error newer than the last one seen."""
        for name, rig in self.manager.rigs.items():
            self.state_of(name, rig)
            counts = rate_counts(rig)
            if counts is None:
                continue
            with self._lock:
                self._track(name).samples.append((time.monotonic(), counts))
            self._note_device_errors(name, rig)

    def _note_device_errors(self, name: str, rig: ManagedRig) -> None:
        if rig.runtime is None:
            return
        with self._lock:
            track = self._track(name)
            for key, h in rig.runtime.health.items():
                errors, message = h.errors, h.last_error
                if errors > track.device_errors.get(key, 0) and message is not None:
                    track.last_device_error = ThreadError(
                        f"device-{key}", message, "DeviceError", time.time(), time.monotonic()
                    )
                track.device_errors[key] = errors

    def last_error(self, name: str, rig: ManagedRig) -> ThreadError | None:
        """The newest error of the rig: an exception in one of its threads,
        or a device failure (whose time is when it was first seen: by
        sampling, or by this call)."""
        self._note_device_errors(name, rig)
        with self._lock:
            device = self._track(name).last_device_error
        thread = rig.runtime.errors.last if rig.runtime is not None else None
        found = [e for e in (thread, device) if e is not None]
        return max(found, key=lambda e: e.at_monotonic) if found else None

    def state_of(self, name: str, rig: ManagedRig) -> tuple[str, float, float]:
        """The rig's state, and the wall and monotonic time it entered it
        (first seen by sampling, so up to :attr:`SAMPLE_S` late)."""
        state = rig.state
        with self._lock:
            track = self._track(name)
            if state != track.state:
                track.state, track.since_wall, track.since_monotonic = (
                    state,
                    time.time(),
                    time.monotonic(),
                )
            return track.state, track.since_wall, track.since_monotonic

    def rates(self, name: str, rig: ManagedRig) -> tuple[dict[str, float | None], float | None]:
        """Events per second over about the last :attr:`WINDOW_S` seconds, and
        the window they were taken over (None before two readings)."""
        now, counts = time.monotonic(), rate_counts(rig)
        with self._lock:
            samples = list(self._track(name).samples)
        recent = [s for s in samples if now - s[0] <= self.WINDOW_S]
        base = recent[0] if recent else (samples[-1] if samples else None)
        if counts is None or base is None or now - base[0] <= 0.0:
            return dict.fromkeys(RATE_KEYS), None
        dt = now - base[0]
        return {k: (counts[k] - base[1][k]) / dt for k in RATE_KEYS}, dt

    def observe_skew(self, name: str, skew_s: float) -> None:
        with self._lock:
            self._track(name).skews_s.append(skew_s)

    def skews(self, name: str) -> np.ndarray:
        with self._lock:
            return np.array(self._track(name).skews_s, dtype=float)


class RigMetrics:
    """The metrics and health figures of one app's rigs."""

    def __init__(self, manager: RigManager) -> None:
        self.manager = manager
        self.registry = CollectorRegistry()
        self.registry.register(RigCollector(manager, self))
        self.stage_seconds = Histogram(
            "rigsync_pipeline_stage_seconds",
            "Time of each processing stage of a published pair.",
            ["rig", "stage"],
            buckets=STAGE_BUCKETS_S,
            registry=self.registry,
        )
        self.latency_seconds = Histogram(
            "rigsync_pair_latency_seconds",
            "Trigger pulse (or left exposure) to published result, per published pair.",
            ["rig"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.health = HealthTracker(manager)
        self.streams: StreamHub | None = None  # the app's, set by create_app
        for rig in manager.rigs.values():
            rig.on_publish.append(self.observe)
        # rigs added or removed over HTTP while the service runs
        manager.on_added.append(lambda rig: rig.on_publish.append(self.observe))
        manager.on_removed.append(self._forget)

    def _forget(self, name: str) -> None:
        """A removed rig's health track and histogram series go with it (its counters are read
        live from the manager, so they are gone already)."""
        self.health.forget(name)
        for metric in (self.stage_seconds, self.latency_seconds):
            for labels in list(metric._metrics):  # prometheus-client keeps them by label tuple
                if labels and labels[0] == name:
                    metric.remove(*labels)

    def observe(self, rig: ManagedRig, pair: StereoPair, result: Result) -> None:
        """Runs on the rig's publishing thread, once per published pair."""
        for stage, ms in result.timings_ms.items():
            self.stage_seconds.labels(rig.name, stage).observe(ms / 1e3)
        self.latency_seconds.labels(rig.name).observe((now_ns() - pair.stamp_ns) / 1e9)
        self.health.observe_skew(rig.name, abs(pair.skew_ns) / 1e9)

    def start(self) -> None:
        self.health.start()

    def stop(self) -> None:
        self.health.stop()
