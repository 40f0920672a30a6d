"""``GET /rigs/{rig}/health``: state and since when, recent rates, drops by
side and cause, skew, gain and devices — the figures ``/metrics`` exports,
for a person (``GET /rigs/{rig}`` keeps the runtime's own snapshot)."""

from __future__ import annotations

import time
from dataclasses import asdict
from datetime import UTC, datetime

import numpy as np
from fastapi import APIRouter
from rigsync.rig.books import camera_frames, frame_drops, missing_frames, pair_drops, pairing_books

from ..api_models import RigHealth
from ..metrics import device_counters, device_format, trigger_clock
from .deps import RigDep, errors
from .metrics import MetricsDep

router = APIRouter(prefix="/rigs", tags=["rigs"])


@router.get(
    "/{rig}/health",
    response_model=RigHealth,
    responses=errors(404, 422),
    summary="One rig's health",
)
def rig_health(rig: RigDep, m: MetricsDep) -> dict[str, object]:
    tracker = m.health
    state, since_wall, since = tracker.state_of(rig.name, rig)
    rates, window = tracker.rates(rig.name, rig)
    skews = tracker.skews(rig.name)
    runtime = rig.runtime
    pairs = processed = 0
    drops: dict[str, int] = {}
    devices: dict[str, dict[str, object]] = {}
    thread_errors: dict[str, int] = {}
    last_error = None
    clock: dict[str, float | None] = {}
    gain: dict[str, object] = {"master": None, "slave": None, "mismatch": None, "writes": 0}
    max_ever = None
    if runtime is not None:
        c = runtime.counters.as_dict()
        books = pairing_books(rig)
        pairs = books.pairs
        max_ever = books.skew_max_ms / 1e3 if books.pairs else None
        processed = c["processed"]
        drops = pair_drops(rig)
        master, slave = c["last_gain_left"], c["last_gain_right"]
        gain = {
            "master": master,
            "slave": slave,
            "mismatch": abs(master - slave) if master is not None and slave is not None else None,
            "writes": c["gain_updates"],
            "writes_per_s": runtime.mirror.writes_per_s() if runtime.mirror is not None else None,
        }
        frames = camera_frames(rig)
        devices = {
            key: {
                "name": h.name,
                "state": h.state,
                "errors": h.errors,
                "reconnects": h.reconnects,
                "timeouts": h.timeouts,
                "frames": frames.get(key),
                "counters": device_counters(
                    runtime.trigger if key == "trigger" else runtime.cameras.get(key)
                ),
                "format": device_format(runtime.cameras.get(key)),
                "last_error": h.last_error,
            }
            for key, h in runtime.health.items()
        }
        thread_errors = runtime.errors.counts
        last = tracker.last_error(rig.name, rig)
        last_error = last.as_dict() if last is not None else None
        clock = {
            side: (t.clock.offset_ns / 1e9 if t.clock.offset_ns is not None else None)
            for side, t in runtime.timing.items()
        }
    return {
        "name": rig.name,
        "state": {
            "state": state,
            "reason": rig.reason,
            "since": datetime.fromtimestamp(since_wall, UTC).isoformat(timespec="milliseconds"),
            "for_s": round(time.monotonic() - since, 3),
        },
        "rates": {"window_s": window, **rates},
        "pairs": pairs,
        "processed_pairs": processed,
        "frame_drops": [asdict(d) for d in frame_drops(rig)],
        "missing_frames": missing_frames(rig),
        "pair_drops": drops,
        "skew": {
            "pairs": int(skews.size),
            # percentiles that are observed skews, so p50 <= p99 <= max holds exactly
            "p50_s": float(np.percentile(skews, 50, method="inverted_cdf")) if skews.size else None,
            "p99_s": float(np.percentile(skews, 99, method="inverted_cdf")) if skews.size else None,
            "max_s": float(skews.max()) if skews.size else None,
            "max_ever_s": max_ever,
        },
        "gain": {**gain, "mirroring": runtime is not None and runtime.gain_mirroring},
        "clock_offset_s": clock,
        "trigger_clock": trigger_clock(rig),
        "devices": devices,
        "thread_errors": thread_errors,
        "last_error": last_error,
        "error": rig.error,
    }
