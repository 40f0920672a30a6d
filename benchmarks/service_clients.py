"""What many HTTP clients cost a running rig: the simulated UAV rig served by
the real service (uvicorn in its own process), its pair rate measured from
``GET /rigs/sim`` with no clients, then with ``--clients`` threads polling
each endpoint in ``--endpoints`` (``--rate`` requests/s each, or as fast as
they are answered with ``--rate 0``; ``--wait`` asks with ``?wait=true``, so
each client gets every new result once).

Before obstacles were clustered once per pair off the request path, 20
clients polling ``/obstacles/latest`` took the rig from 20 to 3.5 pairs/s;
before results were encoded once per pair, 20 clients polling
``/depth/latest`` (120 requests/s) took it from 20 to about 7-10.
Reports the pair rate of each phase and its ratio to the idle rate, the
requests answered, the rig's own trigger-to-result latency (``/rigs/sim``,
its last 512 pairs, which reach back into the phase before and the clients'
start; and ``rig_latency_window_ms``, the pairs of the measured window alone,
from ``/metrics``' histogram) and the clients' trigger-to-answer latency (the answer's
``X-Rigsync-Stamp-Ns``, wall clock, against the wall clock at receipt: it
includes the time a result waits for the next poll). Prints one JSON object.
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
from prometheus_client.parser import text_string_to_metric_families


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


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) the process ``pid`` has used."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rig_latency(client: httpx.Client) -> dict[str, float | None]:
    return client.get("/rigs/sim").json()["latency_ms"]


def latency_buckets(client: httpx.Client) -> dict[float, float]:
    """The sim rig's cumulative trigger-to-result histogram from ``/metrics``:
    upper bound (s) -> pairs at or under it."""
    text = client.get("/metrics").text
    out: dict[float, float] = {}
    for family in text_string_to_metric_families(text):
        if family.name != "rigsync_pair_latency_seconds":
            continue
        for sample in family.samples:
            if sample.name.endswith("_bucket") and sample.labels.get("rig") == "sim":
                out[float(sample.labels["le"])] = sample.value
    return out


def window_quantiles(
    before: dict[float, float], after: dict[float, float]
) -> dict[str, float | None]:
    """p50 and p99 (ms) of the pairs published between two scrapes, as
    Prometheus' histogram_quantile reads them: linear inside the bucket that
    holds the quantile (so only as fine as the buckets)."""
    bounds = sorted(after)
    counts = [after[b] - before.get(b, 0.0) for b in bounds]
    total = counts[-1] if counts else 0.0
    out: dict[str, float | None] = {}
    for name, q in (("p50", 0.5), ("p99", 0.99)):
        if total <= 0:
            out[name] = None
            continue
        rank = q * total
        lower, below = 0.0, 0.0
        for bound, count in zip(bounds, counts, strict=True):
            if count >= rank:
                if bound == float("inf"):
                    out[name] = lower * 1e3  # past the last bound: its lower edge
                else:
                    share = (rank - below) / (count - below) if count > below else 1.0
                    out[name] = (lower + (bound - lower) * share) * 1e3
                break
            lower, below = bound, count
    out["pairs"] = total
    return out


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None}
    ordered = sorted(values)
    pick = lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))]  # noqa: E731
    return {"p50": pick(0.50), "p99": pick(0.99)}


def phase(
    base: str, pid: int, endpoint: str, clients: int, seconds: float, rate_hz: float, wait: bool
) -> dict[str, object]:
    stop = threading.Event()
    answered = [0] * clients
    failed = [0] * clients
    latency_ms: list[float] = []  # list.append is atomic: the threads share it
    params = {"wait": "true"} if wait else {}

    def poll(i: int) -> None:
        period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        due = time.monotonic() + period * i / clients  # spread over one period
        with httpx.Client(base_url=base, timeout=10.0) as c:
            while not stop.is_set():
                if period:
                    stop.wait(max(0.0, due - time.monotonic()))
                    due += period
                try:
                    r = c.get(endpoint, params=params)
                    ok = r.status_code == 200
                    if ok:
                        trigger = int(r.headers["X-Rigsync-Stamp-Ns"])
                        latency_ms.append((time.time_ns() - trigger) / 1e6)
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
        del latency_ms[:]
        t0, server0, clients0 = time.monotonic(), cpu_s(pid), time.process_time()
        buckets0 = latency_buckets(c)
        pairs_per_s = rate(c, seconds)
        t1, server1, clients1 = time.monotonic(), cpu_s(pid), time.process_time()
        window_ms = window_quantiles(buckets0, latency_buckets(c))
        rig_ms = rig_latency(c)
    stop.set()
    for t in threads:
        t.join(timeout=15.0)
    return {
        "endpoint": endpoint,
        "clients": clients,
        "pairs_per_s": pairs_per_s,
        "rate_hz_per_client": rate_hz,
        "wait": wait,
        "requests_per_s": sum(answered) / (seconds + 1.0),
        "failed": sum(failed),
        "rig_latency_ms": rig_ms,
        "rig_latency_window_ms": window_ms,
        "trigger_to_answer_ms": percentiles(latency_ms),
        # cores busy on average: the service and these clients, on one machine
        "cpu_cores": {
            "server": round((server1 - server0) / (t1 - t0), 2),
            "clients": round((clients1 - clients0) / (t1 - t0), 2),
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument(
        "--seconds",
        type=float,
        default=30.0,
        help="measuring time of each phase (600 pairs: a p99 of 200 is their second worst)",
    )
    ap.add_argument(
        "--endpoints",
        nargs="+",
        default=[
            "/rigs/sim/depth/latest",
            "/rigs/sim/obstacles/latest",
            "/rigs/sim/scans/latest",
        ],
    )
    ap.add_argument(
        "--rate",
        type=float,
        default=6.0,
        help="requests/s of each client (0: as fast as answered); 20 x 6 = the issue's 120/s",
    )
    ap.add_argument("--wait", action="store_true", help="ask with ?wait=true")
    args = ap.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rigsync.cli.main",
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
            buckets0 = latency_buckets(c)
            idle = rate(c, args.seconds)
            idle_window_ms = window_quantiles(buckets0, latency_buckets(c))
            idle_ms = rig_latency(c)
        phases = [
            phase(base, proc.pid, e, args.clients, args.seconds, args.rate, args.wait)
            for e in args.endpoints
        ]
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
                "idle_rig_latency_ms": idle_ms,
                "idle_rig_latency_window_ms": idle_window_ms,
                "phases": phases,
            }
        )
    )


if __name__ == "__main__":
    main()
