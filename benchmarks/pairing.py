"""What each pairing strategy sustains on one core, and the latency it adds.

For each strategy (``trigger``, ``frame_counter``, ``free_run``,
``free_run_bounded`` (approximate time told that one camera's stamps are at
least half a period apart), ``side_by_side``) a synthetic 30 fps stream of ``--exposures`` exposures
with 5 % independent drops per side is built first (frames share one small
image, so only the matcher is measured), then pushed in host-time order:

* ``pairs_per_s`` / ``us_per_pair``: pairs emitted over the wall time of the
  whole push loop (pulses and dropped frames included), best of
  ``--repeat`` runs; the target is 20,000 pairs/s (50 us a pair).
* ``latency_us``: p50/p99 of the wall time of the push call that emitted a
  pair (the time from the deciding frame's push to the pair), timed in a
  separate run.
* ``wait_ms``: p50/p99 of how long, in stream time, a pair waits after its
  later frame for the frame that settles it (approximate time waits for the
  earlier side's next frame; the others emit at once).

The process is pinned to one CPU where the OS allows. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable

import numpy as np
from rigsync.drivers.base import Frame, TriggerPulse
from rigsync.sync.pairing import PairMatcher
from rigsync.sync.strategies import TriggerSequencePairer, make_pairer

FPS = 30.0
P = int(1e9 / FPS)
MS = 1_000_000
IMAGE = np.zeros((2, 2), np.uint8)
SBS = np.zeros((2, 4), np.uint8)

# an event: (host time, side or None for a trigger pulse, frame or pulse)
Event = tuple[int, str | None, object]


def stream(kind: str, n: int, seed: int) -> list[Event]:
    rng = np.random.default_rng(seed)
    keep = rng.random((n, 2)) >= 0.05
    jitter = rng.uniform(0.0, 1.0, (n, 2)) * MS
    events: list[Event] = []
    for k in range(n):
        base = k * P
        if kind == "side_by_side":  # one device: a frame is lost whole
            if keep[k, 0]:
                events.append((base, "both", Frame(SBS, base, "sbs", frame_no=k)))
            continue
        if kind == "trigger":
            events.append((base, None, TriggerPulse(k, base)))
        for i, (side, lat) in enumerate((("left", 20 * MS), ("right", 23 * MS))):
            if keep[k, i]:
                t = base + lat + int(jitter[k, i])
                no = (1000 + k) if side == "left" else (7 + k)
                events.append((t, side, Frame(IMAGE, t, side, frame_no=no)))
    events.sort(key=lambda e: e[0])
    return events


def matcher(kind: str) -> PairMatcher:
    if kind == "trigger":
        return make_pairer(
            "trigger", rate_hz=FPS, nominal_latency_ns={"left": 20 * MS, "right": 23 * MS}
        )
    if kind in ("frame_counter", "free_run"):
        return make_pairer(kind, fps=FPS)  # type: ignore[arg-type]
    if kind == "free_run_bounded":
        return make_pairer("free_run", fps=FPS, min_interval_ns=P // 2)
    return make_pairer("side_by_side")


def run_plain(m: PairMatcher, events: list[Event]) -> tuple[int, float]:
    """Pairs emitted and seconds taken, no per-call timing."""
    push = m.push
    pulse: Callable[[TriggerPulse], None] | None = (
        m.add_pulse if isinstance(m, TriggerSequencePairer) else None
    )
    pairs = 0
    t0 = time.perf_counter()
    for _, side, item in events:
        if side is None:
            pulse(item)  # type: ignore[misc, arg-type]
        else:
            pairs += len(push(side, item))  # type: ignore[arg-type]
    elapsed = time.perf_counter() - t0
    return pairs + len(m.flush()), elapsed


def run_timed(m: PairMatcher, events: list[Event]) -> tuple[np.ndarray, np.ndarray]:
    """Per emitted pair: the emitting call's wall time (ns) and its stream wait (ns)."""
    push = m.push
    pulse = m.add_pulse if isinstance(m, TriggerSequencePairer) else None
    clock = time.perf_counter_ns
    lat = np.empty(len(events), np.int64)
    wait = np.empty(len(events), np.int64)
    n = 0
    for t, side, item in events:
        if side is None:
            pulse(item)  # type: ignore[misc, arg-type]
            continue
        t0 = clock()
        out = push(side, item)  # type: ignore[arg-type]
        dt = clock() - t0
        for pair in out:
            lat[n] = dt
            wait[n] = t - max(pair.left.host_ts_ns, pair.right.host_ts_ns)
            n += 1
    return lat[:n], wait[:n]


def pin_one_core() -> int | None:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--exposures", type=int, default=100_000, help="exposures per stream")
    ap.add_argument("--repeat", type=int, default=3, help="throughput runs; the best counts")
    ap.add_argument(
        "--kinds", default="trigger,frame_counter,free_run,free_run_bounded,side_by_side"
    )
    args = ap.parse_args()
    if args.exposures < 10 or args.repeat < 1:
        ap.error(f"--exposures {args.exposures} / --repeat {args.repeat}: expected >= 10 / >= 1")
    cpu = pin_one_core()
    report: dict[str, object] = {
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
            "pinned_cpu": cpu,
        },
        "exposures": args.exposures,
        "fps": FPS,
        "target_pairs_per_s": 20_000,
        "strategies": {},
    }
    strategies: dict[str, object] = {}
    for i, kind in enumerate(args.kinds.split(",")):
        events = stream(kind, args.exposures, seed=i)
        best = None
        for _ in range(args.repeat):
            pairs, elapsed = run_plain(matcher(kind), events)
            if best is None or elapsed < best[1]:
                best = (pairs, elapsed)
        assert best is not None
        pairs, elapsed = best
        lat, wait = run_timed(matcher(kind), events)
        strategies[kind] = {
            "pairs": pairs,
            "frames": sum(1 for e in events if e[1] is not None),
            "pairs_per_s": pairs / elapsed,
            "us_per_pair": elapsed / pairs * 1e6,
            "latency_us": {
                "p50": float(np.percentile(lat, 50)) / 1e3,
                "p99": float(np.percentile(lat, 99)) / 1e3,
            },
            "wait_ms": {
                "p50": float(np.percentile(wait, 50)) / 1e6,
                "p99": float(np.percentile(wait, 99)) / 1e6,
            },
        }
    report["strategies"] = strategies
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
