"""What many HTTP clients cost a running rig: the simulated UAV rig served by
the real service (uvicorn in its own process), its pair rate measured from
``GET /rigs/sim`` with no clients, then with ``--clients`` threads polling
each endpoint in ``--endpoints`` as fast as they are answered.

Before obstacles were clustered once per pair off the request path, 20
clients polling ``/obstacles/latest`` took the rig from 20 to 3.5 pairs/s.
Reports the pair rate of each phase and its ratio to the idle rate, and the
requests answered. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import threading
import time

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pairs(client: httpx.Client) -> tuple[int, float]:
    detail = client.get("/rigs/sim").json()
    return detail["health"]["runtime"]["processed"], time.monotonic()


def rate(client: httpx.Client, seconds: float) -> float:
    n0, t0 = pairs(client)
    time.sleep(seconds)
    n1, t1 = pairs(client)
    return (n1 - n0) / (t1 - t0)


def phase(base: str, endpoint: str, clients: int, seconds: float) -> dict[str, object]:
    stop = threading.Event()
    answered = [0] * clients
    failed = [0] * clients

    def poll(i: int) -> None:
        with httpx.Client(base_url=base, timeout=10.0) as c:
            while not stop.is_set():
                try:
                    ok = c.get(endpoint).status_code == 200
                except httpx.HTTPError:
                    ok = False
                if ok:
                    answered[i] += 1
                else:
                    failed[i] += 1

    threads = [threading.Thread(target=poll, args=(i,), daemon=True) for i in range(clients)]
    for t in threads:
        t.start()
    with httpx.Client(base_url=base, timeout=10.0) as c:
        time.sleep(1.0)  # let the clients get going
        pairs_per_s = rate(c, seconds)
    stop.set()
    for t in threads:
        t.join(timeout=15.0)
    return {
        "endpoint": endpoint,
        "clients": clients,
        "pairs_per_s": pairs_per_s,
        "requests_per_s": sum(answered) / (seconds + 1.0),
        "failed": sum(failed),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=10.0, help="measuring time of each phase")
    ap.add_argument(
        "--endpoints",
        nargs="+",
        default=["/rigs/sim/obstacles/latest", "/rigs/sim/scans/latest"],
    )
    args = ap.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rigsync.server.cli",
            "serve",
            "--port",
            str(port),
            "--log-level",
            "warning",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with httpx.Client(base_url=base, timeout=5.0) as c:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if c.get("/rigs/sim/scans/latest").status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise SystemExit("the service gave no scan within 60 s")
                time.sleep(0.2)
            time.sleep(2.0)  # steady state
            idle = rate(c, args.seconds)
        phases = [phase(base, e, args.clients, args.seconds) for e in args.endpoints]
        for p in phases:
            p["ratio_to_idle"] = p["pairs_per_s"] / idle if idle > 0 else None
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    print(
        json.dumps(
            {
                "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
                "idle_pairs_per_s": idle,
                "phases": phases,
            }
        )
    )


if __name__ == "__main__":
    main()
