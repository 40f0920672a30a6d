"""What recording costs: the UAV sim rig (2 x 752x480 mono at 20 Hz, with
depth, disparity and scans) run in this process for ``--seconds`` twice,
side by side in one run: once as it is, once with an MCAP recorder attached
(the sink ``rigsync record`` and ``sinks: [{kind: mcap}]`` use).

Reported: pairs processed per second in each run, the process's CPU seconds
per processed pair and their ratio (the recording's cost), pairs the
recorder dropped (it sits behind a bounded queue and never holds the rig
up), MB written and MB/s, and the file's pairs read back with Foxglove's
reader. Then the recording is replayed (``kind: replay``, rate 0: as fast
as the pipeline goes) and its pairs/s set against the live rig's. Prints
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from rigsync.rig.config import rig_model
from rigsync.rig.managed import ManagedRig
from rigsync.rig.recording import McapSink


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(seconds: float, record_to: Path | None, compression: str) -> dict[str, Any]:
    rig = ManagedRig(rig_model("sim")(name="uav", kind="sim"), 0)
    sink = McapSink("uav", record_to, compression=compression) if record_to else None
    runner = rig.attach("record", sink, inline=False) if sink is not None else None
    rig.start()
    # warm-up: the first pair (worlds built, pipelines made) is not measured
    deadline = time.monotonic() + 60
    while rig.latest is None and time.monotonic() < deadline:
        time.sleep(0.05)
    first = rig.latest.seq if rig.latest is not None else 0
    c0, t0 = cpu_s(), time.monotonic()
    pairs0 = sink.pairs if sink is not None else 0
    time.sleep(seconds)
    c1, t1 = cpu_s(), time.monotonic()
    processed = (rig.latest.seq if rig.latest is not None else first) - first
    recorded = (sink.pairs if sink is not None else 0) - pairs0
    rig.stop()
    out: dict[str, Any] = {
        "seconds": round(t1 - t0, 2),
        "pairs_processed": processed,
        "pairs_per_s": round(processed / (t1 - t0), 2),
        "cpu_s": round(c1 - c0, 2),
        "cpu_ms_per_pair": round(1000 * (c1 - c0) / max(processed, 1), 1),
    }
    if sink is not None and runner is not None:
        runner.close()
        books = sink.books()
        size = record_to.stat().st_size if record_to is not None else 0
        out.update(
            pairs_recorded=recorded,
            pairs_in_file=books["pairs"],
            dropped=runner.dropped,
            mb=round(size / 1e6, 1),
            mb_per_s=round(size / 1e6 / (t1 - t0), 2),
            read_back_pairs=read_back(record_to) if record_to is not None else 0,
        )
    return out


def replay(path: Path) -> dict[str, Any]:
    """The recording through the pipeline again, as fast as it goes."""
    rig = ManagedRig(rig_model("replay")(name="again", kind="replay", file=str(path), rate=0), 0)
    published: list[float] = []
    rig.on_publish.append(lambda *_: published.append(time.monotonic()))
    c0, t0 = cpu_s(), time.monotonic()
    rig.start()
    deadline = t0 + 600
    while "end of the recording" not in (rig.reason or "") and time.monotonic() < deadline:
        time.sleep(0.05)
    c1 = cpu_s()
    rig.stop()
    span = published[-1] - published[0] if len(published) > 1 else 0.0
    return {
        "pairs": len(published),
        "pairs_per_s": round((len(published) - 1) / span, 2) if span > 0 else 0.0,
        "cpu_ms_per_pair": round(1000 * (c1 - c0) / max(len(published), 1), 1),
    }


def read_back(path: Path) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return sum(1 for _ in reader.iter_messages(topics=["/uav/left/image_raw"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="rigsync-bench-rec-") as folder:
        plain = run(args.seconds, None, args.compression)
        recorded = run(args.seconds, Path(folder) / "uav.mcap", args.compression)
        replayed = replay(Path(folder) / "uav.mcap")
    report = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "rig": "sim (UAV: 2 x 752x480 mono, 20 Hz, depth, disparity, scans)",
        "compression": args.compression,
        "without_recording": plain,
        "with_recording": recorded,
        "cpu_per_pair_ratio": round(
            recorded["cpu_ms_per_pair"] / max(plain["cpu_ms_per_pair"], 1e-9), 3
        ),
        "rate_ratio": round(recorded["pairs_per_s"] / max(plain["pairs_per_s"], 1e-9), 3),
        "replay_rate_0": replayed,
        "replay_to_live_ratio": round(replayed["pairs_per_s"] / max(plain["pairs_per_s"], 1e-9), 3),
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
