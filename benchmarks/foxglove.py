"""What the Foxglove live view costs: the UAV sim rig (2 x 752x480 mono at
20 Hz, with depth, disparity and scans) in this process with its Foxglove
server, for ``--seconds`` each with 0, 1 and 5 clients subscribed to every
channel (plain websockets in a second process, ``foxglove_clients.py``), side
by side in one run.

Reported for each: pairs processed per second and the ratio to no client (the
goal: at least 0.95), CPU ms per pair in this process, messages and MB per
second to the clients, and a horizontal scan's latency from its trigger to
its arrival at a client (p50, p99). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

# run as a script, this folder is first on sys.path, and `import foxglove` (the
# SDK, in rigsync.rig.foxglove) would find this file instead
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]

from rigsync.rig.config import rig_model  # noqa: E402
from rigsync.rig.foxglove import FoxgloveBridge  # noqa: E402
from rigsync.rig.managed import ManagedRig  # noqa: E402


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(seconds: float, clients: int) -> dict[str, Any]:
    bridge = FoxgloveBridge(port=0)
    wall = time.time_ns() - time.monotonic_ns()  # stamps in wall-clock time, as served
    rig = ManagedRig(rig_model("sim")(name="uav", kind="sim"), wall)
    bridge.add(rig)
    rig.start()
    deadline = time.monotonic() + 60
    while rig.latest is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc = None
    if clients:
        proc = subprocess.Popen(
            [sys.executable, str(HERE / "foxglove_clients.py"), bridge.url,
             str(clients), str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        assert proc.stdout is not None
        assert json.loads(proc.stdout.readline()) == {"ready": True}
    time.sleep(1.0)  # the first messages' costs paid
    first = rig.latest.seq if rig.latest is not None else 0
    c0, t0 = cpu_s(), time.monotonic()
    time.sleep(seconds)
    c1, t1 = cpu_s(), time.monotonic()
    processed = (rig.latest.seq if rig.latest is not None else first) - first
    out: dict[str, Any] = {
        "clients": clients,
        "seconds": round(t1 - t0, 2),
        "pairs_per_s": round(processed / (t1 - t0), 2),
        "cpu_ms_per_pair": round(1000 * (c1 - c0) / max(processed, 1), 1),
    }
    if proc is not None:
        assert proc.stdout is not None
        out["received"] = json.loads(proc.stdout.readline())
        proc.wait(timeout=60)
    rig.close()
    out["sink_dropped"] = sum(s["dropped"] for s in rig.sink_status() if s["name"] == "foxglove")
    out["client_overflow_notices"] = sum(bridge.overflows.values())
    bridge.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 5])
    args = ap.parse_args()
    none = run(args.seconds, 0)
    runs = [run(args.seconds, n) for n in args.clients]
    for r in runs:
        r["ratio_to_no_client"] = (
            round(r["pairs_per_s"] / none["pairs_per_s"], 3) if none["pairs_per_s"] else None
        )
    doc = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "rig": "uav sim: 2 x 752x480 mono, 20 Hz, SGBM 3+64; JPEG quality 80",
        "no_client": none,
        "with_clients": runs,
        "meets_goal": all((r["ratio_to_no_client"] or 0) >= 0.95 for r in runs),
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
