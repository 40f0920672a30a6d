"""A running rig's books, read once for every reader: the frames each camera
delivered, every frame and pair thrown away by cause, and the pairing's
totals. ``/metrics``, ``/rigs/{rig}/health`` and the sinks' health snapshots
all read them here, so a cause is named and counted in one place, and only
this module takes the pairer's lock."""

from __future__ import annotations

from dataclasses import dataclass

from .managed import ManagedRig


@dataclass(frozen=True, slots=True)
class Drop:
    """Frames of one side thrown away for one cause. ``side`` is ``unknown``
    where the count does not record which camera the frame came from."""

    side: str
    cause: str
    frames: int


def frame_drops(rig: ManagedRig) -> list[Drop]:
    """Every frame thrown away between a camera and a pair, counted on the
    side it came from, by cause: the one list both ``/metrics`` and
    ``/rigs/{rig}/health`` show.

    ``orphan``: its partner never came (the other camera missed the
    trigger); ``unassigned``: nothing to pair it by (no pulse fits);
    ``late``: its trigger was already paired past; ``duplicate``: a second
    frame for one trigger on one side; ``stale``: its stamp does not follow
    the previous frame's; ``queue_full``: the pairing thread fell behind and
    the oldest frame was dropped from the runtime's queue."""
    runtime = rig.runtime
    if runtime is None:
        return []
    stats = runtime.pairer.stats
    with stats.lock:
        by_side = getattr(stats, "dropped", None)  # per side and cause, where the pairer keeps it
        if isinstance(by_side, dict):
            drops = [
                Drop(side, cause, int(n))
                for side, causes in by_side.items()
                for cause, n in causes.items()
            ]
        else:
            drops = [
                Drop("left", "orphan", stats.dropped_right),  # the right frame never came
                Drop("right", "orphan", stats.dropped_left),
                Drop("left", "unassigned", stats.unassigned_left),
                Drop("right", "unassigned", stats.unassigned_right),
                Drop("unknown", "late", stats.late),
                Drop("unknown", "duplicate", stats.duplicates),
            ]
    c = runtime.counters
    drops += [
        Drop("left", "queue_full", c.queue_drops_left),
        Drop("right", "queue_full", c.queue_drops_right),
    ]
    return drops


def missing_frames(rig: ManagedRig) -> dict[str, int]:
    """Per side, the triggers whose frame of that side never came while the
    other side's did: a camera's missed triggers, as the host sees them."""
    runtime = rig.runtime
    if runtime is None:
        return {}
    stats = runtime.pairer.stats
    with stats.lock:
        return {"left": stats.dropped_left, "right": stats.dropped_right}


def camera_frames(rig: ManagedRig) -> dict[str, int]:
    """Frames each camera delivered to the host (the driver's own count,
    where the driver keeps one)."""
    runtime = rig.runtime
    if runtime is None:
        return {}
    out: dict[str, int] = {}
    for side, camera in runtime.cameras.items():
        stats = getattr(camera, "stats", None)
        frames = getattr(stats, "frames", None)
        if isinstance(frames, int):
            out[side] = frames
    return out


@dataclass(frozen=True, slots=True)
class PairingBooks:
    """The pairer's totals at one moment (read under its lock)."""

    pairs: int
    skew_counts: list[int]
    skew_sum_ms: float
    skew_max_ms: float


def pairing_books(rig: ManagedRig) -> PairingBooks:
    runtime = rig.runtime
    if runtime is None:
        return PairingBooks(0, [], 0.0, 0.0)
    stats = runtime.pairer.stats
    with stats.lock:
        return PairingBooks(
            stats.pairs, list(stats.skew_counts), stats.skew_sum_ms, stats.skew_max_ms
        )


def pair_drops(rig: ManagedRig) -> dict[str, int]:
    """Pairs thrown away after pairing, by cause: ``queue_full`` (the
    processing workers fell behind), ``compute_error`` (the pipeline raised),
    ``publish_error`` (publishing raised)."""
    runtime = rig.runtime
    if runtime is None:
        return {"queue_full": 0, "compute_error": 0, "publish_error": 0}
    c = runtime.counters
    return {
        "queue_full": c.pipeline_drops,
        "compute_error": c.process_errors,
        "publish_error": c.publish_errors,
    }
