"""Streams of the real service (uvicorn in its own process, the sim rig):
MJPEG parts are JPEGs at the pair rate, the WebSocket pushes every pair's
scans in trigger order with topics and decimation as asked, SSE carries
health, and clients that never read cost the rig nothing but their own drops."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import time
from collections.abc import Callable, Iterator

import cv2
import httpx
import numpy as np
import pytest
import websockets
from rigsync.drivers.sim import code

from tests.client.live import live_service, processed
from tests.waiting import wait_until

RATE_HZ = 10.0  # the sim rig's trigger: above the MJPEG limit that a test sets (4)
WINDOW_S = 3.0
LIMIT_S = 60.0  # the most a stream is read while what a test counts has not come


@pytest.fixture(scope="module")
def base() -> Iterator[str]:
    with live_service(rate_hz=RATE_HZ) as url:
        yield url


@pytest.fixture
def client(base: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=base, timeout=10.0) as c:
        yield c


def ws_url(base: str, rig: str = "sim") -> str:
    return base.replace("http://", "ws://") + f"/rigs/{rig}/ws"


# -- MJPEG ------------------------------------------------------------------------------


def mjpeg_parts(
    client: httpx.Client, path: str, seconds: float, at_least: int = 1
) -> list[tuple[dict, bytes]]:
    """The parts (headers, body) of an MJPEG stream read for ``seconds`` and
    until ``at_least`` whole parts have come (a loaded machine may take longer
    than ``seconds`` for the first; after LIMIT_S the test fails), parsed by
    their Content-Length as a browser does."""
    parts: list[tuple[dict, bytes]] = []
    limit = time.monotonic() + LIMIT_S
    with client.stream("GET", path) as resp:
        assert resp.status_code == 200, resp.read()
        ctype = resp.headers["content-type"]
        assert ctype.startswith("multipart/x-mixed-replace; boundary=")
        boundary = ctype.split("boundary=", 1)[1]
        buf = b""
        deadline = time.monotonic() + seconds
        for chunk in resp.iter_bytes():
            buf += chunk
            while True:
                head_end = buf.find(b"\r\n\r\n")
                if head_end < 0:
                    break
                lines = buf[:head_end].decode().split("\r\n")
                assert lines[0] == f"--{boundary}", lines[0]
                headers = dict(line.split(": ", 1) for line in lines[1:])
                n = int(headers["Content-Length"])
                if len(buf) < head_end + 4 + n + 2:
                    break
                body = buf[head_end + 4 : head_end + 4 + n]
                assert buf[head_end + 4 + n : head_end + 6 + n] == b"\r\n"
                parts.append((headers, body))
                buf = buf[head_end + 6 + n :]
            now = time.monotonic()
            if now > deadline and len(parts) >= at_least:
                break
            assert now < limit, f"{len(parts)} of {at_least} parts of {path} in {LIMIT_S:g} s"
    return parts


def test_mjpeg_parts_are_jpegs_of_every_pair(client: httpx.Client) -> None:
    n0, t0 = processed(client)
    # 20 parts at least: a loaded machine may process fewer pairs in the window
    parts = mjpeg_parts(client, "/rigs/sim/stream/left.mjpg?quality=95", WINDOW_S, at_least=20)
    n1, t1 = processed(client)
    assert parts, "no part within the window"
    seqs = [int(h["X-Rigsync-Seq"]) for h, _ in parts]
    assert seqs == sorted(set(seqs)), "parts out of trigger order or repeated"
    for headers, body in parts:
        assert headers["Content-Type"] == "image/jpeg"
        assert body[:2] == b"\xff\xd8" and body[-2:] == b"\xff\xd9"  # SOI .. EOI
    img = cv2.imdecode(np.frombuffer(parts[-1][1], np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 752)
    # the sim burns the trigger number into the pixels: the part is that pair's
    assert code.decode(img) == seqs[-1]
    # about the pair rate: the parts keep up with what the rig processed
    # meanwhile (a part per pair, less those that came while a part was sent)
    pairs = n1 - n0
    assert pairs >= 10, f"the rig processed only {pairs} pairs in {t1 - t0:.1f} s"
    assert len(parts) >= 0.6 * pairs, (len(parts), pairs)
    assert len(parts) <= pairs + 2


@pytest.mark.parametrize(
    ("view", "shape"),
    [("right", (480, 752)), ("pair", (480, 1504)), ("rectified", (480, 1504))],
)
def test_mjpeg_views(client: httpx.Client, view: str, shape: tuple[int, int]) -> None:
    parts = mjpeg_parts(client, f"/rigs/sim/stream/{view}.mjpg?quality=95", 1.0)
    headers, body = parts[-1]
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == shape
    if view == "pair":  # both halves are the same trigger
        seq = int(headers["X-Rigsync-Seq"])
        assert code.decode(img[:, :752]) == seq == code.decode(img[:, 752:])


def test_mjpeg_disparity_is_colour_mapped(client: httpx.Client) -> None:
    _, body = mjpeg_parts(client, "/rigs/sim/stream/disparity.mjpg", 1.0)[-1]
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 752, 3)
    # outside the ROI (rows 120..360) there is no disparity: black
    assert img[:100].max() < 30 and img[380:].max() < 30
    band = img[200:280].astype(int)
    assert np.abs(band[..., 0] - band[..., 2]).mean() > 20  # in colour, not grey


def test_mjpeg_fps_and_quality(client: httpx.Client) -> None:
    # the limit shows only in a window where the rig runs faster than it: a loaded machine
    # slows the rig for seconds at a time, so the window is read again until it did
    limit = time.monotonic() + LIMIT_S
    while True:
        n0, _ = processed(client)
        slow = mjpeg_parts(client, "/rigs/sim/stream/left.mjpg?fps=4&quality=10", WINDOW_S)
        n1, _ = processed(client)
        rate = (n1 - n0) / WINDOW_S
        if rate > 6 or time.monotonic() > limit:
            break
    assert rate > 6, f"the rig runs at {rate:.1f} pairs/s: too slow to see a limit of 4"
    assert 0.5 * 4 * WINDOW_S <= len(slow) <= 4 * WINDOW_S + 2
    fine = mjpeg_parts(client, "/rigs/sim/stream/left.mjpg?quality=95", 0.5)
    small = np.median([len(b) for _, b in slow])
    large = np.median([len(b) for _, b in fine])
    assert small < 0.5 * large, (small, large)


def test_mjpeg_bad_arguments(client: httpx.Client) -> None:
    assert client.get("/rigs/nope/stream/left.mjpg").status_code == 404
    for path, field in [
        ("/rigs/sim/stream/middle.mjpg", "view"),
        ("/rigs/sim/stream/left.mjpg?quality=0", "quality"),
        ("/rigs/sim/stream/left.mjpg?quality=101", "quality"),
        ("/rigs/sim/stream/left.mjpg?fps=0", "fps"),
    ]:
        resp = client.get(path)
        assert resp.status_code == 422, path
        assert field in resp.text, (path, resp.text)


# -- WebSocket ------------------------------------------------------------------------------


async def collect(
    url: str,
    first: dict | None,
    seconds: float,
    *,
    until: Callable[[list[dict]], bool] | None = None,
    stop: asyncio.Event | None = None,
    done: asyncio.Event | None = None,
    at_ack: Callable[[], None] | None = None,
    at_end: Callable[[], None] | None = None,
    limit_s: float = LIMIT_S,
    out: list[dict] | None = None,
) -> tuple[list[dict], float]:
    """Every message of one connection after the subscribed one, and how long
    it was read: for ``seconds`` and then until ``until(messages)`` holds (a
    loaded machine may be slower; after ``limit_s`` the test fails), or instead
    until ``stop`` is set. ``done`` is set when it stops; ``at_ack`` and
    ``at_end`` are called as the window opens and closes; ``out`` is the list
    the messages go to (another client's ``until`` may look at it)."""
    out = [] if out is None else out
    async with websockets.connect(url, open_timeout=limit_s) as ws:
        if first is not None:
            await ws.send(json.dumps(first))
        ack = json.loads(await asyncio.wait_for(ws.recv(), limit_s))
        assert ack["topic"] == "subscribed", ack
        if at_ack is not None:
            at_ack()
        loop = asyncio.get_running_loop()
        began = loop.time()
        deadline, limit = began + seconds, began + limit_s
        while True:
            now = loop.time()
            if stop is not None:
                if stop.is_set():
                    break
                wait = 0.02
            elif now >= deadline:
                if until is None or until(out):
                    break
                wait = 0.1
            else:
                wait = deadline - now
            assert now < limit, f"{len(out)} messages in {limit_s:g} s, not what the test needs"
            with contextlib.suppress(TimeoutError):
                out.append(json.loads(await asyncio.wait_for(ws.recv(), wait)))
        took = loop.time() - began
        if at_end is not None:
            at_end()
    if done is not None:
        done.set()
    return out, took


class Marks:
    """The rig's processed-pair count where a stream's window opened and closed."""

    def __init__(self, client: httpx.Client) -> None:
        self.client = client
        self.counts: list[int] = []

    def __call__(self) -> None:
        self.counts.append(processed(self.client)[0])

    @property
    def pairs(self) -> int:
        first, last = self.counts
        return last - first


def test_websocket_pushes_every_pair_in_trigger_order(client: httpx.Client, base: str) -> None:
    # counted from the subscription's answer to the window's end, 20 messages at least (a
    # loaded machine may process fewer pairs in the window, or take a while to connect)
    marks = Marks(client)
    msgs, _ = asyncio.run(
        collect(
            ws_url(base),
            {"topics": ["scans"]},
            WINDOW_S,
            until=lambda out: len(out) >= 20,
            at_ack=marks,
            at_end=marks,
        )
    )
    assert {m["topic"] for m in msgs} == {"scans"}
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(set(seqs))
    pairs = marks.pairs
    assert pairs >= 10 and len(msgs) >= 0.8 * pairs, (len(msgs), pairs)
    m = msgs[-1]
    data = m["data"]
    assert set(m) == {"topic", "seq", "stamp", "dropped", "data"}
    # data is the body of GET /scans/latest for the same pair
    assert data["seq"] == m["seq"] and data["stamp"] == m["stamp"]
    assert set(data) == {"seq", "stamp", "age_s", "stale", "blind", "horizontal", "vertical"}
    assert data["horizontal"]["header"]["frame_id"] == "sim_scan_horizontal"
    ranges = np.array([np.nan if r is None else r for r in data["horizontal"]["ranges"]])
    assert np.nanmin(ranges) == pytest.approx(4.0, rel=0.03)  # the box 4 m ahead
    # the stamp is the trigger's wall-clock time: a moment ago
    stamp = m["stamp"]["sec"] + m["stamp"]["nanosec"] / 1e9
    assert 0.0 < time.time() - stamp < 5.0


def test_websocket_messages_are_not_deflated_per_client(base: str) -> None:
    """The client offers permessage-deflate (as browsers and websockets do);
    the service declines it, since each client's own deflate context would
    compress every message once per client."""

    async def negotiated() -> tuple[str | None, dict]:
        async with websockets.connect(ws_url(base), compression="deflate") as ws:
            await ws.send(json.dumps({"topics": ["scans"]}))
            first = json.loads(await asyncio.wait_for(ws.recv(), LIMIT_S))
            return ws.response.headers.get("Sec-WebSocket-Extensions"), first

    extensions, first = asyncio.run(negotiated())
    assert extensions is None
    assert first["topic"] == "subscribed"  # the stream works without it


def test_websocket_default_topics_and_health_rate(base: str) -> None:
    msgs, took = asyncio.run(
        collect(ws_url(base), None, 2.5, until=lambda out: health_count(out) >= 2)
    )
    topics = [m["topic"] for m in msgs]
    assert set(topics) == {"scans", "health"}
    health = [m for m in msgs if m["topic"] == "health"]
    assert 2 <= len(health) <= int(took) + 2  # once a second, the first at once
    assert health[-1]["data"]["name"] == "sim"
    assert health[-1]["data"]["state"]["state"] == "running"


def health_count(msgs: list[dict]) -> int:
    return sum(m["topic"] == "health" for m in msgs)


def test_websocket_topic_selection_and_decimation(base: str) -> None:
    async def both() -> list[tuple[list[dict], float]]:
        url = ws_url(base)
        # one window for all three: the first client's, which lasts until it has 30 pairs
        # and the health client two messages (a loaded machine may process fewer in WINDOW_S)
        done = asyncio.Event()
        health: list[dict] = []

        def enough(out: list[dict]) -> bool:
            return len(out) >= 30 and len(health) >= 2

        return await asyncio.gather(
            collect(url, {"topics": ["scans"]}, WINDOW_S, until=enough, done=done),
            collect(url, {"topics": ["scans"], "decimation": 3}, WINDOW_S, stop=done),
            collect(url, {"topics": ["health"]}, WINDOW_S, stop=done, out=health),
        )

    (every, _), (third, _), (health, took) = asyncio.run(both())
    assert {m["topic"] for m in third} == {"scans"}
    assert {m["topic"] for m in health} == {"health"}
    assert 2 <= len(health) <= int(took) + 2
    # a health-only client asked for no pairs: it lost none, however many passed
    assert [m["dropped"] for m in health] == [0] * len(health)
    n_all, n_third = len(every), len(third)
    assert n_all >= 10
    assert abs(3 * n_third - n_all) <= 6, (n_all, n_third)


def test_websocket_obstacles_topic(base: str) -> None:
    # on-request clustering takes the time the rig leaves it: a loaded machine may give no
    # report in 6 s, so the window goes on until one has come (at most 90 s)
    msgs, _ = asyncio.run(
        collect(
            ws_url(base),
            {"topics": ["obstacles"]},
            6.0,
            until=lambda out: len(out) >= 1,
            limit_s=90.0,
        )
    )
    assert msgs and {m["topic"] for m in msgs} == {"obstacles"}
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(set(seqs))  # a report once, however many pairs pass
    near = msgs[-1]["data"]["nearest"]
    assert near["range_m"] == pytest.approx(4.0, rel=0.03)


@pytest.mark.parametrize(
    ("first", "named"),
    [
        ({"topics": ["scans", "nope"]}, "topics"),
        ({"topics": []}, "topics"),
        ({"topics": ["scans"], "decimation": 0}, "decimation"),
        ({"topics": ["scans"], "decimation": "2"}, "decimation"),
        ({"topic": ["scans"]}, "unknown keys"),
        ("not json", "not JSON"),
    ],
)
def test_websocket_bad_subscription_is_refused(base: str, first: object, named: str) -> None:
    async def run() -> tuple[dict, websockets.ConnectionClosed]:
        async with websockets.connect(ws_url(base)) as ws:
            await ws.send(first if isinstance(first, str) else json.dumps(first))
            msg = json.loads(await asyncio.wait_for(ws.recv(), 30.0))
            try:
                await asyncio.wait_for(ws.recv(), 30.0)
            except websockets.ConnectionClosed as closed:
                return msg, closed
            raise AssertionError("the connection stayed open after a bad subscription")

    msg, closed = asyncio.run(run())
    assert msg["topic"] == "error" and named in msg["data"]["detail"]
    assert closed.rcvd is not None and closed.rcvd.code == 1008


def test_websocket_unknown_rig_is_404_before_upgrade(base: str) -> None:
    async def run() -> None:
        async with websockets.connect(ws_url(base, "nope")):
            pass

    with pytest.raises(websockets.InvalidStatus) as err:
        asyncio.run(run())
    assert err.value.response.status_code == 404
    assert json.loads(err.value.response.body)["detail"] == "no rig named 'nope' (rigs: sim)"


# -- SSE --------------------------------------------------------------------------------------


def test_sse_health_events(client: httpx.Client) -> None:
    events: list[dict] = []
    began = time.monotonic()
    with client.stream("GET", "/rigs/sim/events") as resp:
        assert resp.status_code == 200
        assert resp.headers["content-type"].startswith("text/event-stream")
        event: dict[str, str] = {}
        for line in resp.iter_lines():
            if line == "":
                if "data" in event:
                    events.append(event)
                event = {}
                if len(events) == 3:
                    break
                continue
            key, _, value = line.partition(": ")
            event[key] = value
    took = time.monotonic() - began
    assert [e["event"] for e in events] == ["health"] * 3
    assert [int(e["id"]) for e in events] == [1, 2, 3]
    docs = [json.loads(e["data"]) for e in events]
    assert all(d["name"] == "sim" and d["state"]["state"] == "running" for d in docs)
    assert docs[-1]["processed_pairs"] > docs[0]["processed_pairs"]
    assert 1.5 < took < 6.0  # about one a second, the first at once


# -- clients that never read ---------------------------------------------------------------------


def stalled_websocket(base: str) -> socket.socket:
    """A WebSocket client that upgrades and then never reads: a raw socket
    with a tiny receive buffer, so the service's sends back up at once."""
    host, port = base.removeprefix("http://").split(":")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    sock.sendall(
        (
            "GET /rigs/sim/ws HTTP/1.1\r\n"
            f"Host: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    sock.settimeout(5.0)
    head = sock.recv(1024)  # only the handshake's answer, then nothing ever again
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


def pair_rate(client: httpx.Client, seconds: float) -> float:
    n0, t0 = processed(client)
    time.sleep(seconds)  # the window being measured, not a wait for a condition
    n1, t1 = processed(client)
    return (n1 - n0) / (t1 - t0)


def best_rate(client: httpx.Client, good: Callable[[float], bool], tries: int = 5) -> float:
    """The highest pair rate of up to ``tries`` 4 s windows, stopping at a good one: a
    loaded machine slows the rig for a few seconds now and then, which lowers one window;
    a cost the rig really pays lowers them all."""
    best = 0.0
    for _ in range(tries):
        best = max(best, pair_rate(client, 4.0))
        if good(best):
            break
    return best


def test_clients_that_never_read_cost_the_rig_nothing(client: httpx.Client, base: str) -> None:
    alone = best_rate(client, lambda rate: rate > 5)
    socks = [stalled_websocket(base) for _ in range(20)]
    try:
        wait_until(
            lambda: len(client.get("/rigs/sim/streams").json()["clients"]) >= 20,
            60,
            "20 WebSocket clients subscribed",
        )
        time.sleep(1.0)  # the window below starts with their queues full
        crowded = best_rate(client, lambda rate: rate >= 0.8 * alone)
        # a reading client alongside still gets every pair in order (20 at least, counted
        # from its subscription's answer: a loaded machine may take a while to connect);
        # like the rates, up to three windows: a machine that keeps the service off the CPU
        # for a few pair periods makes any client lose pairs, the stalled ones or not
        for _ in range(3):
            marks = Marks(client)
            reader, _ = asyncio.run(
                collect(
                    ws_url(base),
                    {"topics": ["scans"]},
                    3.0,
                    until=lambda out: len(out) >= 20,
                    at_ack=marks,
                    at_end=marks,
                )
            )
            if len(reader) >= 0.7 * marks.pairs and max(m["dropped"] for m in reader) <= 2:
                break
        doc = client.get("/rigs/sim/streams").json()
    finally:
        for s in socks:
            s.close()
    assert alone > 5, f"the rig alone runs at {alone:.1f} pairs/s"
    assert crowded >= 0.8 * alone, (alone, crowded)
    seqs = [m["seq"] for m in reader]
    assert len(seqs) >= 0.7 * marks.pairs and seqs == sorted(set(seqs)), (len(seqs), marks.pairs)
    assert max(m["dropped"] for m in reader) <= 2
    stalled = [c for c in doc["clients"] if c["kind"] == "ws" and c["dropped"] > 0]
    assert len(stalled) >= 20
    for c in stalled:
        # each lost what it could not take, and nothing vanished uncounted
        assert c["queued"] == c["dropped"] + c["delivered"] + c["pending"]
        assert c["dropped"] >= 0.5 * 4.0 * crowded
    assert doc["dropped_total"] >= sum(c["dropped"] for c in stalled)
    # the hub lets them go when they close
    wait_until(
        lambda: not client.get("/rigs/sim/streams").json()["clients"],
        15,
        "the stalled clients to be unsubscribed",
        poll=0.2,
    )
