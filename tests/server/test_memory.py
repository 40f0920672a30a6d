"""Bursts of concurrent requests do not leave the service bigger each time.

Each request for an image used to be encoded in one of the server's forty
request threads, with full-frame copies on the way, and each of those
threads kept a malloc arena holding the freed buffers: a burst of 200
requests left the process about 350 MB bigger, for good. The service is a
real uvicorn process; its resident set is read from ``/proc/<pid>/status``
after each burst, once it has settled (waited for with a deadline)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.serving import serve

BURSTS = 4
CONCURRENT = 200
LIMIT_MB = 50.0
PATHS = [
    "/rigs/sim/depth/latest",
    "/rigs/sim/depth/latest?format=npy",
    "/rigs/sim/images/pair/latest",
    "/rigs/sim/images/rectified/latest",
    "/rigs/sim/disparity/latest?format=jpeg",
    "/rigs/sim/cloud/latest?format=npy",
    "/rigs/sim/scans/latest",
    "/rigs/sim/images/left/latest?format=jpeg&quality=70",
]

pytestmark = pytest.mark.skipif(
    not Path("/proc/self/status").exists(), reason="reads the resident set from /proc"
)


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"/proc/{pid}/status has no VmRSS line")


def settled_rss(pid: int, timeout: float = 30.0) -> float:
    """The resident set once four readings half a second apart agree within
    5 MB (or the last reading at the deadline: growth still shows)."""
    readings: list[float] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        readings.append(rss_mb(pid))
        last = readings[-4:]
        if len(last) == 4 and max(last) - min(last) < 5.0:
            break
        time.sleep(0.5)
    return readings[-1]


@pytest.fixture(scope="module")
def service() -> Iterator[tuple[int, str]]:
    """The service's pid and URL."""
    # results to answer, full size (what each request encodes); what is measured is
    # the HTTP side, so the rig runs slowly: its own work is no part of the figures
    with serve(rate_hz=1.0) as running:
        yield running.pid, running.url


async def burst(base: str) -> list[int]:
    limits = httpx.Limits(max_connections=CONCURRENT, max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=base, timeout=60.0, limits=limits) as c:
        answers = await asyncio.gather(
            *(c.get(PATHS[i % len(PATHS)]) for i in range(CONCURRENT)), return_exceptions=True
        )
    return [a.status_code if isinstance(a, httpx.Response) else -1 for a in answers]


def test_bursts_do_not_grow_the_service(service: tuple[int, str]) -> None:
    pid, base = service
    start = settled_rss(pid)
    after: list[float] = []
    for _ in range(BURSTS):
        codes = asyncio.run(burst(base))
        assert codes == [200] * CONCURRENT, sorted(set(codes))
        after.append(settled_rss(pid))
    first = after[0]
    figures = f"RSS at start {start:.0f} MB, after each burst {[round(x) for x in after]} MB"
    # what stays: the median and the last burst's (a reading in one burst's transient,
    # as a loaded machine's late frees give, is not growth; a leak raises them all)
    later = sorted(after[1:])
    assert later[len(later) // 2] - first <= LIMIT_MB, figures
    assert after[-1] - first <= LIMIT_MB, figures
    assert first - start <= 2 * LIMIT_MB, figures  # and the first burst is no flood either
