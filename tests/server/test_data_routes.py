"""The data routes: every result's headers and body, its formats, ``?wait=true``
and the encode-once cache.

Formats and waiting are read over real HTTP from the real service (uvicorn in
its own process, the built-in sim rig); the encode-once property is counted
in-process, on a rig stopped after a few pairs so that every request asks
for the same result."""

from __future__ import annotations

import asyncio
import importlib
import io
import itertools
import json
import sys
import threading
import time
from collections.abc import Iterator

import cv2
import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from rigsync.drivers.sim import code
from rigsync.rig.managed import RigResult
from rigsync.server.app import SWITCH_INTERVAL_S, create_app
from rigsync.server.encoding import EncodeCache, ply_bytes

from tests.serving import serve
from tests.waiting import wait_until

W, H = 752, 480
BOX_M = 4.0
ROI_TOP, ROI_BOTTOM = 120, 360  # the UAV rig's band of rows: no depth outside it


# -- the cache on its own ------------------------------------------------------------------------


def latest(seq: int, published: float | None = None) -> RigResult:
    return RigResult(
        seq,
        0,
        None,
        published=published if published is not None else float(seq),  # type: ignore[arg-type]
    )


def test_concurrent_requests_for_one_key_run_one_encoder() -> None:
    cache = EncodeCache()
    calls = []
    gate = threading.Event()

    def encode() -> bytes:
        calls.append(1)
        gate.wait(5.0)  # everyone asks while the first encoding runs
        return b"body"

    async def ask_all() -> list[bytes]:
        tasks = [
            asyncio.ensure_future(cache.get("sim", latest(7), "depth", ("png16",), encode))
            for _ in range(50)
        ]
        await asyncio.sleep(0.05)
        gate.set()
        return await asyncio.gather(*tasks)

    try:
        bodies = asyncio.run(ask_all())
        assert bodies == [b"body"] * 50
        assert len(calls) == 1 and cache.encodes == 1 and cache.shared == 49
        # another key of the same result is another encoding (the count is real)
        assert cache.future("sim", latest(7), "depth", ("npy",), lambda: b"npy").result() == b"npy"
        assert cache.encodes == 2
        # later requests for a kept key are answered from it
        assert cache.future("sim", latest(7), "depth", ("png16",), encode).result() == b"body"
        assert len(calls) == 1
    finally:
        cache.close()


def test_only_the_newest_result_is_kept() -> None:
    cache = EncodeCache()
    try:
        for seq in range(1, 6):
            cache.future("sim", latest(seq), "depth", (), lambda s=seq: b"x" * 1000 * s).result()
        assert cache.kept_bytes() == 5000  # seq 5 alone
        # the older result is encoded again (not kept), the newest is not
        cache.future("sim", latest(4), "depth", (), lambda: b"old").result()
        cache.future("sim", latest(5), "depth", (), lambda: b"new").result()
        assert cache.encodes == 6 and cache.kept_bytes() == 5000
        # a restarted rig counts again from 1: a later publication is newer
        again = cache.future("sim", latest(1, published=100.0), "depth", (), lambda: b"run 2")
        assert again.result() == b"run 2" and cache.kept_bytes() == 5
        # rigs are kept apart
        cache.future("other", latest(9), "depth", (), lambda: b"yy").result()
        assert cache.kept_bytes() == 7
    finally:
        cache.close()


def test_a_failed_encoding_is_not_kept() -> None:
    cache = EncodeCache()

    def broken() -> bytes:
        raise ValueError("cannot")

    try:
        with pytest.raises(ValueError, match="cannot"):
            cache.future("sim", latest(1), "depth", (), broken).result()
        assert cache.future("sim", latest(1), "depth", (), lambda: b"ok").result() == b"ok"
        assert cache.encodes == 2
    finally:
        cache.close()


def test_encoding_runs_in_the_pool_not_in_the_callers_thread() -> None:
    cache = EncodeCache()
    try:
        where = cache.future(
            "sim", latest(1), "t", (), lambda: threading.current_thread().name.encode()
        ).result()
        assert where.startswith(b"rigsync-encode")
    finally:
        cache.close()


def test_ply_header_counts_its_vertices() -> None:
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    data = ply_bytes(pts, "frame")
    header, body = parse_ply(data)
    assert "element vertex 4" in header and "comment frame" in header
    assert np.array_equal(body, pts)


# -- encode once, through the routes ---------------------------------------------------------------


