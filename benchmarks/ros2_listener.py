"""The second process of ``benchmarks/ros2.py``: a DDS participant that takes
every topic of rig ``NAMESPACE`` for ``SECONDS`` (images and clouds best
effort, as ROS 2's sensor-data QoS is; the rest reliable), counts messages and
bytes, and times each horizontal scan from its writing (its DDS source
timestamp, the publisher's clock: one machine) to its arrival here. Prints one
JSON object; ``{"ready": true}`` first, once its readers exist.

    python benchmarks/ros2_listener.py NAMESPACE SECONDS
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
from rigsync.rig.dds import RELIABLE, SENSOR_DATA, DdsNode, domain_from_env
from rigsync.rig.ros2 import TOPIC_TYPES
from rigsync.rig.ros2_sink import SENSOR_TYPES


def main() -> None:
    ns, seconds = sys.argv[1].strip("/"), float(sys.argv[2])
    node = DdsNode(domain_from_env())
    counts: dict[str, int] = {}
    nbytes: dict[str, int] = {}
    latency_ms: list[float] = []
    lock = threading.Lock()
    for name, msgtype in TOPIC_TYPES.items():
        topic = name if name.startswith("/") else f"/{ns}/{name}"
        qos = SENSOR_DATA if msgtype in SENSOR_TYPES else RELIABLE

        def got(data: bytes, sent_ns: int, name: str = name) -> None:
            arrived = time.time_ns()
            with lock:
                counts[name] = counts.get(name, 0) + 1
                nbytes[name] = nbytes.get(name, 0) + len(data)
                if name == "scan/horizontal":
                    latency_ms.append((arrived - sent_ns) / 1e6)

        node.subscribe(topic, msgtype, qos, got, raw=True)
    print(json.dumps({"ready": True}), flush=True)
    time.sleep(seconds)
    with lock:
        lat = np.asarray(latency_ms)
        doc = {
            "seconds": seconds,
            "messages": dict(sorted(counts.items())),
            "mb": {k: round(v / 1e6, 2) for k, v in sorted(nbytes.items())},
            "scan_latency_ms": {
                "count": int(lat.size),
                "p50": round(float(np.percentile(lat, 50)), 3) if lat.size else None,
                "p99": round(float(np.percentile(lat, 99)), 3) if lat.size else None,
                "max": round(float(lat.max()), 3) if lat.size else None,
            },
        }
    node.close()
    print(json.dumps(doc), flush=True)


if __name__ == "__main__":
    main()
