"""Rigs over Zenoh against rigs served locally, side by side in one run.

Three phases of ``--seconds`` each, on this machine, with the same two rigs
(the built-in sim rig, ``sim`` and ``sim2``, UAV-sized, at ``--rate-hz``):

- ``local``: one ``rigsync serve`` running both rigs itself;
- ``remote_raw``: two ``rigsync agent`` processes (one rig each) on loopback
  and one ``rigsync serve`` with both as ``kind: remote`` rigs, every part of
  a result sent as it is;
- ``remote_compressed``: the same with the agents' zenoh sinks set to
  ``images: jpeg, depth: zstd, disparity: zstd`` (and the left view's JPEG
  topic, ``left/image_raw/compressed``, for a radio link's figures).

Per phase and rig: pairs per second reaching the service (its results'
``seq`` counted through ``GET /rigs/{rig}/scans/latest?wait=true``), and the
scan latency from the trigger (``X-Rigsync-Stamp-Ns``, the same host clock)
to its arrival at this client, p50 and p99; the remote phases also give each
rig's rate as a ratio to the local one, what the service's link carried
(MB/s per key, while the rates were measured), and then, with a subscriber
here to every key, MB/s per ROS 2 topic, raw and compressed.
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np

# this file is named zenoh.py: run as a script, its own folder comes first on
# the path and would shadow the zenoh package
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]

RIGS = ("sim", "sim2")
TOKEN = "zenoh-benchmark-token-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


SMALL = False  # --small: 376x240 views, rendered without supersampling


def rig_text(name: str, rate_hz: float, sink: str = "") -> str:
    text = f"  - kind: sim\n    name: {name}\n    trigger: {{port: 'sim://', rate_hz: {rate_hz}}}\n"
    if SMALL:
        text += "    cameras: {width: 376, height: 240}\n    sim: {supersample: 1}\n"
    return text + (f"    sinks: [{sink}]\n" if sink else "")


LOGS: list[Path] = []


def spawn(*args: str) -> subprocess.Popen[bytes]:
    """``rigsync ARGS``, its output kept in a file to show if it fails."""
    env = {**os.environ, "RIGSYNC_TOKEN": TOKEN}
    log = Path(tempfile.mkstemp(prefix="rigsync-zenoh-", suffix=".log")[1])
    LOGS.append(log)
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "rigsync.cli.main", *args, "--log-level", "warning"],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )


def wait_scans(client: httpx.Client, procs: list[subprocess.Popen[bytes]]) -> None:
    deadline = time.monotonic() + 120
    while True:
        try:
            if all(client.get(f"/rigs/{r}/scans/latest").status_code == 200 for r in RIGS):
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
            tails = "\n".join(f"{log}:\n{log.read_text()[-2000:]}" for log in LOGS)
            raise SystemExit(f"the rigs gave no scan within 120 s\n{tails}")
        time.sleep(0.2)


def follow(base: str, rig: str, seconds: float) -> dict[str, Any]:
    """Every new scan of ``rig`` for ``seconds``: its rate and latency."""
    latencies: list[float] = []
    seqs: list[int] = []
    with httpx.Client(base_url=base, timeout=10.0) as client:
        after = -1
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            resp = client.get(f"/rigs/{rig}/scans/latest", params={"wait": "true", "after": after})
            if resp.status_code != 200:
                continue
            arrived = time.time_ns()
            after = int(resp.headers["X-Rigsync-Seq"])
            seqs.append(after)
            latencies.append((arrived - int(resp.headers["X-Rigsync-Stamp-Ns"])) / 1e6)
    span = seconds
    values = np.array(latencies[1:]) if len(latencies) > 1 else np.array([])
    return {
        "pairs_per_s": (len(seqs) - 1) / span if len(seqs) > 1 else 0.0,
        "scan_latency_ms": {
            "p50": float(np.percentile(values, 50)) if values.size else None,
            "p99": float(np.percentile(values, 99)) if values.size else None,
        },
    }


def measure(base: str, seconds: float) -> dict[str, Any]:
    results: dict[str, Any] = {}

    def one(rig: str) -> None:
        results[rig] = follow(base, rig, seconds)

    threads = [threading.Thread(target=one, args=(r,)) for r in RIGS]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results


@contextmanager
def service(config: Path) -> Iterator[str]:
    port = free_port()
    proc = spawn("serve", "--config", str(config), "--port", str(port))
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, timeout=5.0) as client:
            wait_scans(client, [proc])
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=30)


class KeyCounter:
    """Bytes and messages per key the agents publish, from a subscriber here."""

    def __init__(self, endpoints: list[str], keys: str) -> None:
        from rigsync.rig.zenoh_link import open_session

        self.session = open_session(connect=endpoints)
        self.bytes: dict[str, int] = {}
        self.count: dict[str, int] = {}
        self._lock = threading.Lock()
        self._on = False
        self._sub = self.session.declare_subscriber(keys, self._sample)

    def _sample(self, sample: Any) -> None:
        if not self._on:
            return
        key = str(sample.key_expr).split("/", 1)[1]  # <rig>/<topic>
        size = len(sample.payload.to_bytes())
        with self._lock:
            self.bytes[key] = self.bytes.get(key, 0) + size
            self.count[key] = self.count.get(key, 0) + 1

    @contextmanager
    def counting(self) -> Iterator[None]:
        self._on = True
        start = time.monotonic()
        yield
        self._on = False
        self.span = time.monotonic() - start

    def report(self) -> dict[str, Any]:
        with self._lock:
            return {
                key: {
                    "mb_per_s": self.bytes[key] / self.span / 1e6,
                    "messages_per_s": self.count[key] / self.span,
                    "kb_per_message": self.bytes[key] / self.count[key] / 1e3,
                }
                for key in sorted(self.bytes)
            }

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def remote_phase(folder: Path, seconds: float, rate_hz: float, sink: str) -> dict[str, Any]:
    ports = {rig: free_port() for rig in RIGS}
    agents = []
    for rig in RIGS:
        config = folder / f"agent-{rig}.yaml"
        config.write_text("rigs:\n" + rig_text(rig, rate_hz, sink))
        endpoint = f"tcp/127.0.0.1:{ports[rig]}"
        agents.append(spawn("agent", "--config", str(config), "--listen", endpoint))
    config = folder / "remote.yaml"
    config.write_text(
        "rigs:\n"
        + "".join(
            f"  - {{name: {r}, kind: remote, connect: [tcp/127.0.0.1:{ports[r]}]}}\n" for r in RIGS
        )
    )
    endpoints = [f"tcp/127.0.0.1:{p}" for p in ports.values()]
    try:
        with service(config) as base:
            time.sleep(min(2.0, seconds))  # steady state
            # what the service's link carries, while the rates are measured
            link = KeyCounter(endpoints, "rigsync/*/rigsync/**")
            with link.counting():
                rigs = measure(base, seconds)
            link.close()
            # then every ROS 2 topic too (a subscriber to each makes the agents encode it)
            every = KeyCounter(endpoints, "rigsync/**")
            with every.counting():
                time.sleep(max(1.0, seconds / 2))
            every.close()
        return {"rigs": rigs, "link": link.report(), "topics": every.report()}
    finally:
        for agent in agents:
            agent.terminate()
        for agent in agents:
            agent.wait(timeout=30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="measuring time of each phase")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="each sim rig's trigger rate")
    ap.add_argument(
        "--small",
        action="store_true",
        help="376x240 rigs (a quick run: the figures are not the UAV's)",
    )
    args = ap.parse_args()
    global SMALL
    SMALL = args.small
    with tempfile.TemporaryDirectory(prefix="rigsync-zenoh-") as tmp:
        folder = Path(tmp)
        local_config = folder / "local.yaml"
        local_config.write_text("rigs:\n" + "".join(rig_text(r, args.rate_hz) for r in RIGS))
        with service(local_config) as base:
            time.sleep(min(2.0, args.seconds))  # steady state
            local = measure(base, args.seconds)
        raw = remote_phase(folder, args.seconds, args.rate_hz, "")
        compressed = remote_phase(
            folder,
            args.seconds,
            args.rate_hz,
            "{kind: zenoh, images: jpeg, depth: zstd, disparity: zstd, topics: [depth/image_rect,"
            " disparity, scan/horizontal, scan/vertical, left/image_raw/compressed]}",
        )
    for phase in (raw, compressed):
        for rig, figures in phase["rigs"].items():
            here = local[rig]["pairs_per_s"]
            figures["rate_ratio_to_local"] = figures["pairs_per_s"] / here if here else None
    report = {
        "benchmark": "zenoh",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "seconds": args.seconds,
        "rate_hz": args.rate_hz,
        "image_size": [376, 240] if args.small else [752, 480],
        "local": local,
        "remote_raw": raw["rigs"],
        "remote_compressed": compressed["rigs"],
        "service_link": {"raw": raw["link"], "compressed": compressed["link"]},
        "topics": {"raw": raw["topics"], "compressed": compressed["topics"]},
    }
    print(json.dumps(report, indent=2))
    for log in LOGS:
        log.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
