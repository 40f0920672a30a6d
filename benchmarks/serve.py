"""What streaming clients cost a running rig: the simulated UAV rig served by
the real service (uvicorn in its own process), its processed-pair rate with 0,
then 10 and 50 WebSocket clients (reading every scan) plus 5 MJPEG viewers;
the latency from trigger to scan received by a WebSocket client (the
message's stamp is the trigger's wall-clock time, the client reads
``time.time()`` on the same machine); and the server's RSS over ``--minutes``
of clients connecting and leaving. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import subprocess
import sys
import time

import httpx
import numpy as np
import websockets
from service_clients import cpu_s, free_port  # the sibling benchmark in this folder

SERVE = """
import sys
import uvicorn
from rigsync.server.app import create_app
from rigsync.server.routes.streams import router
from rigsync.server.streams import WS_PROTOCOL

app = create_app()
if "/rigs/{rig}/ws" not in {getattr(r, "path", "") for r in app.routes}:
    app.include_router(router)
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning",
            timeout_graceful_shutdown=3, ws=WS_PROTOCOL or "auto",
            ws_per_message_deflate=False)  # as rigsync serve runs it
"""


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


async def processed(http: httpx.AsyncClient) -> tuple[int, float]:
    doc = (await http.get("/rigs/sim")).json()
    return doc["health"]["runtime"]["processed"], time.monotonic()


async def ws_client(url: str, stop: asyncio.Event, latencies: list[float] | None) -> int:
    """Reads every scan; only the latency probe (``latencies`` given) parses
    them, so that the clients' own CPU takes less from the server's cores."""
    n = 0
    async with websockets.connect(url, max_size=None) as ws:
        await ws.send(json.dumps({"topics": ["scans"]}))
        while not stop.is_set():
            try:
                text = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            now = time.time()
            if latencies is None:
                n += text.startswith('{"topic":"scans"')  # the envelope's first key
                continue
            msg = json.loads(text)
            if msg["topic"] != "scans":
                continue
            n += 1
            s = msg["stamp"]
            latencies.append(now - (s["sec"] + s["nanosec"] / 1e9))
    return n


async def mjpeg_client(base: str, view: str, stop: asyncio.Event) -> int:
    n = 0
    async with (
        httpx.AsyncClient(base_url=base, timeout=30.0) as http,
        http.stream("GET", f"/rigs/sim/stream/{view}.mjpg") as resp,
    ):
        async for chunk in resp.aiter_bytes():
            n += chunk.count(b"Content-Type: image/jpeg")
            if stop.is_set():
                break
    return n


async def phase(base: str, pid: int, ws: int, mjpeg: int, seconds: float) -> dict[str, object]:
    stop = asyncio.Event()
    url = base.replace("http://", "ws://") + "/rigs/sim/ws"
    latencies: list[float] = []
    tasks = [
        asyncio.create_task(ws_client(url, stop, latencies if i == 0 else None)) for i in range(ws)
    ]
    views = ["left", "right", "pair", "rectified", "disparity"]
    tasks += [asyncio.create_task(mjpeg_client(base, views[i % 5], stop)) for i in range(mjpeg)]
    async with httpx.AsyncClient(base_url=base, timeout=10.0) as http:
        await asyncio.sleep(2.0)  # the clients connect and settle
        latencies.clear()
        n0, t0 = await processed(http)
        server0, clients0 = cpu_s(pid), time.process_time()
        await asyncio.sleep(seconds)
        server1, clients1 = cpu_s(pid), time.process_time()
        n1, t1 = await processed(http)
        streams = (await http.get("/rigs/sim/streams")).json()
    stop.set()
    got = await asyncio.gather(*tasks, return_exceptions=True)
    lat = np.array(latencies) * 1e3
    return {
        "ws_clients": ws,
        "mjpeg_clients": mjpeg,
        "pairs_per_s": (n1 - n0) / (t1 - t0),
        "latency_ms": {
            "p50": float(np.percentile(lat, 50)) if lat.size else None,
            "p99": float(np.percentile(lat, 99)) if lat.size else None,
            "n": int(lat.size),
        },
        # cores busy on average: the service (rig included) and this benchmark's
        # clients, which share the machine with it
        "cpu_cores": {
            "server": round((server1 - server0) / (t1 - t0), 2),
            "clients": round((clients1 - clients0) / (t1 - t0), 2),
        },
        "messages_received": sum(g for g in got if isinstance(g, int)),
        "client_errors": [repr(g) for g in got if isinstance(g, BaseException)][:3],
        "dropped_total": streams["dropped_total"],
    }


async def churn(base: str, pid: int, minutes: float) -> dict[str, object]:
    """Clients connecting and leaving in cycles; RSS sampled every second."""
    samples: list[tuple[float, float]] = []
    began = time.monotonic()
    end = began + minutes * 60
    while time.monotonic() < end:
        stop = asyncio.Event()
        url = base.replace("http://", "ws://") + "/rigs/sim/ws"
        tasks = [asyncio.create_task(ws_client(url, stop, None)) for _ in range(20)]
        tasks += [asyncio.create_task(mjpeg_client(base, "left", stop)) for _ in range(2)]
        for _ in range(5):
            await asyncio.sleep(1.0)
            samples.append((time.monotonic() - began, rss_mb(pid)))
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        for _ in range(5):
            await asyncio.sleep(1.0)
            samples.append((time.monotonic() - began, rss_mb(pid)))
    rss = np.array([r for _, r in samples])
    settle = max(1, len(rss) // 5)  # the first fifth is warm-up
    steady = rss[settle:]
    # drift: the last minute's median against the median just after warm-up
    tail = steady[-60:] if len(steady) >= 60 else steady[len(steady) // 2 :]
    head = steady[: len(tail)]
    return {
        "minutes": minutes,
        "rss_mb_start": float(rss[0]),
        "rss_mb_after_warmup": float(np.median(head)),
        "rss_mb_end": float(np.median(tail)),
        "rss_mb_max": float(rss.max()),
        "drift_mb": float(np.median(tail) - np.median(head)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measured window of each phase")
    ap.add_argument("--minutes", type=float, default=1.0, help="length of the RSS run")
    ap.add_argument("--mjpeg", type=int, default=5, help="MJPEG viewers beside the WebSockets")
    args = ap.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVE, str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                doc = httpx.get(f"{base}/rigs/sim", timeout=2.0).json()
                if doc["health"]["runtime"]["processed"] > 20:
                    break
            except (httpx.HTTPError, KeyError, ValueError):
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit("the service did not start")
            time.sleep(0.5)

        async def run() -> dict[str, object]:
            phases = [
                await phase(base, proc.pid, 0, 0, args.seconds),
                await phase(base, proc.pid, 1, 0, args.seconds),
                await phase(base, proc.pid, 10, args.mjpeg, args.seconds),
                await phase(base, proc.pid, 50, args.mjpeg, args.seconds),
            ]
            return {"phases": phases, "rss": await churn(base, proc.pid, args.minutes)}

        out = asyncio.run(run())
        idle = out["phases"][0]["pairs_per_s"]
        for p in out["phases"]:
            p["ratio_to_idle"] = p["pairs_per_s"] / idle if idle else None
        out["note"] = (
            "the first WebSocket client of each phase is the latency probe; latency = "
            "client time.time() at receipt - the message's stamp (the trigger's "
            "wall-clock time, the rig's monotonic stamp plus the wall offset taken at start)"
        )
        out["machine"] = {"cpus": os.cpu_count(), "python": platform.python_version()}
        print(json.dumps(out, indent=2))
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    main()