@pytest.fixture(scope="module")
def stopped_app() -> Iterator[FastAPI]:
    """The sim rig run until it has results, then stopped: its newest result
    stays the same for every request."""
    app = create_app()
    manager = app.state.manager
    manager.start()
    try:
        wait_until(
            lambda: (x := manager.get("sim").latest) is not None and x.seq >= 3, 60, "3 pairs"
        )
    finally:
        manager.stop()
    yield app
    cache = getattr(app.state, "encoder", None)
    if cache is not None:
        cache.close()


def test_the_service_shortens_the_gil_switch_interval_while_it_runs() -> None:
    """The rig's numpy threads take the GIL back faster beside a busy loop;
    the process gets its own interval back when the service stops."""
    previous = sys.getswitchinterval()  # 1 ms already while another test's service runs
    sys.setswitchinterval(0.004)  # the process's own, for this test
    try:
        with TestClient(create_app()) as client:
            assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
            assert client.get("/health").status_code == 200
        assert sys.getswitchinterval() == pytest.approx(0.004)
    finally:
        sys.setswitchinterval(previous)
    assert SWITCH_INTERVAL_S < 0.004


def ask(app: FastAPI, paths: list[str]) -> list[httpx.Response]:
    async def run() -> list[httpx.Response]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            return await asyncio.gather(*(c.get(p) for p in paths))

    return asyncio.run(run())


@pytest.mark.parametrize(
    "path, where, encoder",
    [
        ("/rigs/sim/depth/latest", "routes.data", "depth_png16"),
        ("/rigs/sim/depth/latest?format=npy", "routes.data", "depth_npy"),
        ("/rigs/sim/images/pair/latest", "encoding", "image_bytes"),
        ("/rigs/sim/disparity/latest?format=jpeg", "encoding", "disparity_image"),
    ],
)
def test_many_clients_one_encoding(
    stopped_app: FastAPI, monkeypatch: pytest.MonkeyPatch, path: str, where: str, encoder: str
) -> None:
    module = importlib.import_module(f"rigsync.server.{where}")
    real = getattr(module, encoder)
    calls: list[int] = []

    def counted(*args: object, **kwargs: object) -> bytes:
        calls.append(1)
        time.sleep(0.05)  # the others ask while it runs
        return real(*args, **kwargs)

    monkeypatch.setattr(module, encoder, counted)
    answers = ask(stopped_app, [path] * 30)
    assert {r.status_code for r in answers} == {200}
    assert len({r.content for r in answers}) == 1
    assert len({r.headers["X-Rigsync-Seq"] for r in answers}) == 1
    assert len(calls) == 1
    # another quality of the same view is another encoding
    if "jpeg" in path:
        ask(stopped_app, [path + "&quality=20"] * 5)
        assert len(calls) == 2


@pytest.mark.parametrize("view", ["left", "disparity"])
def test_streams_and_polling_clients_share_one_jpeg(stopped_app: FastAPI, view: str) -> None:
    """An MJPEG viewer's part is the bytes a client polling the same view as
    JPEG gets, encoded once for both (the app's one encode cache)."""
    from rigsync.server.routes.streams import jpeg

    cache = stopped_app.state.encoder
    rig = stopped_app.state.manager.get("sim")
    path = "/disparity/latest" if view == "disparity" else f"/images/{view}/latest"
    before = cache.encodes
    (polled,) = ask(stopped_app, [f"/rigs/sim{path}?format=jpeg&quality=70"])
    assert polled.status_code == 200 and polled.headers["content-type"] == "image/jpeg"
    streamed = asyncio.run(jpeg(cache, rig, rig.latest, view, 70))
    assert streamed == polled.content
    assert cache.encodes - before == 1
    asyncio.run(jpeg(cache, rig, rig.latest, view, 71))  # control: another quality encodes
    assert cache.encodes - before == 2


def test_wait_on_a_stopped_rig_is_503(stopped_app: FastAPI) -> None:
    (r,) = ask(stopped_app, ["/rigs/sim/scans/latest?wait=true&timeout_s=1"])
    assert r.status_code == 503 and "stopped" in r.json()["detail"]
    (r,) = ask(stopped_app, ["/rigs/sim/scans/latest"])  # the last result is still there
    assert r.status_code == 200 and r.json()["seq"] >= 3


# -- the live service ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def service() -> Iterator[httpx.Client]:
    with serve(rate_hz=5.0) as running:  # results to read, not 20 a second
        yield running.client


def decode(resp: httpx.Response) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None, f"{resp.headers.get('content-type')} does not decode"
    return img


