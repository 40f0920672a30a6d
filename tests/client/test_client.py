"""rigsync.client.RigClient against the real service (uvicorn in its own
process, the sim rig), as another program would use it."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from rigsync.client import RigClient, RigClientError, StreamMessage
from rigsync.drivers.sim import code

from tests.client.live import TOKEN, live_service

BOX_M = 4.0


@pytest.fixture(scope="module")
def rc() -> Iterator[RigClient]:
    with live_service(rate_hz=5.0) as url, RigClient(url) as client:
        yield client


def test_rigs_and_health(rc: RigClient) -> None:
    rigs = rc.rigs()
    assert [(r["name"], r["kind"]) for r in rigs] == [("sim", "sim")]
    health = rc.health("sim")
    assert health["name"] == "sim" and health["state"]["state"] == "running"
    assert health["processed_pairs"] > 0


def test_scans_see_the_box(rc: RigClient) -> None:
    scans = rc.scans("sim")
    h = scans["horizontal"]
    ranges = np.array([np.nan if r is None else r for r in h["ranges"]])
    assert np.nanmin(ranges) == pytest.approx(BOX_M, rel=0.03)
    newer = rc.scans("sim", wait=True)
    assert newer["seq"] > scans["seq"]


def test_depth_is_float32_metres(rc: RigClient) -> None:
    depth = rc.depth("sim")
    assert depth.dtype == np.float32 and depth.shape == (480, 752)
    box = depth[200:280, 320:400]
    assert np.nanmedian(box[np.isfinite(box)]) == pytest.approx(BOX_M, rel=0.02)
    assert not np.isfinite(depth[:100]).any()  # outside the ROI: no depth


def test_image_is_the_lossless_view(rc: RigClient) -> None:
    left = rc.image("sim", "left")
    assert left.dtype == np.uint8 and left.shape == (480, 752)
    assert code.decode(left) >= 0  # the trigger number burnt into the pixels reads back
    pair = rc.image("sim", "pair")
    assert pair.shape == (480, 1504)
    assert code.decode(pair[:, :752]) == code.decode(pair[:, 752:])


def test_errors_carry_the_status_and_the_services_detail(rc: RigClient) -> None:
    with pytest.raises(RigClientError) as err:
        rc.scans("nope")
    assert err.value.status == 404
    assert err.value.detail == "no rig named 'nope' (rigs: sim)"
    assert "404" in str(err.value) and "nope" in str(err.value)
    with pytest.raises(RigClientError) as err:
        rc.image("sim", "middle")
    assert err.value.status == 422 and "view" in str(err.value)


def test_stream_scans_in_trigger_order(rc: RigClient) -> None:
    async def take(n: int) -> list[dict]:
        out = []
        async for scans in rc.stream_scans("sim"):
            out.append(scans)
            if len(out) == n:
                break
        return out

    got = asyncio.run(asyncio.wait_for(take(8), 20.0))
    seqs = [s["seq"] for s in got]
    assert seqs == sorted(set(seqs))
    ranges = np.array([np.nan if r is None else r for r in got[-1]["horizontal"]["ranges"]])
    assert np.nanmin(ranges) == pytest.approx(BOX_M, rel=0.03)


LOOPS = {
    "plain-break": """
    async for scans in client.stream_scans("sim"):
        print(scans["seq"])
        break
""",
    "async-with": """
    async with client.stream_scans("sim") as stream:
        async for scans in stream:
            print(scans["seq"])
            break
""",
    "aclosing": """
    async with contextlib.aclosing(client.stream_scans("sim")) as stream:
        async for scans in stream:
            print(scans["seq"])
            break
""",
}


@pytest.mark.integration
@pytest.mark.parametrize("loop", list(LOOPS))
def test_breaking_out_of_stream_scans_is_clean(rc: RigClient, loop: str) -> None:
    """The docs' loop, broken out of, as a program of its own that shows
    ResourceWarnings: the async generator it was had asyncio's shutdown close it and the
    websockets generators inside it at once ("aclose(): asynchronous generator
    is already running"), and left the socket to the garbage collector. Now
    nothing but the printed sequence number reaches the output."""
    script = (
        "import asyncio, contextlib, sys\n"
        "from rigsync.client import RigClient\n\n"
        "async def main():\n"
        "    client = RigClient(sys.argv[1])\n"
        f"{LOOPS[loop]}\n"
        "asyncio.run(main())\n"
    )
    proc = subprocess.run(
        [sys.executable, "-W", "always::ResourceWarning", "-c", script, rc.url],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().isdigit() and int(proc.stdout) > 0, proc.stdout
    assert proc.stderr == ""


def test_stream_topics(rc: RigClient) -> None:
    async def take() -> list[StreamMessage]:
        out: list[StreamMessage] = []
        async for msg in rc.stream("sim", ["health", "scans"], decimation=2):
            out.append(msg)
            if sum(m.topic == "health" for m in out) == 2:
                break
        return out

    msgs = asyncio.run(asyncio.wait_for(take(), 20.0))
    assert {m.topic for m in msgs} == {"health", "scans"}
    scan = next(m for m in msgs if m.topic == "scans")
    assert scan.seq == scan.data["seq"]
    assert 0.0 < time.time() - scan.stamp < 10.0  # the trigger's wall-clock time


def test_stream_errors(rc: RigClient) -> None:
    async def first(rig: str, topics: list[str]) -> StreamMessage:
        async for msg in rc.stream(rig, topics):
            return msg
        raise AssertionError("the stream ended without a message")

    with pytest.raises(RigClientError) as err:
        asyncio.run(first("nope", ["scans"]))
    assert err.value.status == 404 and "nope" in str(err.value.detail)
    with pytest.raises(RigClientError) as err:
        asyncio.run(first("sim", ["scans", "weather"]))
    assert err.value.status == 1008 and "weather" in str(err.value.detail)


def test_set_camera_needs_the_token(rc: RigClient) -> None:
    """Last in the module: it changes the rig (and puts it back)."""
    with pytest.raises(RigClientError) as err:
        rc.set_camera("sim", exposure_ms=1.0)
    assert err.value.status == 401
    with RigClient(rc.url, token=TOKEN) as admin:
        before = admin.set_camera("sim")["cameras"]["left"]["exposure_ms"]  # changes nothing
        try:
            answer = admin.set_camera("sim", exposure_ms=before * 2, side="left")
            assert answer["cameras"]["left"]["exposure_ms"] == pytest.approx(before * 2)
            assert answer["cameras"]["right"]["exposure_ms"] == pytest.approx(before)
            with pytest.raises(RigClientError) as err:
                admin.set_camera("sim", exposure_ms=-1)
            assert err.value.status == 422 and "exposure_ms" in str(err.value)
        finally:
            admin.set_camera("sim", exposure_ms=before, side="left")
