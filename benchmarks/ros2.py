"""What publishing on ROS 2 costs: the UAV sim rig (2 x 752x480 mono at 20 Hz,
with depth, disparity and scans) run in this process for ``--seconds`` twice,
side by side in one run: once with no sink, once with the ``ros2`` sink
publishing every topic (the raw pairs and camera infos, depth, disparity,
both scans, the point cloud, both JPEG images, image_combine, /tf_static,
/diagnostics, settings) to a subscriber of them all in a second process
(``ros2_listener.py``) on loopback, multicast off.

Reported: pairs processed per second in each run and their ratio (the goal:
at least 0.95), CPU ms per pair in this process, what the subscriber got per
topic (messages, MB), and the latency of a horizontal scan from its writing
here to its arrival there (p50, p99). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rigsync.rig.config import rig_model
from rigsync.rig.managed import ManagedRig

LOOPBACK = (
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><Peers>"
    "<Peer address='127.0.0.1'/></Peers><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>"
)
EVERY_TOPIC = {
    "points2": True,
    "left/image_raw/compressed": True,
    "right/image_raw/compressed": True,
    "image_combine": True,
}


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(seconds: float, publish: bool) -> dict[str, Any]:
    sinks = [{"kind": "ros2", "topics": EVERY_TOPIC}] if publish else []
    rig = ManagedRig(rig_model("sim")(name="uav", kind="sim", sinks=sinks), 0)
    listener = None
    if publish:
        listener = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("ros2_listener.py")), "uav",
             str(seconds + 4.0)],
            stdout=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        assert listener.stdout is not None
        assert json.loads(listener.stdout.readline()) == {"ready": True}
    rig.start()
    deadline = time.monotonic() + 60
    while rig.latest is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(2.0)  # discovery done, the first pairs' costs paid
    first = rig.latest.seq if rig.latest is not None else 0
    c0, t0 = cpu_s(), time.monotonic()
    time.sleep(seconds)
    c1, t1 = cpu_s(), time.monotonic()
    processed = (rig.latest.seq if rig.latest is not None else first) - first
    rig.close()
    out: dict[str, Any] = {
        "seconds": round(t1 - t0, 2),
        "pairs_processed": processed,
        "pairs_per_s": round(processed / (t1 - t0), 2),
        "cpu_ms_per_pair": round(1000 * (c1 - c0) / max(processed, 1), 1),
    }
    if listener is not None:
        assert listener.stdout is not None
        got = json.loads(listener.stdout.readline())
        listener.wait(timeout=60)
        out["subscriber"] = got
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK)
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(100, 200)))
    plain = run(args.seconds, publish=False)
    published = run(args.seconds, publish=True)
    ratio = published["pairs_per_s"] / plain["pairs_per_s"] if plain["pairs_per_s"] else None
    doc = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "rig": "uav sim: 2 x 752x480 mono, 20 Hz, SGBM 3+64",
        "without_sink": plain,
        "with_ros2_sink": published,
        "pair_rate_ratio": round(ratio, 3) if ratio is not None else None,
        "meets_goal": ratio is not None and ratio >= 0.95,
        "cpu_per_pair_ratio": round(
            published["cpu_ms_per_pair"] / max(plain["cpu_ms_per_pair"], 1e-9), 3
        ),
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