def same_pair(service: httpx.Client, *requests: tuple[str, dict]) -> list[httpx.Response]:
    """The answers to ``requests`` for one pair (the rig runs on meanwhile; a loaded
    machine may publish between the answers many times in a row: 60 s of tries)."""

    def answers() -> list[httpx.Response] | None:
        got = [service.get(p, params=q) for p, q in requests]
        return got if len({r.headers["X-Rigsync-Seq"] for r in got}) == 1 else None

    return wait_until(answers, 60, f"a single pair answering all of {requests}")


def parse_ply(data: bytes) -> tuple[str, np.ndarray]:
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii")
    assert header.startswith("ply\nformat binary_little_endian 1.0\n")
    n = int(next(x for x in header.splitlines() if x.startswith("element vertex")).split()[-1])
    body = np.frombuffer(data[end:], dtype="<f4")
    assert body.size == 3 * n, f"{body.size} floats after a header of {n} vertices"
    return header, body.reshape(n, 3)


def test_headers_and_bodies_name_their_pair(service: httpx.Client) -> None:
    """Binary answers carry the pair in headers; JSON ones in both."""
    for path in ("/rigs/sim/scans/latest", "/rigs/sim/obstacles/latest"):
        r = service.get(path)
        assert r.status_code == 200 and r.headers["content-type"] == "application/json"
        body = r.json()
        assert int(r.headers["X-Rigsync-Seq"]) == body["seq"]
        stamp = body["stamp"]["sec"] * 1_000_000_000 + body["stamp"]["nanosec"]
        assert int(r.headers["X-Rigsync-Stamp-Ns"]) == stamp
        assert abs(stamp / 1e9 - time.time()) < 60
    scans = service.get("/rigs/sim/scans/latest").json()
    assert set(scans) == {"seq", "stamp", "age_s", "stale", "blind", "horizontal", "vertical"}
    assert len(scans["horizontal"]["ranges"]) > 100
    for path in (
        "/rigs/sim/depth/latest",
        "/rigs/sim/disparity/latest",
        "/rigs/sim/images/left/latest",
        "/rigs/sim/cloud/latest",
    ):
        r = service.get(path)
        assert r.status_code == 200, path
        assert int(r.headers["X-Rigsync-Seq"]) > 0 and int(r.headers["X-Rigsync-Stamp-Ns"]) > 0


def test_depth_png16_png_and_npy(service: httpx.Client) -> None:
    png16, png, npy = same_pair(
        service,
        ("/rigs/sim/depth/latest", {"format": "png16"}),
        ("/rigs/sim/depth/latest", {"format": "png"}),
        ("/rigs/sim/depth/latest", {"format": "npy"}),
    )
    assert png16.content == png.content  # png is png16's alias
    mm = decode(png16)
    assert mm.dtype == np.uint16 and mm.shape == (H, W)
    assert npy.headers["content-type"] == "application/x-npy"
    depth = np.load(io.BytesIO(npy.content), allow_pickle=False)
    assert depth.dtype == np.float32 and depth.shape == (H, W)
    valid = np.isfinite(depth) & (depth > 0)
    assert valid.sum() > 10_000 and (mm[~valid] == 0).all()
    assert np.abs(mm[valid] - depth[valid] * 1000.0).max() <= 1.0
    box = depth[200:280, 320:400]
    assert np.nanmedian(box[np.isfinite(box)]) == pytest.approx(BOX_M, rel=0.02)


def test_disparity_colour_png_and_jpeg(service: httpx.Client) -> None:
    png, jpeg, low = same_pair(
        service,
        ("/rigs/sim/disparity/latest", {}),
        ("/rigs/sim/disparity/latest", {"format": "jpeg", "quality": 95}),
        ("/rigs/sim/disparity/latest", {"format": "jpeg", "quality": 5}),
    )
    assert png.headers["content-type"] == "image/png"
    assert jpeg.headers["content-type"] == "image/jpeg"
    colour = decode(png)
    assert colour.shape == (H, W, 3) and colour.dtype == np.uint8
    assert (colour[:ROI_TOP] == 0).all() and (colour[ROI_BOTTOM:] == 0).all()  # no match there
    band = colour[ROI_TOP:ROI_BOTTOM]
    assert (band.max(axis=2) > 0).mean() > 0.5  # matched pixels have a colour
    assert len(np.unique(band.reshape(-1, 3), axis=0)) > 20  # a colour map, not one colour
    j = decode(jpeg)
    assert j.shape == (H, W, 3)
    assert np.abs(j.astype(int) - colour).mean() < 8  # the same picture, lossy
    assert len(low.content) < len(jpeg.content)  # quality is applied
    lo, hi = (int(v) for v in png.headers["X-Rigsync-Disparity-Range"].split(","))
    assert (lo, hi) == (3, 67)  # the UAV matcher: minDisparity 3, numDisparities 64
    bad = service.get("/rigs/sim/disparity/latest", params={"quality": 101, "format": "jpeg"})
    assert bad.status_code == 422 and "quality" in bad.text


