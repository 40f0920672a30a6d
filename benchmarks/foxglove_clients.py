"""The second process of ``benchmarks/foxglove.py``: N Foxglove WebSocket
clients (plain websockets, subprotocol ``foxglove.sdk.v1``) that subscribe to
every channel of URL for SECONDS, count messages and bytes, and time each
horizontal scan from its pair's trigger (the message's log time, the
trigger's wall-clock time) to its arrival. Prints one JSON object; ``{"ready":
true}`` first, once every client has subscribed.

    python benchmarks/foxglove_clients.py URL N SECONDS
"""

from __future__ import annotations

import asyncio
import json
import struct
import sys
import time

import numpy as np
import websockets


async def client(url: str, ready: asyncio.Event, stop: asyncio.Event, out: dict) -> None:
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels: dict[int, str] = {}
        subscribed: dict[int, str] = {}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the advertisements, then subscribe to them all
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                if channels:
                    break
                continue
            if isinstance(frame, str):
                doc = json.loads(frame)
                if doc.get("op") == "advertise":
                    channels.update({c["id"]: c["topic"] for c in doc["channels"]})
        subs = [{"id": i + 1, "channelId": cid} for i, cid in enumerate(channels)]
        subscribed = {i + 1: topic for i, topic in enumerate(channels.values())}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        ready.set()
        while not stop.is_set():
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, str) or frame[0] != 1:
                continue
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = subscribed.get(sub, "?")
            out["messages"] += 1
            out["bytes"] += len(frame)
            if topic.endswith("/scan/horizontal"):
                out["latency_ms"].append((time.time_ns() - log_time) / 1e6)


async def main() -> None:
    url, n, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    stop = asyncio.Event()
    readies = [asyncio.Event() for _ in range(n)]
    books = [{"messages": 0, "bytes": 0, "latency_ms": []} for _ in range(n)]
    pairs = zip(readies, books, strict=True)
    tasks = [asyncio.create_task(client(url, r, stop, b)) for r, b in pairs]
    await asyncio.wait_for(asyncio.gather(*(r.wait() for r in readies)), timeout=60)
    print(json.dumps({"ready": True}), flush=True)
    for b in books:
        b.update(messages=0, bytes=0, latency_ms=[])
    t0 = time.monotonic()
    await asyncio.sleep(seconds)
    elapsed = time.monotonic() - t0
    got = [dict(b, latency_ms=list(b["latency_ms"])) for b in books]
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    lat = np.concatenate([np.asarray(b["latency_ms"]) for b in got]) if got else np.array([])
    print(
        json.dumps(
            {
                "clients": n,
                "seconds": round(elapsed, 2),
                "messages_per_s": round(sum(b["messages"] for b in got) / elapsed, 1),
                "mb_per_s": round(sum(b["bytes"] for b in got) / elapsed / 1e6, 2),
                "scan_latency_ms": {
                    "count": int(lat.size),
                    "p50": round(float(np.percentile(lat, 50)), 2) if lat.size else None,
                    "p99": round(float(np.percentile(lat, 99)), 2) if lat.size else None,
                },
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    asyncio.run(main())