def test_images_of_every_view(service: httpx.Client) -> None:
    left, right, pair, rect, rect_pair = same_pair(
        service,
        ("/rigs/sim/images/left/latest", {}),
        ("/rigs/sim/images/right/latest", {}),
        ("/rigs/sim/images/pair/latest", {}),
        ("/rigs/sim/images/rectified/latest", {}),
        ("/rigs/sim/images/pair/latest", {"rectified": "true"}),
    )
    seq = int(left.headers["X-Rigsync-Seq"])
    lv, rv, pv, rectv = decode(left), decode(right), decode(pair), decode(rect)
    assert lv.shape == rv.shape == (H, W)
    assert code.decode(lv) == code.decode(rv) == seq  # both views of this trigger
    assert pv.shape == (H, 2 * W)
    assert np.array_equal(pv[:, :W], lv) and np.array_equal(pv[:, W:], rv)
    assert rectv.shape == (H, 2 * W)
    assert np.array_equal(rectv, decode(rect_pair))  # ?rectified=true still works
    assert not np.array_equal(rectv, pv)  # the sim's lenses distort: rectified differs
    jpeg = service.get("/rigs/sim/images/left/latest", params={"format": "jpeg"})
    assert jpeg.headers["content-type"] == "image/jpeg" and decode(jpeg).shape == (H, W)
    bad = service.get("/rigs/sim/images/middle/latest")
    assert bad.status_code == 422 and "view" in bad.text


def test_cloud_ply_and_npy(service: httpx.Client) -> None:
    ply, npy, depth = same_pair(
        service,
        ("/rigs/sim/cloud/latest", {}),
        ("/rigs/sim/cloud/latest", {"format": "npy"}),
        ("/rigs/sim/depth/latest", {"format": "npy"}),
    )
    assert ply.headers["content-type"] == "application/x-ply"
    _, pts = parse_ply(ply.content)
    arr = np.load(io.BytesIO(npy.content), allow_pickle=False)
    assert arr.dtype == np.float32 and arr.shape == pts.shape and np.array_equal(arr, pts)
    d = np.load(io.BytesIO(depth.content), allow_pickle=False)
    valid = np.isfinite(d) & (d > 0)
    assert len(pts) == valid.sum() > 10_000  # one point per pixel with a depth
    assert np.array_equal(np.sort(pts[:, 2]), np.sort(d[valid]))  # z is the depth
    # the box 4 m ahead, in the optical frame (x right, y down): on the axis
    ahead = pts[(np.abs(pts[:, 0]) < 0.2) & (np.abs(pts[:, 1]) < 0.2)]
    assert len(ahead) > 100 and np.median(ahead[:, 2]) == pytest.approx(BOX_M, rel=0.02)


@pytest.mark.parametrize(
    "path",
    [
        "/rigs/sim/scans/latest",
        "/rigs/sim/depth/latest",
        "/rigs/sim/images/pair/latest",
        "/rigs/sim/cloud/latest?format=npy",
        "/rigs/sim/obstacles/latest",
    ],
)
def test_wait_answers_a_newer_result(service: httpx.Client, path: str) -> None:
    # a first obstacles request waits 5 s for on-request clustering, which takes the time
    # the rig leaves it: on a loaded machine it may answer 503 (Retry-After) first
    first = wait_until(
        lambda: (r := service.get(path, timeout=30.0)).status_code == 200 and r,
        60,
        f"a first answer of {path}",
    )
    seen = int(first.headers["X-Rigsync-Seq"])
    wait = {"wait": "true", "timeout_s": 20}  # obstacle reports come a clustering apart
    after = service.get(path, params={**wait, "after": seen}, timeout=30.0)
    assert after.status_code == 200 and int(after.headers["X-Rigsync-Seq"]) > seen
    # without after: newer than the newest at request time (never the same twice)
    again = service.get(path, params=wait, timeout=30.0)
    assert again.status_code == 200
    assert int(again.headers["X-Rigsync-Seq"]) > int(after.headers["X-Rigsync-Seq"])


def test_wait_follows_every_pair(service: httpx.Client) -> None:
    """A client that always waits gets each result once, in trigger order."""
    seqs = [service.get("/rigs/sim/scans/latest").json()["seq"]]
    for _ in range(8):
        r = service.get("/rigs/sim/scans/latest", params={"wait": "true", "after": seqs[-1]})
        seqs.append(r.json()["seq"])
    assert all(b > a for a, b in itertools.pairwise(seqs))


def test_wait_times_out_cleanly(service: httpx.Client) -> None:
    began = time.monotonic()
    r = service.get(
        "/rigs/sim/depth/latest", params={"wait": "true", "after": 10**12, "timeout_s": 0.5}
    )
    assert time.monotonic() - began >= 0.5
    assert r.status_code == 504 and r.headers["content-type"] == "application/json"
    assert "timeout_s=0.5" in r.json()["detail"] and "sim" in r.json()["detail"]
    for bad in ({"timeout_s": 31}, {"timeout_s": 0}, {"after": "x"}):
        r = service.get("/rigs/sim/depth/latest", params={"wait": "true", **bad})
        assert r.status_code == 422 and next(iter(bad)) in r.text


def test_waiting_clients_do_not_hold_up_others(service: httpx.Client) -> None:
    """40 clients waiting for a result that never comes, and the service
    still answers everyone else: they wait on the event loop, not in threads."""
    base = str(service.base_url)

    async def run() -> tuple[list[int], list[int]]:
        async with httpx.AsyncClient(base_url=base, timeout=30.0) as c:
            # long enough for the others to be answered on a loaded machine meanwhile
            params = {"wait": "true", "after": 10**12, "timeout_s": 15}
            waiting = [
                asyncio.ensure_future(c.get("/rigs/sim/scans/latest", params=params))
                for _ in range(40)
            ]
            await asyncio.sleep(0.5)
            others = [await c.get("/rigs/sim/depth/latest") for _ in range(5)]
            pending = sum(not w.done() for w in waiting)
            done = await asyncio.gather(*waiting)
            return [r.status_code for r in others] + [pending], [r.status_code for r in done]

    others, waited = asyncio.run(run())
    assert others[:5] == [200] * 5
    assert others[5] == 40  # answered while all 40 still waited
    assert waited == [504] * 40


class _SentTexts:
    """What a WebSocket session needs of its socket: the app, and a send."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.texts: list[str] = []

    async def send_text(self, text: str) -> None:
        self.texts.append(text)


def test_websocket_clients_share_one_message_per_pair(
    stopped_app: FastAPI, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Five clients with nothing lost get one string, made once; a client that
    has lost pairs gets its own (its ``dropped`` differs), made once more."""
    from rigsync.server.streams import hub_of

    # by import name: the routes package names its router ``streams`` too
    routes = importlib.import_module("rigsync.server.routes.streams")

    made: list[tuple[str, int]] = []
    real = routes.message

    def counting(topic: str, seq: int | None, stamp_ns: int, dropped: int, body: str) -> str:
        made.append((topic, dropped))
        return real(topic, seq, stamp_ns, dropped, body)

    monkeypatch.setattr(routes, "message", counting)
    rig = stopped_app.state.manager.get("sim")
    stream = hub_of(stopped_app).stream(rig)
    cache = stopped_app.state.encoder

    async def run() -> list[_SentTexts]:
        sockets = [_SentTexts(stopped_app) for _ in range(6)]
        sessions = [
            routes.Session(s, stream, stopped_app.state.manager, ("scans",), 1, cache)  # type: ignore[arg-type]
            for s in sockets
        ]
        sessions[-1].sub.dropped = 2
        try:
            await asyncio.gather(*(s.send_pair(rig.latest) for s in sessions))
        finally:
            for s in sessions:
                stream.unsubscribe(s.sub)
        return sockets

    sockets = asyncio.run(run())
    texts = [s.texts[0] for s in sockets]
    assert all(len(s.texts) == 1 for s in sockets)
    assert all(t is texts[0] for t in texts[:5])  # one object, not five equal ones
    assert made == [("scans", 0), ("scans", 2)]
    first, last = json.loads(texts[0]), json.loads(texts[5])
    assert first["seq"] == last["seq"] == rig.latest.seq
    assert (first["dropped"], last["dropped"]) == (0, 2)
    for m in (first, last):
        assert m["data"].pop("age_s") >= 0  # the message's age when it was made
    assert first["data"] == last["data"] and first["data"]["horizontal"]
